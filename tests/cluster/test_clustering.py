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
    # each family lands its own way: one landing direction per cluster, in the order of their mean course
    assert result.cluster_direction == (0, 1) and result.directions.n_directions == 2
    assert list(result.directions.mean_course_deg) == sorted(result.directions.mean_course_deg)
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


def test_a_route_smaller_than_k_max_clusters_each_small_direction_as_one():
    """Five flights, k_max 8: no error any more; each landing direction (2 and 3 flights, fewer than
    2 × min_train_flights_per_cluster) is one cluster, and the summary says so."""
    points, flights = two_family_flights(5, np.random.default_rng(0), mean_points=30, dt_s=60.0)
    config = ClusterConfig(k_max=8)
    dist, _ = compute_route_distances(points, "LEBL-LEMD", config)
    result = cluster_route(dist, points, config)
    family = flights.set_index("flight_id").loc[result.flight_ids, "family"].to_numpy()
    assert result.k == 2 and result.unsplit_directions == (0, 1)
    assert all(len(set(family[result.labels == c])) == 1 for c in range(2))
    _, summary = cluster_trajectories({"LEBL-LEMD": dist}, points, config)
    rows = summary["LEBL-LEMD"]["landing_directions"]
    assert [r["cluster_keys"] for r in rows] == [["LEBL-LEMD-c0"], ["LEBL-LEMD-c1"]]
    assert all(r["one_cluster_too_small"] and "fewer than 2 × min_train_flights_per_cluster = 20" in r["note"]
               for r in rows)
    assert sorted(r["n_flights"] for r in rows) == sorted(np.bincount(family).tolist())


def test_identical_trajectories_are_a_clear_error():
    points, _ = two_family_flights(1, np.random.default_rng(0), mean_points=30)
    copies = [points.assign(flight_id=f"F{i}") for i in range(6)]
    import pandas as pd

    pts = pd.concat(copies, ignore_index=True)
    config = ClusterConfig(k_max=3, min_train_flights_per_cluster=3)  # six flights: one direction large enough to split
    dist, _ = compute_route_distances(pts, "LEBL-LEMD", config)
    with pytest.raises(ClusteringError, match=r"route LEBL-LEMD: all 6 trajectories landing final \d{3}° are identical"):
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


def test_names_say_the_entry_and_the_landing_direction(two_families):
    """``names`` carry the landing direction's mean course (not the medoid's own course), and the summary lists
    the directions with their cluster keys and no flight left out."""
    from pipeline.airports import airport

    points, _ = two_families
    config = ClusterConfig(dtw_stride=2, k_max=4)
    dist, _ = compute_route_distances(points, "LEBL-LEMD", config)
    _, summary = cluster_trajectories({"LEBL-LEMD": dist}, points, config, destinations={"LEBL-LEMD": airport("LEMD")})
    route = summary["LEBL-LEMD"]
    directions = route["landing_directions"]
    assert [d["cluster_keys"] for d in directions] == [["LEBL-LEMD-c0"], ["LEBL-LEMD-c1"]]
    assert sum(d["n_flights"] for d in directions) == 40 and route["landing_skipped"]["n_flights"] == 0
    # every flight starts at Barcelona (east of Madrid); family 0 lands heading south-west, family 1 north-west
    assert [route["names"][d["cluster_keys"][0]] for d in directions] == [f"from E, {d['name']}" for d in directions]
    assert 200 < directions[0]["course_deg"] < 220 and 305 < directions[1]["course_deg"] < 325
