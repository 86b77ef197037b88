"""Benchmark: generating the synthetic world (paper-scale month and the tiny test world).

Baselines in the same process: (1) the tiny world, (2) a plain numpy pass that evaluates a comparable
analytic expression (a few exp/sin per point) over as many points as the month's truth has, so the ratio
shows what the generator costs beyond raw arithmetic. Target: the paper month ≤ 2 min on the 2-core box.

    .venv/bin/python bench/synth_generation.py             # paper month (April 2016, 528 flights, seed 7)
    .venv/bin/python bench/synth_generation.py --days 7    # quicker look
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.synth import WorldSpec, generate_world


def numpy_baseline(n_points: int, rng: np.random.Generator) -> float:
    t0 = time.perf_counter()
    x, y, t = rng.random(n_points), rng.random(n_points), rng.random(n_points)
    acc = np.zeros(n_points)
    for k in range(14):  # like the 14 moving pressure systems, twice (two time iterations)
        acc += np.exp(-((x - 0.1 * k) ** 2 + (y - t) ** 2)) + np.sin(x * k + t)
        acc += np.exp(-((x - 0.1 * k) ** 2 + (y - t) ** 2)) + np.sin(x * k + t)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=None, help="only the first N days (default: the whole month)")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="synth-bench-") as tmp:
        t0 = time.perf_counter()
        tiny = generate_world(Path(tmp) / "tiny", WorldSpec.tiny(seed=a.seed))
        t_tiny = time.perf_counter() - t0
        spec = WorldSpec(seed=a.seed, days=a.days, flights=528 if a.days is None else max(1, round(17.6 * a.days)))
        t0 = time.perf_counter()
        month = generate_world(Path(tmp) / "month", spec)
        t_month = time.perf_counter() - t0
        size_mb = sum(p.stat().st_size for p in (Path(tmp) / "month").rglob("*") if p.is_file()) / 1e6
    n_truth_points = int(month["radar_rows"])
    t_np = numpy_baseline(n_truth_points, np.random.default_rng(0))
    print(f"tiny world   : {t_tiny:7.2f} s  ({tiny['n_flights_total']} flights, {tiny['radar_rows']} radar rows)")
    print(f"paper month  : {t_month:7.2f} s  ({month['n_flights_total']} flights, {month['n_lebl_lemd']} LEBL→LEMD, "
          f"{month['radar_rows']} radar rows, {month['gfs_files']} GRIB files, {size_mb:.0f} MB)")
    print("  stages     : " + ", ".join(f"{k} {v:.1f} s" for k, v in month["timings_s"].items()))
    print(f"numpy pass   : {t_np:7.2f} s  over {n_truth_points} points")
    print(f"ratio month / tiny       : {t_month / t_tiny:6.1f}")
    print(f"ratio month / numpy pass : {t_month / t_np:6.1f}")
    print(f"North share {month['north_share']:.3f}, median airborne {month['airborne_min_median']:.1f} min, "
          f"target ≤ 120 s: {'met' if t_month <= 120 else 'NOT met'}")


if __name__ == "__main__":
    main()
