"""Time the evaluation: all settings, 50 test flights × 4 M × 20 runs, on the GAIL toy world or
(``--lake DATA_ROOT``) on a trained warehouse, e.g. the paper-scale synthetic month. Scoring runs in
``--scoring-workers`` processes behind the rollouts (``EvaluationConfig.scoring_workers``).

Target: ≤ 60 s on the 2-core machine. Baseline in the same process: the same settings done unbatched
(one rollout call and one scoring call per run) on a few flights, reported per run, so the printed
ratio is the speed-up from batching. Toy world: policies are behaviour-cloned on its training flights
(the GAIL policies cost the same to roll out: same network). With ``--lake`` the warehouse's own policies,
test flights (the first 50) and weather are used, as the ``evaluation_job`` does.
Run: ``python bench/evaluation.py`` or ``python bench/evaluation.py --lake /data/paper``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
import torch

from pipeline.evaluate.baselines import analogue_library
from pipeline.evaluate.config import ALL_SETTINGS, DETERMINISTIC_SETTINGS, EvaluationConfig
from pipeline.evaluate.runs import (
    PolicyBank,
    RouteTestSet,
    build_starts,
    run_evaluation,
    run_setting,
)
from pipeline.features import METAR_FEATURES
from pipeline.gail.bc import behaviour_clone
from pipeline.gail.config import GailConfig
from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.weather_torch import TorchWeather
from pipeline.predict.approach import cluster_speed_schedule


def build_world(n_test: int, n_train: int, seed: int = 0):
    cube = toy_cube(days=2.0)
    flights = toy_flights(cube, n_test + n_train, np.random.default_rng(seed), max_points=1000)
    first = flights.groupby("flight_id").first()
    labels = pd.DataFrame({"flight_id": first.index,
                           "true_cluster": np.where(first["lat_deg"] > 40.5, "TOY-TOYD-c0", "TOY-TOYD-c1")})
    ids = sorted(labels["flight_id"])
    test_ids, train_ids = ids[:n_test], ids[n_test:]
    train = flights[flights["flight_id"].isin(train_ids)]
    cfg = GailConfig.from_preset("ci", bc_epochs=10, hidden_sizes=(100, 100))
    cluster = {}
    for key in ("TOY-TOYD-c0", "TOY-TOYD-c1"):
        sel = labels[(labels["true_cluster"] == key) & labels["flight_id"].isin(train_ids)]["flight_id"]
        cluster[key], _ = behaviour_clone(expert_from_enriched(train, sel), cfg, uses_metar=False, seed=1)
    one, _ = behaviour_clone(expert_from_enriched(train), cfg, uses_metar=True, seed=2)
    medoids = {k: train[train["flight_id"] == labels[(labels.true_cluster == k) & labels.flight_id.isin(train_ids)]
                        ["flight_id"].iloc[0]][["lon_deg", "lat_deg", "alt_m"]].to_numpy() for k in cluster}
    info = labels[labels["flight_id"].isin(test_ids)].copy()
    info["predicted_cluster"] = info["true_cluster"]
    info = info.join(flights.groupby("flight_id")[list(METAR_FEATURES)].first(), on="flight_id")
    test = RouteTestSet(toy_route(), flights[flights["flight_id"].isin(test_ids)], info)
    analogues = {"TOY-TOYD": analogue_library(toy_route(), train, EvaluationConfig.analogue_horizontal_scale_m,
                                              EvaluationConfig.analogue_vertical_scale_m)}
    approach = {k: cluster_speed_schedule(train, set(labels.loc[labels["true_cluster"] == k, "flight_id"]), toy_route())
                for k in cluster}
    bank = PolicyBank(cluster=cluster, cluster_bc=cluster, one={"TOY-TOYD": one}, one_bc={"TOY-TOYD": one},
                      medoids=medoids, analogues=analogues, approach_speeds=approach)
    return test, bank, TorchWeather(cube)


def lake_world(root: str, n_test: int):
    """Test flights, policies and weather of a trained warehouse (as ``pipeline.evaluate.stage``)."""
    from pipeline.config import load_routes
    from pipeline.evaluate.inputs import (
        analogue_libraries,
        approach_schedules,
        load_policy_bank,
        load_test_sets,
        medoid_tracks,
    )
    from pipeline.lake import DataLake
    from pipeline.warehouse import Warehouse

    lake = DataLake(root)
    routes = load_routes(lake.routes_path)
    inputs = load_test_sets(lake, routes, n_test)
    keys = sorted(inputs.clusters["cluster_key"].unique())
    bank = load_policy_bank(lake, routes, keys, medoid_tracks(inputs.trajectories, inputs.clusters), "cpu",
                            analogues=analogue_libraries(inputs, EvaluationConfig()),
                            approach_speeds=approach_schedules(inputs))
    return inputs.tests[0], bank, TorchWeather(Warehouse(lake).weather_cube(inputs.months))


def unbatched_seconds_per_run(test, bank, weather, config, n_flights: int) -> float:
    """Baseline: every run rolled out and scored on its own (n_runs=1 per call, one start per call)."""
    small = RouteTestSet(test.route, test.trajectories, test.flights.iloc[:n_flights])
    starts = build_starts(small, config.start_fractions)
    one_run = EvaluationConfig(**{**config.to_dict(), "n_runs": 1, "rollout_batch_starts": 1})
    t0, runs = time.perf_counter(), 0
    for setting in config.settings:
        reps = 1 if setting in DETERMINISTIC_SETTINGS else config.n_runs
        for r in range(reps):
            res = run_setting(setting, small, starts, bank, weather,
                              EvaluationConfig(**{**one_run.to_dict(), "seed": r}))
            runs += len(res.metrics)
    return (time.perf_counter() - t0) / runs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flights", type=int, default=50)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--baseline-flights", type=int, default=2)
    ap.add_argument("--lake", help="DATA_ROOT of a trained warehouse (default: the toy world)")
    ap.add_argument("--scoring-workers", type=int, default=EvaluationConfig.scoring_workers,
                    help="processes scoring while the next setting rolls out (default %(default)s; 0 = inline)")
    ap.add_argument("--compact-below", type=float, default=EvaluationConfig.rollout_compact_below,
                    help="drop finished runs from a rollout batch below this running fraction (default %(default)s; "
                         "0 = step every run to the end of its batch)")
    args = ap.parse_args()
    torch.set_num_threads(1)  # same for batched and baseline (see EvaluationConfig.torch_threads)
    t = time.perf_counter()
    test, bank, weather = lake_world(args.lake, args.flights) if args.lake else build_world(args.flights, 30)
    print(f"{'lake ' + args.lake if args.lake else 'world + BC policies'} loaded in {time.perf_counter() - t:.1f} s; "
          f"test flights {test.flights.shape[0]}, mean length {test.trajectories.groupby('flight_id').size().mean():.0f} points")
    config = EvaluationConfig(n_runs=args.runs, settings=ALL_SETTINGS, scoring_workers=args.scoring_workers,
                              rollout_compact_below=args.compact_below)
    timings: dict[str, float] = {}
    last = [time.perf_counter()]

    def progress(d):
        now = time.perf_counter()
        timings[d["setting"]] = now - last[0]
        last[0] = now

    t0 = time.perf_counter()
    preds, metrics, _ = run_evaluation([test], bank, weather, config, on_progress=progress)
    total = time.perf_counter() - t0
    n_runs = len(metrics)
    for s, sec in timings.items():
        print(f"  {s:26s} {sec:6.1f} s  ({(metrics.setting == s).sum()} runs)")
    print(f"batched evaluation: {total:.1f} s for {n_runs} runs ({len(preds)} predicted points), "
          f"target 60 s → {total / 60.0:.2f}× of target")
    base = unbatched_seconds_per_run(test, bank, weather, config, args.baseline_flights)
    print(f"baseline unbatched: {base * 1000:.1f} ms per run → {base * n_runs:.0f} s extrapolated; "
          f"batched per run {total / n_runs * 1000:.1f} ms; speed-up ×{base * n_runs / total:.1f}")


if __name__ == "__main__":
    main()
