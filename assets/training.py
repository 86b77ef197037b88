"""Assets of the training stage (paper §4.3, §5.1): BC warm starts and GAIL policies.

``bc_cluster_policy`` → ``cluster_policy`` per cluster (dynamic partitions ``clusters``, MultPolicies) and
``bc_one_policy`` → ``one_policy`` per route over all training flights with the METAR inputs (OnePolicy).
The observation follows the inputs the lake has in every month read (``pipeline.inputs``): without GRIB no NOAA
block, without METAR OnePolicy has no METAR block; each policy records its feature set.
Models go through ``pipeline.warehouse`` (``models/<asset>/<key>/policy.{pt,json}``); GAIL checkpoints to
``.../checkpoints`` so a retried or relaunched run resumes. Seeds derive from the key.
"""


import dagster as dg

from assets.metadata import png_md
from assets.partitions import CLUSTERS
from pipeline.gail.curves import training_curves_png
from pipeline.gail.data import load_training_data, seed_of_key
from pipeline.gail.policy_io import policy_inputs
from pipeline.gail.precision import matmul_dtype
from pipeline.gail.train import (
    bc_uses_metar,
    policy_health,
    policy_metadata,
    stopping_note,
    train_bc_policy,
    train_gail_policy,
)
from pipeline.gail.warm import WarmStart, choose_warm_start, recorded_learners
from pipeline.lake import LakeError
from pipeline.warehouse import (
    BC_CLUSTER_POLICY,
    BC_ONE_POLICY,
    CLUSTER_POLICY,
    ENRICHED_TRAJECTORIES,
    GFS_FIELDS,
    ONE_POLICY,
    TRAIN_TEST_SPLIT,
    TRAJECTORY_CLUSTERS,
)
from resources.lake import DataLakeResource, SettingsResource, TorchDeviceResource

RETRY = dg.RetryPolicy(max_retries=2, delay=10, backoff=dg.Backoff.EXPONENTIAL)
POOL = "gpu"
"""Concurrency pool of training steps (``dagster instance concurrency set gpu 1``)."""
GPU_OP_TAGS = {
    # dagster-celery: training steps go to the queue served by GPU workers (assets/celery_definitions.py)
    "dagster-celery/queue": "gpu",
    # dagster-k8s executor: each training step's pod asks for one GPU
    "dagster-k8s/config": {"container_config": {"resources": {"limits": {"nvidia.com/gpu": "1"}}}},
}
MONTHLY_DEPS = [dg.AssetDep(k, partition_mapping=dg.AllPartitionMapping()) for k in (GFS_FIELDS, ENRICHED_TRAJECTORIES)]
CLUSTER_DEPS = [TRAJECTORY_CLUSTERS, TRAIN_TEST_SPLIT, *MONTHLY_DEPS]


