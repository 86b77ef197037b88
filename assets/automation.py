"""Retraining when a new month lands: landing sensor, monthly schedule, automation conditions.

The chain, with no manual step once ``dagster-daemon`` (or ``dagster dev``) runs:

1. ``new_month_sensor`` (or ``monthly_ingest_schedule`` on the 2nd of each month) sees a *complete* month
   in the landing zone (radar, GRIB2 and METAR) and launches ``ingest_job`` for that month partition.
2. Automation conditions carry it on: the unpartitioned clustering assets re-run when any month of their
   upstream is updated (``eager`` without the "all months present" clause — most calendar months have no
   data, so that clause would never hold), every cluster partition of the training assets re-trains when the clusters
   change (new clusters included; vanished ones are deleted by ``trajectory_clusters``), then the report.
3. ``automation_condition_sensor`` evaluates those conditions every 30 s (``SENSOR_INTERVAL_S``).

Where no one drops the files by hand, ``monthly_fetch_schedule`` runs ``fetch_job`` (``assets/fetch.py``) for the
month that ended; the sensor waits while that run is in flight and then sees the landed month like any other.
"""

import json
from datetime import datetime, timedelta

import dagster as dg

from assets.fetch import FETCH_ASSET_KEYS
from assets.jobs import FETCH_JOB
from assets.partitions import MONTHS
from assets.settings import ENVIRONMENT
from pipeline.lake import month_of_partition_key, partition_key_of_month
from pipeline.warehouse import LANDING_INVENTORY
from resources.lake import DataLakeResource, SettingsResource

MONTHLY = dg.AssetSelection.groups("landing", "ingest")
"""Monthly-partitioned assets: most calendar months have no data, so their missing partitions never block."""

ALL_MONTHS_EAGER = dg.AutomationCondition.eager().without(
    ~dg.AutomationCondition.any_deps_missing()
) & ~dg.AutomationCondition.any_deps_missing().ignore(MONTHLY)
"""Clustering assets (unpartitioned, over all months): run when any upstream month was updated; the
clustering chain itself (split → distances → clusters → classifier) runs as one run."""

AFTER_UPSTREAM_SETTLES = ALL_MONTHS_EAGER & ~dg.AutomationCondition.any_deps_match(
    dg.AutomationCondition.will_be_requested()
)
"""Training and evaluation: like ALL_MONTHS_EAGER, but wait while an upstream asset is about to run, so the
report is rebuilt once, after every cluster policy has been retrained (new clusters included)."""


def condition_for(spec: dg.AssetSpec) -> dg.AutomationCondition | None:
    """Monthly assets are started by the sensor/schedules (one run per month); the rest follow automatically."""
    if spec.group_name in ("fetch", "landing", "ingest"):
        return spec.automation_condition
    if spec.group_name == "clustering":
        return ALL_MONTHS_EAGER
    return AFTER_UPSTREAM_SETTLES


def apply_automation_conditions(assets: list) -> list:
    return list(dg.map_asset_specs(lambda s: s.replace_attributes(automation_condition=condition_for(s)), assets))


_IN_FLIGHT = [dg.DagsterRunStatus.NOT_STARTED, dg.DagsterRunStatus.QUEUED, dg.DagsterRunStatus.STARTING,
              dg.DagsterRunStatus.STARTED]


def months_being_fetched(instance: dg.DagsterInstance) -> set[str]:
    """Months with a fetch in flight (``fetch_job``, or fetch assets materialised from the UI): their files land
    one by one, so the month may look complete (a radar day and a GRIB file suffice) before the fetch is done;
    the sensor waits for the run to end."""
    runs = instance.get_runs(filters=dg.RunsFilter(statuses=_IN_FLIGHT))
    fetching = [r for r in runs if r.job_name == FETCH_JOB or (r.asset_selection or set()) & FETCH_ASSET_KEYS]
    return {month_of_partition_key(r.tags["dagster/partition"]) for r in fetching if "dagster/partition" in r.tags}


