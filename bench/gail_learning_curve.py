"""GAIL learning curve on a data lake: held-out 3-D RMSE (DTW-matched, paper §5.1) of the policy every K
iterations, against its BC warm start, for one cluster policy (MultPolicies, scored on the test flights of
that true cluster) or OnePolicy (all test flights of the route).

    .venv/bin/python bench/gail_learning_curve.py --data-root /tmp/paperlake --preset quick \
        --key <cluster_key | route name> --iterations 300 --every 25 [--runs 5] [--M 0 0.5] [cfg overrides]

Training resumes from its own checkpoint between evaluation points, so the curve is that of one
uninterrupted run (``train_gail`` resumes exactly). Prints one line per evaluation point.
"""

from __future__ import annotations

import argparse
import ast
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_routes  # noqa: E402
from pipeline.evaluate.config import MULT_POLICIES_TRUE_CLUSTER, ONE_POLICY, EvaluationConfig  # noqa: E402
from pipeline.evaluate.inputs import load_test_sets  # noqa: E402
from pipeline.evaluate.runs import PolicyBank, RouteTestSet, build_starts, run_setting  # noqa: E402
from pipeline.gail.bc import behaviour_clone  # noqa: E402
from pipeline.gail.config import GailConfig  # noqa: E402
from pipeline.gail.data import load_training_data, seed_of_key  # noqa: E402
from pipeline.gail.trainer import train_gail  # noqa: E402
from pipeline.gail.weather_torch import TorchWeather  # noqa: E402
from pipeline.lake import DataLake  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--key", required=True, help="cluster key (MultPolicies) or route name (OnePolicy)")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--M", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--max-test-flights", type=int, default=40)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("set", nargs="*", help="GailConfig overrides name=value")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    overrides = {k: ast.literal_eval(v) for k, v in (s.split("=", 1) for s in a.set)}
    cfg = GailConfig.from_preset(a.preset, **overrides)
    lake = DataLake(a.data_root)
    routes = load_routes(Path(a.data_root) / "routes.yaml")
    inputs = load_test_sets(lake, routes, None)
    route_names = {r.name for r in routes}
    one = a.key in route_names
    route = a.key if one else str(inputs.clusters.loc[inputs.clusters["cluster_key"] == a.key, "route"].iloc[0])
    test = next(t for t in inputs.tests if t.route.name == route)
    flights = test.flights if one else test.flights[test.flights["true_cluster"] == a.key]
    flights = flights.sort_values("flight_id").head(a.max_test_flights)
    test = RouteTestSet(test.route, test.trajectories[test.trajectories["flight_id"].isin(flights["flight_id"])], flights)
    starts = build_starts(test, a.M)
    data = load_training_data(lake, routes, route, None if one else a.key)
    weather = TorchWeather(data.cube)
    ecfg = EvaluationConfig(n_runs=a.runs, start_fractions=tuple(a.M), max_steps=cfg.max_points - 1, torch_threads=None)
    setting = ONE_POLICY if one else MULT_POLICIES_TRUE_CLUSTER

    def score(policy) -> dict:
        bank = PolicyBank(one={route: policy}) if one else PolicyBank(cluster={a.key: policy})
        m = run_setting(setting, test, starts, bank, weather, ecfg).metrics
        out = {f"rmse3d_M{mm:g}": float(m.loc[np.isclose(m["M"], mm), "rmse_3d_m"].mean()) for mm in a.M}
        out["rmse3d"] = float(m["rmse_3d_m"].mean())
        out["reached"] = float(m["reached"].mean())
        return out

    seed = seed_of_key(a.key) if a.seed is None else a.seed
    t0 = time.perf_counter()
    bc, rep = behaviour_clone(data.expert, cfg, one, seed)
    print(f"# key={a.key} flights train={data.expert.n_flights} test={len(flights)} BC val_mse_n={rep.val_mse_n:.4f} "
          f"({time.perf_counter() - t0:.0f}s) cfg overrides={overrides}", flush=True)
    base = score(bc)
    print("it=0 (BC) " + " ".join(f"{k}={v:.0f}" if k.startswith("rmse") else f"{k}={v:.2f}"
                                    for k, v in base.items()), flush=True)
    total = cfg.n_iterations if a.iterations is None else a.iterations
    with tempfile.TemporaryDirectory() as ck:
        for stop in range(a.every, total + 1, a.every):
            t1 = time.perf_counter()
            res = train_gail(data.expert, weather, data.route, bc, cfg, seed, checkpoint_dir=ck, n_iterations=stop)
            h = res.history[-a.every:]
            s = score(res.policy)
            mean = lambda k, h=h: float(np.nanmean([r[k] for r in h]))  # noqa: E731
            print(f"it={stop} " + " ".join(f"{k}={v:.0f}" if k.startswith("rmse") else f"{k}={v:.2f}"
                                           for k, v in s.items())
                  + f" | accE={mean('disc/acc_expert'):.2f} accP={mean('disc/acc_policy'):.2f}"
                    f" kl={mean('policy/kl'):.4f} ls_ok={mean('policy/line_search_ok'):.2f}"
                    f" trreach={mean('episodes/reached_fraction'):.2f} left={mean('episodes/left_box_fraction'):.2f}"
                    f" rew={mean('reward/mean'):.2f} sps={mean('time/samples_per_s'):.0f}"
                    f" ({time.perf_counter() - t1:.0f}s)", flush=True)


if __name__ == "__main__":
    main()
