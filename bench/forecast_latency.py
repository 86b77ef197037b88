"""One forecast's latency: the pipelines rolled out together against each alone, in one process.

``forecast_starts`` rolls out every (pipeline, cluster, runs or mean-action) batch of a call in one joint rollout
(``pipeline.gail.rollout.rollout_parts``) and re-flies the runs of a joint rollout in one envelope pass, up to
``batch_starts`` starts' runs together (``forecaster._joint`` groups them). With every group a single batch, each
is rolled out and flown alone, one after the other: the path before the joint rollout. This bench forecasts the route's example
start (``GET /routes``' ``example``) with ``--runs`` runs for ``--seeds`` seeds both ways, checks that both give the
same forecast bit for bit, and prints the p50 of each and their ratio. Usage::

    python bench/forecast_latency.py --data-root DATA [--route LEBL-LEMD] [--runs 40] [--seeds 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pipeline.predict.api as api  # noqa: E402
from pipeline.config import load_routes  # noqa: E402
from pipeline.forecast import forecaster  # noqa: E402
from pipeline.lake import DataLake  # noqa: E402
from pipeline.serve.catalog import describe_route  # noqa: E402
from pipeline.serve.schema import time_s  # noqa: E402
from pipeline.warehouse import Warehouse  # noqa: E402


def forecast_arrays(fc) -> list[np.ndarray]:
    return [fc.steps.select_dtypes("number").to_numpy(), fc.runs[["lon_deg", "lat_deg", "alt_m"]].to_numpy()]


def example_forecast(data_root: Path, route: str | None = None):
    """(route name, its loaded models, the service's example start, its weather) of a trained lake: the forecast
    the latency benches time (``GET /routes``' ``example``)."""
    lake = DataLake(data_root)
    name = route or load_routes(lake.routes_path)[0].name
    models = api.load_route_models(data_root, name)
    example = describe_route(Warehouse(lake), models)["example"]
    if example is None:
        raise SystemExit(f"{name}: no medoid in the warehouse to start the example on")
    start = api.StartState(time_s(example["time"]), example["lon_deg"], example["lat_deg"], example["alt_m"],
                           example.get("elapsed_s"))
    return name, models, start, example.get("features") or example.get("metar"), example


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", required=True, type=Path)
    ap.add_argument("--route", default=None, help="route name (default: the lake's first)")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=7)
    args = ap.parse_args(argv)

    import torch

    name, models, start, weather, example = example_forecast(args.data_root, args.route)
    print(f"route {name}, runs {args.runs}, {args.seeds} seeds; torch threads {torch.get_num_threads()}; start "
          f"{example['time']} ({example['lon_deg']}, {example['lat_deg']}, {example['alt_m']} m)")
    joined = forecaster._joint

    def forecast(seed: int, alone: bool):
        forecaster._joint = (lambda batches, *_: [[b] for b in batches]) if alone else joined
        try:
            t = time.perf_counter()
            fc = api.forecast_flight(models, start, weather, n_runs=args.runs, seed=seed)
            return fc, time.perf_counter() - t
        finally:
            forecaster._joint = joined

    forecast(0, False)  # torch's kernels and the month's weather cube, once
    times = {False: [], True: []}
    same = True
    for seed in range(args.seeds):
        for alone in (seed % 2 == 0, seed % 2 == 1):  # alternate which goes first
            fc, dt = forecast(seed, alone)
            times[alone].append(dt)
            if alone:
                ref = forecast_arrays(fc)
            else:
                got = forecast_arrays(fc)
        same &= all(np.array_equal(a, b, equal_nan=True) for a, b in zip(ref, got, strict=True))
    alone, joint = statistics.median(times[True]), statistics.median(times[False])
    print(f"each batch alone:  p50 {alone:.2f} s  (min {min(times[True]):.2f}, max {max(times[True]):.2f})")
    print(f"joint rollout:     p50 {joint:.2f} s  (min {min(times[False]):.2f}, max {max(times[False]):.2f})  "
          f"ratio {alone / joint:.2f}x faster")
    print(f"same forecasts bit for bit: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
