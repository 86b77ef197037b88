"""Assets of the evaluation stage (paper §5.1–5.2): the forecast's calibration, prediction runs, per-run metrics,
the report.

``forecast_calibration`` fits each route's forecast spec on its calibration flights (``pipeline.forecast.calibrate``);
``predictions`` and ``prediction_metrics`` come from one call (the rollouts and their DTW scoring run together)
and score the calibrated specs on the test flights; ``evaluation_report`` renders Tables 1–2 beside the paper's
numbers, box plots and maps.
"""


import time

import dagster as dg

from assets.metadata import png_md
from pipeline.evaluate.inputs import load_test_sets
from pipeline.evaluate.stage import evaluate_lake, report_for_lake, route_specs
from pipeline.evaluate.tables import frame_markdown, table_markdown
from pipeline.forecast.calibrate import calibrate_lake, search_png
from pipeline.inputs import common_inputs
from pipeline.warehouse import (
    CLUSTER_CLASSIFIER,
    ENSEMBLE_METRICS,
    FORECAST_CALIBRATION,
    PREDICTION_METRICS,
    PREDICTIONS,
    TRAIN_TEST_SPLIT,
    TRAJECTORY_CLUSTERS,
)
from resources.lake import DataLakeResource, SettingsResource, TorchDeviceResource


def _training_deps() -> list[dg.AssetDep]:
    """Every policy asset of the training stage (GAIL and BC, any partitioning), all partitions."""
    from assets import training

    deps = []
    for a in dg.load_assets_from_modules([training]):
        for key in getattr(a, "keys", []):
            mapping = dg.AllPartitionMapping() if a.partitions_def is not None else None
            deps.append(dg.AssetDep(key, partition_mapping=mapping))
    return deps


CALIBRATION_UPSTREAM = [*_training_deps(), CLUSTER_CLASSIFIER, TRAJECTORY_CLUSTERS, TRAIN_TEST_SPLIT]
EVALUATION_UPSTREAM = [*CALIBRATION_UPSTREAM, FORECAST_CALIBRATION]


@dg.asset(
    name=FORECAST_CALIBRATION,
    group_name="evaluation",
    code_version="1",
    deps=CALIBRATION_UPSTREAM,
    description="Per route, the forecast spec (noise, approach re-timing, spread factors, consensus weights and "
    "timing) fitted on the route's calibration flights by the evaluation's proper scores, never on test flights; "
    "the prior where a route is too small to calibrate. The search, the result, an ablation and a plot per route.",
)
def forecast_calibration(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                         device: TorchDeviceResource) -> dg.MaterializeResult:
    wh, config = lake.warehouse(), settings.evaluation_config()
    t0 = time.perf_counter()
    results = calibrate_lake(wh.lake, lake.routes(), config, device=device.torch_device())
    meta: dict = {"seconds": dg.MetadataValue.float(time.perf_counter() - t0)}
    sources = {}
    for route, cal in sorted(results.items()):
        path = wh.write_forecast_calibration(route, cal.record())
        sources[route] = {"source": cal.spec.source, "n_flights": cal.n_flights, "n_starts": cal.n_starts,
                          "notes": cal.notes, "path": str(path)}
        for note in cal.notes:
            context.log.warning(note)
        meta[f"{route}_spec"] = dg.MetadataValue.json(cal.spec.to_dict())
        if len(cal.search):
            cols = ["stage", "parameter", "value", "objective_value", "chosen"]
            meta[f"{route}_search"] = dg.MetadataValue.md(cal.search[cols].to_markdown(index=False, floatfmt=".4g"))
            meta[f"{route}_search_plot"] = png_md(search_png(cal.search), f"{route}_search.png")
        if len(cal.ablation):
            meta[f"{route}_ablation"] = dg.MetadataValue.md(cal.ablation.to_markdown(index=False, floatfmt=".4g"))
    meta["routes"] = dg.MetadataValue.json(sources)
    return dg.MaterializeResult(metadata=meta)


