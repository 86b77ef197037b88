"""Two approach families into Madrid, for tests and the benchmark of this stage.

Not the project's synthetic world (``pipeline.synth``): a small, fast generator of canonical
``enriched_trajectories`` / ``enriched_flights`` rows whose hidden family (the runway configuration,
paper §5.1, Figure 1) is known, so that clustering and the classifier can be checked against it.
Family 0 lands north-flow (wind from the north), family 1 south-flow; METAR wind direction follows.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .config import METAR_FEATURES, NOAA_FEATURES

LEBL_LON_LAT = (2.078, 41.297)
LEMD_LON_LAT = (-3.561, 40.472)
# Entry fixes of the two families: north-east of Madrid then a turn south, or south-east then north.
_FAMILY_FIX_LON_LAT = {0: (-3.2, 40.95), 1: (-3.0, 40.05)}
_CRUISE_ALT_M = 10500.0


def _polyline(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` points equally spaced in arc length along the polyline ``points`` (lon/lat, small area)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])])


def _altitude_profile_m(n: int, rng: np.random.Generator) -> np.ndarray:
    x = np.linspace(0.0, 1.0, n)
    top_climb, top_descent = rng.uniform(0.18, 0.25), rng.uniform(0.62, 0.72)
    alt = np.where(x < top_climb, x / top_climb, np.where(x > top_descent, (1 - x) / (1 - top_descent), 1.0))
    return 600.0 + (_CRUISE_ALT_M + rng.normal(0, 300) - 600.0) * alt


def two_family_flights(
    n_flights: int,
    rng: np.random.Generator,
    *,
    route: str = "LEBL-LEMD",
    dt_s: float = 5.0,
    mean_points: int = 700,
    t0_s: float = 1_459_468_800.0,
    fix_noise_deg: float = 0.04,
    first_index: int = 0,
    family_1_share: float = 0.5,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Return ``(points, flights)`` in the enriched contract layout; ``flights.family`` is the truth.

    ``round(family_1_share · n_flights)`` flights are of family 1, in random order; lengths vary by ±10 %;
    ids are ``{route}-{first_index + i:05d}`` and departures fall within 24 days after ``t0_s``.
    """
    n_1 = int(round(family_1_share * n_flights))
    families = rng.permutation(np.r_[np.zeros(n_flights - n_1, int), np.ones(n_1, int)])
    point_frames, flight_rows = [], []
    for i, fam in enumerate(families):
        fid = f"{route}-{first_index + i:05d}"
        n = int(mean_points * rng.uniform(0.9, 1.1))
        fix = np.array(_FAMILY_FIX_LON_LAT[int(fam)]) + rng.normal(0, fix_noise_deg, 2)
        mid = np.array([-0.5, 41.0]) + rng.normal(0, 0.05, 2)
        xy = _polyline(np.array([LEBL_LON_LAT, mid, fix, LEMD_LON_LAT]), n)
        xy += rng.normal(0, 0.002, xy.shape)
        start = t0_s + float(rng.uniform(0, 24 * 86400))
        steps = np.arange(n, dtype=np.int32)
        frame = pd.DataFrame(
            {
                "flight_id": fid,
                "route": route,
                "step": steps,
                "time_s": start + steps * dt_s,
                "lon_deg": xy[:, 0],
                "lat_deg": xy[:, 1],
                "alt_m": _altitude_profile_m(n, rng),
            }
        )
        for j, name in enumerate(NOAA_FEATURES):
            frame[name] = rng.normal(j, 1.0, n)
        # METAR at arrival: north-flow ↔ northerly wind (paper: runway choice follows the weather).
        wind_dir = (0.0 if fam == 0 else 180.0) + rng.normal(0, 35)
        metar = {
            "metar_wind_dir_deg": float(np.mod(wind_dir, 360.0)),
            "metar_wind_speed_kt": float(rng.uniform(3, 20)),
            "metar_altimeter_inhg": float(rng.normal(30.0, 0.2)),
            "metar_visibility_mi": float(rng.choice([6.21, 5.0, 3.0])),
            "metar_gust_kt": float(rng.choice([0.0, 0.0, 25.0])),
        }
        for name in METAR_FEATURES:
            frame[name] = metar[name]
        point_frames.append(frame)
        duration = (n - 1) * dt_s
        flight_rows.append(
            {"flight_id": fid, "route": route, "t0_s": start, "arrival_time_s": start + duration,
             "duration_s": duration, "n_points": n, **metar, "family": int(fam)}
        )
    return pd.concat(point_frames, ignore_index=True), pd.DataFrame(flight_rows)


def family_flights(
    n_flights: int,
    rng: np.random.Generator,
    *,
    n_families: int = 4,
    route: str = "LEBL-LEMD",
    dt_s: float = 5.0,
    mean_points: int = 700,
    t0_s: float = 1_459_468_800.0,
    fix_noise_deg: float = 0.08,
    first_index: int = 0,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``n_families`` approach families (positions only, ``trajectories`` layout), for scale tests and benches.

    Family ``f`` enters the terminal area through a fix on a 1° circle around Madrid at bearing
    ``30° + f · 300° / n_families`` (an arrival stream each), with per-flight variation: the entry fix
    (``fix_noise_deg``), the en-route midpoint (0.05°), 0.002° (~200 m) track noise, length ±10 % and the
    altitude profile (top of climb/descent, cruise level). Families are drawn uniformly; ``flights.family``
    is the truth.
    """
    if n_families < 1:
        raise ValueError(f"n_families must be ≥ 1, got {n_families}")
    bearing = np.radians(30.0 + np.arange(n_families) * 300.0 / n_families)
    fixes = np.column_stack([LEMD_LON_LAT[0] + 1.0 * np.sin(bearing) / np.cos(np.radians(LEMD_LON_LAT[1])),
                             LEMD_LON_LAT[1] + 1.0 * np.cos(bearing)])
    families = rng.integers(0, n_families, n_flights)
    lengths = (mean_points * rng.uniform(0.9, 1.1, n_flights)).astype(int)
    starts = t0_s + rng.uniform(0, 24 * 86400, n_flights)
    cols = {k: [] for k in ("lon_deg", "lat_deg", "alt_m")}
    for fam, n in zip(families, lengths, strict=True):
        fix = fixes[fam] + rng.normal(0, fix_noise_deg, 2)
        mid = np.array([-0.5, 41.0]) + rng.normal(0, 0.05, 2)
        xy = _polyline(np.array([LEBL_LON_LAT, mid, fix, LEMD_LON_LAT]), int(n)) + rng.normal(0, 0.002, (n, 2))
        cols["lon_deg"].append(xy[:, 0])
        cols["lat_deg"].append(xy[:, 1])
        cols["alt_m"].append(_altitude_profile_m(int(n), rng))
    ids = np.array([f"{route}-{first_index + i:06d}" for i in range(n_flights)])
    steps = np.concatenate([np.arange(n, dtype=np.int32) for n in lengths])
    points = pd.DataFrame({
        "flight_id": np.repeat(ids, lengths), "route": route, "step": steps,
        "time_s": np.repeat(starts, lengths) + steps * dt_s,
        **{k: np.concatenate(v) for k, v in cols.items()}})
    flights = pd.DataFrame({"flight_id": ids, "route": route, "t0_s": starts, "n_points": lengths,
                            "duration_s": (lengths - 1) * dt_s, "family": families})
    return points, flights
