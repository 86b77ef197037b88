"""The single ``Definitions`` of the project; ``workspace.yaml`` and ``dagster dev`` load it.

Resources are chosen here once, from the environment read by ``assets.settings`` (its table lists every
variable).
"""

from __future__ import annotations

import dagster as dg

from assets import clustering, evaluation, fetch, ingest, landing, training
from assets.automation import apply_automation_conditions, build_automation
from assets.jobs import build_jobs
from assets.settings import ENVIRONMENT as env
from assets.settings import credential
from pipeline.fetch.era5 import CDS_URL
from resources.fetch import CdsResource, FetchResource, OpenSkyResource
from resources.lake import DataLakeResource, SettingsResource, TorchDeviceResource

STAGE_MODULES = (fetch, landing, ingest, clustering, training, evaluation)

ALL_ASSETS = apply_automation_conditions(list(dg.load_assets_from_modules(list(STAGE_MODULES))))
ALL_CHECKS = list(dg.load_asset_checks_from_modules(list(STAGE_MODULES)))
JOBS = build_jobs(ALL_ASSETS)
SCHEDULES, SENSORS = build_automation(JOBS)

defs = dg.Definitions(
    assets=ALL_ASSETS,
    asset_checks=ALL_CHECKS,
    jobs=JOBS,
    schedules=SCHEDULES,
    sensors=SENSORS,
    # One heavy step at a time on a small machine; assets/celery_definitions.py scales out instead.
    executor=dg.in_process_executor,
    resources={
        "lake": DataLakeResource(root=env.data_root, training_window_months=env.training_window_months),
        "settings": SettingsResource(preset=env.preset, training_seed=env.training_seed,
                                     training_box_margin_deg=env.training_box_margin_deg,
                                     weather_source=env.weather_source,
                                     training_configuration=env.training_configuration,
                                     training_matmul_dtype=env.training_matmul_dtype,
                                     training_stopping=env.training_stopping,
                                     training_policy_average=env.training_policy_average),
        "device": TorchDeviceResource(device=env.torch_device),
        # The fetch group's services; the accounts' secrets stay in the environment (dg.EnvVar).
        "fetch": FetchResource(),
        "opensky": OpenSkyResource(username=credential("OPENSKY_USERNAME"), password=credential("OPENSKY_PASSWORD")),
        "cds": CdsResource(key=credential("CDSAPI_KEY"), url=credential("CDSAPI_URL") or CDS_URL),
    },
)
