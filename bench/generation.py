"""Benchmark: synthetic world generation time per month (``pipeline.synth.generate_world``, paper world).

Each setting generates ``--flights`` LEBL→LEMD flights per month (the paper's 528) plus the other traffic,
from January 2016, for each month count in ``--months``, in a fresh child process (so the peak RSS,
``VmHWM``, is its own). Baseline in the same process: the first month count (1 by default); the ratio of
seconds per month against it shows whether the cost grows linearly with the period (1.0) or faster.
Printed per setting: wall time, seconds per month, flights per second (LEBL→LEMD and all), peak memory,
size on disk, and each generator stage's share.

    .venv/bin/python bench/generation.py                   # 1 and 2 months
    .venv/bin/python bench/generation.py --months 1 3      # any month counts
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path

from pipeline.synth import WorldSpec, generate_world


def peak_rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _generate(months: int, flights: int, seed: int, out) -> None:
    with tempfile.TemporaryDirectory(prefix="gen-bench-") as tmp:
        t0 = time.perf_counter()
        summary = generate_world(Path(tmp), WorldSpec(start="2016-01", months=months, flights=flights, seed=seed))
        wall_s = time.perf_counter() - t0
        size_mb = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file()) / 1e6
    out.put({"wall_s": wall_s, "rss_mib": peak_rss_mib(), "size_mb": size_mb, "timings_s": summary["timings_s"],
             "n_route": summary["n_lebl_lemd"], "n_all": summary["n_flights_total"]})


def measure(months: int, flights: int, seed: int) -> dict:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    proc = ctx.Process(target=_generate, args=(months, flights, seed, out))
    proc.start()
    result = out.get()
    proc.join()
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--months", type=int, nargs="+", default=[1, 2], help="month counts (default 1 2)")
    ap.add_argument("--flights", type=int, default=528, help="LEBL→LEMD flights per month (default 528)")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    print(f"paper world from 2016-01, {a.flights} LEBL→LEMD flights per month, seed {a.seed}, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    base = None
    for months in a.months:
        r = measure(months, a.flights, a.seed)
        per_month = r["wall_s"] / months
        base = base or per_month
        stages = ", ".join(f"{k} {v / months:.1f}" for k, v in r["timings_s"].items())
        print(f"{months:2d} month(s): {r['wall_s']:7.1f} s = {per_month:6.1f} s/month "
              f"(ratio to {a.months[0]} month(s): {per_month / base:.2f}); "
              f"{r['n_route'] / r['wall_s']:5.1f} LEBL→LEMD flights/s, {r['n_all'] / r['wall_s']:5.1f} flights/s "
              f"all traffic ({r['n_all']}); peak RSS {r['rss_mib']:,.0f} MiB, {r['size_mb']:,.0f} MB on disk")
        print(f"           s/month by stage: {stages}")


if __name__ == "__main__":
    main()
