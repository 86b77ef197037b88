"""Asset invocation of the training stage on a small generated lake."""

import dagster as dg
import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from assets.partitions import CLUSTERS
from assets.training import (
    bc_cluster_policy,
    bc_one_policy,
    cluster_policy,
    cluster_policy_reaches_destination,
    one_policy,
    one_policy_reaches_destination,
)
from pipeline.airports import airport
from pipeline.gail.config import GailConfig
from pipeline.gail.policy_io import load_policy
from pipeline.gail.rollout import StartBatch, rollout
from pipeline.gail.toyworld import toy_bbox_yaml, toy_cube, toy_flights, toy_route
from pipeline.gail.weather_torch import TorchWeather
from pipeline.lake import DataLake
from pipeline.weather.cube import WeatherCube
from resources.lake import DataLakeResource, SettingsResource, TorchDeviceResource


@pytest.fixture(scope="module")
def lake(tmp_path_factory):
    root = tmp_path_factory.mktemp("lake")
    route = toy_route(airport("LEMD"), name="LEBL-LEMD")
    (root / "routes.yaml").write_text(yaml.safe_dump({"routes": [{
        "name": "LEBL-LEMD", "origin": "LEBL", "destination": "LEMD", "bbox": toy_bbox_yaml(route),
        "arrival_radius_km": 5.0, "dt_s": 5.0}]}))
    cube = toy_cube(route)
    df = toy_flights(cube, 14, np.random.default_rng(11), route=route)
    dl = DataLake(root)
    for asset, key, ext in (("enriched_trajectories", "2016-04", "parquet"), ("gfs_fields", "2016-04", "nc"),
                            ("train_test_split", "split", "parquet"), ("trajectory_clusters", "clusters", "parquet")):
        dl.table_path(asset, key, ext).parent.mkdir(parents=True, exist_ok=True)
    df.to_parquet(dl.table_path("enriched_trajectories", "2016-04"))
    cube.save(dl.table_path("gfs_fields", "2016-04", "nc"))
    ids = sorted(df["flight_id"].unique())
    pd.DataFrame({"flight_id": ids, "route": "LEBL-LEMD", "split": ["test"] * 2 + ["train"] * 12}).to_parquet(
        dl.table_path("train_test_split", "split"))
    pd.DataFrame({"flight_id": ids, "route": "LEBL-LEMD",
                  "cluster_key": [f"LEBL-LEMD-c{i % 2}" for i in range(14)], "is_medoid": False,
                  "assignment_ndtw": 0.0}).to_parquet(
        dl.table_path("trajectory_clusters", "clusters"))
    return root


def _resources(root):
    return {"lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci"),
            "device": TorchDeviceResource(device="cpu")}


def test_cluster_policy_assets_and_check(lake):
    with dg.DagsterInstance.ephemeral() as instance:
        instance.add_dynamic_partitions(CLUSTERS.name, ["LEBL-LEMD-c0", "LEBL-LEMD-c1"])
        result = dg.materialize([bc_cluster_policy, cluster_policy, cluster_policy_reaches_destination],
                                partition_key="LEBL-LEMD-c1", instance=instance, resources=_resources(lake))
        assert result.success
        evals = result.get_asset_check_evaluations()
        assert len(evals) == 1 and "reach_fraction" in evals[0].metadata
        mats = {e.materialization.asset_key.path[-1]: e.materialization.metadata
                for e in result.get_asset_materialization_events()}
        assert "training_curves" in mats["cluster_policy"] and "val_mse_normalised" in mats["bc_cluster_policy"]
        assert mats["cluster_policy"]["samples_per_s"].value > 0
        # trained in the prediction region; the tiny world's expert points all lie inside it
        assert mats["cluster_policy"]["box_margin_deg"].value == 0.25
        assert mats["cluster_policy"]["expert_points_outside_region"].value == 0
    dl = DataLake(lake)
    for asset in ("bc_cluster_policy", "cluster_policy"):
        pol = load_policy(dl.model_dir(asset, "LEBL-LEMD-c1"))
        assert not pol.uses_metar and pol.meta["key"] == "LEBL-LEMD-c1"
    assert load_policy(dl.model_dir("cluster_policy", "LEBL-LEMD-c1")).meta["box_margin_deg"] == 0.25
    assert (dl.model_dir("cluster_policy", "LEBL-LEMD-c1") / "checkpoints" / "checkpoint.pt").is_file()


