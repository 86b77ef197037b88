"""Assets of the training stage (paper §4.3, §5.1): BC warm starts and GAIL policies.

``bc_cluster_policy`` → ``cluster_policy`` per cluster (dynamic partitions ``clusters``, MultPolicies) and
``bc_one_policy`` → ``one_policy`` per route over all training flights with the METAR inputs (OnePolicy).
Models go to ``warehouse/models/<asset>/<key>/policy.{pt,json}`` (``pipeline.gail.policy_io``); GAIL
checkpoints to ``.../checkpoints`` so a retried or relaunched run resumes. Seeds derive from the key.
"""


import base64

import dagster as dg

from assets.partitions import CLUSTERS
from pipeline.gail.curves import training_curves_png
from pipeline.gail.data import load_training_data, route_of_cluster, seed_of_key
from pipeline.gail.policy_io import load_policy, save_policy
from pipeline.gail.train import policy_health, train_bc_policy, train_gail_policy
from resources.lake import DataLakeResource, SettingsResource, TorchDeviceResource

RETRY = dg.RetryPolicy(max_retries=2, delay=10, backoff=dg.Backoff.EXPONENTIAL)
POOL = "gpu"
GPU_OP_TAGS = {
    # dagster-celery: training steps go to the queue served by GPU workers (assets/celery_definitions.py)
    "dagster-celery/queue": "gpu",
    # dagster-k8s executor: each training step's pod asks for one GPU
    "dagster-k8s/config": {"container_config": {"resources": {"limits": {"nvidia.com/gpu": "1"}}}},
}
"""Concurrency pool of training steps (``dagster instance concurrency set gpu 1``)."""
MONTHLY_DEPS = [dg.AssetDep(k, partition_mapping=dg.AllPartitionMapping())
                for k in ("gfs_fields", "enriched_trajectories")]
CLUSTER_DEPS = ["trajectory_clusters", "train_test_split", *MONTHLY_DEPS]


def _png_md(png: bytes, alt: str) -> dg.MetadataValue:
    return dg.MetadataValue.md(f"![{alt}](data:image/png;base64,{base64.b64encode(png).decode()})")


def _logger(context, every: str):
    def log(row: dict) -> None:
        context.log.info(f"{every}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                  for k, v in row.items() if not k.startswith("time/") or k == "time/samples_per_s"))
    return log


def _bc(context, lake, settings, device, asset: str, key: str, route: str, cluster_key: str | None, metar: bool):
    dl = lake.lake()
    cfg = settings.gail_config()
    data = load_training_data(dl, lake.routes(), route, cluster_key)
    seed = seed_of_key(key, settings.training_seed)
    policy, report = train_bc_policy(data, cfg, metar, seed, device.torch_device(), _logger(context, key))
    path = save_policy(policy, dl.model_dir(asset, key), {"route": route, "key": key, "preset": settings.preset,
                                                          "training_seed": settings.training_seed, "seed": seed,
                                                          "bc": report.to_dict(), "n_flights": data.expert.n_flights})
    return dg.MaterializeResult(metadata={
        "val_mse_normalised": dg.MetadataValue.float(report.val_mse_n),
        "fold_val_mse_normalised": dg.MetadataValue.json(list(report.fold_val_mse_n)),
        "val_rmse_dlon_dlat_dalt": dg.MetadataValue.json(list(report.val_rmse_raw)),
        "n_flights": dg.MetadataValue.int(data.expert.n_flights), "n_pairs": dg.MetadataValue.int(report.n_pairs),
        "path": dg.MetadataValue.path(str(path)),
    })


def _gail(context, lake, settings, device, bc_asset: str, asset: str, key: str, route: str, cluster_key: str | None):
    dl = lake.lake()
    cfg = settings.gail_config()
    data = load_training_data(dl, lake.routes(), route, cluster_key)
    dev = device.torch_device()
    bc = load_policy(dl.model_dir(bc_asset, key), dev)
    seed = seed_of_key(key, settings.training_seed)
    region = data.route.bbox.padded(cfg.box_margin_deg)
    outside = int((~region.contains(data.expert.lon_deg, data.expert.lat_deg)).sum())
    if outside:
        context.log.warning(f"{key}: {outside} of {len(data.expert.lon_deg)} expert points lie outside the training "
                            f"region (route box + {cfg.box_margin_deg}°); episodes started there end at once")
    res = train_gail_policy(data, bc, cfg, seed, dev, checkpoint_dir=dl.model_dir(asset, key) / "checkpoints",
                            on_progress=_logger(context, key))
    last = res.history[-1]
    path = save_policy(res.policy, dl.model_dir(asset, key), {"route": route, "key": key, "preset": settings.preset,
                                                              "training_seed": settings.training_seed, "seed": seed,
                                                              "box_margin_deg": cfg.box_margin_deg,
                                                              "iterations": len(res.history), "final": last})
    return dg.MaterializeResult(metadata={
        "training_curves": _png_md(training_curves_png(res.history, key), f"{asset} {key}"),
        "samples_per_s": dg.MetadataValue.float(float(res.samples_per_s)),
        "iterations": dg.MetadataValue.int(len(res.history)),
        "resumed_from": dg.MetadataValue.int(res.resumed_from or 0),
        "box_margin_deg": dg.MetadataValue.float(float(cfg.box_margin_deg)),
        "expert_points_outside_region": dg.MetadataValue.int(outside),
        "disc_acc_expert": dg.MetadataValue.float(float(last["disc/acc_expert"])),
        "disc_acc_policy": dg.MetadataValue.float(float(last["disc/acc_policy"])),
        "reached_fraction": dg.MetadataValue.float(float(last["episodes/reached_fraction"])),
        "device": dg.MetadataValue.text(str(dev)),
        "path": dg.MetadataValue.path(str(path)),
    })


@dg.asset(group_name="training", code_version="1", partitions_def=CLUSTERS, deps=CLUSTER_DEPS, pool=POOL, op_tags=GPU_OP_TAGS,
          retry_policy=RETRY, description="Behavioural-cloning policy per cluster (paper §4.3: MSE, Adam, 100 epochs, "
          "10-fold CV), the warm start of cluster_policy.")
def bc_cluster_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                      device: TorchDeviceResource) -> dg.MaterializeResult:
    key = context.partition_key
    return _bc(context, lake, settings, device, "bc_cluster_policy", key, route_of_cluster(lake.lake(), key), key, False)


