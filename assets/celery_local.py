"""A Celery cluster on one machine: a local Redis broker, N dagster-celery workers, and partition runs
submitted side by side — how several cluster partitions train at the same time (scale-out test and
``bench/celery_training.py``).

A partitioned asset job materialises one partition per run, so concurrency across cluster partitions comes
from several runs in flight at once (what the daemon does for a backfill or for automation conditions that
request every cluster partition); each run's celery executor sends its training steps to the ``gpu`` queue,
and whichever worker is free takes the next step. Each worker here runs one step at a time (``-c 1``) with
one torch/BLAS thread, so N workers use N cores and the speed-up is measurable.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKER_CONFIG = ROOT / "assets" / "run_config" / "celery_worker.yaml"
CELERY_MODULE = "assets.celery_definitions"
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
"""Torch takes its intra-op thread count from OMP_NUM_THREADS when it starts, and training does not set it."""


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


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM to the worker's process group: ``dagster-celery worker start`` runs ``celery`` as its child,
    which would outlive a signal sent to the wrapper alone; celery's warm shutdown then stops its pool."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        proc.poll()  # reap the wrapper so a zombie does not keep the group alive
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _stop(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class LocalCelery:
    """Redis on a free port of 127.0.0.1 and ``n_workers`` one-thread dagster-celery workers (a context manager).

    ``env`` (the caller's environment, PATH included) must carry DAGSTER_HOME and DATA_ROOT (shared by the workers
    and the runs); logs go to ``log_dir``.
    """

    def __init__(self, redis_server: str, n_workers: int, env: Mapping[str, str], log_dir: Path,
                 queues: str = "dagster,gpu", ready_timeout_s: float = 180.0):
        if n_workers < 1:
            raise ValueError(f"n_workers must be ≥ 1, got {n_workers}")
        self.port = free_port()
        self.env = {**env, **ONE_THREAD,
                    "CELERY_BROKER_URL": f"redis://127.0.0.1:{self.port}/0",
                    "CELERY_BACKEND_URL": f"redis://127.0.0.1:{self.port}/1",
                    "PATH": f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"}
        self.redis_server, self.n_workers, self.queues = redis_server, n_workers, queues
        self.log_dir, self.ready_timeout_s = Path(log_dir), ready_timeout_s
        self.names = [f"worker{i + 1}-{self.port}" for i in range(n_workers)]
        self.worker_logs = [self.log_dir / f"{n}.log" for n in self.names]
        self._redis: subprocess.Popen | None = None
        self._workers: list[subprocess.Popen] = []

    # ``-i CELERY_MODULE``: the worker imports the definitions (torch, the assets) once at start-up, before its
    # pool process forks, instead of in the first step it is given; that step would otherwise start late.
    def __enter__(self) -> LocalCelery:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            self._redis = subprocess.Popen(
                [self.redis_server, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            wait_port(self.port, 20)
            for name, log in zip(self.names, self.worker_logs, strict=True):
                self._workers.append(subprocess.Popen(
                    ["dagster-celery", "worker", "start", "-A", "dagster_celery.app", "-n", name, "-y",
                     str(WORKER_CONFIG), "-q", self.queues, "-i", CELERY_MODULE, "-l", "info", "--", "-c", "1"],
                    cwd=ROOT, env=self.env, stdout=open(log, "w"), stderr=subprocess.STDOUT, start_new_session=True))
            self._wait_ready()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        for proc, log in zip(self._workers, self.worker_logs, strict=True):
            while " ready." not in log.read_text():  # the worker consumes its queues
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"celery worker did not start ({log}):\n{log.read_text()[-3000:]}")
                time.sleep(0.5)

    def __exit__(self, *exc) -> None:
        for proc in self._workers:
            _stop_group(proc)
        _stop(self._redis)

    def worker_groups_alive(self) -> list[int]:
        """Process groups of the workers that still have a live process (empty once the cluster stopped)."""
        alive = []
        for proc in self._workers:
            try:
                os.killpg(proc.pid, 0)
                alive.append(proc.pid)
            except ProcessLookupError:
                pass
        return alive

    def worker_log_text(self) -> str:
        return "\n".join(f"--- {log.name} ---\n{log.read_text()[-3000:]}" for log in self.worker_logs if log.exists())


@dataclass(frozen=True)
class PartitionRuns:
    """Runs of one job, one per partition key, started together; ``wall_s`` from the first start to the last exit."""

    keys: tuple[str, ...]
    returncodes: tuple[int, ...]
    logs: tuple[str, ...]
    wall_s: float
    started_epoch_s: float

    @property
    def ok(self) -> bool:
        return all(rc == 0 for rc in self.returncodes)


def run_partitions_concurrently(job: str, keys: Sequence[str], env: Mapping[str, str],
                                timeout_s: float = 600.0) -> PartitionRuns:
    """``dagster job execute`` of ``job`` once per partition key, all in flight at once, via the celery executor."""
    t0, started = time.monotonic(), time.time()
    procs = [subprocess.Popen(
        ["dagster", "job", "execute", "-m", CELERY_MODULE, "-j", job, "--tags", json.dumps({"dagster/partition": k})],
        cwd=ROOT, env=dict(env), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for k in keys]
    logs, codes = [], []
    for proc in procs:
        try:
            out, _ = proc.communicate(timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        logs.append(out)
        codes.append(proc.returncode)
    return PartitionRuns(tuple(keys), tuple(codes), tuple(logs), time.monotonic() - t0, started)


@dataclass(frozen=True)
class StepExecution:
    """One step of one run as the event log recorded it: the worker that ran it and when."""

    run_id: str
    partition: str
    step_key: str
    worker: str
    start_s: float
    end_s: float
    submitted_s: float
    """When the run's executor put the step on its queue."""
    picked_s: float
    """When a worker began the task (before it loads the job and builds the plan: ``start_s`` minus this is
    the worker's set-up per step)."""


