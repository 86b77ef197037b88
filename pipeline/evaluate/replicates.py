"""Training replicates: the same evaluation on warehouses trained with different ``TRAINING_SEED``.

One training run is one draw of the GAIL training noise; a comparison of two settings within it mixes what
the methods do with which seed each policy got. Given several lakes with the same landing data and test
flights, each trained with its own ``TRAINING_SEED``, this pools their ``prediction_metrics``: every flight's
value is its mean over replicates × runs, and the paired bootstrap over flights (``stats``) then estimates
the methods' expected difference over training seeds. Per-replicate means are shown beside it.

    python -m pipeline.evaluate.replicates /data/rep0 /data/rep1 [--out replicates.md]
        [--seed-ensemble MultPolicies-MeanAction]

``--seed-ensemble SETTING`` adds the per-step mean of a deterministic setting's track over the lakes
(``pipeline.evaluate.seed_ensemble``), compared with the setting itself, the medoid and the analogue.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.evaluate import stats, tables
from pipeline.evaluate.config import (
    ANALOGUE,
    CONSENSUS,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_MEDIAN,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
    ONE_POLICY_FORECAST,
    ONE_POLICY_FORECAST_MEDIAN,
    ONE_POLICY_MEAN,
    ONE_POLICY_MEDIAN,
)
from pipeline.evaluate.seed_ensemble import SUFFIX as SEED_ENSEMBLE
from pipeline.evaluate.starts import EvaluationInputError
from pipeline.lake import DataLake
from pipeline.warehouse import POLICY_ASSETS, MissingTableError, Warehouse

PAIRS = [(MULT_POLICIES, ONE_POLICY), (MULT_POLICIES_MEDIAN, ONE_POLICY_MEDIAN), (MULT_POLICIES_MEAN, ONE_POLICY_MEAN),
         (MULT_POLICIES_FORECAST, MULT_POLICIES), (ONE_POLICY_FORECAST, ONE_POLICY),
         (MULT_POLICIES_FORECAST_MEDIAN, MEDOID), (ONE_POLICY_FORECAST_MEDIAN, MEDOID),
         (MULT_POLICIES_FORECAST_MEDIAN, ANALOGUE), (CONSENSUS, MEDOID), (CONSENSUS, ANALOGUE),
         (CONSENSUS, MULT_POLICIES_MEAN)]
"""(a, b): a's 3-D RMSE against b's; pairs whose settings a lake did not evaluate are left out."""
FORECAST_PAIRS = [(CONSENSUS, MEDOID), (CONSENSUS, ANALOGUE)]
"""(a, b): the forecast's track against the baselines, compared in every replicate on its own too."""
ETA_PAIRS = [(CONSENSUS, MEDOID)]
"""(a, b): a's absolute ETA error against b's."""
ENERGY_PAIRS = [(MULTI_MODEL_FORECAST, MULT_POLICIES), (MULT_POLICIES_FORECAST, MULT_POLICIES),
                (ONE_POLICY_FORECAST, ONE_POLICY)]
"""(a, b): a's energy score against b's (the forecast's ensemble and sampling noise against the paper's)."""


class ReplicateError(ValueError):
    """Lakes that cannot be pooled; the message names the lake and what differs."""


def _training_seed(root: Path) -> int | None:
    """TRAINING_SEED recorded with the lake's policies (None if no policy records one)."""
    wh = Warehouse(DataLake(root))
    for meta in sorted(p for asset in POLICY_ASSETS for p in wh.lake.asset_dir("models").joinpath(asset).glob("*/policy.json")):
        seed = json.loads(meta.read_text()).get("meta", {}).get("training_seed")
        if seed is not None:
            return int(seed)
    return None


def load_ensemble_replicates(roots: list[str | Path]) -> pd.DataFrame | None:
    """Concatenated ``ensemble_metrics`` with a ``replicate`` column; None when a lake has none."""
    frames = []
    for i, root in enumerate(roots):
        e = Warehouse(DataLake(root)).ensemble_metrics_if_any()
        if e is None:
            return None
        frames.append(e.assign(replicate=i))
    return pd.concat(frames, ignore_index=True)


