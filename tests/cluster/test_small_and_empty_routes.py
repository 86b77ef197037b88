"""Routes of every size through the clustering assets: a route without a kept flight is listed with the flights
table's counts by status, a small route holds out what the rule gives (or nothing, with a note) and still
clusters, and the stages that need test flights skip a route that has none, saying so."""

import dagster as dg
import numpy as np
import pandas as pd
import pytest

from assets.clustering import cluster_classifier, train_test_split, trajectory_clusters, trajectory_distances
from assets.training import _one_policy_routes
from pipeline.cluster.synthetic import two_family_flights
from pipeline.config import default_routes_yaml
from pipeline.evaluate.inputs import load_test_sets
from pipeline.ingest.resample import TRAJECTORY_COLUMNS
from pipeline.lake import DataLake, LakeError
from pipeline.warehouse import (
    ENRICHED_FLIGHTS,
    ENRICHED_TRAJECTORIES,
    FLIGHTS,
    METAR_OBSERVATIONS,
    TRAJECTORIES,
    Warehouse,
)
from resources.lake import DataLakeResource, SettingsResource

CLUSTERING = [train_test_split, trajectory_distances, trajectory_clusters]


def _write_route(lake: DataLake, n: int, route: str = "LEBL-LEMD", month: str = "2016-04", seed: int = 1):
    t0 = pd.Timestamp(f"{month}-01", tz="UTC").timestamp()
    points, flights = two_family_flights(n, np.random.default_rng(seed), route=route, mean_points=60, dt_s=60.0,
                                         t0_s=t0)
    wh = Warehouse(lake)
    wh.write_month(TRAJECTORIES, month, points[list(TRAJECTORY_COLUMNS)])
    wh.write_month(ENRICHED_TRAJECTORIES, month, points)
    wh.write_month(ENRICHED_FLIGHTS, month, flights.assign(month=month))
    return flights


