"""Prediction runs of paper §5.1: every test flight × M × setting, ``n_runs`` stochastic rollouts each.

Start state at M: the actual point k = round(M × (n − 1)) of the test flight (its state M × flight
duration after t0), with its absolute time, elapsed time k·Δt and, for OnePolicy, the forecast METAR.
All starts that share a policy are rolled out in one batched call (``pipeline.gail.rollout``).
The actual trajectory compared against is the flight's points after k; the predicted points are the
rollout's points after the start.
"""

from __future__ import annotations

import multiprocessing
import zlib
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from pipeline.config import RouteConfig
from pipeline.evaluate.config import (
    MEDIAN_OF,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_BC,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_TRUE_CLUSTER,
    ONE_POLICY,
    ONE_POLICY_BC,
    ONE_POLICY_MEAN,
    STOCHASTIC_SETTINGS,
    EvaluationConfig,
)
from pipeline.evaluate.metrics import METRIC_COLUMNS, score_predictions
from pipeline.features import METAR_FEATURES
from pipeline.gail.rollout import StartBatch
from pipeline.predict.policies import roll_policy
from pipeline.predict.tracks import median_track

PREDICTION_COLUMNS = ("setting", "route", "flight_id", "M", "run", "step", "time_s", "lon_deg", "lat_deg", "alt_m")


class EvaluationInputError(ValueError):
    """Test flights, clusters or policies that cannot be evaluated; the message names them."""


@dataclass(frozen=True)
class RouteTestSet:
    """The test flights of one route: trajectories plus the per-flight cluster and forecast weather.

    ``flights`` columns: flight_id, true_cluster, predicted_cluster, and the five ``metar_*`` forecast
    features (destination METAR in force at t0 + the classifier's mean training duration, paper §5.1).
    """

    route: RouteConfig
    trajectories: pd.DataFrame
    flights: pd.DataFrame


@dataclass(frozen=True)
class PolicyBank:
    """Policies by key: cluster key for the cluster policies, route name for OnePolicy."""

    cluster: Mapping[str, object] = field(default_factory=dict)
    cluster_bc: Mapping[str, object] = field(default_factory=dict)
    one: Mapping[str, object] = field(default_factory=dict)
    one_bc: Mapping[str, object] = field(default_factory=dict)
    medoids: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Cluster key → medoid trajectory (n, 3) lon_deg, lat_deg, alt_m."""


# setting → (bank attribute, flights column holding the key; None = the route name)
_POLICY_OF = {
    MULT_POLICIES: ("cluster", "predicted_cluster"),
    MULT_POLICIES_TRUE_CLUSTER: ("cluster", "true_cluster"),
    MULT_POLICIES_BC: ("cluster_bc", "predicted_cluster"),
    ONE_POLICY: ("one", None),
    ONE_POLICY_BC: ("one_bc", None),
    MEDOID: ("medoids", "predicted_cluster"),
    MULT_POLICIES_MEAN: ("cluster", "predicted_cluster"),
    ONE_POLICY_MEAN: ("one", None),
}
_POLICY_OF.update({median: _POLICY_OF[base] for median, base in MEDIAN_OF.items()})
_MEAN_ACTION = frozenset({MULT_POLICIES_MEAN, ONE_POLICY_MEAN})


@dataclass(frozen=True)
class Starts:
    """One row per (flight, M): the start state and the actual future after it."""

    table: pd.DataFrame
    """flight_id, M, k, lon_deg, lat_deg, alt_m, time_s, elapsed_s, arrival_time_s, + flights columns."""
    future: list[np.ndarray]
    """Actual points after the start, (m, 3) each, in table order."""


def build_starts(test: RouteTestSet, start_fractions) -> Starts:
    """Start states at every M for every test flight (paper §5.1)."""
    traj = test.trajectories.sort_values(["flight_id", "step"], kind="stable")
    info = test.flights.set_index("flight_id")
    rows, future = [], []
    for fid, f in traj.groupby("flight_id", sort=True):
        if fid not in info.index:
            continue
        xyz = f[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
        t = f["time_s"].to_numpy(dtype=float)
        if len(xyz) < 3 or not np.isfinite(xyz).all():
            raise EvaluationInputError(f"test flight {fid}: {len(xyz)} points or NaN positions; cannot evaluate")
        for m in start_fractions:
            k = int(round(m * (len(xyz) - 1)))
            k = min(k, len(xyz) - 2)
            rows.append({"flight_id": fid, "M": float(m), "k": k, "lon_deg": xyz[k, 0], "lat_deg": xyz[k, 1],
                         "alt_m": xyz[k, 2], "time_s": t[k], "elapsed_s": t[k] - t[0], "arrival_time_s": t[-1]})
            future.append(xyz[k + 1:])
    missing = sorted(set(info.index) - set(traj["flight_id"]))
    if missing:
        raise EvaluationInputError(f"route {test.route.name}: test flights without trajectories, e.g. {missing[:5]}")
    table = pd.DataFrame(rows).merge(test.flights, on="flight_id", how="left")
    return Starts(table, future)


def _seed(base: int, *parts: str) -> int:
    return (base * 1_000_003 + zlib.crc32("/".join(parts).encode())) % (2**63 - 1)


def _medoid_prediction(medoid: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The medoid's points after its point nearest (3-D, metres, locally) to the start state."""
    lat0 = np.radians(start[1])
    dx = (medoid[:, 0] - start[0]) * 111_320.0 * np.cos(lat0)
    dy = (medoid[:, 1] - start[1]) * 110_540.0
    dz = medoid[:, 2] - start[2]
    j = int(np.argmin(dx**2 + dy**2 + dz**2))
    rest = medoid[j + 1:]
    return rest if len(rest) else medoid[-1:]


