"""Forecast service: latency and throughput of POST /forecast against loading the models on every call.

Starts the service (uvicorn in a thread, a free 127.0.0.1 port) on a copy of ``--data-root`` (default: a ``ci``
lake built in a temporary folder), then measures, in this process:

* baseline: ``predict_flight`` called directly, which reads every model from the warehouse on each call;
* ``forecast_flight`` on models loaded once (no HTTP);
* the service: p50/p99 latency of one forecast (``--runs``, default 40), and throughput with 1, 4 and 16
  concurrent clients;
* the same throughput while a writer replaces the cluster policies over and over (``Warehouse.save_policy``):
  failed requests (must be 0) and reloads seen;
* the throughput of ``python -m pipeline.serve --workers N`` (``--workers``, default 2) at the same client
  counts.

Ratios are printed against the baseline of this run. Usage::

    python bench/serve.py [--data-root DATA] [--runs 40] [--latency-requests 6] [--clients 1,4,16] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def build_ci_lake(base: Path) -> Path:
    root = base / "lake"
    subprocess.run([sys.executable, "-m", "assets.run_pipeline", "--preset", "ci", "--data-root", str(root),
                    "--dagster-home", str(base / "home")], cwd=ROOT, check=True)
    return root


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(app):
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.02)
    return server, thread, f"http://127.0.0.1:{port}"


def pct(xs, q) -> float:
    return float(np.percentile(np.asarray(xs, dtype=float), q))


def start_of(body: dict):
    from pipeline.predict.api import StartState
    from pipeline.serve.schema import time_s

    return StartState(time_s(body["time"]), body.get("lon_deg"), body.get("lat_deg"), body.get("alt_m"),
                      body.get("elapsed_s"))


def throughput(url: str, body: dict, clients: int, per_client: int) -> tuple[float, int, int, list[float]]:
    """(forecasts per second, failed, total, latencies) with ``clients`` threads each sending ``per_client``."""
    import httpx

    def one_client(i: int):
        out = []
        with httpx.Client(timeout=600) as c:
            for k in range(per_client):
                t = time.perf_counter()
                r = c.post(f"{url}/forecast", json={**body, "seed": 1000 * i + k})
                out.append((r.status_code, time.perf_counter() - t))
        return out

    t0 = time.perf_counter()
    with ThreadPoolExecutor(clients) as ex:
        results = [x for xs in ex.map(one_client, range(clients)) for x in xs]
    wall = time.perf_counter() - t0
    failed = sum(1 for s, _ in results if s != 200)
    return len(results) / wall, failed, len(results), [t for _, t in results]


def replace_policies(root: Path, stop: threading.Event, saves: list[int]) -> None:
    import torch

    from pipeline.lake import DataLake
    from pipeline.warehouse import CLUSTER_POLICY, Warehouse

    wh = Warehouse(DataLake(root))
    route = next(iter(p.name for p in (root / "warehouse" / "models" / "cluster_classifier").iterdir()))
    keys = wh.classifier(route).cluster_keys
    policies = {k: wh.policy(CLUSTER_POLICY, k) for k in keys}
    i = 0
    while not stop.is_set():
        k = keys[i % len(keys)]
        p = policies[k]
        with torch.no_grad():
            for name, param in p.named_parameters():
                if "log_std" not in name:
                    param.add_(1e-3 * (-1) ** i)
        wh.save_policy(CLUSTER_POLICY, k, p, dict(p.meta, seed=int(p.meta.get("seed", 0)) + 1))
        saves.append(i)
        i += 1
        time.sleep(0.05)


def workers_throughput(root: Path, body: dict, args) -> int:
    """Throughput of ``python -m pipeline.serve --workers N`` (N processes on one socket) at each client count;
    returns the failed requests."""
    import httpx

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.serve", "--data-root", str(root), "--port", str(port),
                             "--workers", str(args.workers), "--log-level", "warning"], cwd=ROOT)
    failed = 0
    try:
        deadline = time.time() + 300
        while True:
            try:
                if httpx.get(f"{url}/health", timeout=5).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.time() > deadline or proc.poll() is not None:
                raise RuntimeError("the multi-worker service did not start")
            time.sleep(0.5)
        throughput(url, body, args.workers, 1)  # every worker loads its torch kernels once
        for n in (int(x) for x in args.clients.split(",")):
            rate, bad, total, ts = throughput(url, body, n, args.per_client)
            failed += bad
            print(f"--workers {args.workers}, {n:>2} clients: {rate:.3f} forecasts/s ({total} requests, {bad} failed, "
                  f"p50 {pct(ts, 50):.2f} s p99 {pct(ts, 99):.2f} s)")
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    return failed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", type=Path, default=None)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--latency-requests", type=int, default=6)
    ap.add_argument("--baseline-calls", type=int, default=3)
    ap.add_argument("--clients", default="1,4,16")
    ap.add_argument("--per-client", type=int, default=1, help="requests each client sends")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--workers", type=int, default=2,
                    help="also measure python -m pipeline.serve --workers N (1: skip)")
    args = ap.parse_args(argv)

    import httpx
    import torch

    from pipeline.predict.api import forecast_flight, load_route_models, predict_flight
    from pipeline.serve.app import create_app

    tmp = Path(tempfile.mkdtemp(prefix="bench-serve-"))
    try:
        source = args.data_root if args.data_root is not None else build_ci_lake(tmp / "built")
        root = tmp / "lake"  # the writer phase replaces policies: never in the caller's lake
        shutil.copytree(source, root, ignore=shutil.ignore_patterns("landing", "truth", "reports"))
        print(f"lake {source} (copied to {root}); torch threads {torch.get_num_threads()}, "
              f"cpus {os.cpu_count()}, device {args.device}")

        t = time.perf_counter()
        app = create_app(root, device=args.device, poll_s=0.2)
        print(f"service start (models loaded once): {time.perf_counter() - t:.2f} s")
        server, thread, url = start_server(app)
        try:
            catalog = httpx.get(f"{url}/routes", timeout=60).json()
            body = {**catalog[0]["example"], "runs": args.runs}
            weather = body.get("features") or body.get("metar")
            start = start_of(body)
            print(f"request: {body}")

            base = []
            for i in range(args.baseline_calls):
                t = time.perf_counter()
                predict_flight(root, body["route"], start, weather, n_runs=args.runs, seed=i, device=args.device)
                base.append(time.perf_counter() - t)
            b50 = statistics.median(base)
            loads = []
            for _ in range(args.baseline_calls):
                t = time.perf_counter()
                load_route_models(root, body["route"], args.device)
                loads.append(time.perf_counter() - t)
            models = app.state.store.current().models[body["route"]]
            # the in-process call and the HTTP request of the same forecast alternate, so that the machine's
            # drift over the run falls on both alike
            direct, lat = [], []
            with httpx.Client(timeout=600) as c:
                for i in range(args.latency_requests):
                    t = time.perf_counter()
                    forecast_flight(models, start, weather, n_runs=args.runs, seed=i,
                                    **({"setting": body["setting"]} if "setting" in body else {}))
                    direct.append(time.perf_counter() - t)
                    t = time.perf_counter()
                    r = c.post(f"{url}/forecast", json={**body, "seed": i})
                    lat.append(time.perf_counter() - t)
                    assert r.status_code == 200, r.text
            d50 = statistics.median(direct)
            s50, s99 = pct(lat, 50), pct(lat, 99)
            print(f"baseline predict_flight (loads every call): p50 {b50:.2f} s over {len(base)}, of which "
                  f"load_route_models p50 {statistics.median(loads):.2f} s")
            print(f"forecast_flight on loaded models:          p50 {d50:.2f} s  ratio {b50 / d50:.2f}x faster")
            print(f"service POST /forecast runs={args.runs}:       p50 {s50:.2f} s  p99 {s99:.2f} s "
                  f"(n={len(lat)})  ratio {b50 / s50:.2f}x faster than baseline, HTTP+JSON overhead "
                  f"{statistics.median(b - a for a, b in zip(direct, lat, strict=True)):+.2f} s (median of pairs)")

            base_rate = 1.0 / b50
            for n in (int(x) for x in args.clients.split(",")):
                rate, failed, total, ts = throughput(url, body, n, args.per_client)
                print(f"throughput {n:>2} clients: {rate:.3f} forecasts/s ({total} requests, {failed} failed, "
                      f"p50 {pct(ts, 50):.2f} s p99 {pct(ts, 99):.2f} s)  ratio {rate / base_rate:.2f}x baseline")

            g0 = httpx.get(f"{url}/health").json()["generation"]
            stop, saves = threading.Event(), []
            writer = threading.Thread(target=replace_policies, args=(root, stop, saves))
            writer.start()
            try:
                n = 4
                rate, failed, total, ts = throughput(url, body, n, max(args.per_client, 2))
            finally:
                stop.set()
                writer.join()
            deadline = time.time() + 60  # the last saves settle, then load: wait for that reload
            h = httpx.get(f"{url}/health").json()
            while h["generation"] == g0 and time.time() < deadline:
                time.sleep(0.5)
                h = httpx.get(f"{url}/health").json()
            print(f"with a writer replacing policies: {rate:.3f} forecasts/s, {n} clients, {total} requests, "
                  f"{failed} failed; {len(saves)} policy saves, {h['generation'] - g0} reloads, "
                  f"{app.state.store.discarded} loads discarded (a file changed while read), "
                  f"reload_error {h['reload_error']}")
            if args.workers > 1:
                failed += workers_throughput(root, body, args)
            return 1 if failed else 0
        finally:
            server.should_exit = True
            thread.join(timeout=30)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
