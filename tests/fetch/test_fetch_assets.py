"""The fetch group in Dagster: the monthly fetch schedule's run lands the month from the local services and
the new-month sensor then requests its ingest; the sensor waits while a fetch is in flight; credentials come
through dg.EnvVar and never reach the logs; a lake without fetching works as before."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from pathlib import Path

import dagster as dg
import pytest
from conftest import MONTH
from fetch_services import SqliteOpenSky, WorldEra5

from assets import fetch as fetch_assets
from assets.definitions import defs
from assets.fetch import FETCH_ASSET_KEYS
from assets.jobs import FETCH_JOB, build_jobs
from pipeline.fetch import FetchError
from resources.fetch import CdsResource, FetchResource, OpenSkyResource
from resources.lake import DataLakeResource, SettingsResource

SECRET = "s3cr3t-Pa55word"


class WorldOpenSky(OpenSkyResource):
    """The synthetic world's state vectors behind a DB-API connection, with the real resource's account check."""

    radar_dir: str

    def connector(self):
        if not self.username or not self.password:
            return super().connector()  # the real resource's error
        return SqliteOpenSky(sorted(Path(self.radar_dir).glob("*.parquet"))).connect


class WorldCds(CdsResource):
    gfs_dir: str

    def retriever(self):
        if not self.key:
            return super().retriever()
        return WorldEra5(sorted(Path(self.gfs_dir).glob("*.grb2")))


def _resources(lake, world, services, with_accounts=True):
    gfs_url = services.url + "/gfs"
    fetch = FetchResource(iem_url=services.url + "/iem/asos.py", gfs_source="aws", gfs_url=gfs_url,
                          min_interval_s=0.0, max_attempts=2, backoff_s=0.0, first_days=3)
    accounts = dict(username=dg.EnvVar("OPENSKY_USERNAME"), password=dg.EnvVar("OPENSKY_PASSWORD")) if with_accounts else {}
    return {
        "lake": DataLakeResource(root=str(lake.root)), "fetch": fetch,
        "opensky": WorldOpenSky(radar_dir=str(world.radar_dir(MONTH)), **accounts),
        "cds": WorldCds(gfs_dir=str(world.gfs_dir(MONTH)), **({"key": dg.EnvVar("CDSAPI_KEY")} if with_accounts else {})),
    }


def _fetch_job(resources):
    """The production fetch job (built by ``build_jobs`` like in ``assets/definitions.py``) on other resources."""
    assets = list(dg.load_assets_from_modules([fetch_assets]))
    (job,) = [j for j in build_jobs(assets) if j.name == FETCH_JOB]
    return dg.Definitions(assets=assets, jobs=[job], resources=resources).resolve_job_def(FETCH_JOB)


def _sensor_tick(lake, instance, cursor=None):
    sensor = defs.resolve_sensor_def("new_month_sensor")
    with dg.build_sensor_context(instance=instance, cursor=cursor, resources={"lake": DataLakeResource(root=str(lake.root)),
                                                                                  "settings": SettingsResource(preset="ci")},
                                 definitions=defs) as ctx:
        return sensor.evaluate_tick(ctx)


def test_fetch_assets_are_optional_and_never_start_by_themselves():
    graph = defs.get_repository_def().asset_graph
    keys = {dg.AssetKey(n) for n in ("fetched_radar", "fetched_metar", "fetched_gfs", "fetched_era5")}
    assert {k for k in graph.get_all_asset_keys() if graph.get(k).group_name == "fetch"} == keys == FETCH_ASSET_KEYS
    assert not keys & set(graph.get(dg.AssetKey("landing_inventory")).parent_keys)  # hand-dropped lakes unchanged
    assert all(graph.get(k).automation_condition is None for k in keys)
    schedule = defs.resolve_schedule_def("monthly_fetch_schedule")
    assert schedule.cron_schedule == "0 2 6 * *" and schedule.job_name == FETCH_JOB
    assert schedule.default_status == dg.DefaultScheduleStatus.STOPPED  # a hand-filled lake never fetches


def test_schedule_fetches_the_month_and_the_sensor_then_ingests_it(world, services, empty_lake, monkeypatch):
    monkeypatch.setenv("OPENSKY_USERNAME", "team")
    monkeypatch.setenv("OPENSKY_PASSWORD", SECRET)
    monkeypatch.setenv("CDSAPI_KEY", SECRET)
    schedule = defs.resolve_schedule_def("monthly_fetch_schedule")
    with dg.build_schedule_context(scheduled_execution_time=datetime(2016, 5, 6, 2, tzinfo=UTC),
                                   repository_def=defs.get_repository_def()) as ctx:
        (request,) = schedule.evaluate_tick(ctx).run_requests
    assert (request.partition_key, request.run_key) == ("2016-04-01", "fetch-2016-04")

    instance = dg.DagsterInstance.ephemeral()
    assert not _sensor_tick(empty_lake, instance).run_requests  # nothing landed yet

    result = _fetch_job(_resources(empty_lake, world, services)).execute_in_process(
        partition_key=request.partition_key, instance=instance, tags=request.tags)
    assert result.success
    assert len(empty_lake.radar_files(MONTH)) == 3 and len(empty_lake.gfs_files(MONTH)) == 25
    assert len(empty_lake.metar_files()) == 2 and len(list((empty_lake.landing / "era5" / MONTH).glob("*.grib"))) == 6
    gfs_meta = result.asset_materializations_for_node("fetched_gfs")[0].metadata
    assert gfs_meta["landed"].value == 25 and gfs_meta["retries"].value == 0

    tick = _sensor_tick(empty_lake, instance)
    assert [(r.partition_key, r.run_key) for r in tick.run_requests] == [("2016-04-01", "ingest-2016-04")]
    assert defs.resolve_sensor_def("new_month_sensor").job_name == "ingest_job"

    # the secret never reaches the event log nor a file
    logs = [str(e.dagster_event) + " " + str(e.user_message) for e in instance.all_logs(result.run_id)]
    assert logs and not any(SECRET in line for line in logs)
    assert not any(SECRET.encode() in p.read_bytes() for p in empty_lake.root.rglob("*") if p.is_file())


@pytest.mark.parametrize("job_name, selection", [(FETCH_JOB, None), ("__ASSET_JOB", {dg.AssetKey("fetched_gfs")})])
def test_sensor_waits_while_the_month_is_being_fetched(world, services, empty_lake, job_name, selection):
    instance = dg.DagsterInstance.ephemeral()
    fetch = FetchResource(iem_url=services.url + "/iem/asos.py", min_interval_s=0.0, first_days=1)
    dg.materialize([fetch_assets.fetched_metar], partition_key="2016-04-01", instance=instance,
                   resources={"lake": DataLakeResource(root=str(empty_lake.root)), "fetch": fetch})
    for sub, src in ((empty_lake.radar_dir(MONTH), world.radar_files(MONTH)[0]),
                     (empty_lake.gfs_dir(MONTH), world.gfs_files(MONTH)[0])):
        sub.mkdir(parents=True, exist_ok=True)
        (sub / src.name).write_bytes(src.read_bytes())  # the first files of a fetch still running
    run = dg.DagsterRun(job_name=job_name, run_id=str(uuid.uuid4()), status=dg.DagsterRunStatus.STARTED,
                        tags={"dagster/partition": "2016-04-01"},
                        asset_selection=frozenset(selection) if selection else None)
    instance.add_run(run)
    waiting = _sensor_tick(empty_lake, instance)
    assert not waiting.run_requests and "still fetching: ['2016-04']" in waiting.skip_message
    instance.report_run_failed(run)  # the fetch run ended (here: failed); what landed is ingested
    done = _sensor_tick(empty_lake, instance)
    assert [r.partition_key for r in done.run_requests] == ["2016-04-01"]


def test_missing_accounts_fail_their_source_only(world, services, empty_lake):
    result = _fetch_job(_resources(empty_lake, world, services, with_accounts=False)).execute_in_process(
        partition_key="2016-04-01", instance=dg.DagsterInstance.ephemeral(), raise_on_error=False)
    assert not result.success
    failed = {e.step_key: e.event_specific_data.error.to_string() for e in result.all_events if e.is_step_failure}
    assert set(failed) == {"fetched_radar", "fetched_era5"}
    assert "set OPENSKY_USERNAME and OPENSKY_PASSWORD" in failed["fetched_radar"]
    assert "set CDSAPI_KEY" in failed["fetched_era5"]
    assert len(empty_lake.gfs_files(MONTH)) == 25 and len(empty_lake.metar_files()) == 2  # the public sources landed


def test_unset_credentials_do_not_become_env_vars(monkeypatch):
    from assets.settings import credential

    monkeypatch.delenv("OPENSKY_PASSWORD", raising=False)
    assert credential("OPENSKY_PASSWORD") is None
    monkeypatch.setenv("OPENSKY_PASSWORD", SECRET)
    ev = credential("OPENSKY_PASSWORD")
    assert isinstance(ev, dg.EnvVar) and ev.env_var_name == "OPENSKY_PASSWORD" and SECRET not in repr(ev)
    with pytest.raises(FetchError, match="OpenSky credentials are not configured"):
        OpenSkyResource().connector()
