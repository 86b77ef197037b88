"""Random forest on METAR features: accuracy on separable families, reproducibility, safe IO, ETA."""

import hashlib
import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import skops.io as sio

from pipeline.cluster.classifier import (
    ClassifierError,
    load_classifier,
    predict_future_cluster,
    train_cluster_classifier,
)
from pipeline.cluster.config import METAR_FEATURES, PAPER_RF_PARAMS, ClusterConfig
from pipeline.cluster.split import CalibrationHoldOut, split_train_test, update_split
from pipeline.cluster.synthetic import two_family_flights
from pipeline.lake import DataLake

CI = ClusterConfig.from_preset("ci")


@pytest.fixture(scope="module")
def labelled():
    _, flights = two_family_flights(120, np.random.default_rng(11), mean_points=20)
    # Clusters = the hidden family here (the clustering itself is tested elsewhere).
    clusters = pd.DataFrame({"flight_id": flights["flight_id"], "route": flights["route"],
                             "cluster_key": "LEBL-LEMD-c" + flights["family"].astype(str), "is_medoid": False})
    split, _ = split_train_test(flights, test_size=20, seed=0)
    return flights, clusters, split


def test_classifier_learns_the_wind_rule_and_reports_accuracy(labelled):
    flights, clusters, split = labelled
    clf = train_cluster_classifier(flights, clusters, split, CI)
    assert clf.cluster_keys == ("LEBL-LEMD-c0", "LEBL-LEMD-c1")
    assert clf.feature_names == METAR_FEATURES
    m = clf.metrics
    assert m["n_train"] == 100 and m["n_test"] == 20 and m["n_accuracy_repeats"] == CI.n_accuracy_repeats
    assert m["n_calibration"] == 0 and np.isnan(m["heldout_calibration_accuracy"])  # a split without calibration
    assert m["accuracy_mean"] > 0.85 and 0 <= m["accuracy_std"] < 0.2
    train_ids = split.loc[split["split"] == "train", "flight_id"]
    assert clf.mean_duration_s == pytest.approx(flights.set_index("flight_id").loc[train_ids, "duration_s"].mean())
    north = pd.DataFrame([{**dict.fromkeys(METAR_FEATURES, 0.0), "metar_altimeter_inhg": 30.0,
                           "metar_visibility_mi": 6.21, "metar_wind_speed_kt": 10.0}])
    south = north.assign(metar_wind_dir_deg=180.0)
    assert list(clf.predict(pd.concat([north, south]))) == ["LEBL-LEMD-c0", "LEBL-LEMD-c1"]
    proba = clf.predict_proba(north)
    assert list(proba.columns) == list(clf.cluster_keys) and proba.sum(axis=1).iloc[0] == pytest.approx(1.0)


def test_held_out_accuracy_is_on_the_test_flights_alone_and_calibration_is_reported_apart(labelled):
    """The calibration flights' clusters are swapped: a forest that never trained on them still scores the test
    flights as before, and scores the calibration flights apart (near 0), so neither set leaks into the other."""
    flights, clusters, _ = labelled
    split, meta = update_split(flights[["flight_id", "route"]], test_size=20, seed=0, previous=None,
                               previous_meta=None, calibration=CalibrationHoldOut(0.1, 5, 50))
    assert meta["n_test"] == {"LEBL-LEMD": 20} and meta["n_calibration"] == {"LEBL-LEMD": 12}
    calibration_ids = set(split.loc[split["split"] == "calibration", "flight_id"])
    swap = {"LEBL-LEMD-c0": "LEBL-LEMD-c1", "LEBL-LEMD-c1": "LEBL-LEMD-c0"}
    wrong = clusters.assign(cluster_key=clusters["cluster_key"].where(
        ~clusters["flight_id"].isin(calibration_ids), clusters["cluster_key"].map(swap)))
    clf = train_cluster_classifier(flights, wrong, split, CI)
    m = clf.metrics
    assert (m["n_train"], m["n_test"], m["n_calibration"]) == (88, 20, 12)
    by_id = flights.set_index("flight_id")
    truth = wrong.set_index("flight_id")["cluster_key"]

    def accuracy(label):
        ids = sorted(split.loc[split["split"] == label, "flight_id"])
        predicted = np.asarray(clf.predict(by_id.loc[ids, list(METAR_FEATURES)]))
        return float((predicted == truth.loc[ids].to_numpy()).mean())

    assert m["heldout_test_accuracy"] == pytest.approx(accuracy("test")) and m["heldout_test_accuracy"] > 0.85
    assert m["heldout_calibration_accuracy"] == pytest.approx(accuracy("calibration"))
    assert m["heldout_calibration_accuracy"] < 0.2  # the swapped labels were not learnt
    train_ids = split.loc[split["split"] == "train", "flight_id"]
    assert clf.mean_duration_s == pytest.approx(by_id.loc[train_ids, "duration_s"].mean())
    # the calibration flights folded back into training count as training flights; the test set is the same
    folded = train_cluster_classifier(flights, wrong, split.replace({"split": {"calibration": "train"}}), CI)
    assert (folded.metrics["n_train"], folded.metrics["n_test"], folded.metrics["n_calibration"]) == (100, 20, 0)


