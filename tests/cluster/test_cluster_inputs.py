"""The cluster from the runway in use and the flown track: no landing at or after a start counts, the flown-track
posterior follows the track, and the classifier trains and predicts without METAR, saying which inputs it used."""

import numpy as np
import pandas as pd
import pytest

from pipeline.cluster.classifier import (
    INPUT_METAR,
    INPUT_RUNWAY,
    INPUT_TRACK,
    cluster_of_start,
    load_classifier,
    train_cluster_classifier,
)
from pipeline.cluster.config import METAR_FEATURES, ClusterConfig
from pipeline.cluster.flown_track import FlownTrackModel, open_end_ndtw, posterior
from pipeline.cluster.runway_in_use import RunwayInUse, RunwayInUseError, cluster_directions, landings_table
from pipeline.cluster.split import split_train_test
from pipeline.cluster.synthetic import two_family_flights
from pipeline.lake import DataLake

CI = ClusterConfig.from_preset("ci")
KEYS = ("R-c0", "R-c1")


def _landings(rows):
    return pd.DataFrame(rows, columns=["flight_id", "cluster_key", "start_time_s", "landing_time_s"])


def test_runway_in_use_counts_only_landings_strictly_before_the_start_and_never_the_flight_itself():
    """Before t = 1000 every landing was c0; at t and after, c1. Using a landing at or after the start (or the
    flight's own) would turn the share towards c1."""
    landings = _landings([("a", "R-c0", 0, 700), ("b", "R-c0", 100, 800), ("own", "R-c1", 200, 900),
                          ("at", "R-c1", 300, 1000), ("later", "R-c1", 400, 1100), ("much_later", "R-c1", 500, 5000)])
    spec = RunwayInUse(3, 3600.0, KEYS, {"R-c0": "final 322°", "R-c1": "final 182°"})
    x = spec.features(landings, [1000.0, 1000.0, 1000.0], ["x", "own", "a"])
    share_c1 = x["runway_share R-c1"].to_numpy()
    assert share_c1[0] == pytest.approx(1 / 3)  # a, b, own: the landing at t itself does not count
    assert share_c1[1] == 0.0 and x["runway_n_landings"].iat[1] == pytest.approx(2 / 3)  # own landing left out
    assert x["runway_latest_age_s"].iat[0] == 100.0 and x["runway_latest_age_s"].iat[1] == 200.0
    assert x["runway_share final 182°"].iat[1] == 0.0 and x["runway_share final 322°"].iat[1] == 1.0
    # nothing within the window: no share, count 0, age censored at the window
    far = spec.features(landings, [20_000.0]).iloc[0]
    assert far["runway_n_landings"] == 0 and far["runway_latest_age_s"] == 3600.0 and far["runway_share R-c0"] == 0
    # the future changing does not change the features at t
    changed = landings.assign(cluster_key=np.where(landings["landing_time_s"] >= 1000, "R-c0", landings["cluster_key"]))
    pd.testing.assert_frame_equal(spec.features(changed, [1000.0], ["own"]), x.iloc[[1]].reset_index(drop=True))


def test_cluster_directions_come_from_the_clustering_or_else_from_medoid_courses_on_the_circle():
    nested = {"landing_directions": [{"name": "final 182°", "cluster_keys": ["c1"]},
                                     {"name": "final 321°", "cluster_keys": ["c0", "c2"]}],
              "approach_course_deg": {"c0": 100.0, "c1": 101.0, "c2": 102.0}}  # the nesting wins over medoid courses
    assert cluster_directions(nested, ["c0", "c1", "c2"], 20.0) == {"c0": "final 321°", "c1": "final 182°",
                                                                     "c2": "final 321°"}
    with pytest.raises(RunwayInUseError, match="c3"):
        cluster_directions(nested, ["c0", "c3"], 20.0)
    old = {"approach_course_deg": {"c0": 322.0, "c1": 181.0, "c2": 318.0, "c3": 358.0, "c4": 4.0}}
    d = cluster_directions(old, ["c0", "c1", "c2", "c3", "c4"], 20.0)
    assert d["c0"] == d["c2"] == "final 320°" and d["c3"] == d["c4"] == "final 001°" and d["c1"] == "final 181°"
    assert cluster_directions(None, ["c0", "c1"], 20.0) == {"c0": "c0", "c1": "c1"}


