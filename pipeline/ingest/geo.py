"""Array helpers of the ingest stage; geodesy and unit constants live in ``pipeline.geo``."""

from __future__ import annotations

import numpy as np

from pipeline.geo import EARTH_RADIUS_M, FPM_TO_MPS, FT_TO_M, KT_TO_MPS, haversine_m

__all__ = ["EARTH_RADIUS_M", "FPM_TO_MPS", "FT_TO_M", "KT_TO_MPS", "group_starts", "haversine_m"]


def group_starts(keys: np.ndarray) -> np.ndarray:
    """Boolean array, True where a run of equal consecutive ``keys`` starts."""
    keys = np.asarray(keys)
    first = np.ones(keys.shape[0], dtype=bool)
    if keys.shape[0] > 1:
        first[1:] = keys[1:] != keys[:-1]
    return first
