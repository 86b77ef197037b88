"""Resampling onto an exact Δt grid assuming constant velocity between consecutive points (paper §5.1:
"interpolates points in trajectories, so that two points have a temporal distance of Δt = 5 seconds").

Each flight's grid is aligned to multiples of Δt: t0 = ⌈t_first / Δt⌉·Δt and ``time_s = t0 + step·Δt``
exactly, for every grid time within [t_first, t_last]. All flights are interpolated in one vectorised pass.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.ingest.geo import group_starts

TRAJECTORY_COLUMNS = ("flight_id", "route", "step", "time_s", "lon_deg", "lat_deg", "alt_m")


def resample_flights(points: pd.DataFrame, dt_s_by_route: dict[str, float]) -> pd.DataFrame:
    """Trajectories table (docs/architecture.md) from cleaned points sorted by (flight_id, time_s)."""
    if points.empty:
        return pd.DataFrame({c: pd.Series(dtype=t) for c, t in zip(
            TRAJECTORY_COLUMNS, (object, object, np.int32, np.float64, np.float64, np.float64, np.float64),
            strict=True)})
    fid = points["flight_id"].to_numpy()
    t = points["time_s"].to_numpy(dtype=np.float64)
    first = np.flatnonzero(group_starts(fid))
    last = np.append(first[1:] - 1, len(t) - 1)
    routes = points["route"].to_numpy()[first]
    dt = np.array([dt_s_by_route[r] for r in routes], dtype=np.float64)
    t0 = np.ceil(t[first] / dt) * dt
    n_steps = np.floor((t[last] - t0) / dt).astype(np.int64) + 1
    n_steps = np.maximum(n_steps, 0)

    total = int(n_steps.sum())
    flight = np.repeat(np.arange(len(first)), n_steps)
    step = np.arange(total) - np.repeat(np.cumsum(n_steps) - n_steps, n_steps)
    tg = t0[flight] + step * dt[flight]

    # Left raw neighbour of each grid time within its own flight (searchsorted on a per-flight offset key).
    span = float(np.max(t[last] - t[first])) + 1.0
    key_raw = np.repeat(np.arange(len(first)), last - first + 1) * span + (t - np.repeat(t[first], last - first + 1))
    key_grid = flight * span + (tg - t[first][flight])
    left = np.searchsorted(key_raw, key_grid, side="right") - 1
    left = np.clip(left, first[flight], np.maximum(last[flight] - 1, first[flight]))
    right = np.minimum(left + 1, last[flight])
    denom = t[right] - t[left]
    w = np.where(denom > 0, (tg - t[left]) / np.where(denom > 0, denom, 1.0), 0.0)

    out = {"flight_id": fid[first][flight], "route": routes[flight], "step": step.astype(np.int32), "time_s": tg}
    for col in ("lon_deg", "lat_deg", "alt_m"):
        x = points[col].to_numpy(dtype=np.float64)
        out[col] = x[left] + w * (x[right] - x[left])
    return pd.DataFrame(out, columns=list(TRAJECTORY_COLUMNS))
