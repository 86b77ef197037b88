"""Geodesy shared by every stage: great-circle distance (numpy or torch), local east/north offsets, courses.

Distances of a few kilometres (arrival tests, jumps between radar points) use the spherical haversine; the
accuracy measures use the WGS84 ellipsoid (``east_north_m``: local radii of curvature, exact to first order
in the separation, error < 0.1 % below 50 km; ``course_deg``: geodesic azimuths, ``pyproj.Geod``).
"""

from __future__ import annotations

import math

import numpy as np
from pyproj import Geod, Transformer

EARTH_RADIUS_M = 6_371_008.8
"""Mean Earth radius (IUGG) of the spherical distance."""
FT_TO_M = 0.3048
KT_TO_MPS = 1852.0 / 3600.0
FPM_TO_MPS = FT_TO_M / 60.0
GEOD = Geod(ellps="WGS84")
_A_M = 6378137.0
_E2 = 6.69437999014e-3


def _namespace(x):
    """``torch`` for tensors (kept on their device, no import otherwise), else ``numpy``."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


def haversine_m(lon1, lat1, lon2, lat2):
    """Great-circle distance in metres between points in degrees; numpy arrays/floats, or torch tensors
    (all four of one kind, broadcasting)."""
    xp = _namespace(lon1)
    if xp is np:
        lon1, lat1, lon2, lat2 = (np.asarray(a, dtype=np.float64) for a in (lon1, lat1, lon2, lat2))
    lon1, lat1, lon2, lat2 = (xp.deg2rad(a) for a in (lon1, lat1, lon2, lat2))
    a = xp.sin((lat2 - lat1) / 2) ** 2 + xp.cos(lat1) * xp.cos(lat2) * xp.sin((lon2 - lon1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * xp.arcsin(xp.sqrt(xp.clip(a, 0.0, 1.0)))


def haversine_term_of(radius_m: float) -> float:
    """sin²(r / 2R): the haversine term h = sin²(Δφ/2) + cos φ₁ cos φ₂ sin²(Δλ/2) of two points ``radius_m`` apart
    (r capped at half the circumference), so that a point lies within r where h ≤ it: the great-circle test
    without the inverse sine and square root (the map from h to the distance is increasing)."""
    return math.sin(min(radius_m, math.pi * EARTH_RADIUS_M) / (2.0 * EARTH_RADIUS_M)) ** 2


def within_m(lon_deg, lat_deg, lon0_deg: float, lat0_deg: float, radius_m: float):
    """``haversine_m(lon, lat, lon0, lat0) <= radius_m`` on float64 torch tensors (``lon0``, ``lat0`` numbers).

    The haversine term h = sin²(Δφ/2) + cos φ cos φ₀ sin²(Δλ/2) (``haversine_terms``) is compared with sin²(r / 2R)
    instead of the distance 2R·asin(√h) with r: the same test (the map is increasing), without the inverse sine and
    square root (a point within rounding of the circle may fall on either side of it). Where no point lies within
    ``radius_m`` of ``lat0`` in latitude, as a rollout's points are most of the time, nothing is computed."""
    import torch

    h = haversine_terms(lon_deg, lat_deg, lon0_deg, lat0_deg, radius_m)
    if h is None:
        shape = lat_deg.shape if lon_deg.shape == lat_deg.shape else torch.broadcast_shapes(lon_deg.shape,
                                                                                             lat_deg.shape)
        return torch.zeros(shape, dtype=torch.bool, device=lat_deg.device)
    return torch.le(h, haversine_term_of(radius_m))


def haversine_terms(lon_deg, lat_deg, lon0_deg: float, lat0_deg: float, band_radius_m: float):
    """The haversine terms h = sin²(Δφ/2) + cos φ cos φ₀ sin²(Δλ/2) of float64 torch tensors of points from one
    point (``lon0``, ``lat0`` numbers), with φ₀'s terms computed once; a point lies within r ≤ ``band_radius_m`` of
    it where h ≤ ``haversine_term_of(r)``, so one set of terms serves tests of several radii. None where no point
    lies within ``band_radius_m`` of ``lat0`` in latitude (none is within that radius: the great-circle distance
    is at least R·|Δφ|, h at least sin²(Δφ/2)); the band is widened by 1e-6 of itself against rounding."""
    import torch

    band_deg = math.degrees(band_radius_m / EARTH_RADIUS_M) * (1.0 + 1e-6)
    if not bool(torch.sub(lat_deg, lat0_deg).abs_().le_(band_deg).any()):
        return None
    half_dlat = torch.sub(lat_deg, lat0_deg).mul_(math.pi / 360.0).sin_().square_()
    half_dlon = torch.sub(lon_deg, lon0_deg).mul_(math.pi / 360.0).sin_().square_()
    return torch.addcmul(half_dlat, torch.mul(lat_deg, math.pi / 180.0).cos_(), half_dlon,
                         value=math.cos(math.radians(lat0_deg)))


