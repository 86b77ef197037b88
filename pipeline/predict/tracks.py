"""The single track a forecast hands a user, from N stochastic runs of one flight, and the runs' offsets
across it (the corridor's coordinate)."""

from __future__ import annotations

import numpy as np

from pipeline.geo import east_north_m


def held(runs: list[np.ndarray], n_steps: int) -> np.ndarray:
    """(m, n_steps, 3): each run's points after the start, held at its last point, cut to ``n_steps``."""
    out = np.empty((len(runs), n_steps, 3))
    for r, p in enumerate(runs):
        k = min(len(p), n_steps)
        out[r, :k] = p[:k]
        out[r, k:] = p[-1]
    return out


def median_track(runs: list[np.ndarray]) -> np.ndarray:
    """Per-step component-wise median of runs (points after the start, (n_r, 3) each): runs that ended are
    held at their last point — "where the N possible aircraft are at that time" — and the track is cut at
    the median run length."""
    n = max(1, int(np.round(np.median([len(r) for r in runs]))))
    return np.median(held(runs, n), axis=0)


def mean_track(tracks: list[np.ndarray]) -> np.ndarray:
    """Per-step component-wise mean of tracks that start together (points after the same start, (n_k, 3) each):
    a track that ended is held at its last point, and the result is cut at the mean length."""
    n = max(1, int(np.round(np.mean([len(t) for t in tracks]))))
    return held(tracks, n).mean(axis=0)


def medoid_continuation(medoid: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The medoid's points (n, 3: lon_deg, lat_deg, alt_m) after its point nearest (3-D, metres, locally) to the
    start state (lon_deg, lat_deg, alt_m); its last point when the start is nearest to that."""
    lat0 = np.radians(start[1])
    dx = (medoid[:, 0] - start[0]) * 111_320.0 * np.cos(lat0)
    dy = (medoid[:, 1] - start[1]) * 110_540.0
    dz = medoid[:, 2] - start[2]
    j = int(np.argmin(dx**2 + dy**2 + dz**2))
    rest = medoid[j + 1:]
    return rest if len(rest) else medoid[-1:]


def cross_track_m(lon_deg, lat_deg, median_lon_deg, median_lat_deg, course_deg) -> np.ndarray:
    """Offsets (m) of points from the median track's points, perpendicular to its course there (positive = right
    of the course); the points broadcast against the per-step median and course arrays."""
    east, north = east_north_m(lon_deg, lat_deg, median_lon_deg, median_lat_deg)
    rad = np.radians(course_deg)
    return east * np.cos(rad) - north * np.sin(rad)
