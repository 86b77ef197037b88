"""Fitting a route's forecast spec on its own calibration flights, by the evaluation's proper scores.

The calibration flights (``pipeline.cluster.split``: held out from training, never test flights) are started at
the evaluation's start fractions M and forecast through ``pipeline.forecast.forecaster`` exactly as the
evaluation will; each constant of the stack is then chosen in turn, the others held at the values chosen so far
(coordinate search from the prior):

1. the sampling noise far from and near the destination (``sampling_log_std``, ``near_log_std``): the lowest
   mean fair energy score of the pooled runs (a proper score of the ensemble as a distribution);
2. the approach re-timing's outer edge (``approach_radius_m``, or none): the lowest mean |error| of the pooled
   runs' median arrival time;
3. the spread factors: ``time_spread`` by the ETA interval's coverage nearest nominal, ``alt_spread`` by the
   altitude band's (ties: the lower energy score);
4. the consensus weights: the lowest mean 3-D RMSE (DTW-matched, the paper's measure) of the consensus track;
5. the consensus's re-timing ``consensus_eta_half_s``: the lowest mean |ETA error| of the consensus track.

Candidates that change only stages 3–6 reuse the runs already rolled out (``forecast_starts(reuse=…)``). A route
with fewer calibration flights than ``CalibrationConfig.min_flights`` keeps the prior, and the record says so.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.ensemble import level_name, score_start
from pipeline.evaluate.metrics import score_predictions
from pipeline.evaluate.starts import RouteTestSet, Starts, build_starts
from pipeline.forecast.forecaster import (
    ForecastBatch,
    ForecastError,
    ForecastModels,
    ForecastStarts,
    Runs,
    forecast_starts,
    start_seed,
)
from pipeline.forecast.search import CalibrationConfig
from pipeline.forecast.spec import CALIBRATED, STAGES, ForecastSpec
from pipeline.predict.settings import MEDOID, MULT_POLICIES, MULT_POLICIES_MEAN, ONE_POLICY, ONE_POLICY_MEAN


@dataclass
class Calibration:
    """A route's calibration: the spec it gives, every candidate tried and why it ended where it did."""

    route: str
    spec: ForecastSpec
    search: pd.DataFrame = field(default_factory=pd.DataFrame)
    """One row per candidate: stage, parameter, value, objective, the scores, chosen."""
    ablation: pd.DataFrame = field(default_factory=pd.DataFrame)
    """The calibrated spec with each stage switched off in turn, on the calibration flights (``ablation``)."""
    n_flights: int = 0
    n_starts: int = 0
    notes: list[str] = field(default_factory=list)

    def record(self) -> dict:
        """The JSON record the ``forecast_calibration`` asset writes (the warehouse reads ``spec`` back)."""
        return {"route": self.route, "spec": self.spec.to_dict(), "n_flights": self.n_flights,
                "n_starts": self.n_starts, "notes": list(self.notes),
                "search": self.search.replace({np.nan: None}).to_dict("records"),
                "ablation": self.ablation.replace({np.nan: None}).to_dict("records")}