def _run(root, assets, preset="ci", instance=None):
    return dg.materialize(assets, instance=instance, raise_on_error=False, resources={
        "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset=preset)})


def _md(result, asset):
    return {k: getattr(v, "value", v) for k, v in result.asset_materializations_for_node(asset)[0].metadata.items()}


def test_a_46_flight_route_holds_out_what_the_rule_gives_and_clusters(tmp_path):
    lake = DataLake(tmp_path)
    _write_route(lake, 46, route="ANY-LFPG")
    with dg.DagsterInstance.ephemeral() as instance:
        result = _run(tmp_path, CLUSTERING, preset="paper", instance=instance)
        assert result.success
        keys = instance.get_dynamic_partitions("clusters")
    md = _md(result, "train_test_split")
    assert md["held_out"] == {"ANY-LFPG": {"flights": 46, "test": 5, "calibration": 5}} and md["n_test"] == 5
    assert (md["n_train"], md["n_calibration"]) == (36, 5)
    assert md["held_out_notes"] == {"ANY-LFPG": "route ANY-LFPG: 46 flights, 5 held out as test flights (10 % of 46 "
                                                "= 4.6; floor 5, cap 50)"}
    assert md["held_out_rule"] == ("10 % of a route's flights at its first split, at least 5 and at most 50; none "
                                   "when fewer than twice the held-out count remain")
    assert md["routes_without_test_set"] == {} and md["routes_without_flights"] == {}
    wh = Warehouse(lake)
    assert (wh.split()["split"] == "test").sum() == 5 and wh.split_meta()["n_test"] == {"ANY-LFPG": 5}
    assert len(wh.clusters()) == 46 and keys == ["ANY-LFPG-c0", "ANY-LFPG-c1"]


def test_a_route_too_small_to_hold_any_out_clusters_and_the_test_stages_skip_it(tmp_path):
    """Seven flights under the ci rule (4 held out, so at least 8 flights): none held out, all trained on; the
    clusters and the classifier are made, the classifier's held-out accuracy and the evaluation skip the route
    with the note, and the runner's line says it."""
    from assets.run_pipeline import _summary, ensure_dagster_home

    lake = DataLake(tmp_path / "lake")
    _write_route(lake, 7, seed=3)
    (lake.root / "routes.yaml").write_text(default_routes_yaml())
    note = ("route LEBL-LEMD: 7 flights, too few to hold out a test set (the floor of 4 needs at least 8 flights); "
            "all 7 are training flights: it clusters and trains, the classifier's held-out accuracy and the "
            "evaluation skip it")
    home = ensure_dagster_home(tmp_path / "home")
    with dg.DagsterInstance.from_config(str(home)) as instance:
        result = _run(lake.root, [*CLUSTERING, cluster_classifier], instance=instance)
    assert result.success
    md = _md(result, "train_test_split")
    assert md["held_out"] == {"LEBL-LEMD": {"flights": 7, "test": 0, "calibration": 0}}
    assert md["routes_without_test_set"] == {"LEBL-LEMD": note}
    wh = Warehouse(lake)
    assert (wh.split()["split"] == "train").all() and len(wh.clusters()) == 7
    clf = _md(result, "cluster_classifier")
    assert clf["heldout_accuracy_skipped"] == 1
    assert clf["heldout_accuracy_skipped_routes"] == {"LEBL-LEMD": (
        f"route LEBL-LEMD: held-out accuracy skipped, no test flight ({note}); the repeated-split accuracy over its "
        f"clustered flights stands")}
    assert np.isnan(wh.classifier("LEBL-LEMD").metrics["heldout_test_accuracy"])
    counts, notes = _summary(home, "clustering_job")
    assert "held out LEBL-LEMD 0 of 7" in counts
    assert "held-out classifier accuracy skipped for 1 route(s) without test flights" in counts
    assert notes == [note]
    routes, skipped = _one_policy_routes(DataLakeResource(root=str(lake.root)))
    assert [r.name for r in routes] == ["LEBL-LEMD"] and skipped == {}
    wh.write_month(METAR_OBSERVATIONS, "2016-04", pd.DataFrame({"station": pd.Series(dtype=object)}))
    with pytest.raises(LakeError, match="no test flights with clusters for routes") as info:
        load_test_sets(lake, DataLakeResource(root=str(lake.root)).routes(), None)
    assert str(info.value).endswith(f": {note}")
    with pytest.raises(LakeError, match="no calibration flights with clusters for routes") as info:
        load_test_sets(lake, DataLakeResource(root=str(lake.root)).routes(), None, split_name="calibration")
    assert str(info.value).endswith(
        ": route LEBL-LEMD: no calibration flights (route LEBL-LEMD: 7 flights, no test set, so no calibration "
        "flights either; all 7 are training flights and the forecast uses its default (prior) post-processing "
        "constants on it)")


def _hourly_metar(station: str, month: str = "2016-04") -> pd.DataFrame:
    t = np.arange(pd.Timestamp(f"{month}-01", tz="UTC").timestamp(), pd.Timestamp(f"{month}-01", tz="UTC").timestamp()
                  + 31 * 86400, 3600.0)
    wind = np.where((t // 86400) % 2 == 0, 0.0, 180.0)
    return pd.DataFrame({"station": station, "valid_time_s": t, "wind_is_vrb": False, "wind_dir_deg": wind,
                         "wind_speed_kt": 10.0, "altimeter_inhg": 30.0, "visibility_mi": 6.21, "gust_kt": np.nan})


def test_the_calibration_flights_load_like_the_test_flights_and_apart_from_them(tmp_path):
    """Sixty flights under the ci rules: 4 test, 4 calibration, 52 training flights. The evaluation's loader gives
    the test flights by default and the calibration flights on request, each with the classifier's accuracy on
    that set; neither is a training flight of the analogues."""
    lake = DataLake(tmp_path)
    _write_route(lake, 60, seed=5)
    (tmp_path / "routes.yaml").write_text(default_routes_yaml())
    result = _run(tmp_path, [*CLUSTERING, cluster_classifier])
    assert result.success
    md = _md(result, "train_test_split")
    assert md["held_out"] == {"LEBL-LEMD": {"flights": 60, "test": 4, "calibration": 4}}
    assert (md["n_train"], md["n_calibration"], md["n_test"]) == (52, 4, 4)
    assert md["routes_without_calibration_set"] == {} and md["calibration_redrawn"] == "no"
    wh = Warehouse(lake)
    wh.write_month(METAR_OBSERVATIONS, "2016-04", _hourly_metar("LEMD"))
    split, metrics = wh.split(), wh.classifier("LEBL-LEMD").metrics
    assert (metrics["n_train"], metrics["n_test"], metrics["n_calibration"]) == (52, 4, 4)
    routes = DataLakeResource(root=str(tmp_path)).routes()
    test, calibration = load_test_sets(lake, routes, None), load_test_sets(lake, routes, None, split_name="calibration")
    ids = {name: set(split.loc[split["split"] == name, "flight_id"]) for name in ("train", "calibration", "test")}
    assert set(test.tests[0].flights["flight_id"]) == ids["test"]
    assert set(calibration.tests[0].flights["flight_id"]) == ids["calibration"]
    assert set(calibration.tests[0].trajectories["flight_id"]) == ids["calibration"]
    assert not ids["calibration"] & ids["test"]
    for inputs in (test, calibration):
        assert set(inputs.training["LEBL-LEMD"]["flight_id"]) == ids["train"] and inputs.skipped_routes == {}
    assert test.classifier_accuracy == {"LEBL-LEMD": metrics["heldout_test_accuracy"]}
    assert calibration.classifier_accuracy == {"LEBL-LEMD": metrics["heldout_calibration_accuracy"]}
    with pytest.raises(ValueError, match="split_name must be one of"):
        load_test_sets(lake, routes, None, split_name="train")


TWO_ROUTES = default_routes_yaml() + """  - name: LEMD-LEPA
    origin: LEMD
    destination: LEPA
    bbox: {lon_min: -4.5, lon_max: 3.5, lat_min: 39.0, lat_max: 41.0}
"""


def test_a_route_without_a_kept_flight_is_listed_with_its_counts_and_the_others_go_on(tmp_path):
    lake = DataLake(tmp_path)
    flights = _write_route(lake, 30)
    (tmp_path / "routes.yaml").write_text(TWO_ROUTES)
    summary = pd.DataFrame({
        "flight_id": [*flights["flight_id"], "x1", "x2", "x3", "x4"],
        "route": ["LEBL-LEMD"] * 30 + ["", "", "", ""],
        "status": ["kept"] * 30 + ["incomplete_arrival", "outside_bbox", "outside_bbox", "stationary"],
        "departure_icao": ["LEBL"] * 30 + ["LEMD", "", "", ""],
        "arrival_icao": ["LEMD"] * 30 + ["", "LEPA", "LEPA", ""]})
    Warehouse(lake).write_month(FLIGHTS, "2016-04", summary)
    why = (f"route LEMD-LEPA: no flight kept in 2016-04 (flights table {lake.asset_dir(FLIGHTS)}): 2016-04: 3 "
           f"candidate segments (started near LEMD or landed at LEPA) by status: 2 outside_bbox, 1 incomplete_arrival; "
           f"the month's 34 segments by status: 30 kept, 2 outside_bbox, 1 incomplete_arrival, 1 stationary")
    result = _run(tmp_path, CLUSTERING)
    assert result.success
    md = _md(result, "train_test_split")
    assert md["routes_without_flights"] == {"LEMD-LEPA": why}
    assert md["held_out"] == {"LEBL-LEMD": {"flights": 30, "test": 4, "calibration": 4}}
    assert Warehouse(lake).split_meta()["routes_without_flights"] == {"LEMD-LEPA": why}
    assert set(Warehouse(lake).clusters()["route"]) == {"LEBL-LEMD"}
    routes, skipped = _one_policy_routes(DataLakeResource(root=str(tmp_path)))
    assert [r.name for r in routes] == ["LEBL-LEMD"] and skipped == {"LEMD-LEPA": why}
