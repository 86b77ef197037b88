"""Small vectorised geodesy helpers (spherical Earth; ample for radii of kilometres)."""

from __future__ import annotations

import numpy as np

EARTH_RADIUS_M = 6371008.8
FT_TO_M = 0.3048
KT_TO_MPS = 1852.0 / 3600.0
FPM_TO_MPS = FT_TO_M / 60.0


def haversine_m(lon1, lat1, lon2, lat2) -> np.ndarray:
    """Great-circle distance in metres between points given in degrees (broadcasting)."""
    lon1, lat1, lon2, lat2 = (np.radians(np.asarray(a, dtype=np.float64)) for a in (lon1, lat1, lon2, lat2))
    a = np.sin((lat2 - lat1) / 2) ** 2 + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def group_starts(keys: np.ndarray) -> np.ndarray:
    """Boolean array, True where a run of equal consecutive ``keys`` starts."""
    keys = np.asarray(keys)
    first = np.ones(keys.shape[0], dtype=bool)
    if keys.shape[0] > 1:
        first[1:] = keys[1:] != keys[:-1]
    return first
