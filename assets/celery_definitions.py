"""The same assets and jobs, executed by ``dagster-celery`` workers over a Redis broker (scale-out).

    export CELERY_BROKER_URL=redis://127.0.0.1:6379/0 CELERY_BACKEND_URL=redis://127.0.0.1:6379/1
    dagster-celery worker start -A dagster_celery.app -y assets/run_config/celery_worker.yaml -q dagster   # CPU
    dagster-celery worker start -A dagster_celery.app -y assets/run_config/celery_worker.yaml -q gpu \
        -i assets.celery_definitions -- -c 1                                                               # GPU box
    dagster job execute -m assets.celery_definitions -j ingest_job --tags '{"dagster/partition": "2016-04-01"}'

Steps go to the ``dagster`` queue; training steps carry the op tag ``dagster-celery/queue: gpu`` and go to
the ``gpu`` queue, served by workers on GPU machines (one step at a time each: ``-c 1``; ``-i`` imports the
definitions at start-up). Workers need the same DAGSTER_HOME storage and DATA_ROOT; docs/scaling.md says more.
"""

import dagster as dg
from dagster_celery import celery_executor

from assets import definitions as local

CONFIG_SOURCE = {
    # late acknowledgement + prefetch 1: a one-thread worker takes a step only when it can start it, so the
    # next training step goes to an idle worker instead of waiting behind a busy one
    "task_acks_late": True,
    "worker_prefetch_multiplier": 1,
    # Redis redelivers an unacknowledged task after visibility_timeout s; longer than any training step
    "broker_transport_options": {"visibility_timeout": 172800, "max_retries": 3, "interval_start": 0,
                                 "interval_step": 0.2, "interval_max": 0.5},
}
"""Celery settings of the runs' executor; the workers read the same block from run_config/celery_worker.yaml."""

CELERY_EXECUTOR = celery_executor.configured(
    {"broker": {"env": "CELERY_BROKER_URL"}, "backend": {"env": "CELERY_BACKEND_URL"},
     "config_source": CONFIG_SOURCE},
    name="celery_redis",
)

landing_inventory_job = dg.define_asset_job(
    "landing_inventory_job", selection=dg.AssetSelection.assets("landing_inventory"),
    description="Smallest partitioned job: the landing inventory of one month (used to check the workers).",
)

defs = dg.Definitions(
    assets=local.ALL_ASSETS,
    asset_checks=local.ALL_CHECKS,
    jobs=[*local.JOBS, landing_inventory_job],
    schedules=local.SCHEDULES,
    sensors=local.SENSORS,
    resources=local.defs.resources,
    executor=CELERY_EXECUTOR,
)
