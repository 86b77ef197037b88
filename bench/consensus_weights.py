"""Benchmark (accuracy): the consensus track's weights on evaluated warehouses, and a cross-fitted check.

For each lake (same data, own ``TRAINING_SEED``), from the evaluation's stored tracks of ``Medoid``,
``MultPolicies-MeanAction`` and ``OnePolicy-MeanAction`` (no rollouts), the consensus (``pipeline.predict.consensus``,
without the envelope, which changes its RMSE by under a metre) is scored for a grid of weights: the medoid's
(0.4 / 0.5 / 0.6) × OnePolicy's (0 … 0.25), MultPolicies the rest. Prints each grid point's 3-D RMSE against the
medoid, pooled over the lakes (mean over M), and the cross-fitted check: the weights chosen on one half of each
lake's test flights (by mean RMSE) and scored on the other half, per lake and M, as the difference from the
medoid with a paired-bootstrap 95 % interval. docs/decisions.md has the run that chose ``CONSENSUS_WEIGHTS``.

    .venv/bin/python bench/consensus_weights.py R0 R1 R2

A lake without an evaluation is reported and skipped (exit 0), so ``make bench`` runs on a fresh checkout.
"""

from __future__ import annotations

import argparse
import zlib

import numpy as np
import pandas as pd

from pipeline.config import load_routes
from pipeline.evaluate.config import MEDOID, MULT_POLICIES_MEAN, ONE_POLICY_MEAN, EvaluationConfig
from pipeline.evaluate.inputs import load_test_sets
from pipeline.evaluate.metrics import score_predictions
from pipeline.evaluate.starts import build_starts
from pipeline.lake import DataLake
from pipeline.predict.consensus import consensus_track
from pipeline.warehouse import MissingTableError, Warehouse

GRID = [(md, one) for md in (0.4, 0.5, 0.6) for one in (0.0, 0.1, 0.15, 0.2, 0.25)]


def _tracks(p: pd.DataFrame, setting: str, route: str) -> dict:
    d = p[(p["setting"] == setting) & (p["route"] == route) & (p["step"] > 0)]
    return {(str(f), round(float(m), 6)): g.sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy(float)
            for (f, m), g in d.groupby(["flight_id", "M"], observed=True)}


def _rmse(preds: list[np.ndarray], starts, dt_s: float) -> np.ndarray:
    t = starts.table
    return score_predictions(preds, starts.future, np.arange(len(preds)), t["time_s"].to_numpy(),
                             t["arrival_time_s"].to_numpy(), dt_s)["rmse_3d_m"].to_numpy()


def lake_scores(root: str) -> pd.DataFrame:
    """One row per (weights, flight, M): the consensus's and the medoid's 3-D RMSE on one lake."""
    lake = DataLake(root)
    cfg = EvaluationConfig()
    inputs = load_test_sets(lake, load_routes(lake.routes_path), cfg.max_test_flights)
    p = Warehouse(lake).predictions()
    rows = []
    for test in inputs.tests:
        starts = build_starts(test, cfg.start_fractions)
        t = starts.table
        keys = [(str(f), round(float(m), 6)) for f, m in zip(t["flight_id"], t["M"], strict=True)]
        tr = {s: _tracks(p, s, test.route.name) for s in (MEDOID, MULT_POLICIES_MEAN, ONE_POLICY_MEAN)}

        medoid = _rmse([tr[MEDOID][k] for k in keys], starts, test.route.dt_s)
        for md, one in GRID:
            preds = [consensus_track(tr[MEDOID][k], [tr[MULT_POLICIES_MEAN][k], tr[ONE_POLICY_MEAN][k]],
                                     [round(1.0 - md - one, 6), one], md) for k in keys]
            rmse = _rmse(preds, starts, test.route.dt_s)
            rows.append(pd.DataFrame({"lake": root, "weights": f"medoid {md} / OnePolicy {one}",
                                      "flight_id": t["flight_id"].astype(str).to_numpy(), "M": t["M"].to_numpy(),
                                      "rmse": rmse, "medoid": medoid}))
    return pd.concat(rows, ignore_index=True)


def _ci(d: np.ndarray, seed: int = 0) -> str:
    boot = d[np.random.default_rng(seed).integers(0, len(d), size=(2000, len(d)))].mean(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return f"{d.mean():+.0f} [{lo:+.0f}, {hi:+.0f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("lakes", nargs="*", default=["data"], help="evaluated lakes (default ./data)")
    lakes = []
    for root in ap.parse_args().lakes:
        try:
            Warehouse(DataLake(root)).prediction_metrics()
            lakes.append(root)
        except (MissingTableError, FileNotFoundError, ValueError) as exc:
            print(f"skipped {root}: {exc}")
    if not lakes:
        return
    df = pd.concat([lake_scores(r) for r in lakes], ignore_index=True)
    df["diff"] = df["rmse"] - df["medoid"]
    print("grid, pooled over lakes: mean 3-D RMSE over M (m) and its difference from the medoid")
    print(df.groupby("weights")[["rmse", "diff"]].mean().sort_values("rmse").round(1).to_string())
    df["fold"] = df["flight_id"].map(lambda f: zlib.crc32(f.encode()) % 2)
    held = []
    for lake in lakes:
        for fold in (0, 1):
            cal = df[(df["lake"] == lake) & (df["fold"] != fold)]
            best = cal.groupby("weights")["rmse"].mean().idxmin()
            print(f"{lake}, flights of fold {fold}: weights chosen on the other fold: {best}")
            held.append(df[(df["lake"] == lake) & (df["fold"] == fold) & (df["weights"] == best)])
    cf = pd.concat(held)
    print("cross-fitted consensus − medoid (m), paired bootstrap over flights:")
    for m, g in cf.groupby("M"):
        per = " | ".join(f"{lake}: {_ci(x['diff'].to_numpy())}" for lake, x in g.groupby("lake"))
        print(f"M={m:g}: pooled {_ci(g.groupby('flight_id')['diff'].mean().to_numpy())} | {per}")


if __name__ == "__main__":
    main()
