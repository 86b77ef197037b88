"""nDTW against a direct implementation of the paper's equation, input validation, incremental reuse."""

import numpy as np
import pytest

from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import DistanceInputError, DistanceMatrix, compute_route_distances, ndtw_block


def direct_ndtw(a: np.ndarray, b: np.ndarray) -> float:
    """Paper §4.1: DTW (squared-Euclidean point cost, square root of the path sum) / sqrt(d·max(|a|,|b|))."""
    n, m = len(a), len(b)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost = float(((a[i - 1] - b[j - 1]) ** 2).sum())
            acc[i, j] = cost + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    return float(np.sqrt(acc[n, m]) / np.sqrt(a.shape[1] * max(n, m)))


@pytest.mark.parametrize("d", [1, 3])
def test_ndtw_matches_direct_formula(d):
    rng = np.random.default_rng(d)
    series = [np.ascontiguousarray(rng.normal(size=(int(rng.integers(4, 11)), d))) for _ in range(5)]
    got = ndtw_block(series, window_frac=None, parallel=True)
    for i in range(5):
        for j in range(5):
            assert got[i, j] == pytest.approx(direct_ndtw(series[i], series[j]), rel=1e-9, abs=1e-12)


def test_ndtw_known_value():
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [2.0]])
    # Best path: (0,0) (1,0)|(1,1) (2,1) → costs 0 + 1 + 0 → DTW = 1, normalised by sqrt(1·3).
    assert ndtw_block([a, b], window_frac=None, parallel=False)[0, 1] == pytest.approx(1 / np.sqrt(3))


def test_nan_feature_is_a_clear_error(two_families):
    points, _ = two_families
    bad = points.copy()
    target = bad["flight_id"].unique()[3]
    bad.loc[(bad["flight_id"] == target) & (bad["step"] == 5), "alt_m"] = np.nan
    with pytest.raises(DistanceInputError, match=rf"flight {target}: non-finite alt_m at step 5"):
        compute_route_distances(bad, "LEBL-LEMD", ClusterConfig())


def test_missing_column_is_a_clear_error(two_families):
    points, _ = two_families
    with pytest.raises(DistanceInputError, match=r"lack columns \['alt_m'\]"):
        compute_route_distances(points.drop(columns="alt_m"), "LEBL-LEMD", ClusterConfig())


def test_incremental_computes_only_new_pairs(two_families, tmp_path):
    points, _ = two_families
    config = ClusterConfig(dtw_stride=2)
    ids = sorted(points["flight_id"].unique())
    first = points[points["flight_id"].isin(ids[:30])]
    old, stats_old = compute_route_distances(first, "LEBL-LEMD", config)
    assert stats_old == {"n_flights": 30, "n_pairs_computed": 435, "n_pairs_reused": 0, "reused": False}
    old.save(tmp_path / "d.npz")
    loaded = DistanceMatrix.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(loaded.ndtw, old.ndtw)
    grown, stats = compute_route_distances(points, "LEBL-LEMD", config, previous=loaded)
    assert stats["n_pairs_reused"] == 435 and stats["n_pairs_computed"] == 40 * 39 // 2 - 435
    # Same frozen standardisation → identical to a fresh computation with the old statistics.
    assert np.allclose(grown.ndtw[:30, :30], old.ndtw)
    assert np.allclose(grown.ndtw, grown.ndtw.T) and np.all(np.diag(grown.ndtw) == 0)
    mean, std = old.feature_mean, old.feature_std
    fresh = ndtw_block(
        [((g.sort_values("step")[list(config.dtw_features)].to_numpy() - mean) / std)[::2].copy()
         for _, g in points.groupby("flight_id", sort=True)],
        window_frac=None, parallel=True,
    )
    np.testing.assert_allclose(grown.ndtw, fresh, rtol=1e-12)


def test_changed_flight_and_changed_settings_are_recomputed(two_families):
    points, _ = two_families
    config = ClusterConfig(dtw_stride=3)
    base, _ = compute_route_distances(points, "LEBL-LEMD", config)
    moved = points.copy()
    fid = sorted(points["flight_id"].unique())[0]
    moved.loc[moved["flight_id"] == fid, "lat_deg"] += 0.1
    _, stats = compute_route_distances(moved, "LEBL-LEMD", config, previous=base)
    assert stats["n_pairs_computed"] == 39  # one changed flight against the 39 others
    _, stats = compute_route_distances(points, "LEBL-LEMD", ClusterConfig(dtw_stride=2), previous=base)
    assert stats["reused"] is False and stats["n_pairs_reused"] == 0


def test_dropped_flight_is_removed(two_families):
    points, _ = two_families
    base, _ = compute_route_distances(points, "LEBL-LEMD", ClusterConfig(dtw_stride=3))
    gone = sorted(points["flight_id"].unique())[5]
    fewer, stats = compute_route_distances(points[points["flight_id"] != gone], "LEBL-LEMD",
                                           ClusterConfig(dtw_stride=3), previous=base)
    assert gone not in set(fewer.flight_ids) and stats["n_pairs_computed"] == 0
    keep = [i for i, f in enumerate(base.flight_ids) if f != gone]
    np.testing.assert_array_equal(fewer.ndtw, base.ndtw[np.ix_(keep, keep)])


def test_window_and_enriched_features(two_families):
    points, _ = two_families
    cfg = ClusterConfig(dtw_features=("lon_deg", "lat_deg", "alt_m", "u_mps", "v_mps"), dtw_window_frac=0.05)
    dist, _ = compute_route_distances(points, "LEBL-LEMD", cfg)
    assert dist.feature_mean.shape == (5,) and np.isfinite(dist.ndtw).all()
    assert list(dist.flight_ids) == sorted(dist.flight_ids)
    free, _ = compute_route_distances(points, "LEBL-LEMD", ClusterConfig(dtw_features=cfg.dtw_features))
    assert np.all(dist.ndtw >= free.ndtw - 1e-12)  # a band can only lengthen the optimal path
    assert (dist.ndtw > free.ndtw + 1e-9).any()