@dg.multi_asset(
    specs=[
        dg.AssetSpec(PREDICTIONS, group_name="evaluation", code_version="6", deps=EVALUATION_UPSTREAM,
                     description="Rollouts for every test flight, M ∈ {0, 0.2, 0.5, 0.7} and setting (MultPolicies, "
                     "OnePolicy and baselines: BC, true cluster, medoid, analogue, constant velocity, mean action, median "
                     "tracks), n_runs each (paper §5.1): setting, route, flight_id, M, run, step, "
                     "time_s, lon_deg, lat_deg, alt_m."),
        dg.AssetSpec(PREDICTION_METRICS, group_name="evaluation", code_version="6", deps=EVALUATION_UPSTREAM,
                     description="One row per flight × M × run × setting: DTW-matched RMSE (lon, lat, alt, 3D), "
                     "ATE/CTE/V signed and absolute means, ETA error, plausibility violation counts "
                     "(docs/evaluation.md)."),
        dg.AssetSpec(ENSEMBLE_METRICS, group_name="evaluation", code_version="2", deps=EVALUATION_UPSTREAM,
                     description="One row per setting × route × flight × M: coverage of the runs' 50/80/90 % lateral "
                     "corridor, altitude band and ETA interval by the actual flight, energy score, sharpness "
                     "(docs/evaluation.md)."),
    ],
)
def prediction_runs(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                    device: TorchDeviceResource):
    wh, config = lake.warehouse(), settings.evaluation_config()
    t0 = time.perf_counter()
    preds, metrics, skipped, inputs, ensemble = evaluate_lake(
        wh.lake, lake.routes(), config, device.torch_device(),
        on_progress=lambda d: context.log.info(f"evaluation progress {d}"))
    lake_inputs = common_inputs(wh, inputs.months)
    for note in lake_inputs.notes():
        context.log.warning(f"evaluation: {note}")
    paths = wh.write_predictions(preds, metrics, ensemble)
    per_setting = metrics.groupby(["setting", "M"])["rmse_3d_m"].agg(["count", "mean"]).reset_index()
    yield dg.MaterializeResult(asset_key=PREDICTIONS, metadata={
        "rows": dg.MetadataValue.int(len(preds)), "path": dg.MetadataValue.path(str(paths[PREDICTIONS])),
        "skipped_settings": dg.MetadataValue.json(skipped), "seconds": dg.MetadataValue.float(time.perf_counter() - t0),
        "routes_evaluated": dg.MetadataValue.json([t.route.name for t in inputs.tests]),
        "routes_skipped": dg.MetadataValue.int(len(inputs.skipped_routes)),
        "routes_skipped_why": dg.MetadataValue.json(inputs.skipped_routes),
        "inputs": dg.MetadataValue.text(lake_inputs.inputs.describe()),
    })
    for why in inputs.skipped_routes.values():
        context.log.warning(f"evaluation skips {why}")
    yield dg.MaterializeResult(asset_key=PREDICTION_METRICS, metadata={
        "rows": dg.MetadataValue.int(len(metrics)), "path": dg.MetadataValue.path(str(paths[PREDICTION_METRICS])),
        "rmse_3d_m_by_setting": dg.MetadataValue.md(per_setting.to_markdown(index=False)),
    })
    yield dg.MaterializeResult(asset_key=ENSEMBLE_METRICS, metadata={
        "rows": dg.MetadataValue.int(len(ensemble)), "path": dg.MetadataValue.path(str(paths[ENSEMBLE_METRICS])),
    })


@dg.asset(
    group_name="evaluation",
    code_version="5",
    deps=[PREDICTIONS, PREDICTION_METRICS, ENSEMBLE_METRICS, FORECAST_CALIBRATION],
    description="HTML + Markdown report: the paper's Tables 1–2 with its numbers beside ours, box plots per "
    "measure and M, probabilistic scores with a calibration plot, plausibility counts, the cluster map, sample predicted-vs-actual maps with the spread of the runs, and plain "
    "statements of where we stand against the paper and the baselines.",
)
def evaluation_report(lake: DataLakeResource, settings: SettingsResource) -> dg.MaterializeResult:
    wh, config = lake.warehouse(), settings.evaluation_config()
    preds, metrics = wh.predictions(), wh.prediction_metrics()
    inputs = load_test_sets(wh.lake, lake.routes(), config.max_test_flights)
    skipped = {s: "not in prediction_metrics" for s in config.settings if s not in set(metrics["setting"])}
    records = {r.name: rec for r in lake.routes() if (rec := wh.forecast_calibration(r.name)) is not None}
    lake_inputs = common_inputs(wh, inputs.months)
    report = report_for_lake(preds, metrics, skipped, inputs, config, wh.ensemble_metrics_if_any(),
                             route_specs(wh.lake, lake.routes()), records, lake_inputs)
    html_path = report.write(wh.report_dir())
    meta = {
        "report_html": dg.MetadataValue.path(str(html_path)),
        "report_md": dg.MetadataValue.path(str(html_path.with_name("report.md"))),
        "table_1": dg.MetadataValue.md(table_markdown(report.table1, "Table 1. RMSE (m)")),
        "table_2": dg.MetadataValue.md(table_markdown(report.table2, "Table 2. ATE, CTE, V (m), ETA (s)")),
        "findings": dg.MetadataValue.md("\n".join(f"- {f}" for f in report.findings)),
        "routes_skipped": dg.MetadataValue.json(inputs.skipped_routes),
        "inputs": dg.MetadataValue.text(lake_inputs.inputs.describe()),
    }
    if report.comparisons is not None and len(report.comparisons):
        meta["paired_comparisons"] = dg.MetadataValue.md(frame_markdown(report.comparisons.set_index(["a", "b"]), 0))
    if report.by_cluster is not None:
        meta["rmse_3d_by_true_cluster"] = dg.MetadataValue.md(frame_markdown(report.by_cluster, 0))
    for name, png in report.images.items():
        meta[name.removesuffix(".png")] = png_md(png, name)
    return dg.MaterializeResult(metadata=meta)