def test_one_policy_assets_use_metar_and_roll_out(lake):
    result = dg.materialize([bc_one_policy, one_policy, one_policy_reaches_destination], resources=_resources(lake))
    assert result.success
    dl = DataLake(lake)
    pol = load_policy(dl.model_dir("one_policy", "LEBL-LEMD"))
    assert pol.uses_metar
    route = toy_route(airport("LEMD"), name="LEBL-LEMD")
    w = TorchWeather.from_cubes([WeatherCube.load(dl.table_path("gfs_fields", "2016-04", "nc"))])
    df = pd.read_parquet(dl.table_path("enriched_trajectories", "2016-04")).groupby("flight_id").head(1)
    start = StartBatch(df.lon_deg.values, df.lat_deg.values, df.alt_m.values, df.time_s.values,
                       np.zeros(len(df)), df.filter(like="metar_").values)
    res = rollout(pol, w, route, start, 2, torch.Generator().manual_seed(0), max_steps=50)
    assert res.positions.shape[0] == 2 * len(df)


def test_training_seed_replicates_are_independent_and_reproducible(lake):
    from assets.settings import Environment
    from pipeline.gail.data import seed_of_key

    assert seed_of_key("LEBL-LEMD-c0") == seed_of_key("LEBL-LEMD-c0", 0) != seed_of_key("LEBL-LEMD-c0", 1)
    with pytest.raises(ValueError, match="TRAINING_SEED"):
        Environment.read({"TRAINING_SEED": "-1"})
    dl = DataLake(lake)

    def bc_weights(training_seed):
        res = {**_resources(lake), "settings": SettingsResource(preset="ci", training_seed=training_seed)}
        assert dg.materialize([bc_one_policy], resources=res).success
        pol = load_policy(dl.model_dir("bc_one_policy", "LEBL-LEMD"))
        assert pol.meta["training_seed"] == training_seed
        return [p.detach().clone() for p in pol.net.parameters()]

    w0, w1, w0_again = bc_weights(0), bc_weights(1), bc_weights(0)
    assert all(torch.equal(a, b) for a, b in zip(w0, w0_again, strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(w0, w1, strict=True))


def test_training_region_margin_from_the_environment():
    from assets.settings import Environment

    assert Environment.read({}).training_box_margin_deg is None
    assert SettingsResource(preset="paper").gail_config().box_margin_deg == 0.25
    assert Environment.read({"TRAINING_BOX_MARGIN_DEG": "0"}).training_box_margin_deg == 0.0
    cfg = SettingsResource(preset="ci", training_box_margin_deg=0.0).gail_config()
    assert cfg.box_margin_deg == 0.0 and cfg.n_iterations == GailConfig.from_preset("ci").n_iterations
    for bad in ("-0.1", "wide"):
        with pytest.raises(ValueError, match="TRAINING_BOX_MARGIN_DEG"):
            Environment.read({"TRAINING_BOX_MARGIN_DEG": bad})


def test_matmul_precision_from_the_environment_reaches_the_policy(lake):
    from assets.settings import Environment

    assert Environment.read({}).training_matmul_dtype is None
    assert SettingsResource(preset="ci").gail_config().matmul_dtype == "float32"
    assert Environment.read({"TRAINING_MATMUL_DTYPE": "bfloat16"}).training_matmul_dtype == "bfloat16"
    with pytest.raises(ValueError, match="TRAINING_MATMUL_DTYPE"):
        Environment.read({"TRAINING_MATMUL_DTYPE": "fp8"})
    res = {**_resources(lake), "settings": SettingsResource(preset="ci", training_matmul_dtype="bfloat16")}
    assert dg.materialize([bc_one_policy, one_policy], resources=res).success
    pol = load_policy(DataLake(lake).model_dir("one_policy", "LEBL-LEMD"))
    assert pol.meta["matmul_dtype"] == "bfloat16" and pol.meta["matmul_dtype_used"] == "bfloat16"
    assert pol.meta["policy_average"] == 0.0
    assert all(p.dtype == torch.float32 for p in pol.net.parameters())


def test_the_stopping_rule_from_the_environment():
    from assets.settings import Environment

    assert Environment.read({}).training_stopping is None
    assert SettingsResource(preset="paper").gail_config().stopping == "fixed"
    assert SettingsResource(preset="quick").gail_config().stopping == "fixed"
    assert SettingsResource(preset="ci").gail_config().stopping == "held_out"
    assert Environment.read({"TRAINING_STOPPING": "held_out"}).training_stopping == "held_out"
    cfg = SettingsResource(preset="quick", training_stopping="held_out").gail_config()
    assert cfg.held_out and cfg.gail_rule().enabled and cfg.bc_rule().min_steps == cfg.bc_min_epochs
    assert cfg.gail_rule(warm=True).patience == cfg.warm_eval_patience and cfg.bc_rule(warm=True).min_steps == 0
    with pytest.raises(ValueError, match="TRAINING_STOPPING"):
        Environment.read({"TRAINING_STOPPING": "early"})


def test_the_policy_average_from_the_environment():
    from assets.settings import Environment

    assert Environment.read({}).training_policy_average is None
    assert SettingsResource(preset="quick").gail_config().policy_average == 0.0
    assert Environment.read({"TRAINING_POLICY_AVERAGE": "0.95"}).training_policy_average == 0.95
    assert SettingsResource(preset="quick", training_policy_average=0.95).gail_config().policy_average == 0.95
    for bad in ("1", "-0.1", "often", "nan"):
        with pytest.raises(ValueError, match="TRAINING_POLICY_AVERAGE"):
            Environment.read({"TRAINING_POLICY_AVERAGE": bad})


class _DemandingSettings(SettingsResource):
    """The ci preset with every deterministic rollout asked to arrive, and none needed to unblock."""

    def gail_config(self):
        import dataclasses

        return dataclasses.replace(super().gail_config(), min_reach_fraction=1.0, block_reach_fraction=0.0)


def test_a_weak_policy_fails_its_check_with_a_warning_and_does_not_block(lake, tmp_path):
    from assets.run_pipeline import failed_check_note
    from assets.training import _severity
    from pipeline.config import load_routes
    from pipeline.gail.data import load_training_data
    from pipeline.gail.train import policy_health

    @dg.asset(deps=[cluster_policy], partitions_def=CLUSTERS)
    def after_the_policy() -> None:
        """Stands for the evaluation: runs only where the check does not block."""

    resources = {**_resources(lake), "settings": _DemandingSettings(preset="ci")}
    (tmp_path / "dagster.yaml").touch()
    with dg.DagsterInstance.from_config(str(tmp_path)) as instance:
        instance.add_dynamic_partitions(CLUSTERS.name, ["LEBL-LEMD-c0", "LEBL-LEMD-c1"])
        result = dg.materialize([bc_cluster_policy, cluster_policy, cluster_policy_reaches_destination,
                                 after_the_policy], partition_key="LEBL-LEMD-c0", instance=instance,
                                resources=resources)
        (check,) = result.get_asset_check_evaluations()
        assert result.success and not check.passed and check.severity == dg.AssetCheckSeverity.WARN
        assert check.metadata["reach_fraction"].value < 1.0 and check.metadata["blocking"].value is False
        assert "after_the_policy" in {e.asset_key.path[-1] for e in result.get_asset_materialization_events()}
    # the headless runner's summary says so
    note = failed_check_note(tmp_path, "cluster_policy", "cluster_policy_reaches_destination")
    assert "(LEBL-LEMD-c0) failed with a warning" in note and "of the deterministic rollouts reach" in note
    assert failed_check_note(tmp_path, "cluster_policy", "cluster_policy_reaches_destination", "LEBL-LEMD-c0") == note
    # a partition whose check never ran has no note, whatever another partition's check found
    assert failed_check_note(tmp_path, "cluster_policy", "cluster_policy_reaches_destination", "LEBL-LEMD-c1") is None
    assert failed_check_note(tmp_path, "one_policy", "one_policy_reaches_destination") is None  # never ran
    # the same policy under a block threshold it does not reach is broken: the check's error blocks
    dl = DataLake(lake)
    data = load_training_data(dl, load_routes(dl.routes_path), "LEBL-LEMD", "LEBL-LEMD-c0")
    cfg = GailConfig.from_preset("ci")
    import dataclasses

    h = policy_health(load_policy(dl.model_dir("cluster_policy", "LEBL-LEMD-c0")), data,
                      dataclasses.replace(cfg, min_reach_fraction=1.0, block_reach_fraction=1.0), seed=0)
    assert not h["passed"] and h["blocking"] and _severity([h]) == dg.AssetCheckSeverity.ERROR
    with pytest.raises(ValueError, match="block_reach_fraction"):
        dataclasses.replace(cfg, min_reach_fraction=0.3, block_reach_fraction=0.4)
