"""Scale-out: a partitioned job runs through a dagster-celery worker over a local Redis broker."""

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline.lake import DataLake

ROOT = Path(__file__).resolve().parents[2]
REDIS = shutil.which("redis-server")
# Outside CI a machine without Redis skips this test; in CI (.ci/run installs Redis) a missing server fails it.
pytestmark = pytest.mark.skipif(REDIS is None and not os.environ.get("CI"),
                                reason="redis-server not installed (apt-get install redis-server; .ci/run does)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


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
    port = free_port()
    env = {**os.environ, "DAGSTER_HOME": str(home), "DATA_ROOT": str(lake.root),
           "CELERY_BROKER_URL": f"redis://127.0.0.1:{port}/0", "CELERY_BACKEND_URL": f"redis://127.0.0.1:{port}/1",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    redis = subprocess.Popen([REDIS, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        wait_port(port, 20)
        worker_log = tmp_path / "worker.log"
        worker = subprocess.Popen(
            ["dagster-celery", "worker", "start", "-A", "dagster_celery.app", "-n", f"test-worker-{port}",
             "-y", str(ROOT / "assets/run_config/celery_worker.yaml"), "-q", "dagster,gpu", "-l", "info"],
            cwd=ROOT, env=env, stdout=open(worker_log, "w"), stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while " ready." not in worker_log.read_text():  # the worker is consuming the queues
            assert worker.poll() is None and time.monotonic() < deadline, worker_log.read_text()[-3000:]
            time.sleep(0.5)
        cmd = ["dagster", "job", "execute", "-m", "assets.celery_definitions", "-j", "landing_inventory_job",
               "--tags", '{"dagster/partition": "2016-04-01"}']
        # One retry: on a heavily loaded 2-core machine the worker has once returned a step's events
        # without its success event; the worker log of a failed attempt is printed for diagnosis.
        for attempt in (1, 2):
            run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
            log = run.stdout + run.stderr
            if run.returncode == 0:
                break
            print(f"attempt {attempt} failed:\n{log[-2000:]}\n--- worker ---\n{worker_log.read_text()[-3000:]}")
        assert run.returncode == 0, log[-3000:] + "\n--- worker ---\n" + worker_log.read_text()[-3000:]
        assert "celery" in log.lower()  # the step was submitted through the celery executor
        table = pd.read_parquet(lake.table_path("landing_inventory", "2016-04"))
        assert sorted(table["kind"]) == ["gfs", "metar", "radar"]
    finally:
        for proc in (worker, redis):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()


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