def load_replicates(roots: list[str | Path]) -> pd.DataFrame:
    """Concatenated ``prediction_metrics`` of every lake with ``replicate`` (0..) and ``training_seed`` columns.

    Every lake must have evaluated the same (route, flight, M) starts for each setting it shares with the
    first lake, or pooling would compare different flights."""
    if len(roots) < 2:
        raise ReplicateError(f"need at least two lakes to pool replicates, got {len(roots)}")
    frames, seeds = [], []
    for i, root in enumerate(roots):
        try:
            m = Warehouse(DataLake(root)).prediction_metrics()
        except MissingTableError as exc:
            raise ReplicateError(f"{root}: {exc}") from None
        seed = _training_seed(Path(root))
        seeds.append(seed)
        frames.append(m.assign(replicate=i, training_seed=seed if seed is not None else -1))
    dup = [s for s in set(seeds) if s is not None and seeds.count(s) > 1]
    if dup:
        raise ReplicateError(f"lakes {list(map(str, roots))} share TRAINING_SEED {dup}: they are not independent")
    ref = frames[0]
    for root, m in zip(roots[1:], frames[1:], strict=True):
        for setting in sorted(set(ref["setting"]) & set(m["setting"])):
            a = set(map(tuple, ref.loc[ref["setting"] == setting, ["route", "flight_id", "M"]].to_numpy()))
            b = set(map(tuple, m.loc[m["setting"] == setting, ["route", "flight_id", "M"]].to_numpy()))
            if a != b:
                raise ReplicateError(f"{root}: setting {setting} was evaluated on other starts than {roots[0]} "
                                     f"({len(a ^ b)} (route, flight, M) differ, e.g. {sorted(a ^ b)[:2]})")
    return pd.concat(frames, ignore_index=True)


def per_replicate_means(pooled: pd.DataFrame, settings: tuple[str, ...], column: str = "rmse_3d_m") -> pd.DataFrame:
    """Mean ``column`` per (M) × (setting, replicate)."""
    hit = pooled[pooled["setting"].isin(settings)]
    out = hit.groupby(["M", "setting", "replicate"], observed=True)[column].mean().unstack(["setting", "replicate"])
    out.columns = [f"{s} r{r}" for s, r in out.columns]
    return out


def per_replicate_comparisons(frame: pd.DataFrame, pairs, column: str = "rmse_3d_m") -> pd.DataFrame:
    """The paired bootstrap of ``pairs`` within each replicate: one row per (a, b, M), one column per replicate
    holding "difference [95 % CI] verdict"."""
    rows: dict[tuple, dict[str, str]] = {}
    for rep, part in frame.groupby("replicate", sort=True):
        for r in stats.comparison_table(part, list(pairs), column=column).itertuples(index=False):
            rows.setdefault((r.a, r.b, r.M), {})[f"r{rep}"] = (
                f"{r.diff_a_minus_b:+,.0f} [{r.ci95_low:+,.0f}, {r.ci95_high:+,.0f}] {r.verdict}")
    out = pd.DataFrame.from_dict(rows, orient="index")
    if len(out):
        out.index = pd.MultiIndex.from_tuples(out.index, names=["a", "b", "M"])
    return out


def with_seed_ensembles(pooled: pd.DataFrame, roots: list[str | Path], settings: list[str]
                        ) -> tuple[pd.DataFrame, list[tuple[str, str]]]:
    """``pooled`` with the seed ensembles of ``settings`` over ``roots`` (``pipeline.evaluate.seed_ensemble``)
    added as settings of their own, and the pairs that compare each with its setting, the medoid and the
    analogue."""
    from pipeline.evaluate.seed_ensemble import seed_ensemble_metrics

    frames, pairs = [pooled], []
    for setting in settings:
        frames.append(seed_ensemble_metrics(roots, setting).assign(replicate=0, training_seed=-1))
        pairs += [(setting + SEED_ENSEMBLE, b) for b in (setting, MEDOID, ANALOGUE)]
    return pd.concat(frames, ignore_index=True), pairs


