"""Train a policy from a data lake on the command line, with a progress bar.

    python -m pipeline.gail --data-root data --cluster LEBL-LEMD-c0 --preset quick
    python -m pipeline.gail --data-root data --one-policy LEBL-LEMD --preset quick

Writes the BC and GAIL policies where the assets would (``warehouse/models/...``).
"""

from __future__ import annotations

import argparse

from pipeline.config import load_routes
from pipeline.gail.config import GailConfig
from pipeline.gail.data import load_training_data, route_of_cluster, seed_of_key
from pipeline.gail.policy_io import save_policy
from pipeline.gail.train import policy_health, train_bc_policy, train_gail_policy
from pipeline.gail.trainer import default_device
from pipeline.lake import DataLake


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", default="data")
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--cluster", help="cluster key (MultPolicies)")
    group.add_argument("--one-policy", metavar="ROUTE", help="route name (OnePolicy, with METAR inputs)")
    ap.add_argument("--preset", default="quick", choices=["paper", "quick", "ci"])
    ap.add_argument("--device", default=None)
    args = ap.parse_args(argv)
    lake = DataLake(args.data_root)
    routes = load_routes(lake.routes_path)
    key = args.cluster or args.one_policy
    route = route_of_cluster(lake, key) if args.cluster else args.one_policy
    data = load_training_data(lake, routes, route, args.cluster)
    cfg = GailConfig.from_preset(args.preset)
    device = args.device or default_device()
    seed = seed_of_key(key)
    uses_metar = args.cluster is None
    names = ("bc_cluster_policy", "cluster_policy") if args.cluster else ("bc_one_policy", "one_policy")
    bc, report = train_bc_policy(data, cfg, uses_metar, seed, device, on_progress=print)
    save_policy(bc, lake.model_dir(names[0], key), {"route": route, "key": key, "bc": report.to_dict()})
    print(f"BC validation MSE (normalised) {report.val_mse_n:.4f}")
    res = train_gail_policy(data, bc, cfg, seed, device, progress_bar=True,
                            checkpoint_dir=lake.model_dir(names[1], key) / "checkpoints")
    save_policy(res.policy, lake.model_dir(names[1], key), {"route": route, "key": key, "preset": args.preset})
    print(f"{res.samples_per_s:.0f} samples/s; health: {policy_health(res.policy, data, cfg, seed, device)}")


if __name__ == "__main__":
    main()