def test_paper_optimum_is_in_the_grid_and_the_default(labelled):
    flights, clusters, split = labelled
    only_paper = replace(CI, rf_grid={})
    clf = train_cluster_classifier(flights, clusters, split, only_paper)
    assert clf.params == PAPER_RF_PARAMS and clf.metrics["n_grid_candidates"] == 1
    full = train_cluster_classifier(flights, clusters, split, CI)
    assert full.metrics["n_grid_candidates"] == 1 + 4


def test_classifier_is_reproducible_by_seed(labelled, tmp_path):
    flights, clusters, split = labelled
    a = train_cluster_classifier(flights, clusters, split, CI)
    b = train_cluster_classifier(flights, clusters, split, CI)
    grid = np.column_stack([np.linspace(0, 359, 50)] + [np.full(50, v) for v in (10, 30.0, 6.21, 0.0)])
    probe = pd.DataFrame(grid, columns=list(METAR_FEATURES))
    pd.testing.assert_frame_equal(a.predict_proba(probe), b.predict_proba(probe))
    assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True) and a.params == b.params  # NaN-aware


def test_save_load_roundtrip_only_from_the_warehouse(labelled, tmp_path):
    flights, clusters, split = labelled
    clf = train_cluster_classifier(flights, clusters, split, CI)
    lake = DataLake(tmp_path)
    model_dir = lake.model_dir("cluster_classifier", "LEBL-LEMD")
    clf.save(model_dir)
    loaded = load_classifier(model_dir)
    probe = flights[list(METAR_FEATURES)]
    pd.testing.assert_frame_equal(loaded.predict_proba(probe), clf.predict_proba(probe))
    assert loaded.mean_duration_s == clf.mean_duration_s
    assert json.dumps(loaded.metrics, sort_keys=True) == json.dumps(clf.metrics, sort_keys=True)  # NaN-aware
    meta = json.loads((model_dir / "classifier.json").read_text())
    assert meta["cluster_keys"] == list(clf.cluster_keys)

    elsewhere = tmp_path / "downloads" / "LEBL-LEMD"
    elsewhere.mkdir(parents=True)
    with pytest.raises(ClassifierError, match="not a warehouse/models/cluster_classifier"):
        load_classifier(elsewhere)
    (model_dir / "model.skops").write_bytes((model_dir / "model.skops").read_bytes() + b"x")
    with pytest.raises(ClassifierError, match="sha256 does not match"):
        load_classifier(model_dir)


def test_untrusted_type_is_refused(labelled, tmp_path):
    import os

    from sklearn.preprocessing import FunctionTransformer

    model_dir = DataLake(tmp_path).model_dir("cluster_classifier", "R")
    flights, clusters, split = labelled
    clf = train_cluster_classifier(flights, clusters, split, CI)
    clf.save(model_dir)
    sio.dump(FunctionTransformer(os.system), model_dir / "model.skops")  # would run a shell on use
    meta = json.loads((model_dir / "classifier.json").read_text())
    meta["skops_sha256"] = hashlib.sha256((model_dir / "model.skops").read_bytes()).hexdigest()
    (model_dir / "classifier.json").write_text(json.dumps(meta))
    with pytest.raises(ClassifierError, match=r"untrusted types \['(posix|nt)\.system'\]"):
        load_classifier(model_dir)


def test_nan_metar_feature_is_a_clear_error(labelled):
    flights, clusters, split = labelled
    bad = flights.copy()
    bad.loc[7, "metar_visibility_mi"] = np.nan
    with pytest.raises(ClassifierError, match=rf"non-finite METAR features \['metar_visibility_mi'\].*{bad.loc[7, 'flight_id']}"):
        train_cluster_classifier(bad, clusters, split, CI)


def test_predict_future_cluster_uses_report_in_force_at_eta(labelled):
    flights, clusters, split = labelled
    clf = train_cluster_classifier(flights, clusters, split, CI)
    base = {"metar_wind_speed_kt": 8.0, "metar_altimeter_inhg": 30.0, "metar_visibility_mi": 6.21, "metar_gust_kt": 0.0}
    forecast = pd.DataFrame([
        {"valid_time_s": 0.0, "metar_wind_dir_deg": 0.0, **base},
        {"valid_time_s": 10_000.0, "metar_wind_dir_deg": 180.0, **base},
    ])
    dep_north = 10_000.0 - clf.mean_duration_s - 1.0
    dep_south = 10_000.0 - clf.mean_duration_s + 1.0
    out = predict_future_cluster(clf, [dep_north, dep_south], forecast)
    assert list(out["forecast_valid_time_s"]) == [0.0, 10_000.0]
    assert list(out["cluster_key"]) == ["LEBL-LEMD-c0", "LEBL-LEMD-c1"]
    assert out["eta_s"].iloc[0] == pytest.approx(dep_north + clf.mean_duration_s)
    with pytest.raises(ClassifierError, match="no report valid at or before ETA"):
        predict_future_cluster(clf, -1e6, forecast)