def _logger(context, every: str):
    def log(row: dict) -> None:
        context.log.info(f"{every}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                  for k, v in row.items() if not k.startswith("time/") or k == "time/samples_per_s"))
    return log


def _run_meta(settings: SettingsResource) -> dict:
    cfgs = settings.configs()
    return {"preset": cfgs.name, "training_seed": settings.training_seed,
            "weather_source": cfgs.ingest.weather_source, "weather_ensemble": cfgs.ingest.ensemble}


def _warm_start(context, wh, cfg, gail_asset: str, key: str, data, metar: bool, device) -> WarmStart | None:
    """The previous month's GAIL policy of ``key`` to start from (``pipeline.gail.warm``), where the config warm
    starts; None where it does not."""
    if not (cfg.warm_start and cfg.held_out):
        return None
    warm = choose_warm_start(wh.policy_versions(gail_asset, key), data.months,
                             data.expert.obs_names(bc_uses_metar(data, metar)), device)
    context.log.info(f"{key}: " + (f"warm start from the policy of months {warm.record['months']}" if warm.warm
                                   else f"from scratch: {warm.record['why']}"))
    return warm


def _warm_learners(context, wh, asset: str, key: str, started: dict, device) -> dict | None:
    """The discriminator and critic saved with the policy that ``key``'s BC warm start started from
    (``pipeline.gail.warm.recorded_learners``), or None (logged) where there are none to take."""
    learners, why = recorded_learners(wh.policy_versions(asset, key), started, device)
    if learners is None:
        context.log.info(f"{key}: D and the critic start fresh: {why}")
    return learners


def _bc(context, lake, settings, device, asset: str, gail_asset: str, key: str, route: str, cluster_key: str | None,
        metar: bool):
    wh, cfg = lake.warehouse(), settings.gail_config()
    data = load_training_data(wh.lake, lake.routes(), route, cluster_key)
    seed = seed_of_key(key, settings.training_seed)
    dev = device.torch_device()
    warm = _warm_start(context, wh, cfg, gail_asset, key, data, metar, dev)
    note = stopping_note(cfg, data)
    context.log.info(f"{key}: {note}")
    policy, report = train_bc_policy(data, cfg, metar, seed, dev, _logger(context, key), warm=warm)
    started = report.started_from or {"from": "scratch"}
    path = wh.save_policy(asset, key, policy, policy_metadata(data, cfg, key=key, seed=seed, bc=report.to_dict(),
                                                              started_from=started, stopping_note=note,
                                                              **_run_meta(settings)))
    _log_inputs(context, key, data)
    return dg.MaterializeResult(metadata={
        "started_from": dg.MetadataValue.json(started),
        "validation": dg.MetadataValue.text(report.validation),
        "stopping": dg.MetadataValue.text(note),
        "epochs": dg.MetadataValue.int(report.epochs),
        **({"held_out_curve": dg.MetadataValue.json(report.stopping["curve"])} if report.stopping else {}),
        **_inputs_metadata(policy, data),
        "val_mse_normalised": dg.MetadataValue.float(report.val_mse_n),
        "fold_val_mse_normalised": dg.MetadataValue.json(list(report.fold_val_mse_n)),
        "val_rmse_dlon_dlat_dalt": dg.MetadataValue.json(list(report.val_rmse_raw)),
        "n_flights": dg.MetadataValue.int(data.expert.n_flights), "n_pairs": dg.MetadataValue.int(report.n_pairs),
        "arrival_radius_m": dg.MetadataValue.float(float(data.route.arrival_radius_m)),
        "path": dg.MetadataValue.path(str(path)),
    })


def _gail(context, lake, settings, device, bc_asset: str, asset: str, key: str, route: str, cluster_key: str | None):
    wh, cfg = lake.warehouse(), settings.gail_config()
    data = load_training_data(wh.lake, lake.routes(), route, cluster_key)
    dev = device.torch_device()
    bc = wh.policy(bc_asset, key, dev)
    seed = seed_of_key(key, settings.training_seed)
    region = data.route.bbox.padded(cfg.box_margin_deg)
    outside = int((~region.contains(data.expert.lon_deg, data.expert.lat_deg)).sum())
    if outside:
        context.log.warning(f"{key}: {outside} of {len(data.expert.lon_deg)} expert points lie outside the training "
                            f"region (route box + {cfg.box_margin_deg}°); episodes started there end at once")
    started = dict(bc.meta.get("started_from") or {"from": "scratch"})
    warm = started.get("from") == "previous_policy"
    learners = _warm_learners(context, wh, asset, key, started, dev) if warm else None
    note = stopping_note(cfg, data)
    res = train_gail_policy(data, bc, cfg, seed, dev, checkpoint_dir=wh.checkpoint_dir(asset, key),
                            on_progress=_logger(context, key), warm=warm, warm_learners=learners)
    last = res.history[-1] if res.history else {}
    stop = res.stopping
    kept = stop.get("best_step") if stop.get("rule") == "held_out" else len(res.history)
    context.log.info(f"{key}: {note}; ran {len(res.history)} iterations, kept iteration {kept}"
                     + (f" (held-out DTW path mean {stop['best_score_m']:.0f} m)" if stop.get("best_score_m") else ""))
    products = str(matmul_dtype(cfg.matmul_dtype, dev)).removeprefix("torch.")
    wh.archive_policy(asset, key, list(data.months))
    path = wh.save_policy(asset, key, res.policy, policy_metadata(
        data, cfg, key=key, seed=seed, iterations=len(res.history), kept_iteration=kept, final=last,
        **_run_meta(settings), matmul_dtype_used=products, started_from=started, stopping_note=note,
        stopping={k: v for k, v in stop.items() if k != "curve"}, held_out_curve=stop.get("curve", []),
        training_wall_s=res.wall_s, warm_learners=learners is not None), learners=(res.discriminator, res.critic))
    _log_inputs(context, key, data)
    return dg.MaterializeResult(metadata={
        **_inputs_metadata(res.policy, data),
        "training_curves": png_md(training_curves_png(res.history, key, stop.get("curve") or None),
                                  f"{asset} {key}"),
        "started_from": dg.MetadataValue.json(started),
        "stopping": dg.MetadataValue.text(note),
        "kept_iteration": dg.MetadataValue.int(int(kept or 0)),
        "held_out_curve": dg.MetadataValue.json(stop.get("curve", [])),
        "training_wall_s": dg.MetadataValue.float(float(res.wall_s)),
        "samples_per_s": dg.MetadataValue.float(float(res.samples_per_s)),
        "iterations": dg.MetadataValue.int(len(res.history)),
        "resumed_from": dg.MetadataValue.int(res.resumed_from or 0),
        "box_margin_deg": dg.MetadataValue.float(float(cfg.box_margin_deg)),
        "arrival_radius_m": dg.MetadataValue.float(float(data.route.arrival_radius_m)),
        "expert_points_outside_region": dg.MetadataValue.int(outside),
        "disc_acc_expert": dg.MetadataValue.float(float(last.get("disc/acc_expert", float("nan")))),
        "disc_acc_policy": dg.MetadataValue.float(float(last.get("disc/acc_policy", float("nan")))),
        "reached_fraction": dg.MetadataValue.float(float(last.get("episodes/reached_fraction", float("nan")))),
        "device": dg.MetadataValue.text(str(dev)),
        "matmul_dtype": dg.MetadataValue.text(products),
        "path": dg.MetadataValue.path(str(path)),
    })


def _inputs_metadata(policy, data) -> dict:
    """The policy's feature set (the blocks its observation holds: MultPolicies never takes METAR, paper §4.3),
    the inputs the lake has in every month read, and what it lacked (``pipeline.inputs``)."""
    return {"inputs": dg.MetadataValue.text(policy_inputs(policy).describe()),
            "lake_inputs": dg.MetadataValue.text(data.inputs.inputs.describe()),
            "obs_names": dg.MetadataValue.json(list(policy.obs_names)),
            "inputs_notes": dg.MetadataValue.json(data.inputs.notes())}


def _log_inputs(context, key: str, data) -> None:
    for note in data.inputs.notes():
        context.log.warning(f"{key}: {note}")


def _one_policy_routes(lake: DataLakeResource, log=None) -> tuple[list, dict[str, str]]:
    """The routes with training flights, and route → why for the others (no flight kept: train_test_split's
    reason, with the flights table's counts by status). None with training flights is an error."""
    wh = lake.warehouse()
    split = wh.split()
    have = set(split.loc[split["split"] == "train", "route"].astype(str))
    reasons = (wh.split_meta() or {}).get("routes_without_flights", {})
    routes = [r for r in lake.routes() if r.name in have]
    skipped = {r.name: reasons.get(r.name, f"route {r.name}: no training flight in {wh.split_path}")
               for r in lake.routes() if r.name not in have}
    if not routes:
        raise LakeError(f"OnePolicy: no route has training flights: {'; '.join(skipped.values())}")
    for why in skipped.values():
        if log is not None:
            log.warning(f"OnePolicy skips {why}")
    return routes, skipped


def _per_route_result(results: list[dg.MaterializeResult], routes: list, skipped: dict[str, str]):
    extra = {"routes_skipped": dg.MetadataValue.json(skipped)} if skipped else {}
    if len(results) == 1:
        return dg.MaterializeResult(metadata={**(results[0].metadata or {}), **extra})
    return dg.MaterializeResult(metadata={"routes": dg.MetadataValue.json([r.name for r in routes]), **extra})


def _route_of(lake: DataLakeResource, cluster_key: str) -> str:
    return lake.warehouse().route_of_cluster(cluster_key)


@dg.asset(group_name="training", code_version="3", partitions_def=CLUSTERS, deps=CLUSTER_DEPS, pool=POOL,
          op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="Behavioural-cloning policy per cluster (paper §4.3: "
          "MSE, Adam, 100 epochs, 10-fold CV), the warm start of cluster_policy.")
def bc_cluster_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                      device: TorchDeviceResource) -> dg.MaterializeResult:
    key = context.partition_key
    return _bc(context, lake, settings, device, BC_CLUSTER_POLICY, CLUSTER_POLICY, key, _route_of(lake, key), key,
               False)