def test_open_end_ndtw_of_every_prefix_is_that_of_the_prefix_alone():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(12, 3)), rng.normal(size=(9, 3))
    full = open_end_ndtw(a, b)
    assert full[4] == pytest.approx(open_end_ndtw(a[:5], b)[-1]) and full[-1] <= open_end_ndtw(a, b[:4])[-1] + 1e-12
    assert open_end_ndtw(b[:6], b)[-1] == pytest.approx(0.0)  # the medoid's own prefix matches its prefix exactly


def test_the_flown_track_posterior_follows_the_stream_once_it_diverges():
    """Two medoids share their first half and then turn apart; the prior favours c0. Before the turn the posterior
    keeps the prior's cluster, after it (the flight follows c1's turn) it picks c1."""
    s = np.linspace(0, 1, 41)
    common = np.column_stack([s, np.zeros_like(s), 10_000 - 9_000 * s])
    turn = np.where(s > 0.5, s - 0.5, 0.0)
    m0, m1 = common + np.column_stack([0 * s, turn, 0 * s]), common - np.column_stack([0 * s, turn, 0 * s])
    model = FlownTrackModel(KEYS, {"R-c0": m0, "R-c1": m1}, np.zeros(3), np.array([0.1, 0.1, 3000.0]), 1,
                            {"frequency": 0.05}, {"frequency": 0.01}, {})
    flight = m1 + np.random.default_rng(1).normal(0, 0.002, m1.shape) * np.array([1, 1, 0])
    prior = np.array([[0.7, 0.3]])
    early, late = model.ndtw(flight[:15]), model.ndtw(flight[:35])
    assert early[0] == pytest.approx(early[1], abs=0.05)  # before the turn the track says nothing
    assert posterior(prior, early[None], 0.05, 0.01).argmax() == 0
    p_late = posterior(prior, late[None], 0.05, 0.01)
    assert p_late.argmax() == 1 and p_late[0, 1] > 0.9


