"""Ward + silhouette on generated families: K, members, deterministic labels, bad input."""

import numpy as np
import pytest

from pipeline.cluster.clustering import (
    ClusteringError,
    cluster_route,
    cluster_trajectories,
    final_approach_course_deg,
)
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.synthetic import two_family_flights


@pytest.fixture(scope="module")
def clustered(two_families):
    points, flights = two_families
    config = ClusterConfig(dtw_stride=2, k_max=6)
    dist, _ = compute_route_distances(points, "LEBL-LEMD", config)
    return points, flights, dist, cluster_route(dist, points, config)


def test_two_families_give_k2_with_the_right_members(clustered):
    _, flights, _, result = clustered
    assert result.k == 2
    assert max(result.silhouette_by_k, key=result.silhouette_by_k.get) == 2
    family = flights.set_index("flight_id").loc[result.flight_ids, "family"].to_numpy()
    # Perfect recovery (up to naming): each cluster is exactly one family.
    for c in range(2):
        assert len(set(family[result.labels == c])) == 1
    assert set(family[result.labels == 0]) != set(family[result.labels == 1])


def test_labels_ordered_by_final_approach_course(clustered):
    points, flights, _, result = clustered
    assert list(result.approach_course_deg) == sorted(result.approach_course_deg)
    # Family 0 comes from the north-east fix (heading south-west), family 1 from the south-east.
    family = flights.set_index("flight_id")["family"]
    assert family[result.medoid_ids[0]] == 0 and family[result.medoid_ids[1]] == 1
    table = result.table()
    assert table["is_medoid"].sum() == 2
    assert set(table["cluster_key"]) == {"LEBL-LEMD-c0", "LEBL-LEMD-c1"}
    assert not table["cluster_key"].str.contains(",").any()


def test_medoid_minimises_within_cluster_distance(clustered):
    _, _, dist, result = clustered
    for c, medoid in enumerate(result.medoid_ids):
        members = np.flatnonzero(result.labels == c)
        sums = dist.ndtw[np.ix_(members, members)].sum(axis=1)
        assert dist.flight_ids[members[np.argmin(sums)]] == medoid


def test_labels_identical_across_reruns_and_input_order(two_families):
    points, _ = two_families
    config = ClusterConfig(dtw_stride=2, k_max=4)
    runs = []
    for seed in (0, 1):
        shuffled = points.sample(frac=1.0, random_state=seed)
        dist, _ = compute_route_distances(shuffled, "LEBL-LEMD", config)
        table, summary = cluster_trajectories({"LEBL-LEMD": dist}, shuffled, config)
        runs.append((table, summary))
    assert runs[0][0].equals(runs[1][0])
    assert runs[0][1] == runs[1][1]


def test_fewer_flights_than_clusters_is_a_clear_error():
    points, _ = two_family_flights(5, np.random.default_rng(0), mean_points=30)
    config = ClusterConfig(k_max=8)
    dist, _ = compute_route_distances(points, "LEBL-LEMD", config)
    with pytest.raises(ClusteringError, match=r"route LEBL-LEMD: 5 flights but up to K=8 clusters requested"):
        cluster_route(dist, points, config)


def test_identical_trajectories_are_a_clear_error():
    points, _ = two_family_flights(1, np.random.default_rng(0), mean_points=30)
    copies = [points.assign(flight_id=f"F{i}") for i in range(6)]
    import pandas as pd

    pts = pd.concat(copies, ignore_index=True)
    config = ClusterConfig(k_max=3)
    dist, _ = compute_route_distances(pts, "LEBL-LEMD", config)
    with pytest.raises(ClusteringError, match="identical"):
        cluster_route(dist, pts, config)


@pytest.mark.parametrize(
    ("dlon", "dlat", "course"), [(0.0, 1.0, 0.0), (1.0, 0.0, 90.0), (0.0, -1.0, 180.0), (-1.0, 0.0, 270.0)]
)
def test_final_approach_course(dlon, dlat, course):
    import pandas as pd

    t = np.arange(0.0, 600.0, 5.0)
    x = np.linspace(0, 1, len(t))
    track = pd.DataFrame({"time_s": t, "lon_deg": dlon * x, "lat_deg": dlat * x})
    assert final_approach_course_deg(track, 300.0) == pytest.approx(course, abs=1e-6)


def test_clusters_are_named_by_entry_direction_and_final_course():
    from pipeline.airports import airport
    from pipeline.cluster.clustering import cluster_name, entry_direction

    lemd = airport("LEMD")
    assert entry_direction(2.08, 41.30, lemd) == "E"      # LEBL, east-north-east of Madrid
    assert entry_direction(-3.56, 41.40, lemd) == "N"
    assert entry_direction(-4.50, 39.80, lemd) == "SW"
    assert cluster_name("NE", 322.3) == "from NE, final 322°"
    assert cluster_name("W", 5.0) == "from W, final 005°"