@dataclass
class SettingResult:
    setting: str
    predictions: pd.DataFrame
    metrics: pd.DataFrame


@dataclass
class Rolled:
    """One setting's predictions before scoring: per start its key, per run its points after the start."""

    setting: str
    keys: np.ndarray
    """Policy / cluster key of every start (``starts.table`` order)."""
    tracks: list[np.ndarray]
    """Points after the start of every run, start-major then run."""
    reached: np.ndarray
    n_runs: int
    shared_from: str | None = None
    """Setting whose runs (and scores) this one reuses where ``shared`` is True (``share_true_cluster_runs``)."""
    shared: np.ndarray | None = None
    """Per run: True where the run is ``shared_from``'s run, so it is scored once."""


def roll_setting(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather,
                 config: EvaluationConfig, device: str = "cpu") -> Rolled:
    """Roll out one setting for every start (batched per policy); the medoid is placed, not rolled."""
    rolled = _roll(setting, test, starts, bank, weather, config, device, None)
    _check_tracks(setting, rolled.tracks)
    return rolled


def share_true_cluster_runs(test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
                            mult: Rolled, device: str = "cpu") -> Rolled:
    """``MultPolicies-TrueCluster`` from the ``MultPolicies`` runs ``mult``: where the classifier picked the true
    cluster the two settings roll out the same policy from the same start, so those runs are reused as they are
    (common random numbers: the two settings then differ only on the misclassified flights, which is what the
    baseline is for, and the paired comparison is sharper); only the misclassified starts are rolled out, with
    the true cluster's policy and this setting's own seed."""
    table = starts.table
    same = table["true_cluster"].astype(str).to_numpy() == table["predicted_cluster"].astype(str).to_numpy()
    own = _roll(MULT_POLICIES_TRUE_CLUSTER, test, starts, bank, weather, config, device, ~same)
    k = mult.n_runs
    shared = np.repeat(same, k)
    tracks = [m if sh else o for m, o, sh in zip(mult.tracks, own.tracks, shared, strict=True)]
    _check_tracks(MULT_POLICIES_TRUE_CLUSTER, tracks)
    reached = np.where(shared, mult.reached, own.reached)
    return Rolled(MULT_POLICIES_TRUE_CLUSTER, own.keys, tracks, reached, k, MULT_POLICIES, shared)


