"""Where one GAIL rollout segment's time goes at the paper batch (2,500 episodes × 20 steps = 50,000 pairs).

Runs ``sample_segment`` on the toy world of ``bench/gail_throughput.py`` (paper preset, the same short BC fit),
then prints: the median wall and CPU seconds of a segment; the torch operators one environment step and one
policy step run; and the profiler's self CPU time of one segment's operators, grouped into the matrix products,
the policy's tanh (its sigmoid on the CPU: ``pipeline.gail.networks.tanh_``), the weather look-up's gather and interpolation, and the rest. CPU time, not wall time,
because a shared machine's load stretches wall time of every phase alike.

    .venv/bin/python bench/rollout_profile.py [--threads 1] [--segments 10]
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
import torch
from gail_throughput import _ours_setup, world
from torch.profiler import ProfilerActivity, profile

from pipeline.gail.allocator import retain_freed_memory
from pipeline.gail.env import TrajectoryEnv
from pipeline.gail.iteration import sample_segment
from pipeline.gail.weather_torch import TorchWeather

GROUPS = {"matrix products": ("aten::addmm", "aten::mm"), "tanh": ("aten::tanh_", "aten::tanh", "aten::sigmoid_"),
          "look-up gather": ("aten::index_select",), "look-up interpolation": ("aten::lerp",)}


def _top_level(prof) -> list:
    """Operators called from Python (not from inside another operator)."""
    return [e for e in prof.events() if e.name.startswith("aten::")
            and (e.cpu_parent is None or not e.cpu_parent.name.startswith("aten::"))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--segments", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    retain_freed_memory()  # as the trainer does
    cube, expert, route = world(60)
    cfg, pol = _ours_setup(expert, "float32")
    gen = torch.Generator().manual_seed(0)
    env = TrajectoryEnv(expert, TorchWeather(cube), route, cfg.n_envs, cfg.max_points, pol.uses_metar, gen,
                        box=route.bbox.padded(cfg.box_margin_deg))
    n_steps = cfg.steps_per_iteration
    for _ in range(3):
        sample_segment(env, pol, n_steps, gen)
    wall, cpu = [], []
    for _ in range(args.segments):
        t0, c0 = time.perf_counter(), time.process_time()
        sample_segment(env, pol, n_steps, gen)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    print(f"torch threads {torch.get_num_threads()}, {cfg.n_envs} episodes × {n_steps} steps: segment median "
          f"{np.median(wall) * 1e3:.1f} ms wall, {np.median(cpu) * 1e3:.1f} ms CPU ({args.segments} segments)")
    with profile(activities=[ProfilerActivity.CPU]) as p:
        env.step(torch.zeros(cfg.n_envs, 3))
    print(f"operators per environment step: {len(_top_level(p))} (views included)")
    with profile(activities=[ProfilerActivity.CPU]) as p:
        sample_segment(env, pol, n_steps, gen)
    self_us = collections.Counter()
    for e in p.key_averages():
        self_us[e.key] += e.self_cpu_time_total
    total = sum(self_us.values())
    print(f"one segment under the profiler: {total / 1e3:.1f} ms self CPU")
    for group, names in GROUPS.items():
        us = sum(self_us.pop(k, 0) for k in names)
        print(f"  {group:<22} {us / 1e3:8.1f} ms  {100 * us / total:5.1f} %")
    rest = sum(self_us.values())
    print(f"  {'everything else':<22} {rest / 1e3:8.1f} ms  {100 * rest / total:5.1f} %   largest: "
          + ", ".join(f"{k.removeprefix('aten::')} {v / 1e3:.1f}" for k, v in self_us.most_common(6)))


if __name__ == "__main__":
    main()
