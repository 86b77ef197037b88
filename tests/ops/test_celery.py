"""Scale-out: a partitioned job runs through a dagster-celery worker over a local Redis broker."""

import os
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from assets.celery_local import LocalCelery
from pipeline.lake import DataLake

ROOT = Path(__file__).resolve().parents[2]
REDIS = shutil.which("redis-server")
# Outside CI a machine without Redis skips this test; in CI (.ci/run installs Redis) a missing server fails it.
pytestmark = pytest.mark.skipif(REDIS is None and not os.environ.get("CI"),
                                reason="redis-server not installed (apt-get install redis-server; .ci/run does)")


def test_partitioned_job_through_celery_worker(tmp_path):
    lake = DataLake(tmp_path / "lake")
    lake.radar_dir("2016-04").mkdir(parents=True)
    (lake.radar_dir("2016-04") / "states.parquet").write_bytes(b"radar")
    lake.gfs_dir("2016-04").mkdir(parents=True)
    (lake.gfs_dir("2016-04") / "gfs_4_20160401_0000_000.grb2").write_bytes(b"grib")
    lake.metar_dir.mkdir(parents=True)
    (lake.metar_dir / "LEMD.csv").write_text("station,valid,metar\n")
    home = tmp_path / "home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    env = {**os.environ, "DAGSTER_HOME": str(home), "DATA_ROOT": str(lake.root)}
    with LocalCelery(REDIS, 1, env, tmp_path / "workers") as cluster:
        cmd = ["dagster", "job", "execute", "-m", "assets.celery_definitions", "-j", "landing_inventory_job",
               "--tags", '{"dagster/partition": "2016-04-01"}']
        # One retry: on a heavily loaded 2-core machine the worker has once returned a step's events
        # without its success event; the worker log of a failed attempt is printed for diagnosis.
        for attempt in (1, 2):
            run = subprocess.run(cmd, cwd=ROOT, env=cluster.env, capture_output=True, text=True, timeout=240)
            log = run.stdout + run.stderr
            if run.returncode == 0:
                break
            print(f"attempt {attempt} failed:\n{log[-2000:]}\n--- worker ---\n{cluster.worker_log_text()}")
        assert run.returncode == 0, log[-3000:] + "\n--- worker ---\n" + cluster.worker_log_text()
    assert "celery" in log.lower()  # the step was submitted through the celery executor
    table = pd.read_parquet(lake.table_path("landing_inventory", "2016-04"))
    assert sorted(table["kind"]) == ["gfs", "metar", "radar"]


def test_training_steps_are_routed_to_the_gpu_queue():
    from assets.celery_definitions import defs

    graph = defs.get_repository_def().asset_graph
    queues = {k.to_user_string(): graph.get(k).assets_def.op.tags.get("dagster-celery/queue", "dagster")
              for k in graph.get_all_asset_keys()}
    training = {k for k in queues if graph.get(dg_key(k)).group_name == "training"}
    assert training and all(queues[k] == "gpu" for k in training)
    assert all(q == "dagster" for k, q in queues.items() if k not in training)
    import json

    limits = graph.get(dg_key("cluster_policy")).assets_def.op.tags["dagster-k8s/config"]
    limits = json.loads(limits) if isinstance(limits, str) else limits
    assert limits["container_config"]["resources"]["limits"]["nvidia.com/gpu"] == "1"


def dg_key(name: str):
    import dagster as dg

    return dg.AssetKey(name)
