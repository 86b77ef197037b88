"""Sampled-then-assigned clustering: equal to the exact path when the sample is everything, family recovery,
pruning equal to brute force, the lower bound below the DTW, incremental months and stable keys."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from sklearn.metrics import adjusted_rand_score

from pipeline.cluster.assign import AssignStats, PrototypeIndex, assign_to_prototypes, ndtw_pair, sample_mask
from pipeline.cluster.clustering import cluster_route
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.incremental import ClusterModel, route_dtw_inputs, update_route_clusters
from pipeline.cluster.synthetic import family_flights

ROUTE = "LEBL-LEMD"


def _points_of(points):
    return lambda ids: points[points["flight_id"].isin(ids)]


def _run(points, config, previous=None, previous_table=None, previous_dist=None):
    """One run as the assets do it: the sample's matrix (reusing the last one), then clusters."""
    ids = np.sort(points["flight_id"].unique())
    sample = ids[sample_mask(ids, config)]
    dist, _ = compute_route_distances(points[points["flight_id"].isin(sample)], ROUTE, config, previous_dist)
    inputs = route_dtw_inputs([points], {ROUTE: dist}, config)[ROUTE]
    result = update_route_clusters(inputs, dist, _points_of(points), config, previous, previous_table)
    return result, dist


def _next(points, config, before):
    result, dist = before
    return _run(points, config, result.model, result.table, dist)


@pytest.fixture(scope="module")
def four_families():
    return family_flights(240, np.random.default_rng(11), n_families=4, mean_points=120, dt_s=30.0)


def test_sample_is_everything_up_to_the_limit_and_a_stable_subset_beyond():
    ids = np.array([f"f{i:04d}" for i in range(50)])
    assert sample_mask(ids, ClusterConfig(exact_max_flights=50)).all()
    small = ClusterConfig(exact_max_flights=20)
    mask = sample_mask(ids, small)
    assert mask.sum() == 20
    perm = np.random.default_rng(0).permutation(50)  # the draw depends on the ids, not their order
    assert set(ids[perm][sample_mask(ids[perm], small)]) == set(ids[mask])


def test_sample_of_everything_equals_the_exact_clustering(two_families):
    points, _ = two_families
    config = ClusterConfig(dtw_stride=2, k_max=6)
    dist, _ = compute_route_distances(points, ROUTE, config)
    exact = cluster_route(dist, points, config)
    result, _ = _run(points, config)
    assert result.summary["n_clustered_exactly"] == len(exact.flight_ids) and result.summary["assignment"]["n_pairs"] == 0
    assert list(result.table["flight_id"]) == list(exact.flight_ids)
    assert list(result.table["cluster_key"]) == list(exact.table()["cluster_key"])
    assert list(result.table["is_medoid"]) == list(exact.table()["is_medoid"])
    assert result.summary["medoid_ids"] == dict(zip(exact.keys, exact.medoid_ids, strict=True))
    # the outlier score of an exactly clustered flight is its distance to its cluster's nearest prototype
    medoid_rows = result.table[result.table["is_medoid"]]
    assert (medoid_rows["assignment_ndtw"] == 0).all() and (result.table["assignment_ndtw"] >= 0).all()


def test_sampled_then_assigned_recovers_the_families(four_families):
    points, flights = four_families
    result, _ = _run(points, ClusterConfig(dtw_stride=2, exact_max_flights=60))
    assert result.summary["n_clustered_exactly"] == 60 and result.summary["assignment"]["n_flights"] == 180
    truth = flights.set_index("flight_id").loc[result.table["flight_id"], "family"].to_numpy()
    assert result.summary["k"] == 4
    assert adjusted_rand_score(truth, result.table["cluster_key"]) >= 0.95
    stats = result.summary["assignment"]
    assert stats["n_dtw_completed"] < 0.5 * stats["n_pairs"]  # most exact DTWs never completed


def test_pruned_assignment_equals_brute_force(four_families):
    points, _ = four_families
    config = ClusterConfig(dtw_stride=2, exact_max_flights=60)
    ids = np.sort(points["flight_id"].unique())
    inputs = route_dtw_inputs([points], {ROUTE: compute_route_distances(points[points["flight_id"].isin(ids[:20])],
                                                                        ROUTE, config)[0]}, config)[ROUTE]
    rng = np.random.default_rng(3)
    protos = rng.choice(len(ids), 12, replace=False)
    index = PrototypeIndex([inputs.series[i] for i in protos], np.arange(12) % 4, None)
    pruned, d_pruned, stats = assign_to_prototypes(inputs.series, index, prune=True)
    brute, d_brute, _ = assign_to_prototypes(inputs.series, index, prune=False)
    np.testing.assert_array_equal(pruned, brute)
    np.testing.assert_allclose(d_pruned, d_brute, rtol=1e-12)
    assert stats.n_pruned_by_bound + stats.n_dtw_abandoned > 0.5 * stats.n_pairs


@pytest.mark.parametrize("window_frac", [None, 0.2])
def test_lower_bound_never_exceeds_the_ndtw(four_families, window_frac):
    points, _ = four_families
    config = ClusterConfig(dtw_stride=3)
    dist, _ = compute_route_distances(points[points["flight_id"].isin(points["flight_id"].unique()[:10])], ROUTE, config)
    series = route_dtw_inputs([points], {ROUTE: dist}, config)[ROUTE].series[:40]
    series.append(series[0][:1])  # a one-point series: the bound must stay valid
    index = PrototypeIndex(series[:8], np.zeros(8, int), window_frac)
    for a in series:
        lb = index.lower_bounds_ndtw(a)
        exact = np.array([ndtw_pair(a, p, window_frac) for p in index.series])
        assert (lb <= exact * (1 + 1e-12) + 1e-12).all()
    assert AssignStats().as_dict()["fraction_started"] == 0.0


