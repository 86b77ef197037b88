"""Quality gates of the ingest outputs (blocking asset checks), as pure functions returning (passed, details)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.features import METAR_FEATURES
from pipeline.ingest.geo import group_starts
from pipeline.ingest.resample import TRAJECTORY_COLUMNS
from pipeline.inputs import InputSet
from pipeline.weather.cube import NOAA_FEATURES

TRAJECTORY_DTYPES = {"flight_id": "object", "route": "object", "step": "int32", "time_s": "float64",
                     "lon_deg": "float64", "lat_deg": "float64", "alt_m": "float64"}


def check_trajectories(traj: pd.DataFrame, dt_s_by_route: dict[str, float], tol_s: float) -> tuple[bool, dict]:
    """Canonical columns and dtypes, finite values, steps 0..n-1 per flight and time_s = t0 + step·Δt."""
    problems: list[str] = []
    if tuple(traj.columns) != TRAJECTORY_COLUMNS:
        problems.append(f"columns {list(traj.columns)} != {list(TRAJECTORY_COLUMNS)}")
        return False, {"problems": problems}
    for c, dt in TRAJECTORY_DTYPES.items():
        actual = str(traj[c].dtype)
        ok = actual in ("object", "string", "str") if dt == "object" else actual == dt
        if not ok:
            problems.append(f"column {c} has dtype {traj[c].dtype}, expected {dt}")
    num = traj[["time_s", "lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=np.float64)
    if not np.isfinite(num).all():
        problems.append(f"{int((~np.isfinite(num)).sum())} non-finite values")
    fid = traj["flight_id"].to_numpy()
    starts = group_starts(fid)
    n_flights = int(starts.sum())
    if traj["flight_id"].nunique() != n_flights:
        problems.append("rows are not grouped by flight_id")
    first_idx = np.cumsum(starts) - 1
    first_pos = np.flatnonzero(starts)[first_idx] if len(fid) else np.zeros(0, dtype=np.int64)
    step = traj["step"].to_numpy().astype(np.int64)
    expected_step = np.arange(len(fid)) - first_pos
    bad_step = step != expected_step
    if bad_step.any():
        problems.append(f"{int(bad_step.sum())} rows with step out of sequence, e.g. flight {fid[bad_step][0]}")
    unknown = sorted(set(traj["route"]) - set(dt_s_by_route))
    if unknown:
        problems.append(f"unknown route(s) {unknown}")
        max_dev = float("nan")
    else:
        dt = traj["route"].map(dt_s_by_route).to_numpy(dtype=np.float64)
        t = traj["time_s"].to_numpy()
        dev = np.abs(t - (t[first_pos] + step * dt)) if len(t) else np.zeros(0)
        max_dev = float(dev.max()) if dev.size else 0.0
        if max_dev > tol_s:
            problems.append(f"time_s deviates from t0 + step·Δt by up to {max_dev:.3g} s (tolerance {tol_s} s)")
    return not problems, {"flights": n_flights, "rows": len(traj), "max_dt_deviation_s": max_dev,
                          "problems": problems}


def check_enriched(enriched: pd.DataFrame, max_missing_fraction: float,
                   inputs: InputSet | None = None) -> tuple[bool, dict]:
    """Every weather feature of the month's present sources there and finite (fraction of missing values at most
    the threshold). ``inputs`` (default: both sources) says which sources the month has: an absent source's
    columns must be absent (none filled in), and are not counted as missing."""
    inputs = InputSet() if inputs is None else inputs
    cols = list(inputs.features())
    missing_cols = [c for c in cols if c not in enriched.columns]
    stray = [c for c in (*NOAA_FEATURES, *METAR_FEATURES) if c not in cols and c in enriched.columns]
    problems = [f"missing columns {missing_cols}"] * bool(missing_cols)
    problems += [f"columns {stray} of a source the month does not have"] * bool(stray)
    if problems:
        return False, {"problems": problems, "inputs": inputs.describe()}
    vals = enriched[cols].to_numpy(dtype=np.float64)
    per_col = {c: int(n) for c, n in zip(cols, (~np.isfinite(vals)).sum(axis=0), strict=True) if n}
    frac = float((~np.isfinite(vals)).mean()) if vals.size else 0.0
    passed = frac <= max_missing_fraction
    return passed, {"rows": len(enriched), "missing_fraction": frac, "missing_by_feature": per_col,
                    "threshold": max_missing_fraction, "inputs": inputs.describe(),
                    "sources_absent": list(inputs.absent)}
