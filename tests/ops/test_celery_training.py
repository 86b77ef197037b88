"""Training spread over the engine: two cluster partitions train at the same time on two one-thread
dagster-celery workers over a local Redis broker."""

import os
import shutil
import sys
from pathlib import Path

import dagster as dg
import numpy as np
import pytest
import yaml

from assets.celery_local import LocalCelery, concurrent_pairs, run_partitions_concurrently, step_executions
from pipeline.gail.policy_io import load_policy
from pipeline.gail.toyworld import write_training_lake
from pipeline.lake import DataLake

REDIS = shutil.which("redis-server")
# Outside CI a machine without Redis skips this test; in CI (.ci/run installs Redis) a missing server fails it.
needs_redis = pytest.mark.skipif(REDIS is None and not os.environ.get("CI"),
                                 reason="redis-server not installed (apt-get install redis-server; .ci/run does)")
KEYS = ["LEBL-LEMD-c0", "LEBL-LEMD-c1"]


def training_env(tmp_path: Path) -> dict:
    root = write_training_lake(tmp_path / "lake", 24, KEYS, np.random.default_rng(3))
    home = tmp_path / "home"
    home.mkdir()
    # training steps share the "gpu" pool; two workers may hold two slots
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\nconcurrency:\n  pools:\n    default_limit: 2\n")
    with dg.DagsterInstance.from_config(str(home)) as instance:
        instance.add_dynamic_partitions("clusters", KEYS)
    env = {**os.environ, "DAGSTER_HOME": str(home), "DATA_ROOT": str(root), "PRESET": "ci", "TORCH_DEVICE": "cpu",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    return env


@needs_redis
def test_two_cluster_partitions_train_at_once_on_two_workers(tmp_path):
    env = training_env(tmp_path)
    with LocalCelery(REDIS, 2, env, tmp_path / "workers") as cluster:
        runs = run_partitions_concurrently("cluster_training_job", KEYS, cluster.env, timeout_s=400)
        assert runs.ok, "\n".join(log[-2500:] for log in runs.logs) + "\n" + cluster.worker_log_text()
        with dg.DagsterInstance.from_config(env["DAGSTER_HOME"]) as instance:
            steps = step_executions(instance, "cluster_training_job")
            trained = instance.get_materialized_partitions(dg.AssetKey("cluster_policy"))
        worker_logs = cluster.worker_log_text()
        assert len(cluster.worker_groups_alive()) == 2
    assert cluster.worker_groups_alive() == []  # no worker outlives the cluster
    assert set(trained) == set(KEYS)
    lake = DataLake(Path(env["DATA_ROOT"]))
    for key in KEYS:  # both partitions' policies were written, each under its own key
        for asset in ("bc_cluster_policy", "cluster_policy"):
            assert load_policy(lake.model_dir(asset, key)).meta["key"] == key
    # every step of both runs went through a celery worker, and both workers took part
    assert {(s.partition, s.step_key) for s in steps} == {
        (k, a) for k in KEYS for a in ("bc_cluster_policy", "cluster_policy",
                                       "cluster_policy_cluster_policy_reaches_destination")}
    workers = {s.worker for s in steps}
    assert all(steps) and "" not in workers
    assert {w.split("@")[0] for w in workers} == {n for n in cluster.names}
    for name in cluster.names:
        assert f"{name}@" in worker_logs and "execute_plan" in worker_logs
    # the two partitions trained at the same time: steps of different runs overlapped on different workers
    pairs = concurrent_pairs(steps)
    for s in steps:
        print(f"{s.partition} {s.step_key:52s} {s.worker:28s} {s.start_s - steps[0].start_s:6.1f} … "
              f"{s.end_s - steps[0].start_s:6.1f} s")
    assert pairs, [(s.partition, s.step_key, s.worker, round(s.start_s, 1), round(s.end_s, 1)) for s in steps]
    assert {a.partition for a, b, _ in pairs} | {b.partition for a, b, _ in pairs} == set(KEYS)


def test_workers_and_runs_share_one_celery_config():
    from assets.celery_definitions import CONFIG_SOURCE
    from assets.celery_local import WORKER_CONFIG

    worker = yaml.safe_load(WORKER_CONFIG.read_text())["execution"]["config"]
    assert worker["config_source"] == CONFIG_SOURCE
    assert CONFIG_SOURCE["task_acks_late"] and CONFIG_SOURCE["worker_prefetch_multiplier"] == 1