def _two_months(n_families=4):
    first, f1 = family_flights(200, np.random.default_rng(21), n_families=n_families, mean_points=120, dt_s=30.0)
    second, f2 = family_flights(60, np.random.default_rng(22), n_families=n_families, mean_points=120, dt_s=30.0,
                                first_index=1000)
    return first, second, pd.concat([f1, f2], ignore_index=True)


def test_an_added_month_is_assigned_and_keeps_every_key():
    first, second, flights = _two_months()
    config = ClusterConfig(dtw_stride=2, exact_max_flights=80)
    before, dist = _run(first, config)
    after, _ = _next(pd.concat([first, second]), config, (before, dist))
    assert not after.summary["reclustered"] and after.summary["drift"]["n_new_flights"] == 60
    assert set(after.summary["sizes"]) == set(before.summary["sizes"])
    merged = before.table.merge(after.table, on="flight_id", suffixes=("_a", "_b"))
    assert len(merged) == 200 and (merged["cluster_key_a"] == merged["cluster_key_b"]).all()
    new = after.table[after.table["flight_id"].isin(second["flight_id"].unique())]
    truth = flights.set_index("flight_id").loc[new["flight_id"], "family"].to_numpy()
    assert adjusted_rand_score(truth, new["cluster_key"]) >= 0.95
    assert after.summary["assignment"]["n_flights"] == 60  # old flights were not placed again


def test_forced_reclustering_matches_old_keys():
    first, second, _ = _two_months()
    config = ClusterConfig(dtw_stride=2, exact_max_flights=80)
    before, dist = _run(first, config)
    # relabel the stored clusters as if an older clustering had named them c5, c7, c2, c9
    rename = dict(zip(before.model.keys, ["LEBL-LEMD-c5", "LEBL-LEMD-c7", "LEBL-LEMD-c2", "LEBL-LEMD-c9"],
                      strict=True))
    old_model = replace(before.model, keys=tuple(rename[k] for k in before.model.keys), next_index=10)
    old_table = before.table.assign(cluster_key=before.table["cluster_key"].map(rename))
    after, _ = _run(pd.concat([first, second]), replace(config, force_recluster=True), old_model, old_table, dist)
    assert after.summary["reclustered"] and after.summary["recluster_reason"] == "forced"
    assert set(after.summary["sizes"]) == set(rename.values()) and after.summary["keys_vanished"] == []
    merged = old_table.merge(after.table, on="flight_id", suffixes=("_a", "_b"))
    assert (merged["cluster_key_a"] == merged["cluster_key_b"]).mean() >= 0.98


def test_drift_reclusters_and_new_clusters_get_new_keys():
    config = ClusterConfig(dtw_stride=2, exact_max_flights=80)
    points, _ = family_flights(200, np.random.default_rng(31), n_families=2, mean_points=120, dt_s=30.0)
    before, dist = _run(points, config)
    assert before.summary["k"] == 2
    # a month from a different traffic pattern: six streams, most far from both old clusters
    extra, _ = family_flights(150, np.random.default_rng(32), n_families=6, mean_points=120, dt_s=30.0,
                              first_index=5000)
    after, _ = _next(pd.concat([points, extra]), config, (before, dist))
    assert after.summary["reclustered"] and after.summary["recluster_reason"] == "drift"
    kept = set(before.summary["sizes"]) & set(after.summary["sizes"])
    fresh = set(after.summary["sizes"]) - set(before.summary["sizes"])
    assert kept | set(after.summary["keys_vanished"]) == set(before.summary["sizes"])
    assert all(int(k.rsplit("c", 1)[1]) >= 2 for k in fresh)  # new clusters never reuse an old index


def test_model_round_trips(four_families):
    points, _ = four_families
    model = _run(points, ClusterConfig(dtw_stride=2, exact_max_flights=60))[0].model
    back = ClusterModel.from_bytes(model.to_bytes())
    assert back.keys == model.keys and back.proto_ids == model.proto_ids and back.settings == model.settings
    assert all(np.array_equal(a, b) for a, b in zip(back.proto_series, model.proto_series, strict=True))
    np.testing.assert_array_equal(back.flight_sha, model.flight_sha)


def test_changed_dtw_settings_recluster_and_still_keep_keys():
    first, second, _ = _two_months()
    before, _ = _run(first, ClusterConfig(dtw_stride=2, exact_max_flights=80))
    rename = dict(zip(before.model.keys, ["LEBL-LEMD-c3", "LEBL-LEMD-c1", "LEBL-LEMD-c6", "LEBL-LEMD-c4"],
                      strict=True))
    old_model = replace(before.model, keys=tuple(rename[k] for k in before.model.keys), next_index=7)
    old_table = before.table.assign(cluster_key=before.table["cluster_key"].map(rename))
    # another stride: the stored prototype series are useless, the old medoids' current series are not
    after, _ = _run(pd.concat([first, second]), ClusterConfig(dtw_stride=3, exact_max_flights=80), old_model, old_table)
    assert after.summary["recluster_reason"] == "settings, standardisation or table changed"
    assert set(after.summary["sizes"]) == set(rename.values())
    merged = old_table.merge(after.table, on="flight_id", suffixes=("_a", "_b"))
    assert (merged["cluster_key_a"] == merged["cluster_key_b"]).mean() >= 0.98
