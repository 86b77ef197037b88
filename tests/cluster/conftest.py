"""Small generated route data for the clustering tests."""

import numpy as np
import pytest

from pipeline.cluster.synthetic import two_family_flights


@pytest.fixture(scope="session")
def two_families():
    """40 flights of ~120 points in two well-separated approach families (points, flights)."""
    return two_family_flights(40, np.random.default_rng(7), mean_points=120, dt_s=30.0)
