"""Radar only: a lake without GRIB and METAR runs every stage headless (ingest, clustering, training, evaluation)
and in Dagster; the enriched tables, the policies, the report and the prediction say which inputs were absent."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import dagster as dg
import pytest

from assets.clustering import train_test_split, trajectory_clusters, trajectory_distances
from assets.ingest import flights, gfs_fields, metar_observations, surveillance_points, trajectories
from assets.landing import landing_inventory
from pipeline.features import METAR_FEATURES, NOAA_FEATURES
from pipeline.gail.expert import STATE_FEATURES
from pipeline.inputs import InputSet, read_month_inputs
from pipeline.lake import DataLake
from pipeline.synth import WorldSpec, generate_world
from pipeline.warehouse import ENRICHED_TRAJECTORIES, Warehouse
from resources.lake import DataLakeResource, SettingsResource

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def radar_only(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("radar_only") / "lake"
    generate_world(root, WorldSpec.tiny(seed=0))
    for source in ("gfs", "metar"):
        shutil.rmtree(root / "landing" / source)
    return root


def _run(root: Path, home: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("DATA_ROOT", None)
    return subprocess.run([sys.executable, "-m", "assets.run_pipeline", "--preset", "ci", "--data-root", str(root),
                           "--dagster-home", str(home), *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=1500)


@pytest.fixture(scope="module")
def radar_only_run(radar_only, tmp_path_factory):
    """Every stage of the headless runner on the radar-only lake."""
    proc = _run(radar_only, tmp_path_factory.mktemp("home"))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    return out


def test_every_stage_runs_from_radar_alone_and_the_report_says_what_was_absent(radar_only, radar_only_run):
    out = radar_only_run
    assert "weather-free run" in out and "no GRIB in 2016-04" in out and "no METAR in 2016-04" in out
    for job in ("ingest_job", "clustering_job", "cluster_training_job", "one_policy_job", "evaluation_job"):
        assert f"{job} done" in out, job
    wh = Warehouse(DataLake(radar_only))
    assert read_month_inputs(wh, "2016-04").inputs == InputSet(noaa=False, metar=False)
    enriched = wh.read_month(ENRICHED_TRAJECTORIES, "2016-04")
    assert not set(NOAA_FEATURES + METAR_FEATURES) & set(enriched.columns)
    assert not wh.weather_cube_path("2016-04").exists()
    for asset, key in (("cluster_policy", sorted(wh.clusters()["cluster_key"].unique())[0]),
                       ("one_policy", "LEBL-LEMD")):
        doc = json.loads((wh.policy_dir(asset, key) / "policy.json").read_text())
        assert tuple(doc["obs_names"]) == STATE_FEATURES and doc["inputs"]["inputs"] == "radar; no GRIB; no METAR"
    report = (wh.report_dir() / "report.md").read_text()
    assert "inputs: radar; no GRIB; no METAR" in report.split("## Where we stand")[0]
    assert "field elevation" in report and len(wh.prediction_metrics())


def test_predict_flight_without_weather_on_the_radar_only_models(radar_only, radar_only_run):
    from pipeline.predict.api import StartState, predict_flight

    wh = Warehouse(DataLake(radar_only))
    tr = wh.read_month(ENRICHED_TRAJECTORIES, "2016-04")
    first = tr[tr["flight_id"] == sorted(tr["flight_id"].unique())[0]].sort_values("step")
    row = first.iloc[len(first) // 3]
    start = StartState(float(row["time_s"]), float(row["lon_deg"]), float(row["lat_deg"]), float(row["alt_m"]),
                       float(row["time_s"] - first["time_s"].iloc[0]))
    fc = predict_flight(radar_only, "LEBL-LEMD", start, None, n_runs=3, seed=1)
    assert fc.inputs == "radar; no GRIB; no METAR" and "inputs: radar; no GRIB; no METAR" in fc.notes
    assert len(fc.steps) > 1 and fc.weather == {}
    given = predict_flight(radar_only, "LEBL-LEMD", start, [190, 12, 29.97, 6.21, 0], n_runs=3, seed=1)
    assert any("not used" in n for n in given.notes) and given.inputs == fc.inputs
    assert given.runs.equals(fc.runs)  # the METAR given changes nothing


def test_the_weather_free_assets_materialise_in_dagster(radar_only, tmp_path):
    root = tmp_path / "lake"
    shutil.copytree(radar_only / "landing", root / "landing")
    shutil.copy(radar_only / "routes.yaml", root / "routes.yaml")
    res = {"lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")}
    with dg.DagsterInstance.ephemeral() as instance:
        monthly = dg.materialize([landing_inventory, surveillance_points, flights, trajectories, gfs_fields,
                                  metar_observations], partition_key="2016-04-01", resources=res, instance=instance)
        assert monthly.success
        md = {e.materialization.asset_key.path[-1]: e.materialization.metadata
              for e in monthly.get_asset_materialization_events()}
        assert "no weather files" in md["gfs_fields"]["months_without_grib"].value["2016-04"]
        assert "no metar files" in md["metar_observations"]["months_without_metar"].value["2016-04"]
        assert dg.materialize([train_test_split, trajectory_distances, trajectory_clusters], resources=res,
                              instance=instance, selection=[train_test_split, trajectory_distances,
                                                            trajectory_clusters]).success
