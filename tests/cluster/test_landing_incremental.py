"""The large-route path nested in landing directions: a new flight joins only a cluster of its own direction, a
new direction is drift, keys are matched within a direction, a direction the sample misses still gets its
cluster, unmeasurable flights are counted and left out, and the model keeps its directions."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from pipeline.cluster.assign import assign_to_prototypes, sample_mask
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.incremental import ClusterModel, _match_keys, route_dtw_inputs, update_route_clusters
from pipeline.cluster.synthetic import two_family_flights

ROUTE = "LEBL-LEMD"
CONFIG = ClusterConfig(dtw_stride=2, k_max=4)


def _run(points, config=CONFIG, previous=None, previous_table=None, previous_dist=None):
    """One run as the assets do it: the sample's matrix (reusing the last one's standardisation), then the
    clusters."""
    ids = np.sort(points["flight_id"].unique())
    dist, _ = compute_route_distances(points[points["flight_id"].isin(ids[sample_mask(ids, config)])], ROUTE, config,
                                      previous_dist)
    inputs = route_dtw_inputs([points], {ROUTE: dist}, config)[ROUTE]
    return update_route_clusters(inputs, dist, lambda f: points[points["flight_id"].isin(f)], config, previous,
                                 previous_table), dist, inputs


def _landing_turned(points: pd.DataFrame, fid: str, new_id: str, course_deg: float, n_last: int = 4) -> pd.DataFrame:
    """A copy of flight ``fid`` whose last ``n_last`` steps fly ``course_deg`` instead (its landing direction
    changes, the rest of its track does not)."""
    g = points[points["flight_id"] == fid].sort_values("step").copy()
    lon, lat = g["lon_deg"].to_numpy(), g["lat_deg"].to_numpy()
    start = len(g) - n_last - 1
    step = np.hypot(np.diff(lon[start:]) * np.cos(np.radians(lat[start])), np.diff(lat[start:])).mean()
    k = np.arange(1, n_last + 1)
    lat[start + 1:] = lat[start] + k * step * np.cos(np.radians(course_deg))
    lon[start + 1:] = lon[start] + k * step * np.sin(np.radians(course_deg)) / np.cos(np.radians(lat[start]))
    return g.assign(flight_id=new_id, lon_deg=lon, lat_deg=lat)


@pytest.fixture(scope="module")
def first_month(two_families):
    points, flights = two_families
    result, dist, _ = _run(points)
    assert result.summary["k"] == 2 and [len(d["cluster_keys"]) for d in result.summary["landing_directions"]] == [1, 1]
    return points, flights, result, dist


def _second_month(seed: int, n: int = 20) -> pd.DataFrame:
    pts, _ = two_family_flights(n, np.random.default_rng(seed), mean_points=120, dt_s=30.0, first_index=100)
    return pts


def test_a_new_flight_joins_only_a_cluster_of_its_own_landing_direction(first_month):
    points, flights, before, dist = first_month
    model = before.model
    fam1_course = model.direction_course_deg[1]
    fam0_id = flights.loc[flights["family"] == 0, "flight_id"].iloc[0]
    odd = _landing_turned(points, fam0_id, "ODD-1", fam1_course)  # family 0's track, landing family 1's way
    month = pd.concat([points, _second_month(8, 40), odd], ignore_index=True)
    after, _, inputs = _run(month, previous=model, previous_table=before.table, previous_dist=dist)
    assert not after.summary["reclustered"] and after.summary["drift"]["n_new_flights"] == 41
    assert after.summary["drift"]["n_new_flights_outside_landing_directions"] == 0
    key_of = after.table.set_index("flight_id")["cluster_key"]
    fam1_key = before.table.set_index("flight_id")["cluster_key"][flights.loc[flights["family"] == 1, "flight_id"].iloc[0]]
    assert key_of["ODD-1"] == fam1_key
    # without the landing direction it would have joined family 0's cluster: its whole track is family 0's
    labels, _, _ = assign_to_prototypes([inputs.by_id()["ODD-1"]], model.index(CONFIG.dtw_window_frac))
    assert model.keys[labels[0]] != fam1_key
    # every new flight lands the way its cluster does
    for key, d in zip(model.keys, model.cluster_direction, strict=True):
        members = after.table.loc[after.table["cluster_key"] == key, "flight_id"]
        assert (model.directions(CONFIG.landing_gap_deg).locate(inputs.landing_course_deg[
            np.searchsorted(inputs.flight_ids, members)]) == d).all()


def test_a_new_landing_direction_in_a_new_month_is_drift_and_gets_its_own_keys(first_month):
    points, flights, before, dist = first_month
    n_east = CONFIG.min_train_flights_per_cluster + 2  # a direction rarer than this is left out, not drift
    fam0 = flights.loc[flights["family"] == 0, "flight_id"].to_numpy()[:n_east]
    turned = [_landing_turned(points, f, f"EAST-{i}", 100.0) for i, f in enumerate(fam0)]  # a third direction
    month = pd.concat([points, _second_month(9), *turned], ignore_index=True)
    after, _, _ = _run(month, previous=before.model, previous_table=before.table, previous_dist=dist)
    s = after.summary
    assert s["reclustered"] and s["recluster_reason"] == "drift"
    assert s["drift"]["n_new_flights_outside_landing_directions"] == n_east
    assert all(95 < c < 105 for c in s["drift"]["new_landing_courses_deg"])
    names = [d["name"] for d in s["landing_directions"]]
    assert len(names) == 3 and names[0] == "final 100°"
    east_keys = set(after.table.loc[after.table["flight_id"].str.startswith("EAST-"), "cluster_key"])
    assert east_keys == set(s["landing_directions"][0]["cluster_keys"])
    assert not east_keys & set(before.summary["sizes"])  # a fresh key, never an old one
    assert set(before.summary["sizes"]) <= set(s["sizes"]) and s["keys_vanished"] == []


def test_keys_are_matched_only_within_a_landing_direction():
    rng = np.random.default_rng(0)
    x, y = rng.normal(0, 1, (20, 3)), rng.normal(3, 1, (25, 3))
    old_keys = ["R-c0", "R-c1"]
    # new x ≡ old c0 and new y ≡ old c1 in nDTW (cost 0), but each now lands the other way
    keys, nxt = _match_keys("R", [x, y], old_keys, [x, y], 1e-9, 2, None, [90.0, 270.0], [270.0, 90.0], 20.0)
    assert keys == ["R-c2", "R-c3"] and nxt == 4
    keys, nxt = _match_keys("R", [x, y], old_keys, [x, y], 1e-9, 2, None, [90.0, 270.0], [95.0, 265.0], 20.0)
    assert keys == old_keys and nxt == 2
    # a model made before the directions: matched by nDTW alone
    keys, _ = _match_keys("R", [x, y], old_keys, [x, y], 1e-9, 2, None, [90.0, 270.0], [None, None], 20.0)
    assert keys == old_keys


def test_a_model_keeps_its_directions_and_one_without_them_is_reclustered(first_month):
    points, _, before, dist = first_month
    back = ClusterModel.from_bytes(before.model.to_bytes())
    for f in ("cluster_direction", "direction_course_deg", "direction_arc_deg", "landing_rule", "unsplit_directions"):
        assert getattr(back, f) == getattr(before.model, f), f
    old = replace(before.model, cluster_direction=None, direction_course_deg=(), direction_arc_deg=(),
                  landing_rule=None)
    after, _, _ = _run(points, previous=ClusterModel.from_bytes(old.to_bytes()), previous_table=before.table,
                       previous_dist=dist)
    assert after.summary["recluster_reason"] == "landing-direction rule changed, or clusters not nested in landing directions"
    assert after.summary["sizes"] == before.summary["sizes"]  # the same clusters keep their keys
    changed, _, _ = _run(points, replace(CONFIG, landing_gap_deg=25.0), before.model, before.table, dist)
    assert changed.summary["recluster_reason"].startswith("landing-direction rule changed")


def test_a_direction_without_a_sampled_flight_joins_the_exact_clustering():
    points, flights = two_family_flights(60, np.random.default_rng(7), mean_points=60, dt_s=60.0, family_1_share=0.05)
    config = ClusterConfig(dtw_stride=2, k_max=4, exact_max_flights=20, min_train_flights_per_cluster=3)
    ids = np.sort(points["flight_id"].unique())
    rare = set(flights.loc[flights["family"] == 1, "flight_id"])
    assert len(rare) == 3 and not rare & set(ids[sample_mask(ids, config)])  # the sample misses family 1
    result, _, _ = _run(points, config)
    s = result.summary
    assert s["n_added_to_sample"] == 3 and s["n_clustered_exactly"] == 23 and s["n_flights"] == 60
    key_of = result.table.set_index("flight_id")["cluster_key"]
    rare_keys = set(key_of[sorted(rare)])
    assert len(rare_keys) == 1 and not rare_keys & set(key_of.drop(sorted(rare)))
    assert sorted(d["n_flights"] for d in s["landing_directions"]) == [3, 57]
    small = [d for d in s["landing_directions"] if d["one_cluster_too_small"]]
    assert [d["cluster_keys"] for d in small] == [sorted(rare_keys)]


def test_a_flight_without_a_measurable_landing_course_is_counted_and_left_out(first_month):
    points = first_month[0]
    short = points[points["flight_id"] == points["flight_id"].iloc[0]].tail(3).assign(flight_id="SHORT-1")  # 60 s
    month = pd.concat([points, short], ignore_index=True)
    first, dist, _ = _run(month)
    assert first.summary["landing_skipped"]["flight_ids"] == ["SHORT-1"]
    assert "SHORT-1" not in set(first.table["flight_id"]) and first.summary["n_flights"] == 40
    again, _, _ = _run(month, previous=first.model, previous_table=first.table, previous_dist=dist)
    assert not again.summary["reclustered"] and again.summary["drift"]["n_new_flights"] == 0
    assert again.summary["landing_skipped"]["n_flights"] == 1


def test_a_landing_direction_too_rare_to_learn_from_is_left_out_and_counted_not_a_cluster(first_month):
    """A partial track or a lone go-around can land a way no other flight does: one flight is no cluster a policy
    could learn (min_train_flights_per_cluster), so it is left out, counted with its course, and blocks nothing."""
    points, flights, before, dist = first_month
    fam0_id = flights.loc[flights["family"] == 0, "flight_id"].iloc[0]
    odd = _landing_turned(points, fam0_id, "ODD-RARE", (before.model.direction_course_deg[0] - 90.0) % 360.0, 8)
    month = pd.concat([points, odd], ignore_index=True)
    fresh, _, _ = _run(month)  # first clustering of a lake holding it
    assert "ODD-RARE" not in set(fresh.table["flight_id"]) and fresh.summary["k"] == 2
    rare = fresh.summary["landing_rare"]
    assert rare["n_flights"] == 1 and rare["flight_ids"] == ["ODD-RARE"] and "min_train_flights_per_cluster" in rare["reason"]
    assert fresh.summary["landing_skipped"]["n_flights"] == 0  # its course was measured: not counted as unmeasurable
    sizes = fresh.summary["sizes"]
    assert min(sizes.values()) >= CONFIG.min_train_flights_per_cluster
    later, _, _ = _run(month, previous=before.model, previous_table=before.table, previous_dist=dist)
    assert not later.summary["reclustered"] and later.summary["landing_rare"]["flight_ids"] == ["ODD-RARE"]
    # counted against the training flights: the same direction with enough flights but too few of them training
    many = pd.concat([points] + [_landing_turned(points, fam0_id, f"ODD-{i}", 45.0, 8) for i in range(12)],
                     ignore_index=True)
    ids = np.sort(many["flight_id"].unique())
    d2, _ = compute_route_distances(many[many["flight_id"].isin(ids[sample_mask(ids, CONFIG)])], ROUTE, CONFIG)
    inputs = route_dtw_inputs([many], {ROUTE: d2}, CONFIG)[ROUTE]
    of = lambda f: many[many["flight_id"].isin(f)]  # noqa: E731
    kept = update_route_clusters(inputs, d2, of, CONFIG)
    assert kept.summary["landing_rare"]["n_flights"] == 0 and len(kept.summary["landing_directions"]) == 3
    train = set(ids) - {f"ODD-{i}" for i in range(12 - CONFIG.min_train_flights_per_cluster + 1)}
    held = update_route_clusters(inputs, d2, of, CONFIG, train_ids=train)
    assert held.summary["landing_rare"]["n_flights"] == 12 and len(held.summary["landing_directions"]) == 2
