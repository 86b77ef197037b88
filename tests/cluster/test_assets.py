"""The clustering assets on a generated lake: files, dynamic partitions, a new month, blocking gates."""

import json

import dagster as dg
import numpy as np
import pandas as pd

from assets.clustering import (
    classifier_accuracy_above_floor,
    cluster_classifier,
    clusters_have_enough_training_flights,
    train_test_split,
    trajectory_clusters,
    trajectory_distances,
)
from assets.partitions import CLUSTERS
from pipeline.cluster.classifier import load_classifier
from pipeline.cluster.synthetic import two_family_flights
from pipeline.ingest.resample import TRAJECTORY_COLUMNS
from pipeline.lake import DataLake
from pipeline.warehouse import ENRICHED_FLIGHTS, ENRICHED_TRAJECTORIES, TRAJECTORIES, Warehouse
from resources.lake import DataLakeResource, SettingsResource

ASSETS = [train_test_split, trajectory_distances, trajectory_clusters, cluster_classifier]
CHECKS = [clusters_have_enough_training_flights, classifier_accuracy_above_floor]


def _write_month(lake: DataLake, month: str, n: int, first_index: int, seed: int, family_1_share=0.5):
    t0 = pd.Timestamp(f"{month}-01", tz="UTC").timestamp()
    points, flights = two_family_flights(n, np.random.default_rng(seed), mean_points=60, dt_s=60.0, t0_s=t0,
                                         first_index=first_index, family_1_share=family_1_share)
    wh = Warehouse(lake)
    wh.write_month(TRAJECTORIES, month, points[list(TRAJECTORY_COLUMNS)])
    wh.write_month(ENRICHED_TRAJECTORIES, month, points)
    wh.write_month(ENRICHED_FLIGHTS, month, flights.assign(month=month))
    return flights


def _run(root, instance):
    return dg.materialize(
        ASSETS + CHECKS,
        instance=instance,
        resources={"lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")},
        raise_on_error=False,
    )


def test_clustering_assets_end_to_end_and_new_month(tmp_path):
    lake = DataLake(tmp_path)
    flights = _write_month(lake, "2016-04", 30, 0, seed=1)
    with dg.DagsterInstance.ephemeral() as instance:
        result = _run(tmp_path, instance)
        assert result.success
        assert all(e.passed for e in result.get_asset_check_evaluations())
        keys = instance.get_dynamic_partitions(CLUSTERS.name)
        assert keys == ["LEBL-LEMD-c0", "LEBL-LEMD-c1"]
        clusters = Warehouse(lake).clusters()
        family = flights.set_index("flight_id").loc[clusters["flight_id"], "family"].to_numpy()
        assert (pd.crosstab(clusters["cluster_key"].to_numpy(), family).to_numpy() > 0).sum() == 2  # pure
        assert set(Warehouse(lake).medoids()) == set(keys)
        assert Warehouse(lake).cluster_map_path("LEBL-LEMD").read_bytes()[:4] == b"\x89PNG"
        md = result.asset_materializations_for_node("trajectory_clusters")[0].metadata
        assert md["k"].value == {"LEBL-LEMD": 2} and "data:image/png;base64," in md["map_LEBL-LEMD"].value
        assert md["reclustered"].value == {"LEBL-LEMD": "first clustering"}
        assert "assignment_ndtw" in md["assignment_ndtw_top_outliers"].value
        assert np.isfinite(clusters["assignment_ndtw"]).all() and (clusters.loc[clusters["is_medoid"],
                                                                                "assignment_ndtw"] == 0).all()
        assert Warehouse(lake).cluster_model_if_any("LEBL-LEMD").keys == tuple(keys)
        clf = load_classifier(Warehouse(lake).classifier_dir("LEBL-LEMD"))
        assert clf.cluster_keys == tuple(keys)
        split_before = Warehouse(lake).split()

        _write_month(lake, "2016-05", 10, 1000, seed=2)
        instance.add_dynamic_partitions(CLUSTERS.name, ["LEBL-LEMD-c7"])  # stale key from an older clustering
        result = _run(tmp_path, instance)
        assert result.success
        md = result.asset_materializations_for_node("trajectory_distances")[0].metadata
        assert md["n_pairs_reused"].value == 30 * 29 // 2 and md["n_pairs_computed"].value == 40 * 39 // 2 - 435
        split_after = Warehouse(lake).split()
        merged = split_before.merge(split_after, on="flight_id", suffixes=("_a", "_b"))
        assert len(merged) == 30 and (merged["split_a"] == merged["split_b"]).all()
        assert instance.get_dynamic_partitions(CLUSTERS.name) == ["LEBL-LEMD-c0", "LEBL-LEMD-c1"]
        md = result.asset_materializations_for_node("trajectory_clusters")[0].metadata
        assert md["reclustered"].value == {"LEBL-LEMD": None}  # the new month was assigned, not re-clustered
        assert md["drift"].value["LEBL-LEMD"]["n_new_flights"] == 10
        assert md["assignment"].value["LEBL-LEMD"]["n_flights"] == 10
        after = Warehouse(lake).clusters()
        kept = clusters.merge(after, on="flight_id", suffixes=("_a", "_b"))
        assert len(kept) == 30 and (kept["cluster_key_a"] == kept["cluster_key_b"]).all()


