"""Cleaning of a flight's raw points before resampling (paper §5.1 pre-processing).

Removes points without altitude, stale repeated positions (a feed repeating the previous position until
the next position message, then "jumping"; 7 % of airborne rows in a real 1 Hz ADS-B sample), altitude spikes (departure from the
running median) and single-point position spikes (implied speeds no airliner flies on both sides).
Then smooths positions and altitude with a centred local-quadratic fit in time, which reproduces
constant-velocity (and constant-acceleration) motion exactly and reduces measurement noise.
All operations work on the whole month at once; flights never exchange points.
"""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np
import pandas as pd

from pipeline.ingest.config import IngestConfig
from pipeline.ingest.geo import group_starts, haversine_m

_CHUNK = 400_000


def _codes(flight_id: pd.Series) -> np.ndarray:
    """Integer run id per point (points sorted by flight)."""
    return np.cumsum(group_starts(flight_id.to_numpy())) - 1


def running_median(values: np.ndarray, codes: np.ndarray, window: int, t: np.ndarray | None = None,
                   max_half_span_s: float = np.inf) -> np.ndarray:
    """Centred running median that never mixes flights (NaN-aware), computed in chunks; with ``t``, only over
    the neighbours within ``max_half_span_s`` of the point."""
    h = window // 2
    n = len(values)
    out = np.empty(n)
    offsets = np.arange(-h, h + 1)
    for lo in range(0, n, _CHUNK):
        hi = min(n, lo + _CHUNK)
        idx = np.arange(lo, hi)[:, None] + offsets[None, :]
        inside = (idx >= 0) & (idx < n)
        idx_c = np.clip(idx, 0, n - 1)
        ok = inside & (codes[idx_c] == codes[lo:hi, None])
        if t is not None:
            ok &= np.abs(t[idx_c] - t[lo:hi, None]) <= max_half_span_s
        with warnings.catch_warnings():  # a window of missing values has no median: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            out[lo:hi] = np.nanmedian(np.where(ok, values[idx_c], np.nan), axis=1)
    return out


def _det3(a11, a12, a13, a21, a22, a23, a31, a32, a33):
    return a11 * (a22 * a33 - a23 * a32) - a12 * (a21 * a33 - a23 * a31) + a13 * (a21 * a32 - a22 * a31)


def smooth_local_quadratic(t: np.ndarray, values: list[np.ndarray], codes: np.ndarray, window: int,
                           max_half_span_s: float = np.inf) -> list[np.ndarray]:
    """Value at each point of the least-squares quadratic in time fitted over a centred window.

    Fits on offsets from the centre point (x_j − x_i against t_j − t_i) for precision; only neighbours within
    ``max_half_span_s`` of the point take part. Points whose window has fewer than three points of the same
    flight keep their raw value.
    """
    h = window // 2
    n = len(t)
    if h < 1 or n == 0:
        return [v.copy() for v in values]
    scale = 10.0  # seconds; keeps the normal equations well conditioned
    s = [np.zeros(n) for _ in range(5)]
    sx = [[np.zeros(n) for _ in range(3)] for _ in values]
    for k in range(-h, h + 1):
        j = np.arange(n) + k
        ok = (j >= 0) & (j < n)
        jc = np.clip(j, 0, n - 1)
        ok &= (codes[jc] == codes) & (np.abs(t[jc] - t) <= max_half_span_s)
        tau = np.where(ok, (t[jc] - t) / scale, 0.0)
        w = ok.astype(np.float64)
        p = w.copy()
        for m in range(5):
            s[m] += p
            if m < 3:
                for v, acc in zip(values, sx, strict=True):
                    acc[m] += p * np.where(ok, v[jc] - v, 0.0)
            p = p * tau
    det = _det3(s[0], s[1], s[2], s[1], s[2], s[3], s[2], s[3], s[4])
    good = (s[0] >= 3) & (np.abs(det) > 1e-9 * np.maximum(s[0], 1.0) ** 3)
    safe = np.where(good, det, 1.0)
    out = []
    for v, (x0, x1, x2) in zip(values, sx, strict=True):
        a = _det3(x0, s[1], s[2], x1, s[2], s[3], x2, s[3], s[4]) / safe
        out.append(np.where(good, v + a, v))
    return out


def clean_flights(points: pd.DataFrame, cfg: IngestConfig) -> tuple[pd.DataFrame, Counter]:
    """Drop bad points (counted by reason) and smooth; input and output sorted by (flight_id, time_s)."""
    reasons: Counter = Counter()
    p = points.sort_values(["flight_id", "time_s"], kind="stable", ignore_index=True)

    def drop(mask: np.ndarray, reason: str) -> None:
        nonlocal p
        if mask.any():
            reasons[reason] += int(mask.sum())
            p = p.loc[~mask].reset_index(drop=True)

    drop(~np.isfinite(p["alt_m"].to_numpy()), "missing_altitude")

    codes = _codes(p["flight_id"])
    lon, lat = p["lon_deg"].to_numpy(), p["lat_deg"].to_numpy()
    stale = np.zeros(len(p), dtype=bool)
    if len(p) > 1:
        stale[1:] = (codes[1:] == codes[:-1]) & (lon[1:] == lon[:-1]) & (lat[1:] == lat[:-1])
    drop(stale, "stale_position")

    codes = _codes(p["flight_id"])
    alt = p["alt_m"].to_numpy()
    med = running_median(alt, codes, cfg.spike_window_points, p["time_s"].to_numpy(), cfg.window_max_half_span_s)
    drop(np.abs(alt - med) > cfg.spike_alt_m, "altitude_spike")

    drop(_position_spikes(p, cfg), "position_spike")

    counts = p.groupby("flight_id", sort=False)["time_s"].transform("size").to_numpy()
    n_short = p.loc[counts < 2, "flight_id"].nunique()
    if n_short:
        reasons["flights_too_short_after_cleaning"] += int(n_short)
        p = p.loc[counts >= 2].reset_index(drop=True)

    if cfg.smooth_window_points > 1 and len(p):
        codes = _codes(p["flight_id"])
        lon_s, lat_s, alt_s = smooth_local_quadratic(
            p["time_s"].to_numpy(), [p["lon_deg"].to_numpy(), p["lat_deg"].to_numpy(), p["alt_m"].to_numpy()],
            codes, cfg.smooth_window_points, cfg.window_max_half_span_s)
        p["lon_deg"], p["lat_deg"], p["alt_m"] = lon_s, lat_s, alt_s
    return p, reasons


def _position_spikes(p: pd.DataFrame, cfg: IngestConfig) -> np.ndarray:
    """Points reached and left at implausible speed while their neighbours are consistent with each other."""
    n = len(p)
    spike = np.zeros(n, dtype=bool)
    if n < 3:
        return spike
    codes = _codes(p["flight_id"])
    lon, lat, t = (p[c].to_numpy() for c in ("lon_deg", "lat_deg", "time_s"))
    d_prev = haversine_m(lon[:-2], lat[:-2], lon[1:-1], lat[1:-1])
    d_next = haversine_m(lon[1:-1], lat[1:-1], lon[2:], lat[2:])
    d_skip = haversine_m(lon[:-2], lat[:-2], lon[2:], lat[2:])
    v = cfg.max_speed_mps
    same = (codes[:-2] == codes[1:-1]) & (codes[1:-1] == codes[2:])
    spike[1:-1] = same & (d_prev > v * (t[1:-1] - t[:-2])) & (d_next > v * (t[2:] - t[1:-1])) & (
        d_skip <= v * (t[2:] - t[:-2]))
    return spike