def replicate_report(pooled: pd.DataFrame, pairs=PAIRS, ensemble: pd.DataFrame | None = None,
                     eta_pairs: list[tuple[str, str]] | None = None) -> str:
    """Markdown: per-replicate means and the pooled paired comparisons (of the energy score too, given the
    lakes' ``ensemble`` metrics; of the absolute ETA error for ``eta_pairs``)."""
    # a seed ensemble is one prediction over all replicates, not a per-replicate value
    settings = tuple(dict.fromkeys(s for p in pairs for s in p if not s.endswith(SEED_ENSEMBLE)))
    n_rep = pooled["replicate"].nunique()
    seeds = pooled.groupby("replicate")["training_seed"].first().to_dict()
    cmp = stats.comparison_table(pooled, list(pairs))
    lines = [f"# Training replicates ({n_rep} lakes, TRAINING_SEED {seeds})", "",
             "3-D RMSE (m), mean over test flights and runs, per replicate:", "",
             tables.frame_markdown(per_replicate_means(pooled, settings), 0), "",
             "Pooled over replicates (each flight's mean over replicates × runs), paired bootstrap over flights:", "",
             tables.frame_markdown(cmp.set_index(["a", "b"]), 0)]
    own = pooled[pooled["training_seed"] != -1]  # a seed ensemble has no replicate of its own
    per = per_replicate_comparisons(own, FORECAST_PAIRS)
    if len(per):
        lines += ["", "The forecast's track against the baselines in each replicate (3-D RMSE, m; paired bootstrap "
                  "over flights):", "", tables.frame_markdown(per, 0)]
    eta_pairs = list(dict.fromkeys([*ETA_PAIRS, *(eta_pairs or [])]))
    eta = stats.comparison_table(pooled, eta_pairs, column="eta_abs_error_s")
    if len(eta):
        lines += ["", "Absolute ETA error (s), pooled the same way:", "",
                  tables.frame_markdown(eta.set_index(["a", "b"]), 0)]
        per = per_replicate_comparisons(own, ETA_PAIRS, column="eta_abs_error_s")
        if len(per):
            lines += ["", "and in each replicate:", "", tables.frame_markdown(per, 0)]
    if ensemble is not None:
        for column, title in (("energy_score_m", "Energy score (m)"),
                              ("fair_energy_score_m", "Fair energy score (m; unbiased whatever the number of runs)")):
            if column not in ensemble.columns:
                continue
            energy = stats.comparison_table(ensemble, ENERGY_PAIRS, column=column)
            if len(energy):
                lines += ["", f"{title}, pooled the same way:", "",
                          tables.frame_markdown(energy.set_index(["a", "b"]), 0)]
                per = per_replicate_comparisons(ensemble, ENERGY_PAIRS, column=column)
                lines += ["", "and in each replicate:", "", tables.frame_markdown(per, 0)]
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("lakes", nargs="+", help="DATA_ROOTs of the replicates (same landing data, own TRAINING_SEED)")
    ap.add_argument("--out", help="also write the Markdown here")
    ap.add_argument("--seed-ensemble", action="append", default=[], metavar="SETTING",
                    help="also score the per-step mean of this deterministic setting's track over the lakes "
                         "(e.g. MultPolicies-MeanAction) against it, the medoid and the analogue; repeatable")
    args = ap.parse_args(argv)
    try:
        pooled = load_replicates(args.lakes)
        pairs, eta_pairs = list(PAIRS), []
        if args.seed_ensemble:
            pooled, extra = with_seed_ensembles(pooled, args.lakes, args.seed_ensemble)
            pairs += extra
            eta_pairs = [p for p in extra if p[1] == MEDOID]
    except (ReplicateError, EvaluationInputError) as exc:
        raise SystemExit(f"replicates: {exc}") from None
    text = replicate_report(pooled, pairs, ensemble=load_ensemble_replicates(args.lakes), eta_pairs=eta_pairs)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0 if np.isfinite(pooled["rmse_3d_m"]).any() else 1


if __name__ == "__main__":
    raise SystemExit(main())