class _Scorer:
    """Scores of a forecast on the calibration starts, by the evaluation's own functions."""

    def __init__(self, test: RouteTestSet, starts: Starts, config: EvaluationConfig, level: float):
        self.test, self.starts, self.config, self.level = test, starts, config, level
        self.table = starts.table
        self.dt_s = test.route.dt_s

    def runs(self, runs: Runs) -> dict[str, float]:
        """Mean over starts of the pooled runs' fair energy score, coverages at ``level`` and |median ETA error|."""
        rows = []
        t = self.table
        for i in range(len(t)):
            tracks, _ = runs.of(i)
            s = score_start(tracks, t[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)[i], self.starts.future[i],
                            float(t["time_s"].iat[i]), float(t["arrival_time_s"].iat[i]), self.dt_s, (self.level,))
            eta = float(t["time_s"].iat[i]) + self.dt_s * np.median([len(r) for r in tracks])
            s["eta_median_abs_error_s"] = abs(eta - float(t["arrival_time_s"].iat[i]))
            rows.append(s)
        r = pd.DataFrame(rows)
        q = level_name(self.level)
        return {"energy_score_m": float(r["fair_energy_score_m"].mean()),
                "lateral_cover": float(r[f"lateral_cover_{q}"].mean()), "alt_cover": float(r[f"alt_cover_{q}"].mean()),
                "eta_cover": float(r[f"eta_cover_{q}"].mean()),
                "eta_median_abs_error_s": float(r["eta_median_abs_error_s"].mean())}

    def track(self, tracks: list[np.ndarray]) -> dict[str, float]:
        """Mean over M of the per-M mean 3-D RMSE and |ETA error| of one track per start."""
        t = self.table
        scored = score_predictions(tracks, self.starts.future, np.arange(len(t)), t["time_s"].to_numpy(dtype=float),
                                   t["arrival_time_s"].to_numpy(dtype=float), self.dt_s, course=self.config.course,
                                   window_steps=self.config.dtw_window_steps)
        scored["M"] = t["M"].to_numpy()
        per_m = scored.groupby("M")[["rmse_3d_m", "eta_abs_error_s"]].mean()
        return {"rmse_3d_m": float(per_m["rmse_3d_m"].mean()), "eta_abs_error_s": float(per_m["eta_abs_error_s"].mean())}


def calibration_starts(test: RouteTestSet, config: EvaluationConfig) -> tuple[Starts, ForecastStarts]:
    """The calibration flights' start states at the evaluation's M, with their random-stream seeds."""
    starts = build_starts(test, config.start_fractions)
    t = starts.table
    seeds = [start_seed(config.seed, test.route.name, f, f"{m:g}")
             for f, m in zip(t["flight_id"].astype(str), t["M"].astype(float), strict=True)]
    return starts, ForecastStarts.from_table(t, seeds)


