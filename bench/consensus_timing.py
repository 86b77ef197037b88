"""Benchmark (accuracy): the consensus track's timing on evaluated warehouses, a grid of τ½ and a cross-fitted check.

The consensus has the medoid's points, so untimed it arrives when the medoid does; ``timed_consensus`` re-times it
to round(w · m + (1 − w) · n) steps, n its own, m the median of the arrived forecast runs' and
w = τ² / (τ² + τ½²) at its remaining time τ = n · Δt (``pipeline.predict.consensus``; the envelope keeps the
number of steps). For each lake (same data, own ``TRAINING_SEED``) the ETA error of that timing is computed from the evaluation's stored
``Medoid`` and ``MultiModel-Forecast`` rows of ``prediction_metrics`` (no rollouts) for a grid of τ½, and printed
as the mean absolute error per M pooled over the lakes, with the number of lakes whose error is above the
medoid's at each M. The cross-fitted check chooses τ½ by mean absolute error on one half of the test flights and
scores it on the other. docs/decisions.md has the run that chose ``CONSENSUS_ETA_HALF_S``.

    .venv/bin/python bench/consensus_timing.py R0 R1 R2

A lake without an evaluation is reported and skipped (exit 0), so ``make bench`` runs on a fresh checkout.
"""

from __future__ import annotations

import argparse
import zlib

import numpy as np
import pandas as pd

from pipeline.evaluate.config import MEDOID, MULTI_MODEL_FORECAST
from pipeline.lake import DataLake
from pipeline.predict.consensus import runs_eta_weight
from pipeline.warehouse import MissingTableError, Warehouse

GRID_S = (600.0, 900.0, 1200.0, 1500.0, 1800.0, 2100.0, 2400.0, 3600.0)
KEYS = ["flight_id", "M"]


def starts_table(metrics: pd.DataFrame, dt_s: float) -> pd.DataFrame:
    """Per start: the medoid's steps and ETA error, the median steps of the forecast runs that arrived (a start
    with none keeps the medoid's timing: its runs' median is its own steps)."""
    m = metrics.assign(setting=metrics["setting"].astype(str), flight_id=metrics["flight_id"].astype(str))
    medoid = m[m["setting"] == MEDOID].set_index(KEYS)[["n_pred_points", "eta_error_s"]]
    forecast = m[m["setting"] == MULTI_MODEL_FORECAST]
    runs = forecast[forecast["reached"].astype(bool)].groupby(KEYS)["n_pred_points"].median()
    if medoid.empty or runs.empty:
        raise MissingTableError(f"prediction_metrics has no {MEDOID} or {MULTI_MODEL_FORECAST} rows")
    out = medoid.rename(columns={"n_pred_points": "n_medoid", "eta_error_s": "medoid_error_s"})
    out["runs_median_steps"] = runs.reindex(out.index).fillna(out["n_medoid"])
    return out.reset_index().assign(dt_s=dt_s)


def timed_error_s(t: pd.DataFrame, eta_half_s: float) -> np.ndarray:
    """The ETA error of the timed consensus at each start (``timed_consensus``'s step count)."""
    n = t["n_medoid"].to_numpy(float)
    w = np.array([runs_eta_weight(x * dt, eta_half_s) for x, dt in zip(n, t["dt_s"], strict=True)])
    steps = np.maximum(1, np.round(w * t["runs_median_steps"].to_numpy(float) + (1.0 - w) * n))
    return t["medoid_error_s"].to_numpy(float) + t["dt_s"].to_numpy(float) * (steps - n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("lakes", nargs="*", default=["data"], help="evaluated lakes (default ./data)")
    ap.add_argument("--dt-s", type=float, default=5.0, help="the routes' Δt (default 5 s)")
    a = ap.parse_args()
    tables = []
    for root in a.lakes:
        try:
            metrics = Warehouse(DataLake(root)).prediction_metrics()
            tables.append(starts_table(metrics, a.dt_s).assign(lake=root))
        except MissingTableError as exc:
            print(f"skipped {root}: {exc}")
    if not tables:
        return
    t = pd.concat(tables, ignore_index=True)
    rows = []
    for half in (None, *GRID_S):
        err = np.abs(t["medoid_error_s"].to_numpy() if half is None else timed_error_s(t, half))
        d = t.assign(abs_error_s=err)
        per_lake = d.groupby(["lake", "M"])["abs_error_s"].mean().unstack("M")
        medoid = t.assign(abs_error_s=t["medoid_error_s"].abs()).groupby(["lake", "M"])["abs_error_s"].mean().unstack("M")
        row = {"eta_half_s": "medoid" if half is None else f"{half:g}"}
        row.update({f"M={m:g}": round(v, 1) for m, v in d.groupby("M")["abs_error_s"].mean().items()})
        row["lakes above the medoid (per M)"] = "/".join(str(int(v)) for v in (per_lake > medoid + 1e-9).sum())
        rows.append(row)
    runs_err = (t["medoid_error_s"] + t["dt_s"] * (t["runs_median_steps"] - t["n_medoid"])).abs()
    rows.append({"eta_half_s": "runs' median", **{f"M={m:g}": round(v, 1) for m, v in
                                                  t.assign(e=runs_err).groupby("M")["e"].mean().items()}})
    print("ETA mean absolute error (s), pooled over the lakes' test flights:")
    print(pd.DataFrame(rows).fillna("").to_string(index=False))
    fold = t["flight_id"].map(lambda f: zlib.crc32(f.encode()) % 2)
    held = []
    for k in (0, 1):
        cal, test = t[fold != k], t[fold == k]
        best = min(GRID_S, key=lambda h: float(np.abs(timed_error_s(cal, h)).mean()))
        print(f"flights of fold {k}: τ½ chosen on the other fold by MAE: {best:g} s")
        held.append(test.assign(abs_error_s=np.abs(timed_error_s(test, best)), medoid=test["medoid_error_s"].abs()))
    h = pd.concat(held)
    print("cross-fitted MAE per M (s):", " / ".join(f"{v:.1f}" for v in h.groupby("M")["abs_error_s"].mean()),
          "| medoid:", " / ".join(f"{v:.1f}" for v in h.groupby("M")["medoid"].mean()))


if __name__ == "__main__":
    main()