@dg.asset(group_name="training", code_version="5", partitions_def=CLUSTERS, deps=[BC_CLUSTER_POLICY, *CLUSTER_DEPS],
          pool=POOL, op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="GAIL policy per cluster (paper Algorithm 1, "
          "MultPolicies): TRPO generator, discriminator, GAE critic; resumes from its checkpoint.")
def cluster_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                   device: TorchDeviceResource) -> dg.MaterializeResult:
    key = context.partition_key
    return _gail(context, lake, settings, device, BC_CLUSTER_POLICY, CLUSTER_POLICY, key, _route_of(lake, key), key)


@dg.asset(group_name="training", code_version="3", deps=[TRAIN_TEST_SPLIT, *MONTHLY_DEPS],
          pool=POOL, op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="Behavioural-cloning OnePolicy per route "
          "(all training flights, five destination METAR features added to the state).")
def bc_one_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                  device: TorchDeviceResource) -> dg.MaterializeResult:
    routes, skipped = _one_policy_routes(lake, context.log)
    results = [_bc(context, lake, settings, device, BC_ONE_POLICY, ONE_POLICY, r.name, r.name, None, True)
               for r in routes]
    return _per_route_result(results, routes, skipped)


@dg.asset(group_name="training", code_version="5", deps=[BC_ONE_POLICY, TRAIN_TEST_SPLIT, *MONTHLY_DEPS],
          pool=POOL, op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="GAIL OnePolicy per route (paper §5.1 "
          "footnote): one policy over all training flights, with METAR inputs.")