def _monthly_fetch_schedule(job) -> dg.ScheduleDefinition:
    @dg.schedule(
        name="monthly_fetch_schedule",
        job=job,
        cron_schedule="0 2 6 * *",
        execution_timezone="UTC",
        description="On the 6th of each month at 02:00 UTC, fetch the month that just ended (OpenSky, IEM METAR, "
        "NOAA GFS, ERA5) into the landing zone; new_month_sensor then ingests it. The 6th, because the data "
        "store publishes ERA5 about five days behind real time.",
    )
    def monthly_fetch_schedule(context: dg.ScheduleEvaluationContext):
        now: datetime = context.scheduled_execution_time
        month = (now.replace(day=1) - timedelta(days=1)).strftime("%Y-%m")
        return dg.RunRequest(partition_key=partition_key_of_month(month), run_key=f"fetch-{month}")

    return monthly_fetch_schedule


def _new_month_sensor(job) -> dg.SensorDefinition:
    @dg.sensor(
        name="new_month_sensor",
        job=job,
        minimum_interval_seconds=ENVIRONMENT.sensor_interval_s,
        default_status=dg.DefaultSensorStatus.RUNNING,
        description="Starts the monthly ingest when a complete month (radar, GRIB2 and METAR) appears in the "
        "landing zone. The cursor remembers which months were already requested.",
    )
    def new_month_sensor(context: dg.SensorEvaluationContext, lake: DataLakeResource, settings: SettingsResource):
        dl = lake.lake()
        if context.cursor:
            seen = set(json.loads(context.cursor))
        else:  # first tick: months already ingested (e.g. by a headless run) need no new run; a gap month of
            # an ingested range (no radar files then, so no inventory table) is not one of them
            done = context.instance.get_materialized_partitions(dg.AssetKey("landing_inventory"))
            seen = {m for m in map(month_of_partition_key, done) if dl.table_path(LANDING_INVENTORY, m).is_file()}
        fetching = months_being_fetched(context.instance)
        ready = [m for m in dl.landing_months() if m not in seen and m not in fetching and dl.is_month_complete(m, settings.ingest_config().weather_source)]
        if not ready:
            waiting = f"; still fetching: {sorted(fetching)}" if fetching else ""
            return dg.SkipReason(f"no new complete month in {dl.landing} (already requested: {sorted(seen)}{waiting})")
        return dg.SensorResult(
            run_requests=[dg.RunRequest(partition_key=partition_key_of_month(m), run_key=f"ingest-{m}") for m in ready],
            cursor=json.dumps(sorted(seen | set(ready))),
        )

    return new_month_sensor


def _monthly_schedule(job) -> dg.ScheduleDefinition:
    @dg.schedule(
        name="monthly_ingest_schedule",
        job=job,
        cron_schedule="0 3 2 * *",
        execution_timezone="UTC",
        description="On the 2nd of each month at 03:00 UTC, ingest the month that just ended if it is complete "
        "in the landing zone (otherwise skip and say what is missing).",
    )
    def monthly_ingest_schedule(context: dg.ScheduleEvaluationContext, lake: DataLakeResource,
                                settings: SettingsResource):
        now: datetime = context.scheduled_execution_time
        month = (now.replace(day=1) - timedelta(days=1)).strftime("%Y-%m")
        dl = lake.lake()
        if not dl.is_month_complete(month, settings.ingest_config().weather_source):
            return dg.SkipReason(f"month {month} is not complete in {dl.landing} (need radar, GRIB2 and METAR)")
        return dg.RunRequest(partition_key=partition_key_of_month(month), run_key=f"ingest-{month}")

    return monthly_ingest_schedule


def build_automation(jobs) -> tuple[list, list]:
    by_name = {j.name: j for j in jobs}
    schedules, sensors = [], []
    fetch = by_name.get(FETCH_JOB)
    if fetch is not None:
        schedules.append(_monthly_fetch_schedule(fetch))
    ingest = by_name.get("ingest_job")
    if ingest is not None:
        schedules.append(_monthly_schedule(ingest))
        sensors.append(_new_month_sensor(ingest))
    sensors.append(
        dg.AutomationConditionSensorDefinition(
            "automation_condition_sensor",
            target=dg.AssetSelection.all(),
            default_status=dg.DefaultSensorStatus.RUNNING,
            minimum_interval_seconds=ENVIRONMENT.sensor_interval_s,
            description="Evaluates the assets' automation conditions: re-cluster, re-train and re-report after a "
            "new month is ingested.",
        )
    )
    return schedules, sensors


__all__ = ["AFTER_UPSTREAM_SETTLES", "ALL_MONTHS_EAGER", "MONTHS", "apply_automation_conditions", "build_automation"]
