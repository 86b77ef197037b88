"""The landing sensor and the monthly schedule, driven without a daemon."""

from datetime import UTC, datetime

import dagster as dg

from assets.definitions import defs
from pipeline.lake import DataLake
from resources.lake import DataLakeResource, SettingsResource


def drop_month(lake: DataLake, month: str, parts=("radar", "gfs", "metar")) -> None:
    if "radar" in parts:
        lake.radar_dir(month).mkdir(parents=True, exist_ok=True)
        (lake.radar_dir(month) / "states.parquet").write_bytes(b"x")
    if "gfs" in parts:
        lake.gfs_dir(month).mkdir(parents=True, exist_ok=True)
        (lake.gfs_dir(month) / f"gfs_4_{month.replace('-', '')}01_0000_000.grb2").write_bytes(b"x")
    if "metar" in parts:
        lake.metar_dir.mkdir(parents=True, exist_ok=True)
        (lake.metar_dir / "LEMD.csv").write_text("station,valid,metar\n")


def evaluate_sensor(tmp_path, cursor=None, instance=None):
    sensor = defs.resolve_sensor_def("new_month_sensor")
    instance = instance or dg.DagsterInstance.ephemeral()
    with dg.build_sensor_context(instance=instance, cursor=cursor, resources={"lake": DataLakeResource(root=str(tmp_path)),
                                                                                  "settings": SettingsResource(preset="ci")},
                                 definitions=defs) as ctx:
        return sensor.evaluate_tick(ctx)


def test_sensor_requests_only_complete_new_months(tmp_path):
    lake = DataLake(tmp_path)
    drop_month(lake, "2016-04")
    drop_month(lake, "2016-05", parts=("radar",))  # incomplete: no GRIB yet
    result = evaluate_sensor(tmp_path)
    assert [r.partition_key for r in result.run_requests] == ["2016-04-01"]
    assert result.cursor == '["2016-04"]'

    again = evaluate_sensor(tmp_path, cursor=result.cursor)
    assert not again.run_requests and "no new complete month" in again.skip_message

    drop_month(lake, "2016-05", parts=("gfs",))
    third = evaluate_sensor(tmp_path, cursor=result.cursor)
    assert [r.partition_key for r in third.run_requests] == ["2016-05-01"]
    assert third.run_requests[0].run_key == "ingest-2016-05"


def test_schedule_ingests_the_month_that_just_ended(tmp_path):
    lake = DataLake(tmp_path)
    schedule = defs.resolve_schedule_def("monthly_ingest_schedule")
    when = datetime(2016, 5, 2, 3, tzinfo=UTC)
    resources = {"lake": DataLakeResource(root=str(tmp_path)), "settings": SettingsResource(preset="ci")}
    with dg.build_schedule_context(scheduled_execution_time=when, resources=resources, repository_def=defs.get_repository_def()) as ctx:
        skipped = schedule.evaluate_tick(ctx)
    assert not skipped.run_requests and "2016-04 is not complete" in skipped.skip_message
    drop_month(lake, "2016-04")
    with dg.build_schedule_context(scheduled_execution_time=when, resources=resources, repository_def=defs.get_repository_def()) as ctx:
        data = schedule.evaluate_tick(ctx)
    assert [r.partition_key for r in data.run_requests] == ["2016-04-01"]


def test_sensor_first_tick_skips_months_already_ingested(tmp_path):
    from assets.landing import landing_inventory
    from resources.lake import DataLakeResource as Lake
    from resources.lake import SettingsResource

    lake = DataLake(tmp_path)
    drop_month(lake, "2016-04")
    instance = dg.DagsterInstance.ephemeral()
    assert dg.materialize([landing_inventory], partition_key="2016-04-01", instance=instance,
                          resources={"lake": Lake(root=str(tmp_path)), "settings": SettingsResource(preset="ci")}).success
    first = evaluate_sensor(tmp_path, instance=instance)
    assert not first.run_requests
    drop_month(lake, "2016-05")
    second = evaluate_sensor(tmp_path, instance=instance)
    assert [r.partition_key for r in second.run_requests] == ["2016-05-01"]


def test_sensor_waits_for_the_configured_weather_source(tmp_path):
    """With ERA5 as the weather source a month with only GFS files is not complete; its ERA5 files make it so."""
    lake = DataLake(tmp_path)
    drop_month(lake, "2016-04")
    era5 = {"lake": DataLakeResource(root=str(tmp_path)), "settings": SettingsResource(preset="ci", weather_source="era5")}
    sensor = defs.resolve_sensor_def("new_month_sensor")
    with dg.build_sensor_context(instance=dg.DagsterInstance.ephemeral(), resources=era5,
                                 repository_def=defs.get_repository_def()) as ctx:
        assert not sensor.evaluate_tick(ctx).run_requests
    lake.weather_dir("2016-04", "era5").mkdir(parents=True)
    (lake.weather_dir("2016-04", "era5") / "era5_pl_20160401.grib").write_bytes(b"x")
    with dg.build_sensor_context(instance=dg.DagsterInstance.ephemeral(), resources=era5,
                                 repository_def=defs.get_repository_def()) as ctx:
        assert [r.partition_key for r in sensor.evaluate_tick(ctx).run_requests] == ["2016-04-01"]
