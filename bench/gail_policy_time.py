"""Wall time of one policy trained end to end at a preset: BC with its k-fold cross-validation, then GAIL for
the preset's iterations (paper: 10 folds × 100 epochs, 1,500 iterations of 50,000 pairs), on the device given.

By default the policy learns the toy world of ``pipeline.gail.toyworld`` (60 expert flights; the paper
preset's batch, networks and episode endings, so the time per iteration is that of a real cluster); with
``--data-root`` and ``--key`` it learns a cluster (MultPolicies) or a route (OnePolicy) of a data lake instead,
as ``python -m pipeline.gail`` does. Prints the device, the seconds of BC and of GAIL, GAIL's samples/s and
the trained policy's health check.

    .venv/bin/python bench/gail_policy_time.py [--preset paper] [--device cuda] [--iterations N]
        [--data-root DATA --key KEY] [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.gail.config import MATMUL_DTYPES, GailConfig  # noqa: E402
from pipeline.gail.data import TrainingData, load_training_data, seed_of_key  # noqa: E402
from pipeline.gail.expert import expert_from_enriched  # noqa: E402
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route  # noqa: E402
from pipeline.gail.train import policy_health, train_bc_policy, train_gail_policy  # noqa: E402
from pipeline.gail.trainer import default_device  # noqa: E402
from pipeline.presets import PRESET_NAMES  # noqa: E402


def toy_training_data(n_flights: int) -> TrainingData:
    cube = toy_cube()
    expert = expert_from_enriched(toy_flights(cube, n_flights, np.random.default_rng(0)))
    return TrainingData(expert, cube, toy_route(), ("toy",))


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"cuda: {torch.cuda.get_device_name(device)}"
    return f"cpu: {torch.get_num_threads()} torch threads"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="paper", choices=PRESET_NAMES)
    ap.add_argument("--device", default=None, help="default: cuda when present, else cpu")
    ap.add_argument("--iterations", type=int, default=None, help="GAIL iterations (default: the preset's)")
    ap.add_argument("--flights", type=int, default=60, help="toy world's expert flights")
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--key", default=None, help="with --data-root: cluster key (MultPolicies) or route (OnePolicy)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--matmul-dtype", default=None, choices=MATMUL_DTYPES,
                    help="GailConfig.matmul_dtype (default: the preset's)")
    a = ap.parse_args(argv)
    if (a.data_root is None) != (a.key is None):
        ap.error("--data-root and --key go together")
    if a.threads:
        torch.set_num_threads(a.threads)
    device = torch.device(a.device) if a.device else default_device()
    overrides = {} if a.iterations is None else {"n_iterations": a.iterations}
    if a.matmul_dtype:
        overrides["matmul_dtype"] = a.matmul_dtype
    cfg = GailConfig.from_preset(a.preset, **overrides)
    if a.data_root is None:
        data, key, uses_metar = toy_training_data(a.flights), "toy", False
    else:
        from pipeline.config import load_routes
        from pipeline.lake import DataLake
        from pipeline.warehouse import Warehouse

        lake = DataLake(a.data_root)
        routes = load_routes(lake.routes_path)
        uses_metar = a.key in {r.name for r in routes}
        route = a.key if uses_metar else Warehouse(lake).route_of_cluster(a.key)
        data, key = load_training_data(lake, routes, route, None if uses_metar else a.key), a.key
    seed = seed_of_key(key)
    print(f"device {device_name(device)}; preset {a.preset}: {cfg.bc_folds} BC folds × {cfg.bc_epochs} epochs, "
          f"{cfg.n_iterations} GAIL iterations of {cfg.steps_per_iteration * cfg.n_envs:,} pairs; "
          f"{data.expert.n_flights} expert flights ({key})", flush=True)
    t0 = time.perf_counter()
    bc, report = train_bc_policy(data, cfg, uses_metar, seed, device)
    t_bc = time.perf_counter() - t0
    print(f"BC: {t_bc:.1f} s (validation MSE {report.val_mse_n:.4f})", flush=True)
    t1 = time.perf_counter()
    res = train_gail_policy(data, bc, cfg, seed, device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t_gail = time.perf_counter() - t1
    print(f"GAIL: {t_gail:.1f} s, {res.samples_per_s:,.0f} samples/s")
    print(f"policy end to end: {t_bc + t_gail:.1f} s = {(t_bc + t_gail) / 60:.2f} min")
    print(f"health: {policy_health(res.policy, data, cfg, seed, device)}")


if __name__ == "__main__":
    main()
