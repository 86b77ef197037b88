"""The single Definitions loads, every job resolves, and the landing asset materialises on a scratch lake."""

import dagster as dg
import pandas as pd
import pytest

from assets.definitions import defs
from assets.jobs import FETCH_JOB, STAGE_JOBS
from assets.landing import landing_inventory
from pipeline.lake import DataLake
from resources.lake import DataLakeResource, SettingsResource


def test_definitions_load():
    dg.Definitions.validate_loadable(defs)


def test_every_job_resolves():
    repo = defs.get_repository_def()
    names = {j.name for j in repo.get_all_jobs()} - {"__ASSET_JOB"}
    assert "ingest_job" in names
    assert names <= set(STAGE_JOBS) | {FETCH_JOB}
    for name in names:
        job = defs.resolve_job_def(name)
        assert job.name == name and job.graph.node_defs


def test_every_asset_has_group_description_and_code_version():
    repo = defs.get_repository_def()
    graph = repo.asset_graph
    for key in graph.get_all_asset_keys():
        node = graph.get(key)
        assert node.group_name in {"fetch", "landing", "ingest", "clustering", "training", "evaluation"}, key
        assert node.description, f"{key} has no description"
        assert node.code_version, f"{key} has no code_version"


def test_schedule_and_sensor_resolve():
    assert defs.resolve_schedule_def("monthly_ingest_schedule").cron_schedule == "0 3 2 * *"
    assert defs.resolve_sensor_def("new_month_sensor")


def _landing(tmp_path, with_metar=True):
    lake = DataLake(tmp_path)
    lake.radar_dir("2016-04").mkdir(parents=True)
    (lake.radar_dir("2016-04") / "states.parquet").write_bytes(b"radar")
    lake.gfs_dir("2016-04").mkdir(parents=True)
    (lake.gfs_dir("2016-04") / "gfs_4_20160401_0000_000.grb2").write_bytes(b"grib")
    if with_metar:
        lake.metar_dir.mkdir(parents=True)
        (lake.metar_dir / "LEMD.csv").write_text("station,valid,metar\n")
    return lake


def test_landing_inventory_materialises(tmp_path):
    lake = _landing(tmp_path)
    result = dg.materialize([landing_inventory], partition_key="2016-04-01", resources=_resources(tmp_path))
    assert result.success
    table = pd.read_parquet(lake.table_path("landing_inventory", "2016-04"))
    assert sorted(table["kind"]) == ["gfs", "metar", "radar"]
    md = result.asset_materializations_for_node("landing_inventory")[0].metadata
    assert md["radar_bytes"].value == 5 and md["gfs_files"].value == 1
    assert md["sources_present"].value == {"2016-04": {"radar": True, "weather": True, "metar": True}}
    assert (lake.radar_dir("2016-04") / "states.parquet").read_bytes() == b"radar"  # untouched


def _resources(root) -> dict:
    return {"lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")}


def test_landing_inventory_reports_each_source_and_needs_radar(tmp_path):
    """A month without METAR is inventoried (the weather-free stages can run) and says what is missing; a
    month without radar is a clear error naming the folder."""
    lake = _landing(tmp_path, with_metar=False)
    result = dg.materialize([landing_inventory], partition_key="2016-04-01", resources=_resources(tmp_path))
    md = result.asset_materializations_for_node("landing_inventory")[0].metadata
    assert md["sources_present"].value == {"2016-04": {"radar": True, "weather": True, "metar": False}}
    assert lake.missing_sources("2016-04") == ["metar"]
    (lake.radar_dir("2016-04") / "states.parquet").unlink()
    with pytest.raises(FileNotFoundError, match=r"landing month 2016-04 .* no radar files .*radar/2016-04"):
        dg.materialize([landing_inventory], partition_key="2016-04-01", resources=_resources(tmp_path))
