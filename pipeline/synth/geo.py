"""Geometry of the synthetic world: named points, a local plane and smooth (filleted) lateral paths.

Coordinates marked [V] are checked against published navigation data (the ILS glide-slope antennas in the
X-Plane data the ``traffic`` package ships), [S] come from published sources; fixes marked [A] are placed along the
UN870 corridor by hand (the real 2016 coordinates were not available) and only shape the en-route part.
"""

from __future__ import annotations

import numpy as np

from pipeline.geo import EARTH_RADIUS_M, haversine_m  # noqa: F401  (re-exported for the world's modules)

EARTH_R_KM = EARTH_RADIUS_M / 1000.0
LAT0_DEG = 40.85  # plane origin near the route's mean latitude keeps the metric error < 0.5 %
LON0_DEG = -0.5
_COS0 = np.cos(np.radians(LAT0_DEG))

# (lat, lon) of named points.
POINTS: dict[str, tuple[float, float]] = {
    # LEMD ILS glide-slope antennas = touchdown points [V]
    "LEMD_32R": (40.47625, -3.53714),
    "LEMD_32L": (40.46589, -3.55481),
    "LEMD_18L": (40.52542, -3.55806),
    "LEMD_18R": (40.51994, -3.57336),
    # arrival structure [V]
    "RBO": (40.854, -3.247),
    "F18L": (40.692, -3.559),  # 10 NM on the 18L centreline
    "F32R": (40.344, -3.404),  # 10 NM on the 32R centreline
    "PDT": (40.253, -3.348),
    "TOBEK": (40.196, -3.424),
    "CJN": (40.372, -2.545),
    "ADUXO": (40.512, -2.064),
    "NVS": (40.369, -4.249),  # Navas del Rey VOR: west arrivals [S]
    "SLL": (41.52, 2.0),  # [A] north of LEBL, beyond the box's north edge (41.52 N)
    # UN870 corridor BCN→RBO [A: positions along the corridor, published names]
    "BISES": (41.20, 1.55),
    "KARES": (41.13, 1.05),
    "VILAR": (41.06, 0.45),
    "SEROX": (41.02, -0.10),
    "PONEN": (40.99, -0.70),
    "GOVIG": (40.96, -1.20),
    "PISUS": (40.94, -1.65),
    "BRITO": (40.92, -2.05),
    "SEGRE": (40.90, -2.45),
    "PINAR": (40.88, -2.85),
}

UN870 = ("BISES", "KARES", "VILAR", "SEROX", "PONEN", "GOVIG", "PISUS", "BRITO", "SEGRE", "PINAR", "RBO")

# Runways: threshold/touchdown (lat, lon), true course, touchdown elevation ft [V; LEBL positions A]
RUNWAYS: dict[str, dict] = {
    "LEMD_32R": dict(pt=POINTS["LEMD_32R"], course=322.31, elev_ft=1890.0),
    "LEMD_18L": dict(pt=POINTS["LEMD_18L"], course=179.76, elev_ft=1965.0),
    "LEMD_32L": dict(pt=POINTS["LEMD_32L"], course=322.30, elev_ft=1930.0),  # TDZ elevation [A] (1890–1988 ft)
    "LEMD_18R": dict(pt=POINTS["LEMD_18R"], course=179.75, elev_ft=1988.0),
    "LEMD_36L": dict(pt=(40.4650, -3.5740), course=0.0, elev_ft=1990.0),  # departures (North)
    "LEMD_14L": dict(pt=(40.4950, -3.5900), course=142.0, elev_ft=1990.0),  # departures (South)
    "LEBL_25L": dict(pt=(41.2920, 2.1020), course=245.5, elev_ft=14.0),  # departure start, east end
    "LEBL_07R": dict(pt=(41.2810, 2.0650), course=65.5, elev_ft=14.0),
}


RUNWAY_LAYOUTS = ("lemd", "long")
LONG_LAYOUT_SHIFT_KM = 2.4
"""In the ``long`` layout the 18L/18R touchdown points lie this far up their approach (as if those runways
were 2.4 km longer to the north): South-flow landings then end 5.4–6.0 km from the reference point and
North-flow landings ≈ 3 km from it, the geometry measured at hubs with 4 km runways. LEMD's own glide-slope
antennas lie 3.0–3.6 km from its reference point, so the real layout alone does not show that effect."""


