"""Benchmark: cluster training spread over dagster-celery workers — N one-thread workers against one.

For each worker count, a fresh toy lake (``pipeline.gail.toyworld.write_training_lake``: route LEBL-LEMD,
``--partitions`` clusters dealt round-robin over ``--flights`` expert flights) and a fresh Dagster instance;
a local Redis and the workers start (``assets.celery_local.LocalCelery``: ``-c 1``, OMP_NUM_THREADS=1), and
one ``cluster_training_job`` run per cluster partition is submitted at once through the celery executor
(BC warm start, GAIL and the reach check of the ``--preset``). Timed: from the submissions to the last
run's exit. Baseline in the same process: the single worker. Printed per worker count: the wall time, the
summed step time (the work), the overlap of steps on different workers, the time steps waited in the queue
and the workers' set-up per step; then the training span (first step start to last step end) and the
speed-up wall(1) / wall(N). The ideal is min(N, partitions, free cores); the run processes' own start-up
(Dagster import, one per partition) is in both walls but not in the span.

    .venv/bin/python bench/celery_training.py                       # 4 partitions, ci preset, 1 vs 2 workers
    .venv/bin/python bench/celery_training.py --partitions 2 --workers 2
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from assets.celery_local import LocalCelery, concurrent_pairs, run_partitions_concurrently, step_executions
from pipeline.gail.toyworld import write_training_lake

JOB = "cluster_training_job"


def one_setting(base: Path, n_workers: int, keys: list[str], flights: int, preset: str, redis: str) -> dict:
    import dagster as dg

    root = write_training_lake(base / "lake", flights, keys, np.random.default_rng(3))
    home = base / "home"
    home.mkdir()
    (home / "dagster.yaml").write_text(
        f"telemetry:\n  enabled: false\nconcurrency:\n  pools:\n    default_limit: {n_workers}\n")
    with dg.DagsterInstance.from_config(str(home)) as instance:
        instance.add_dynamic_partitions("clusters", keys)
    env = {**os.environ, "DAGSTER_HOME": str(home), "DATA_ROOT": str(root), "PRESET": preset, "TORCH_DEVICE": "cpu",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    with LocalCelery(redis, n_workers, env, base / "workers") as cluster:
        runs = run_partitions_concurrently(JOB, keys, cluster.env, timeout_s=3600)
        if not runs.ok:
            raise SystemExit("\n".join(log[-2000:] for log in runs.logs) + cluster.worker_log_text())
    with dg.DagsterInstance.from_config(str(home)) as instance:
        steps = step_executions(instance, JOB)
    return {"wall_s": runs.wall_s, "step_s": sum(s.end_s - s.start_s for s in steps),
            "span_s": max(s.end_s for s in steps) - min(s.start_s for s in steps),
            "queued_s": sum(s.picked_s - s.submitted_s for s in steps),
            "setup_s": sum(s.start_s - s.picked_s for s in steps),
            "first_submit_s": min(s.submitted_s for s in steps) - runs.started_epoch_s,
            "per_worker": Counter(s.worker.split("@")[0] for s in steps),
            "overlap_s": sum(o for _, _, o in concurrent_pairs(steps))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--partitions", type=int, default=4, help="cluster partitions trained (default 4)")
    ap.add_argument("--workers", type=int, default=2, help="worker count compared with one worker (default 2)")
    ap.add_argument("--flights", type=int, default=40, help="toy expert flights over all partitions (default 40)")
    ap.add_argument("--preset", default="ci", help="training preset (default ci: seconds per step)")
    a = ap.parse_args()
    redis = shutil.which("redis-server")
    if redis is None:
        raise SystemExit("redis-server not found on PATH (apt-get install redis-server)")
    keys = [f"LEBL-LEMD-c{k}" for k in range(a.partitions)]
    print(f"{a.partitions} cluster partitions, preset {a.preset}, {a.flights} toy flights, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    results = {}
    for n in (1, a.workers):
        with tempfile.TemporaryDirectory(prefix=f"celery-bench-{n}-") as tmp:
            t0 = time.perf_counter()
            results[n] = r = one_setting(Path(tmp), n, keys, a.flights, a.preset, redis)
            print(f"{n} worker(s): wall {r['wall_s']:6.1f} s (with start-up {time.perf_counter() - t0:5.1f} s), "
                  f"steps {r['step_s']:6.1f} s summed, overlap {r['overlap_s']:5.1f} s, "
                  f"steps per worker {dict(sorted(r['per_worker'].items()))}")
            print(f"             summed over steps: queued {r['queued_s']:6.1f} s, worker set-up (load job, plan) "
                  f"{r['setup_s']:6.1f} s; first step submitted {r['first_submit_s']:5.1f} s after the runs started")
    print(f"training span (first step start to last step end): 1 worker {results[1]['span_s']:.1f} s, "
          f"{a.workers} workers {results[a.workers]['span_s']:.1f} s, ratio "
          f"{results[1]['span_s'] / results[a.workers]['span_s']:.2f}")
    print(f"speed-up wall(1) / wall({a.workers}): {results[1]['wall_s'] / results[a.workers]['wall_s']:.2f} "
          f"(ideal {min(a.workers, a.partitions, os.cpu_count() or 1)}), "
          f"load average now {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