def _check_tracks(setting: str, tracks: list) -> None:
    too_short = [k for k, p in enumerate(tracks) if p is None or len(p) == 0]
    if too_short:
        raise EvaluationInputError(f"{setting}: {len(too_short)} runs produced no point after the start")


def _roll(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
          device: str, only: np.ndarray | None) -> Rolled:
    """``roll_setting`` for the starts where ``only`` is True (None = all); the other runs' tracks are None."""
    attr, key_col = _POLICY_OF[setting]
    source = getattr(bank, attr)
    table = starts.table
    keys = table[key_col].astype(str).to_numpy() if key_col else np.full(len(table), test.route.name)
    missing = sorted(set(keys) - set(source))
    if missing:
        raise EvaluationInputError(f"{setting}: no {attr} model for {missing} (route {test.route.name})")
    n_runs = config.n_runs if setting in STOCHASTIC_SETTINGS else 1
    pred_tracks: list[np.ndarray | None] = [None] * (len(table) * n_runs)
    reached = np.zeros(len(table) * n_runs, dtype=bool)
    for key in sorted(set(keys)):
        rows = np.flatnonzero((keys == key) if only is None else (keys == key) & only)
        if not len(rows):
            continue
        if setting == MEDOID:
            for i in rows:
                start = table.loc[i, ["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
                pred_tracks[i] = _medoid_prediction(np.asarray(source[key], dtype=float), start)
                reached[i] = True
            continue
        policy = source[key]
        gen = torch.Generator(device=device).manual_seed(_seed(config.seed, setting, key))
        for b0 in range(0, len(rows), config.rollout_batch_starts):
            batch = rows[b0:b0 + config.rollout_batch_starts]
            sub = table.iloc[batch]
            metar = sub[list(METAR_FEATURES)].to_numpy(dtype=float) if policy.uses_metar else None
            sb = StartBatch(sub["lon_deg"].to_numpy(), sub["lat_deg"].to_numpy(), sub["alt_m"].to_numpy(),
                            sub["time_s"].to_numpy(), sub["elapsed_s"].to_numpy(), metar)
            res = roll_policy(policy, weather, test.route, sb, n_runs, gen, max_steps=config.max_steps,
                              deterministic=setting in _MEAN_ACTION, compact_below=config.rollout_compact_below)
            for local, i in enumerate(batch):
                for r in range(n_runs):
                    row = local * n_runs + r
                    n = int(res.lengths[row])
                    pred_tracks[i * n_runs + r] = res.positions[row, 1:n]
                    reached[i * n_runs + r] = bool(res.reached[row])
    return Rolled(setting, keys, pred_tracks, reached, n_runs)


def median_of(setting: str, base: Rolled) -> Rolled:
    """The median track of ``base``'s runs per start as one prediction (``MEDIAN_OF``); it counts as reached
    when at least half of the runs reached the destination."""
    n_start = len(base.keys)
    if len(base.tracks) != n_start * base.n_runs:
        raise EvaluationInputError(f"{setting}: {len(base.tracks)} runs of {base.setting} for {n_start} starts")
    k = base.n_runs
    tracks = [median_track(base.tracks[i * k:(i + 1) * k]) for i in range(n_start)]
    reached = base.reached.reshape(n_start, k).mean(axis=1) >= 0.5
    return Rolled(setting, base.keys, tracks, reached, 1)


def _score_args(rolled: Rolled, test: RouteTestSet, starts: Starts, config: EvaluationConfig) -> tuple[list, dict]:
    """Arguments of ``score_predictions`` for every run of ``rolled`` that is not shared with another setting."""
    table = starts.table
    start_rows = np.repeat(np.arange(len(table)), rolled.n_runs)
    tracks = rolled.tracks
    if rolled.shared is not None:
        own = np.flatnonzero(~rolled.shared)
        tracks, start_rows = [tracks[i] for i in own], start_rows[own]
    args = [tracks, starts.future, start_rows, table["time_s"].to_numpy()[start_rows],
            table["arrival_time_s"].to_numpy(), test.route.dt_s]
    return args, {"course": config.course, "window_steps": config.dtw_window_steps}


def _with_shared_scores(rolled: Rolled, own_scored: pd.DataFrame, base_scored: pd.DataFrame) -> pd.DataFrame:
    """All runs' scores in run order: the shared runs' rows from the setting they are shared with."""
    shared, own = np.flatnonzero(rolled.shared), np.flatnonzero(~rolled.shared)
    parts = [base_scored.iloc[shared]]
    if len(own):
        parts.append(own_scored)
    both = pd.concat(parts, ignore_index=True)
    return both.iloc[np.argsort(np.concatenate([shared, own]), kind="stable")].reset_index(drop=True)


def _assemble(rolled: Rolled, test: RouteTestSet, starts: Starts, scored: pd.DataFrame) -> SettingResult:
    table = starts.table
    start_rows = np.repeat(np.arange(len(table)), rolled.n_runs)
    runs = np.tile(np.arange(rolled.n_runs), len(table))
    meta = pd.DataFrame({
        "setting": rolled.setting, "route": test.route.name, "flight_id": table["flight_id"].to_numpy()[start_rows],
        "M": table["M"].to_numpy()[start_rows], "run": runs, "cluster_key": rolled.keys[start_rows],
        "true_cluster": table["true_cluster"].to_numpy()[start_rows], "reached": rolled.reached,
    })
    metrics = pd.concat([meta, scored], axis=1)
    predictions = _predictions_table(rolled.setting, test.route.name, table, start_rows, runs, rolled.tracks,
                                     test.route.dt_s)
    return SettingResult(rolled.setting, predictions, metrics)


def run_setting(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
                device: str = "cpu") -> SettingResult:
    """Roll out one setting for every start (batched per policy) and score every run."""
    rolled = roll_setting(setting, test, starts, bank, weather, config, device)
    args, kwargs = _score_args(rolled, test, starts, config)
    return _assemble(rolled, test, starts, score_predictions(*args, **kwargs))


def _predictions_table(setting, route, table, start_rows, runs, tracks, dt_s) -> pd.DataFrame:
    """Long table of every run, the start state as step 0 followed by the predicted points."""
    counts = np.array([len(p) + 1 for p in tracks])
    starts_xyz = table[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)[start_rows]
    xyz = np.concatenate([np.vstack([s[None, :], p]) for s, p in zip(starts_xyz, tracks, strict=True)])
    step = np.concatenate([np.arange(c) for c in counts]).astype(np.int32)
    rep = np.repeat(np.arange(len(tracks)), counts)
    t0 = table["time_s"].to_numpy(dtype=float)[start_rows][rep]
    return pd.DataFrame({
        "setting": pd.Categorical([setting] * len(step)),
        "route": pd.Categorical([route] * len(step)),
        "flight_id": pd.Categorical(table["flight_id"].to_numpy()[start_rows][rep]),
        "M": table["M"].to_numpy(dtype=np.float32)[start_rows][rep],
        "run": runs[rep].astype(np.int16),
        "step": step,
        "time_s": t0 + dt_s * step,
        "lon_deg": xyz[:, 0], "lat_deg": xyz[:, 1], "alt_m": xyz[:, 2],
    })


def available_settings(bank: PolicyBank, wanted) -> tuple[list[str], dict[str, str]]:
    """Settings that have models, and the reason each other wanted setting is skipped."""
    ok, skipped = [], {}
    for s in wanted:
        attr, _ = _POLICY_OF[s]
        if getattr(bank, attr):
            ok.append(s)
        else:
            skipped[s] = f"no {attr} models in the warehouse"
    return ok, skipped


def run_evaluation(tests: list[RouteTestSet], bank: PolicyBank, weather, config: EvaluationConfig,
                   device: str = "cpu", on_progress: Callable[[dict], None] | None = None):
    """Every route × setting; returns (predictions, metrics, skipped settings with reasons)."""
    settings, skipped = available_settings(bank, config.settings)
    preds, mets = [], []
    threads_before = torch.get_num_threads()
    if config.torch_threads is not None and device == "cpu":
        torch.set_num_threads(config.torch_threads)
    try:
        _run_all(tests, settings, bank, weather, config, device, on_progress, preds, mets)
    finally:
        torch.set_num_threads(threads_before)
    if not mets:
        raise EvaluationInputError(f"nothing to evaluate: settings {config.settings} skipped: {skipped}")
    predictions = pd.concat(preds, ignore_index=True)
    for c in ("setting", "route", "flight_id"):
        predictions[c] = predictions[c].astype("category")
    return predictions, pd.concat(mets, ignore_index=True), skipped


def _submit_chunks(pool: ProcessPoolExecutor, n_chunks: int, args: list, kwargs: dict) -> list:
    """``score_predictions`` over contiguous chunks of the runs, one per worker (results concatenate in order)."""
    tracks, future, start_rows, start_times, arrivals, dt_s = args
    n_chunks = max(1, min(n_chunks, len(tracks)))
    bounds = np.linspace(0, len(tracks), n_chunks + 1).astype(int)
    return [pool.submit(score_predictions, tracks[a:b], future, start_rows[a:b], start_times[a:b], arrivals, dt_s,
                        **kwargs) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _run_all(tests, settings, bank, weather, config, device, on_progress, preds, mets) -> None:
    """Roll the settings out in order; each one's scoring (DTW, geodesy: numpy/C, no torch) runs in a worker
    process while the next setting rolls out, so both cores work (``EvaluationConfig.scoring_workers``)."""
    pool = (ProcessPoolExecutor(config.scoring_workers, mp_context=multiprocessing.get_context("spawn"))
            if config.scoring_workers > 0 else None)
    pending: list[tuple] = []

    scored_of: dict[tuple[str, str], pd.DataFrame] = {}  # (route, MultPolicies) scores, for shared runs

    def finish(item) -> None:
        test, starts, rolled, job = item
        if pool is None:
            scored = job
        else:
            scored = (pd.concat([f.result() for f in job], ignore_index=True) if job
                      else pd.DataFrame(columns=list(METRIC_COLUMNS)))
        if rolled.setting == MULT_POLICIES:
            scored_of[(test.route.name, MULT_POLICIES)] = scored
        if rolled.shared_from is not None:  # finished after its base: scoring jobs finish in submission order
            scored = _with_shared_scores(rolled, scored, scored_of.pop((test.route.name, rolled.shared_from)))
        res = _assemble(rolled, test, starts, scored)
        preds.append(res.predictions)
        mets.append(res.metrics)
        if on_progress:
            on_progress({"route": test.route.name, "setting": res.setting, "runs": len(res.metrics),
                         "rmse_3d_m": float(res.metrics["rmse_3d_m"].mean())})

    try:
        for test in tests:
            starts = build_starts(test, config.start_fractions)
            done: dict[str, Rolled] = {}
            scored_here: set[str] = set()  # settings of this route already submitted for scoring
            for s in settings:
                if s in MEDIAN_OF:
                    base = MEDIAN_OF[s]
                    if base not in done:  # the median needs the runs even when the base setting was not asked for
                        done[base] = roll_setting(base, test, starts, bank, weather, config, device)
                    rolled = median_of(s, done[base])
                elif s == MULT_POLICIES_TRUE_CLUSTER and MULT_POLICIES in scored_here:
                    rolled = share_true_cluster_runs(test, starts, bank, weather, config, done[MULT_POLICIES], device)
                else:
                    rolled = roll_setting(s, test, starts, bank, weather, config, device)
                    if s in MEDIAN_OF.values() or s == MULT_POLICIES:
                        done[s] = rolled  # its runs are summarised by a median track or shared (true cluster)
                args, kwargs = _score_args(rolled, test, starts, config)
                job = _submit_chunks(pool, config.scoring_workers, args, kwargs) if pool is not None else score_predictions(*args, **kwargs)
                pending.append((test, starts, rolled, job))
                scored_here.add(s)
                while len(pending) > 1:  # keep one scoring job in flight behind the rollouts
                    finish(pending.pop(0))
        while pending:
            finish(pending.pop(0))
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