def lemd_touchdown(runway: str, layout: str = "lemd") -> tuple[np.ndarray, float, float]:
    """(touchdown point xy km, final course °T, touchdown elevation ft) of an LEMD landing runway."""
    if layout not in RUNWAY_LAYOUTS:
        raise ValueError(f"unknown runway layout {layout!r}; expected one of {RUNWAY_LAYOUTS}")
    rw = RUNWAYS[f"LEMD_{runway}"]
    td = xy_of(f"LEMD_{runway}")
    if layout == "long" and runway.startswith("18"):
        td = offset(td, rw["course"] + 180.0, LONG_LAYOUT_SHIFT_KM)
    return td, rw["course"], rw["elev_ft"]


def to_xy(lon_deg, lat_deg):
    """Equirectangular plane (km) about (LAT0, LON0)."""
    lon = np.asarray(lon_deg, dtype=np.float64)
    lat = np.asarray(lat_deg, dtype=np.float64)
    return (np.radians(lon - LON0_DEG) * EARTH_R_KM * _COS0, np.radians(lat - LAT0_DEG) * EARTH_R_KM)


def to_lonlat(x_km, y_km):
    x = np.asarray(x_km, dtype=np.float64)
    y = np.asarray(y_km, dtype=np.float64)
    return (LON0_DEG + np.degrees(x / (EARTH_R_KM * _COS0)), LAT0_DEG + np.degrees(y / EARTH_R_KM))


def xy_of(name: str) -> np.ndarray:
    lat, lon = POINTS[name]
    return np.array(to_xy(lon, lat))


def offset(p_xy: np.ndarray, course_deg: float, dist_km: float) -> np.ndarray:
    c = np.radians(course_deg)
    return p_xy + dist_km * np.array([np.sin(c), np.cos(c)])




def fillet_path(points: np.ndarray, radii_km, ds_km: float) -> tuple[np.ndarray, np.ndarray]:
    """A polyline through ``points`` [n, 2] (km) with circular turns of the given radius at each interior vertex.

    Returns the path resampled every ``ds_km`` ([m, 2]) and, per input vertex, the path distance (km) at which
    the aircraft is abeam it (arc midpoint), so callers can tag segments (e.g. a holding pattern).
    """
    pts = np.asarray(points, dtype=np.float64)
    keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
    idx_map = np.cumsum(keep) - 1
    pts = pts[keep]
    radii = np.broadcast_to(np.asarray(radii_km, dtype=np.float64), (len(keep),))[keep]
    n = len(pts)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    unit = seg / seg_len[:, None]
    pieces = [pts[:1]]
    vertex_idx = [0]
    count = 1
    # Each vertex contributes (tangent-in point, arc points, tangent-out point).
    for i in range(1, n - 1):
        a, b = unit[i - 1], unit[i]
        cosang = float(np.clip(a @ b, -1.0, 1.0))
        theta = np.arccos(cosang)
        if theta < 1e-3:
            pieces.append(pts[i : i + 1])
            vertex_idx.append(count)
            count += 1
            continue
        tan_len = min(radii[i] * np.tan(theta / 2), 0.49 * seg_len[i - 1], 0.49 * seg_len[i])
        r = tan_len / np.tan(theta / 2)
        p_in = pts[i] - a * tan_len
        left = (a[0] * b[1] - a[1] * b[0]) > 0
        normal = np.array([-a[1], a[0]]) if left else np.array([a[1], -a[0]])
        centre = p_in + normal * r
        start_ang = np.arctan2(p_in[1] - centre[1], p_in[0] - centre[0])
        sweep = theta if left else -theta
        n_arc = max(2, int(np.ceil(abs(sweep) * r / (ds_km * 0.5))) + 1)
        ang = start_ang + np.linspace(0.0, sweep, n_arc)
        arc = centre + r * np.column_stack([np.cos(ang), np.sin(ang)])
        pieces.append(arc)
        vertex_idx.append(count + n_arc // 2)
        count += n_arc
    pieces.append(pts[-1:])
    vertex_idx.append(count)
    dense = np.concatenate(pieces)
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    marks = d[np.asarray(vertex_idx)]
    total = d[-1]
    m = max(2, int(np.ceil(total / ds_km)) + 1)
    s = np.linspace(0.0, total, m)
    out = np.column_stack([np.interp(s, d, dense[:, 0]), np.interp(s, d, dense[:, 1])])
    return out, marks[idx_map]
