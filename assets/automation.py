"""Retraining when a new month lands: a landing sensor and a monthly schedule (issue 8)."""


import json

import dagster as dg

from assets.partitions import MONTHS
from pipeline.lake import month_of_partition_key, partition_key_of_month
from resources.lake import DataLakeResource


def _new_month_sensor(job: object) -> dg.SensorDefinition:
    @dg.sensor(
        name="new_month_sensor",
        job=job,
        minimum_interval_seconds=30,
        default_status=dg.DefaultSensorStatus.RUNNING,
        description="Starts the monthly ingest when a complete month (radar, GRIB2 and METAR) appears in the "
        "landing zone. The cursor remembers which months were already requested.",
    )
    def new_month_sensor(context: dg.SensorEvaluationContext, lake: DataLakeResource):
        dl = lake.lake()
        seen = set(json.loads(context.cursor)) if context.cursor else set()
        ready = [m for m in dl.landing_months() if m not in seen and dl.is_month_complete(m)]
        if not ready:
            return dg.SkipReason(f"no new complete month in {dl.landing} (seen: {sorted(seen)})")
        return dg.SensorResult(
            run_requests=[
                dg.RunRequest(partition_key=partition_key_of_month(m), run_key=f"ingest-{m}") for m in ready
            ],
            cursor=json.dumps(sorted(seen | set(ready))),
        )

    return new_month_sensor


def build_automation(jobs) -> tuple[list, list]:
    by_name = {j.name: j for j in jobs}
    schedules, sensors = [], []
    ingest = by_name.get("ingest_job")
    if ingest is not None:
        schedules.append(
            dg.build_schedule_from_partitioned_job(ingest, day_of_month=2, hour_of_day=3, name="monthly_ingest_schedule")
        )
        sensors.append(_new_month_sensor(ingest))
    return schedules, sensors


__all__ = ["MONTHS", "build_automation", "month_of_partition_key"]
