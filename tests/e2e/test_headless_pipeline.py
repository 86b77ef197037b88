"""The whole pipeline, headless, on the tiny world: every stage ran, the report exists, numbers are finite."""

import os

import dagster as dg
import numpy as np
import pandas as pd

from pipeline.lake import DataLake


def test_every_stage_ran_and_was_recorded(trained_lake):
    for job in ("ingest_job", "clustering_job", "cluster_training_job", "one_policy_job", "evaluation_job"):
        assert f"[run_pipeline] {job} done" in trained_lake.log, job
    os.environ["DAGSTER_HOME"] = str(trained_lake.dagster_home)
    try:
        with dg.DagsterInstance.get() as instance:
            keys = instance.get_dynamic_partitions("clusters")
            assert len(keys) >= 2 and all(k.startswith("LEBL-LEMD-c") and "," not in k for k in keys)
            runs = instance.get_runs()
            assert all(r.is_success for r in runs), [(r.job_name, r.status) for r in runs]
            trained = instance.get_materialized_partitions(dg.AssetKey("cluster_policy"))
            assert set(trained) == set(keys)
            for key in ("enriched_trajectories", "trajectory_clusters", "one_policy", "evaluation_report"):
                assert instance.get_latest_materialization_event(dg.AssetKey(key)) is not None, key
    finally:
        os.environ.pop("DAGSTER_HOME", None)


def test_report_exists_with_finite_numbers(trained_lake):
    lake = DataLake(trained_lake.data_root)
    report = lake.report_dir() / "evaluation"
    html, md = report / "report.html", report / "report.md"
    assert html.is_file() and md.is_file()
    assert f"report:    {html}" in trained_lake.log
    text = md.read_text()
    assert "Table 1" in text and "Table 2" in text and "paper" in text
    metrics = pd.read_parquet(lake.table_path("prediction_metrics", "prediction_metrics"))
    assert {"MultPolicies", "OnePolicy", "Medoid", "MultPolicies-BC", "OnePolicy-BC",
            "MultPolicies-TrueCluster"} <= set(metrics["setting"])
    assert set(metrics["M"]) == {0.0, 0.2, 0.5, 0.7}
    numeric = metrics.select_dtypes("number")
    assert np.isfinite(numeric.to_numpy()).all()
    assert (metrics["rmse_3d_m"] > 0).all()


def test_landing_zone_untouched_and_warehouse_laid_out_by_asset(trained_lake):
    lake = DataLake(trained_lake.data_root)
    inventory = pd.read_parquet(lake.table_path("landing_inventory", "2016-04"))
    from pipeline.landing import inventory_month

    now = inventory_month(lake, "2016-04").files
    assert inventory.sort_values("name")["sha256_16"].tolist() == now.sort_values("name")["sha256_16"].tolist()
    for asset in ("surveillance_points", "trajectories", "enriched_trajectories", "enriched_flights"):
        assert lake.table_path(asset, "2016-04").is_file(), asset
    assert lake.table_path("gfs_fields", "2016-04", ext="nc").is_file()