@pytest.fixture(scope="module")
def episodes():
    """Two approach families whose flights come in runway-configuration episodes (family 0 the first 12 days,
    family 1 the next 12, then family 0 again), every flight's cluster its family, a medoid per cluster."""
    points, flights = two_family_flights(60, np.random.default_rng(5), mean_points=30, dt_s=60.0)
    order = flights.sort_values(["family", "flight_id"]).reset_index(drop=True)
    start = {}
    for fam, group in order.groupby("family"):
        days = np.linspace(0, 11.5, len(group)) + (12.0 if fam == 1 else 0.0)
        days[:len(group) // 4] += 24.0 if fam == 0 else 0.0  # a second family-0 episode after the family-1 one
        start.update(dict(zip(group["flight_id"], 1_459_468_800.0 + days * 86400.0, strict=True)))
    t0 = points.groupby("flight_id")["time_s"].transform("min")
    points = points.assign(time_s=points["time_s"] - t0 + points["flight_id"].map(start))
    clusters = pd.DataFrame({"flight_id": flights["flight_id"], "route": flights["route"],
                             "cluster_key": "LEBL-LEMD-c" + flights["family"].astype(str), "is_medoid": False})
    for fam in (0, 1):
        clusters.loc[clusters.index[flights["family"] == fam][0], "is_medoid"] = True
    split, _ = split_train_test(flights, test_size=12, seed=0)
    return points, flights, clusters, split


def test_the_classifier_trains_and_predicts_without_metar_and_names_its_inputs(episodes, tmp_path):
    points, flights, clusters, split = episodes
    landings = landings_table(clusters, points)
    directions = {"LEBL-LEMD-c0": "final 322°", "LEBL-LEMD-c1": "final 182°"}
    no_metar = flights.drop(columns=list(METAR_FEATURES))
    clf = train_cluster_classifier(no_metar, clusters, split, CI, landings=landings, tracks=points,
                                   directions=directions)
    assert clf.inputs == (INPUT_RUNWAY, INPUT_TRACK) and clf.metrics["inputs"] == [INPUT_RUNWAY, INPUT_TRACK]
    assert clf.primary == "runway" and "metar" not in clf.forests
    by_m = clf.metrics["accuracy_by_m"]
    assert set(by_m["0.7"]) == {"runway", "track", "no_metar", "prior", "predicted"}  # no METAR variant
    assert by_m["0.7"]["no_metar"] >= 0.9 and by_m["0"]["runway"] > by_m["0"]["prior"]
    model_dir = DataLake(tmp_path).model_dir("cluster_classifier", "LEBL-LEMD")
    clf.save(model_dir)
    loaded = load_classifier(model_dir)
    assert loaded.inputs == clf.inputs and loaded.runway == clf.runway
    test_ids = sorted(split.loc[split["split"] == "test", "flight_id"])
    starts = landings.set_index("flight_id").loc[test_ids, ["start_time_s"]].rename(columns={"start_time_s": "time_s"})
    starts = starts.reset_index()
    a, b = clf.predict_starts(starts, None, landings), loaded.predict_starts(starts, None, landings)
    pd.testing.assert_frame_equal(a, b)
    assert set(a["classifier_inputs"]) == {INPUT_RUNWAY}
    right = 0
    for fid, t in zip(starts["flight_id"], starts["time_s"], strict=True):
        track = points[points["flight_id"] == fid].sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
        key, probs, used = cluster_of_start(loaded, float(t), None, track[:20], landings)
        assert used == f"{INPUT_RUNWAY}+{INPUT_TRACK}"
        right += key == clusters.set_index("flight_id").loc[fid, "cluster_key"]
    assert right >= len(test_ids) - 2  # an episode's first flight may still get the previous configuration
    assert sum(probs.values()) == pytest.approx(1.0)


def test_with_metar_the_record_names_all_three_inputs(episodes):
    points, flights, clusters, split = episodes
    clf = train_cluster_classifier(flights, clusters, split, CI, landings=landings_table(clusters, points),
                                   tracks=points, directions={"LEBL-LEMD-c0": "final 322°", "LEBL-LEMD-c1": "final 182°"})
    assert set(clf.forests) == {"metar", "runway", "metar_runway"}
    assert clf.metrics["inputs"][0] == INPUT_METAR and clf.metrics["inputs"][-1] == INPUT_TRACK
    assert set(clf.metrics["accuracy_by_m"]["0.2"]) >= {"metar", "runway", "track", "combined", "no_metar", "prior"}


def test_training_features_never_use_the_flights_own_or_later_landings(episodes):
    """Each flight's runway-in-use features at its own start (as its training row is built) stay the same when the
    cluster of its own and every later landing is flipped."""
    points, _, clusters, _ = episodes
    landings = landings_table(clusters, points)
    spec = RunwayInUse(3, 6 * 3600.0, ("LEBL-LEMD-c0", "LEBL-LEMD-c1"),
                       {"LEBL-LEMD-c0": "final 322°", "LEBL-LEMD-c1": "final 182°"})
    t = landings["start_time_s"].to_numpy()
    ids = landings["flight_id"].to_numpy()
    base = spec.features(landings, t, ids)
    flip = {"LEBL-LEMD-c0": "LEBL-LEMD-c1", "LEBL-LEMD-c1": "LEBL-LEMD-c0"}
    for r in range(0, len(landings), 7):
        later = landings["landing_time_s"] >= t[r]
        flipped = landings.assign(cluster_key=np.where(later, landings["cluster_key"].map(flip), landings["cluster_key"]))
        pd.testing.assert_frame_equal(spec.features(flipped, t[[r]], ids[[r]]), base.iloc[[r]].reset_index(drop=True))


def test_a_route_of_one_cluster_gets_a_classifier_that_names_it_with_certainty(episodes, tmp_path):
    """A short sample that lands one way clusters into one cluster: there is nothing to predict, and the classifier
    says so instead of refusing the route (which would stop every later stage)."""
    points, flights, clusters, split = episodes
    one = clusters.assign(cluster_key="LEBL-LEMD-c0", is_medoid=clusters.index == 0)
    clf = train_cluster_classifier(flights, one, split, CI, landings=landings_table(one, points), tracks=points,
                                   directions={"LEBL-LEMD-c0": "final 322°"})
    assert clf.cluster_keys == ("LEBL-LEMD-c0",) and clf.metrics["single_cluster"] is True
    model_dir = DataLake(tmp_path).model_dir("cluster_classifier", "LEBL-LEMD")
    clf.save(model_dir)
    loaded = load_classifier(model_dir)
    starts = pd.DataFrame({"flight_id": flights["flight_id"].iloc[:3], "time_s": 1.6e9}).reset_index(drop=True)
    for c in METAR_FEATURES:
        starts[c] = flights[c].iloc[:3].to_numpy()
    out = loaded.predict_starts(starts, None, landings_table(one, points))
    assert (out["predicted_cluster"] == "LEBL-LEMD-c0").all() and (out["predicted_probability"] == 1.0).all()
    key, probs, _ = cluster_of_start(loaded, 1.6e9, None, None, landings_table(one, points))
    assert key == "LEBL-LEMD-c0" and probs == {"LEBL-LEMD-c0": 1.0}