def test_a_landing_direction_too_rare_to_train_is_left_out_counted_and_blocks_nothing(tmp_path):
    """3 of 30 flights land the other way: fewer training flights than a policy needs, so they are left out of
    the clusters and counted (landing_rare), and the training-flights gate passes: the rest goes on to the
    classifier (which the accuracy gate then judges on its own)."""
    lake = DataLake(tmp_path)
    flights = _write_month(lake, "2016-04", 30, 0, seed=3, family_1_share=3 / 30)
    with dg.DagsterInstance.ephemeral() as instance:
        result = _run(tmp_path, instance)
    evals = {e.check_name: e for e in result.get_asset_check_evaluations()}
    assert evals["clusters_have_enough_training_flights"].passed
    assert result.asset_materializations_for_node("cluster_classifier")
    wh = Warehouse(lake)
    summary = wh.cluster_summary()["LEBL-LEMD"]
    few = sorted(flights.loc[flights["family"] == 1, "flight_id"])
    assert summary["landing_rare"]["flight_ids"] == few and not set(few) & set(wh.clusters()["flight_id"])
    assert len(summary["landing_directions"]) == 1 and summary["landing_skipped"]["n_flights"] == 0


def test_small_cluster_gate_blocks_the_classifier(tmp_path):
    """Within a landing direction Ward can still cut a cluster below the training minimum: the gate stops the run
    before the classifier (here a clusters table with one such cluster, as a re-clustering could leave)."""
    lake = DataLake(tmp_path)
    _write_month(lake, "2016-04", 30, 0, seed=1)
    with dg.DagsterInstance.ephemeral() as instance:
        assert _run(tmp_path, instance).success
    wh = Warehouse(lake)
    clusters = wh.clusters()
    train = wh.split().set_index("flight_id")["split"].eq("train")
    small = clusters.loc[clusters["flight_id"].map(train), "flight_id"].iloc[:2]
    clusters.loc[clusters["flight_id"].isin(small), "cluster_key"] = "LEBL-LEMD-c2"
    wh.write_clusters(clusters, wh.cluster_summary())
    gate = clusters_have_enough_training_flights(lake=DataLakeResource(root=str(tmp_path)),
                                                 settings=SettingsResource(preset="ci"))
    assert not gate.passed and "clusters below 3 training flights" in gate.description
    assert "LEBL-LEMD-c2" in gate.description


def test_classifier_gate_accepts_the_predicted_cluster_on_the_calibration_flights(tmp_path):
    """Arrivals from every side: the forest alone may not know the stream that the first positions show. The gate
    passes on either the forest's repeated-split accuracy or the predicted cluster's accuracy at the start on the
    calibration flights, and fails, naming both, when neither clears the floor."""
    lake = DataLake(tmp_path)
    _write_month(lake, "2016-04", 30, 0, seed=1)
    with dg.DagsterInstance.ephemeral() as instance:
        assert _run(tmp_path, instance).success
    meta_path = Warehouse(lake).classifier_dir("LEBL-LEMD") / "classifier.json"
    meta = json.loads(meta_path.read_text())

    def gate(forest: float, calibration: float):
        meta["metrics"].update(accuracy_mean=forest, heldout_calibration_accuracy=calibration)
        meta_path.write_text(json.dumps(meta))
        return classifier_accuracy_above_floor(lake=DataLakeResource(root=str(tmp_path)),
                                               settings=SettingsResource(preset="ci"))

    assert gate(0.3, 0.9).passed and gate(0.9, 0.3).passed
    low = gate(0.3, 0.4)
    assert not low.passed and "forest_repeated_split" in low.description and "predicted_on_calibration" in low.description