def calibrate_route(test: RouteTestSet, models: ForecastModels, weather, config: EvaluationConfig,
                    prior: ForecastSpec, search: CalibrationConfig | None = None, device: str = "cpu",
                    ablate: bool = True) -> Calibration:
    """The route's spec fitted on its calibration flights ``test`` (module doc; ``search`` None =
    ``config.calibration``); the prior where it cannot be."""
    search = config.calibration if search is None else search
    route = test.route
    n_flights = int(test.flights["flight_id"].nunique())
    if n_flights < search.min_flights:
        return Calibration(route.name, prior, n_flights=n_flights, notes=[
            f"{route.name}: {n_flights} calibration flights, fewer than the {search.min_flights} a calibration needs: "
            f"the forecast keeps the prior spec (chosen on {prior.fitted_on})"])
    starts, fstarts = calibration_starts(test, config)
    scorer = _Scorer(test, starts, config, search.level)
    both = (MULT_POLICIES, ONE_POLICY)

    def run(spec: ForecastSpec, reuse=None, consensus: bool = False) -> ForecastBatch:
        return forecast_starts(spec, models, route, fstarts, weather, config.n_runs, pipelines=both,
                               consensus=consensus, max_steps=config.max_steps, device=device,
                               batch_starts=config.rollout_batch_starts, compact_below=config.rollout_compact_below,
                               reuse=reuse)

    rows: list[dict] = []
    try:
        spec, reuse = prior, None
        noise = [("sampling_log_std", [prior.sampling_log_std + d for d in search.log_std_offsets]
                  if prior.sampling_log_std is not None else [None])]
        if prior.sampling_log_std is not None and prior.near_log_std is not None:
            noise.append(("near_log_std", [prior.near_log_std + d for d in search.near_log_std_offsets]))
        for name, values in noise:  # stage 1: a new rollout per candidate
            scored = []
            for v in values:
                v = round(v, 6) if v is not None else None
                fc = run(spec.replace(**{name: v}))
                s = scorer.runs(fc.pooled)
                scored.append((v, s, s["energy_score_m"], fc.rollouts))
            best = min(range(len(scored)), key=lambda k: (scored[k][2], k))
            rows += _rows("noise", name, scored, best, "fair energy score (m)")
            spec, reuse = spec.replace(**{name: scored[best][0]}), scored[best][3]
        scored = []
        for radius in search.approach_radii_m:  # stage 2: the same runs re-timed
            cand = spec.replace(approach=False) if radius == 0 else spec.replace(approach=True,
                                                                                 approach_radius_m=radius)
            s = scorer.runs(run(cand, reuse).pooled)
            scored.append((radius, s, s["eta_median_abs_error_s"], None))
        best = min(range(len(scored)), key=lambda k: (scored[k][2], k))
        rows += _rows("approach", "approach_radius_m", scored, best, "|median ETA error| of the runs (s)")
        r = scored[best][0]
        spec = spec.replace(approach=False) if r == 0 else spec.replace(approach=True, approach_radius_m=r)
        for name, values, cover in (("time_spread", search.time_spreads, "eta_cover"),
                                    ("alt_spread", search.alt_spreads, "alt_cover")):  # stage 3
            scored = []
            for v in values:
                s = scorer.runs(run(spec.replace(**{name: v}), reuse).pooled)
                scored.append((v, s, abs(s[cover] - search.level), None))
            best = min(range(len(scored)), key=lambda k: (round(scored[k][2], 9), scored[k][1]["energy_score_m"], k))
            rows += _rows("spread", name, scored, best, f"|{cover} − {search.level:g}|")
            spec = spec.replace(**{name: scored[best][0]})
        scored = []
        for weights in _weight_grid(search):  # stage 4: the consensus of the same mean-action tracks
            fc = run(spec.replace(consensus_weights=weights), reuse, consensus=True)
            s = scorer.track(fc.consensus)
            scored.append((weights, s, s["rmse_3d_m"], None))
        best = min(range(len(scored)), key=lambda k: (scored[k][2], k))
        rows += _rows("consensus", "consensus_weights", scored, best, "3-D RMSE of the consensus (m)")
        spec = spec.replace(consensus_weights=scored[best][0])
        scored = []
        for v in search.eta_half_s:  # stage 5
            s = scorer.track(run(spec.replace(consensus_eta_half_s=v), reuse, consensus=True).consensus)
            scored.append((v, s, s["eta_abs_error_s"], None))
        best = min(range(len(scored)), key=lambda k: (scored[k][2], k))
        rows += _rows("consensus", "consensus_eta_half_s", scored, best, "|ETA error| of the consensus (s)")
        spec = spec.replace(consensus_eta_half_s=scored[best][0])
    except ForecastError as exc:
        return Calibration(route.name, prior, n_flights=n_flights, n_starts=len(starts.table), notes=[
            f"{route.name}: cannot calibrate ({exc}): the forecast keeps the prior spec"])
    months = sorted(pd.to_datetime(test.trajectories["time_s"], unit="s", utc=True).dt.strftime("%Y-%m").unique())
    spec = spec.replace(source=CALIBRATED, fitted_on=f"{n_flights} calibration flights of {route.name} "
                                                     f"({', '.join(months)}), {len(starts.table)} starts")
    out = Calibration(route.name, spec, pd.DataFrame(rows), n_flights=n_flights, n_starts=len(starts.table))
    if ablate:
        out.ablation = ablation(spec, run, scorer)
    return out


def _rows(stage: str, parameter: str, scored: list, best: int, objective: str) -> list[dict]:
    out = []
    for k, (value, scores, obj, _) in enumerate(scored):
        shown = (value if not isinstance(value, tuple) else
                 " / ".join(f"{n} {w:g}" for n, w in value))
        out.append({"stage": stage, "parameter": parameter, "value": str(shown), "objective": objective,
                    "objective_value": float(obj), "chosen": k == best, **scores})
    return out


def _weight_grid(search: CalibrationConfig) -> list[tuple[tuple[str, float], ...]]:
    """Distinct consensus weightings of the medoid and both mean-action tracks from the search's grids."""
    out, seen = [], set()
    for w in search.medoid_weights:
        for share in search.mult_shares:
            rest = 1.0 - w
            mult, one = round(rest * share, 6), round(rest * (1.0 - share), 6)
            weights = ((MEDOID, round(1.0 - mult - one, 6)), (MULT_POLICIES_MEAN, mult), (ONE_POLICY_MEAN, one))
            if weights not in seen:
                seen.add(weights)
                out.append(weights)
    return out