@dg.asset(group_name="training", code_version="3", partitions_def=CLUSTERS, deps=["bc_cluster_policy", *CLUSTER_DEPS],
          pool=POOL, op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="GAIL policy per cluster (paper Algorithm 1, MultPolicies): TRPO "
          "generator, discriminator, GAE critic; resumes from its checkpoint.")
def cluster_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                   device: TorchDeviceResource) -> dg.MaterializeResult:
    key = context.partition_key
    return _gail(context, lake, settings, device, "bc_cluster_policy", "cluster_policy", key,
                 route_of_cluster(lake.lake(), key), key)


@dg.asset(group_name="training", code_version="1", deps=["train_test_split", *MONTHLY_DEPS],
          pool=POOL, op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="Behavioural-cloning OnePolicy per route (all training flights, "
          "five destination METAR features added to the state).")
def bc_one_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
                  device: TorchDeviceResource) -> dg.MaterializeResult:
    results = [_bc(context, lake, settings, device, "bc_one_policy", r.name, r.name, None, True) for r in lake.routes()]
    return results[0] if len(results) == 1 else dg.MaterializeResult(
        metadata={"routes": dg.MetadataValue.json([r.name for r in lake.routes()])})


@dg.asset(group_name="training", code_version="3", deps=["bc_one_policy", "train_test_split", *MONTHLY_DEPS],
          pool=POOL, op_tags=GPU_OP_TAGS, retry_policy=RETRY, description="GAIL OnePolicy per route (paper §5.1 footnote): one policy over "
          "all training flights, with METAR inputs.")
def one_policy(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource,
               device: TorchDeviceResource) -> dg.MaterializeResult:
    results = [_gail(context, lake, settings, device, "bc_one_policy", "one_policy", r.name, r.name, None)
               for r in lake.routes()]
    return results[0] if len(results) == 1 else dg.MaterializeResult(
        metadata={"routes": dg.MetadataValue.json([r.name for r in lake.routes()])})


def _health(lake, settings, device, asset: str, key: str, route: str, cluster_key: str | None) -> dict:
    dl = lake.lake()
    cfg = settings.gail_config()
    data = load_training_data(dl, lake.routes(), route, cluster_key)
    dev = device.torch_device()
    seed = seed_of_key(key, settings.training_seed)
    return policy_health(load_policy(dl.model_dir(asset, key), dev), data, cfg, seed, dev)


@dg.asset_check(asset=cluster_policy, blocking=True, partitions_def=CLUSTERS,
                description="Parameters finite and most deterministic rollouts reach the destination (issue 8, item 3).")
def cluster_policy_reaches_destination(context: dg.AssetCheckExecutionContext, lake: DataLakeResource,
                                       settings: SettingsResource, device: TorchDeviceResource) -> dg.AssetCheckResult:
    key = context.partition_key
    h = _health(lake, settings, device, "cluster_policy", key, route_of_cluster(lake.lake(), key), key)
    return dg.AssetCheckResult(passed=h["passed"], metadata={k: v for k, v in h.items() if k != "passed"})


@dg.asset_check(asset=one_policy, blocking=True,
                description="Parameters finite and most deterministic rollouts reach the destination (issue 8, item 3).")
def one_policy_reaches_destination(lake: DataLakeResource, settings: SettingsResource,
                                   device: TorchDeviceResource) -> dg.AssetCheckResult:
    health = {r.name: _health(lake, settings, device, "one_policy", r.name, r.name, None) for r in lake.routes()}
    return dg.AssetCheckResult(passed=all(h["passed"] for h in health.values()),
                               metadata={"reach_fraction": min(h["reach_fraction"] for h in health.values()),
                                         "per_route": dg.MetadataValue.json(health)})
