"""Time the probabilistic scores and plausibility counts of the evaluation on a synthetic predictions table:
``--flights`` straight-in test flights of 300 points × 4 M, three stochastic settings of 20 runs and eight
deterministic ones (about the paper protocol's mix), each run a random walk about the actual future.

Reports seconds for ``ensemble.ensemble_scores`` and ``plausibility.plausibility_counts`` and the per-start
cost, to extrapolate to a paper-scale evaluation. Run: ``python bench/forecast_scores.py --flights 25``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.ensemble import ensemble_scores
from pipeline.evaluate.plausibility import plausibility_counts
from pipeline.evaluate.scoring import _predictions_table
from pipeline.evaluate.starts import RouteTestSet, build_starts
from pipeline.gail.toyworld import toy_route


def synthetic_predictions(n_flights: int, n_points: int = 300, seed: int = 0):
    route, rng = toy_route(), np.random.default_rng(seed)
    rows = []
    for f in range(n_flights):
        lon = route.destination.lon_deg + 1.8 - np.arange(n_points) * 0.006
        lat = route.destination.lat_deg + rng.normal(0, 0.001, n_points).cumsum()
        rows.append(pd.DataFrame({"flight_id": f"f{f}", "step": np.arange(n_points), "time_s": 5.0 * np.arange(n_points),
                                  "lon_deg": lon, "lat_deg": lat, "alt_m": np.linspace(9000, 700, n_points)}))
    flights = pd.DataFrame({"flight_id": [f"f{f}" for f in range(n_flights)], "true_cluster": "c",
                            "predicted_cluster": "c"})
    test = RouteTestSet(route, pd.concat(rows, ignore_index=True), flights)
    starts = build_starts(test, EvaluationConfig().start_fractions)
    parts = []
    for setting, n_runs in [("S0", 20), ("S1", 20), ("S2", 20)] + [(f"D{i}", 1) for i in range(8)]:
        tracks = [f + rng.normal(0, [0.005, 0.005, 50], f.shape).cumsum(axis=0) for f in starts.future
                  for _ in range(n_runs)]
        start_rows = np.repeat(np.arange(len(starts.table)), n_runs)
        runs = np.tile(np.arange(n_runs), len(starts.table))
        parts.append(_predictions_table(setting, route.name, starts.table, start_rows, runs, tracks, route.dt_s))
    preds = pd.concat(parts, ignore_index=True)
    for c in ("setting", "route", "flight_id"):
        preds[c] = preds[c].astype("category")
    return preds, test


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flights", type=int, default=25)
    args = ap.parse_args()
    preds, test = synthetic_predictions(args.flights)
    cfg = EvaluationConfig()
    t = time.perf_counter()
    ens = ensemble_scores(preds, [test], cfg)
    t_ens = time.perf_counter() - t
    t = time.perf_counter()
    counts = plausibility_counts(preds, {test.route.name: test.route}, cfg)
    t_pl = time.perf_counter() - t
    print(f"{len(preds)} predicted rows, {len(ens)} starts, {len(counts)} runs")
    print(f"ensemble_scores:     {t_ens:6.1f} s ({1000 * t_ens / len(ens):.1f} ms per start)")
    print(f"plausibility_counts: {t_pl:6.1f} s ({1e6 * t_pl / len(preds):.2f} µs per predicted row)")


if __name__ == "__main__":
    main()