def bearing_deg(lon1, lat1, lon2, lat2) -> np.ndarray:
    """Initial great-circle bearing from point 1 to point 2 (degrees clockwise from north, 0–360)."""
    lon1, lat1, lon2, lat2 = (np.radians(np.asarray(a, dtype=np.float64)) for a in (lon1, lat1, lon2, lat2))
    y = np.sin(lon2 - lon1) * np.cos(lat2)
    x = np.cos(lat1) * np.sin(lat2) - np.sin(lat1) * np.cos(lat2) * np.cos(lon2 - lon1)
    return np.degrees(np.arctan2(y, x)) % 360.0


def angle_between_deg(a, b) -> np.ndarray:
    """Unsigned angle between two directions in degrees (0–180)."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % 360.0
    return np.minimum(d, 360.0 - d)


def east_north_m(lon_p, lat_p, lon_t, lat_t) -> tuple[np.ndarray, np.ndarray]:
    """Offset of p from t (east, north) in metres, using the WGS84 radii at the mean latitude."""
    lat_mid = np.radians((np.asarray(lat_p) + np.asarray(lat_t)) / 2.0)
    s2 = np.sin(lat_mid) ** 2
    r_prime_vertical = _A_M / np.sqrt(1.0 - _E2 * s2)
    r_meridian = _A_M * (1.0 - _E2) / (1.0 - _E2 * s2) ** 1.5
    dlon = (np.asarray(lon_p) - np.asarray(lon_t) + 180.0) % 360.0 - 180.0
    east = np.radians(dlon) * r_prime_vertical * np.cos(lat_mid)
    north = np.radians(np.asarray(lat_p) - np.asarray(lat_t)) * r_meridian
    return east, north


def course_deg(lon_deg, lat_deg, starts=None) -> np.ndarray:
    """Course (clockwise from north) at every point: the geodesic azimuth to the next point.

    ``starts`` (offsets of the first point of each track, default one track) lets one call handle many
    concatenated tracks. The last point of a track takes its previous course; points where the track does
    not move take the course of the last moving step before them (the first moving step after them for
    leading stationary points). A track that never moves gets course 0.
    """
    lon = np.asarray(lon_deg, dtype=float)
    lat = np.asarray(lat_deg, dtype=float)
    n = len(lon)
    if n == 0:
        return np.zeros(0)
    starts = np.array([0] if starts is None else starts, dtype=np.int64)
    seg_start = np.repeat(starts, np.diff(np.append(starts, n)))
    if n < 2:
        return np.zeros(n)
    az, _, dist = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    az = np.append(np.asarray(az, dtype=float), 0.0)
    last_of_track = np.zeros(n, dtype=bool)
    last_of_track[np.append(starts[1:] - 1, n - 1)] = True
    moving = np.append(np.asarray(dist) > 1e-6, False) & ~last_of_track
    pos = np.arange(n)
    before = np.maximum.accumulate(np.where(moving, pos, -1))
    after = np.minimum.accumulate(np.where(moving, pos, n)[::-1])[::-1]
    seg_end = np.append(starts[1:], n)[np.searchsorted(starts, pos, side="right") - 1]
    use = np.where(before >= seg_start, before, np.where(after < seg_end, after, -1))
    return np.where(use >= 0, az[np.clip(use, 0, n - 1)], 0.0)


def local_projection(lon0_deg: float, lat0_deg: float) -> Transformer:
    """Azimuthal equidistant projection centred on (lon0, lat0): metres, scale error < 0.05 % within 400 km."""
    return Transformer.from_crs(
        "EPSG:4326", f"+proj=aeqd +lat_0={lat0_deg} +lon_0={lon0_deg} +ellps=WGS84 +units=m",
        always_xy=True,
    )
