"""Radar only: ingest and clustering run headless and in Dagster; the stages that need weather say what is
missing for which month."""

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
from pipeline.lake import DataLake
from pipeline.landing import MissingSourceError
from pipeline.synth import WorldSpec, generate_world
from pipeline.warehouse import Warehouse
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
                          timeout=900)


def test_headless_ingest_and_clustering_from_radar_alone(radar_only, tmp_path):
    proc = _run(radar_only, tmp_path / "home", "--stages", "ingest,clustering")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "weather-free run" in out and "no weather files" in out and "no metar files" in out
    assert "tracks_job done" in out and "track_clustering_job done" in out
    wh = Warehouse(DataLake(radar_only))
    assert wh.months("trajectories") == ["2016-04"]
    clusters = wh.clusters()
    assert clusters["cluster_key"].nunique() >= 2 and set(clusters["flight_id"]) == set(wh.split()["flight_id"])
    assert all(name.startswith("from ") for name in wh.cluster_summary()["LEBL-LEMD"]["names"].values())
    assert not wh.weather_cube_path("2016-04").exists()


def test_stages_that_need_weather_stop_naming_the_source_and_month(radar_only, tmp_path):
    proc = _run(radar_only, tmp_path / "home")
    assert proc.returncode != 0
    err = proc.stdout + proc.stderr
    assert "need weather and METAR: 2016-04: no weather files" in err and "landing/gfs/2016-04" in err
    assert "--stages ingest,clustering" in err


def test_the_weather_free_assets_materialise_in_dagster(radar_only, tmp_path):
    root = tmp_path / "lake"
    shutil.copytree(radar_only / "landing", root / "landing")
    shutil.copy(radar_only / "routes.yaml", root / "routes.yaml")
    res = {"lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")}
    with dg.DagsterInstance.ephemeral() as instance:
        monthly = dg.materialize([landing_inventory, surveillance_points, flights, trajectories],
                                 partition_key="2016-04-01", resources=res, instance=instance)
        assert monthly.success
        assert dg.materialize([train_test_split, trajectory_distances, trajectory_clusters], resources=res,
                              instance=instance, selection=[train_test_split, trajectory_distances,
                                                            trajectory_clusters]).success
        for asset, source in ((gfs_fields, "no weather files"), (metar_observations, "no metar files")):
            with pytest.raises(MissingSourceError, match=f"landing month 2016-04: {source}"):
                dg.materialize([asset], partition_key="2016-04-01", resources=res, instance=instance)