def one_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
               device: TorchDeviceResource) -> dg.MaterializeResult:
    routes, skipped = _one_policy_routes(lake, context.log)
    results = [_gail(context, lake, settings, device, BC_ONE_POLICY, ONE_POLICY, r.name, r.name, None) for r in routes]
    return _per_route_result(results, routes, skipped)


def _health(lake, settings, device, asset: str, key: str, route: str, cluster_key: str | None) -> dict:
    wh, cfg = lake.warehouse(), settings.gail_config()
    data = load_training_data(wh.lake, lake.routes(), route, cluster_key)
    dev = device.torch_device()
    seed = seed_of_key(key, settings.training_seed)
    return policy_health(wh.policy(asset, key, dev), data, cfg, seed, dev)


def _severity(healths) -> dg.AssetCheckSeverity:
    """ERROR (blocks the stages downstream) where a policy is broken: non-finite, or its rollouts mostly never
    arrive (``policy_health``'s ``blocking``); else WARN, so that a weak policy fails its check visibly while the
    evaluation still runs and reports it."""
    broken = any(h["blocking"] for h in healths)
    return dg.AssetCheckSeverity.ERROR if broken else dg.AssetCheckSeverity.WARN


@dg.asset_check(asset=cluster_policy, blocking=True, partitions_def=CLUSTERS,
                description="Parameters finite and most deterministic rollouts reach the destination (a failure "
                            "blocks downstream only where the policy is broken: non-finite, or few arrive).")
def cluster_policy_reaches_destination(context: dg.AssetCheckExecutionContext, lake: DataLakeResource,
                                       settings: SettingsResource, device: TorchDeviceResource) -> dg.AssetCheckResult:
    key = context.partition_key
    h = _health(lake, settings, device, CLUSTER_POLICY, key, _route_of(lake, key), key)
    return dg.AssetCheckResult(passed=h["passed"], severity=_severity([h]),
                               metadata={k: v for k, v in h.items() if k != "passed"})


@dg.asset_check(asset=one_policy, blocking=True,
                description="Parameters finite and most deterministic rollouts reach the destination (a failure "
                            "blocks downstream only where the policy is broken: non-finite, or few arrive).")
def one_policy_reaches_destination(lake: DataLakeResource, settings: SettingsResource,
                                   device: TorchDeviceResource) -> dg.AssetCheckResult:
    health = {r.name: _health(lake, settings, device, ONE_POLICY, r.name, r.name, None)
              for r in _one_policy_routes(lake)[0]}
    return dg.AssetCheckResult(passed=all(h["passed"] for h in health.values()), severity=_severity(health.values()),
                               metadata={"reach_fraction": min(h["reach_fraction"] for h in health.values()),
                                         "per_route": dg.MetadataValue.json(health)})
