"""Flying predicted tracks within an airliner's kinematic envelope.

A policy's runs (and a track combined from several) can step faster, climb or turn harder than an airliner
can, or dip below the aerodrome near the destination. ``fly_within`` re-flies such tracks step by step: from
the point reached so far it heads for the track's next point, but with its ground speed, vertical rate and
turn rate capped at ``safety`` × the envelope's limits and, within ``floor_radius_m`` of the destination, not
below the floor. Where a track is feasible the result is that track; where it is not, the re-flown track
pursues it and rejoins it as soon as the limits allow. The number of points (so the ETA) is unchanged.

Each step is ``pipeline.gail.envelope.envelope_step``: WGS84 geodesics, the definitions of the evaluation's
plausibility checks (``pipeline.evaluate.plausibility``).
"""

from __future__ import annotations

import numpy as np

from pipeline.gail.envelope import KinematicEnvelope, envelope_step

__all__ = ["KinematicEnvelope", "envelope_step", "fly_within"]


def fly_within(start_xyz: np.ndarray, points: np.ndarray, dt_s: float, envelope: KinematicEnvelope, *,
               destination_lon_lat: tuple[float, float] | None = None, floor_m=None,
               floor_radius_m: float = 30_000.0) -> np.ndarray:
    """Re-fly tracks within ``envelope``.

    ``start_xyz`` [R, 3] (lon_deg, lat_deg, alt_m) are the start states, ``points`` [R, T, 3] the points after
    them (NaN rows after a track's end stay NaN). ``floor_m`` (one value or one per track) with
    ``destination_lon_lat``: within ``floor_radius_m`` of the destination no point goes below it (climbing to
    it within the vertical-rate limit). Returns the re-flown points, same shape."""
    start = np.asarray(start_xyz, dtype=float).reshape(-1, 3)
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 3 or pts.shape[0] != len(start) or pts.shape[2] != 3:
        raise ValueError(f"fly_within: points {pts.shape} do not match {len(start)} start states")
    if dt_s <= 0:
        raise ValueError(f"fly_within: dt_s must be positive, got {dt_s}")
    n_rows, n_steps = pts.shape[:2]
    floor = None
    if floor_m is not None:
        if destination_lon_lat is None:
            raise ValueError("fly_within: a floor needs the destination's position")
        floor = np.broadcast_to(np.asarray(floor_m, dtype=float), (n_rows,))
    out = np.full_like(pts, np.nan)
    here = start.copy()
    prev_az = np.full(n_rows, np.nan)  # forward azimuth of the previous step where it was long enough
    for k in range(n_steps):
        go = np.isfinite(pts[:, k]).all(axis=1)
        if not go.any():
            break
        idx = np.flatnonzero(go)
        here[idx], prev_az[idx] = envelope_step(here[idx], pts[idx, k], prev_az[idx], dt_s, envelope,
                                                destination_lon_lat, None if floor is None else floor[idx],
                                                floor_radius_m)
        out[idx, k] = here[idx]
    return out