def ablation(spec: ForecastSpec, run, scorer: _Scorer) -> pd.DataFrame:
    """The spec as it is and with each stage of ``STAGES`` switched off in turn: the pooled runs' scores and the
    consensus track's, on ``scorer``'s starts; ``run(spec, reuse, consensus)`` makes a forecast."""
    rows = []
    full = run(spec, None, consensus=True)
    for stage, changes in {"none (the spec as it is)": {}, **STAGES}.items():
        off = spec.replace(**changes)
        if off == spec and changes:
            rows.append({"switched_off": stage, "note": "already off in this spec"})
            continue
        fc = full if not changes else run(off, full.rollouts, consensus=True)
        rows.append({"switched_off": stage, **scorer.runs(fc.pooled), **scorer.track(fc.consensus), "note": ""})
    return pd.DataFrame(rows)


def search_png(search: pd.DataFrame) -> bytes:
    """One panel per searched parameter: its objective per candidate, the chosen one marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = list(dict.fromkeys(search["parameter"]))
    fig, axes = plt.subplots(1, max(len(params), 1), figsize=(3.2 * max(len(params), 1), 3.0), squeeze=False)
    for ax, p in zip(axes[0], params, strict=False):
        sub = search[search["parameter"] == p].reset_index(drop=True)
        x = np.arange(len(sub))
        ax.plot(x, sub["objective_value"], "o-", color="tab:blue")
        chosen = sub.index[sub["chosen"]]
        ax.plot(x[chosen], sub.loc[chosen, "objective_value"], "o", color="tab:red", markersize=9)
        ax.set_xticks(x, [v[:14] for v in sub["value"]], rotation=60, fontsize=6)
        ax.set_title(p, fontsize=8)
        ax.set_ylabel(sub["objective"].iat[0], fontsize=6)
        ax.tick_params(axis="y", labelsize=6)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def calibrate_lake(lake, routes, config: EvaluationConfig, prior: ForecastSpec | None = None,
                   search: CalibrationConfig | None = None, device: str = "cpu") -> dict[str, Calibration]:
    """Every route's calibration from the lake's calibration flights (at most ``config.max_test_flights`` per
    route) and trained models; a route without calibration flights or models keeps the prior and says why."""
    from pipeline.evaluate.inputs import approach_schedules, load_policy_bank, load_test_sets, medoid_tracks
    from pipeline.evaluate.rolling import forecast_models
    from pipeline.evaluate.stage import lake_weather
    from pipeline.lake import LakeError

    prior = config.forecast if prior is None else prior
    try:
        inputs = load_test_sets(lake, routes, config.max_test_flights, split_name="calibration")
    except LakeError as exc:
        return {r.name: Calibration(r.name, prior, notes=[f"{r.name}: no calibration flights ({exc}): the forecast "
                                                          f"keeps the prior spec (chosen on {prior.fitted_on})"])
                for r in routes}
    keys = sorted(inputs.clusters["cluster_key"].unique())
    bank = load_policy_bank(lake, routes, keys, medoid_tracks(inputs.trajectories, inputs.clusters), device,
                            approach_speeds=approach_schedules(inputs))
    weather, _ = lake_weather(lake, inputs.months, bank, device)  # None without GRIB: no look-up
    out = {r: Calibration(r, prior, notes=[f"{why}: the forecast keeps the prior spec (chosen on {prior.fitted_on})"])
           for r, why in inputs.skipped_routes.items()}
    for test in inputs.tests:
        out[test.route.name] = calibrate_route(test, forecast_models(bank, test.route.name), weather, config, prior,
                                               search, device)
    for r in routes:
        out.setdefault(r.name, Calibration(r.name, prior, notes=[f"{r.name}: not in the calibration inputs: the "
                                                                 "forecast keeps the prior spec"]))
    return out