def step_executions(instance, job: str) -> list[StepExecution]:
    """Every finished step of ``job``'s runs: the celery worker (from the executor's engine event) and the
    STEP_START … STEP_SUCCESS/FAILURE interval (epoch seconds)."""
    import dagster as dg

    out = []
    for run in instance.get_runs(filters=dg.RunsFilter(job_name=job)):
        worker, start, end, submitted, picked = {}, {}, {}, {}, {}
        for entry in instance.all_logs(run.run_id):
            ev, step = entry.dagster_event, entry.step_key
            if ev is None or step is None:
                continue
            kind = ev.event_type_value
            if kind == "ENGINE_EVENT":
                md = ev.engine_event_data.metadata or {}
                if "Celery worker" in md:
                    worker[step] = str(getattr(md["Celery worker"], "value", md["Celery worker"]))
                    picked[step] = entry.timestamp
                elif entry.user_message.startswith("Submitting celery task"):
                    submitted[step] = entry.timestamp
            elif kind == "STEP_START":
                start[step] = entry.timestamp
            elif kind in ("STEP_SUCCESS", "STEP_FAILURE"):
                end[step] = entry.timestamp
        for step in start.keys() & end.keys():
            out.append(StepExecution(run.run_id, run.tags.get("dagster/partition", ""), step,
                                     worker.get(step, ""), start[step], end[step],
                                     submitted.get(step, float("nan")), picked.get(step, float("nan"))))
    return sorted(out, key=lambda s: s.start_s)


def concurrent_pairs(steps: Sequence[StepExecution]) -> list[tuple[StepExecution, StepExecution, float]]:
    """Pairs of steps of different runs that ran on different workers with overlapping intervals (overlap in s)."""
    pairs = []
    for i, a in enumerate(steps):
        for b in steps[i + 1:]:
            overlap = min(a.end_s, b.end_s) - max(a.start_s, b.start_s)
            if a.run_id != b.run_id and a.worker and b.worker and a.worker != b.worker and overlap > 0:
                pairs.append((a, b, overlap))
    return pairs
