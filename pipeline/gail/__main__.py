"""Train a policy from a data lake on the command line, with a progress bar.

    python -m pipeline.gail --data-root data --cluster LEBL-LEMD-c0 --preset quick
    python -m pipeline.gail --data-root data --one-policy LEBL-LEMD --preset quick

Writes the BC and GAIL policies where the assets would (``warehouse/models/...``).
"""

from __future__ import annotations

import argparse

from pipeline.config import load_routes
from pipeline.gail.config import GailConfig
from pipeline.gail.data import load_training_data, seed_of_key
from pipeline.gail.train import policy_health, policy_metadata, train_bc_policy, train_gail_policy
from pipeline.gail.trainer import default_device
from pipeline.lake import DataLake
from pipeline.presets import PRESET_NAMES
from pipeline.warehouse import BC_CLUSTER_POLICY, BC_ONE_POLICY, CLUSTER_POLICY, ONE_POLICY, Warehouse


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", default="data")
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--cluster", help="cluster key (MultPolicies)")
    group.add_argument("--one-policy", metavar="ROUTE", help="route name (OnePolicy, with METAR inputs)")
    ap.add_argument("--preset", default="quick", choices=PRESET_NAMES)
    ap.add_argument("--device", default=None)
    args = ap.parse_args(argv)
    lake = DataLake(args.data_root)
    wh = Warehouse(lake)
    routes = load_routes(lake.routes_path)
    key = args.cluster or args.one_policy
    route = wh.route_of_cluster(key) if args.cluster else args.one_policy
    data = load_training_data(lake, routes, route, args.cluster)
    cfg = GailConfig.from_preset(args.preset)
    device = args.device or default_device()
    seed = seed_of_key(key)
    uses_metar = args.cluster is None
    names = (BC_CLUSTER_POLICY, CLUSTER_POLICY) if args.cluster else (BC_ONE_POLICY, ONE_POLICY)
    bc, report = train_bc_policy(data, cfg, uses_metar, seed, device, on_progress=print)
    wh.save_policy(names[0], key, bc, policy_metadata(data, cfg, key=key, seed=seed, preset=args.preset,
                                                      bc=report.to_dict()))
    print(f"BC validation MSE (normalised) {report.val_mse_n:.4f}")
    res = train_gail_policy(data, bc, cfg, seed, device, progress_bar=True,
                            checkpoint_dir=wh.checkpoint_dir(names[1], key))
    stop = res.stopping
    if stop.get("rule") == "held_out":
        print(f"held-out rule: ran {len(res.history)} iterations, kept iteration {stop['best_step']} "
              f"(DTW path mean {stop['best_score_m']:.0f} m on the calibration flights)")
    wh.save_policy(names[1], key, res.policy, policy_metadata(data, cfg, key=key, seed=seed, preset=args.preset,
                                                              iterations=len(res.history), stopping={
                                                                  k: v for k, v in stop.items() if k != "curve"},
                                                              held_out_curve=stop.get("curve", [])),
                   learners=(res.discriminator, res.critic))
    print(f"{res.samples_per_s:.0f} samples/s; health: {policy_health(res.policy, data, cfg, seed, device)}")


if __name__ == "__main__":
    main()
