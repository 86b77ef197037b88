"""Benchmark: clustering that scales past n² — sampled-then-assigned vs the exact clustering (paper §4.1).

For each size, a route's flights are generated into a temporary warehouse (``trajectories``, one monthly
table per ~8,500 flights) by ``pipeline.cluster.synthetic.family_flights``: K approach families (distinct
entry fixes around Madrid) with per-flight variation of the entry fix, the en-route midpoint, the track, the
length (±10 %) and the altitude profile — positions only, ~700 points at 5 s like the paper's LEBL-LEMD.
Not the project's synthetic world (``pipeline.synth``), which does not generate 100,000 flights of one route
in reasonable time. Then, each in a fresh child process (so the peak RSS is its own):

* **sampled**: what the assets do — the nDTW matrix of the seeded-hash sample (``exact_max_flights``),
  Ward + silhouette on it, prototypes, every other flight assigned with lower-bound pruning, month by month;
* **exact** (only up to ``--exact-up-to``): the full n × n nDTW matrix and Ward + silhouette of every flight,
  the reference the sampled labels are scored against (adjusted Rand index).

Printed per size: wall time per phase, peak RSS (``VmHWM`` of the child), the ratios sampled/exact, the ARI against the
exact clustering and against the generating family, and how many exact DTWs the pruning avoided.

    .venv/bin/python bench/scale.py --quick     # 600 and 3,000 flights, exact at 600, sample 300 (< 2 min)
    .venv/bin/python bench/scale.py             # 528, 6,000 (exact reference), 20,000, 100,000
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.metrics import adjusted_rand_score

from pipeline.cluster.assign import sample_mask
from pipeline.cluster.clustering import cluster_route
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.incremental import route_dtw_inputs, update_clusters
from pipeline.cluster.synthetic import family_flights
from pipeline.lake import DataLake
from pipeline.warehouse import TRAJECTORIES, Warehouse

ROUTE = "LEBL-LEMD"
FLIGHTS_PER_MONTH = 8500
POINT_COLUMNS = ["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg", "alt_m"]


def peak_rss_mib() -> float:
    """This process's peak resident memory. ``VmHWM`` belongs to the address space made at exec, whereas
    ``ru_maxrss`` of a spawned child also carries the parent's size at fork; the latter is only the fallback."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


# ---- the world ---------------------------------------------------------------------------------------------------
def write_world(root: Path, n: int, args) -> dict:
    """``n`` flights of ``args.families`` families over ceil(n / 8,500) months; returns timing and truth."""
    wh = Warehouse(DataLake(root))
    n_months = max(1, math.ceil(n / FLIGHTS_PER_MONTH))
    bounds = np.linspace(0, n, n_months + 1).astype(int)
    truth, t_gen, t_write = [], 0.0, 0.0
    for m in range(n_months):
        month = f"{2016 + (3 + m) // 12}-{(3 + m) % 12 + 1:02d}"
        t0 = time.perf_counter()
        points, flights = family_flights(int(bounds[m + 1] - bounds[m]), np.random.default_rng([args.seed, m]),
                                         n_families=args.families, mean_points=args.mean_points,
                                         t0_s=pd.Timestamp(f"{month}-01", tz="UTC").timestamp(),
                                         first_index=int(bounds[m]))
        t_gen += time.perf_counter() - t0
        t0 = time.perf_counter()
        wh.write_month(TRAJECTORIES, month, points[POINT_COLUMNS])
        t_write += time.perf_counter() - t0
        truth.append(flights[["flight_id", "family"]])
        del points
    return {"n_months": n_months, "generate_s": t_gen, "write_s": t_write,
            "truth": pd.concat(truth, ignore_index=True)}


# ---- the two paths, each run in a child process -----------------------------------------------------------------
def run_sampled(root: str, config: ClusterConfig) -> dict:
    """The assets' path: sample matrix, exact clustering of the sample, assignment of the rest."""
    wh, times = Warehouse(DataLake(root)), {}
    t0 = time.perf_counter()
    ids = np.sort(wh.route_flight_ids(TRAJECTORIES)["flight_id"].to_numpy(dtype=str))
    sample = ids[sample_mask(ids, config)]
    points = wh.read_months(TRAJECTORIES, columns=["flight_id", "route", "step", *config.dtw_features],
                            filters=[("flight_id", "in", list(sample))])
    times["read_sample_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    dist, _ = compute_route_distances(points, ROUTE, config)
    times["sample_matrix_s"] = time.perf_counter() - t0
    del points
    t0 = time.perf_counter()
    cols_in = list(dict.fromkeys(["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg", *config.dtw_features]))
    inputs = route_dtw_inputs(wh.iter_months(TRAJECTORIES, cols_in), {ROUTE: dist}, config)
    times["read_prepare_all_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cols = ["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg"]
    points_of = lambda f: wh.read_months(TRAJECTORIES, columns=cols, filters=[("flight_id", "in", sorted(f))])  # noqa: E731
    table, summary, _ = update_clusters(inputs, {ROUTE: dist}, points_of, config, {}, None)
    times["cluster_and_assign_s"] = time.perf_counter() - t0
    return {"times": times, "labels": table[["flight_id", "cluster_key", "assignment_ndtw"]],
            "summary": summary[ROUTE], "peak_rss_mib": peak_rss_mib(), "n_sample": len(sample)}


def run_exact(root: str, config: ClusterConfig) -> dict:
    """The paper's path on every flight: full n × n nDTW matrix, Ward, silhouette."""
    wh, times = Warehouse(DataLake(root)), {}
    t0 = time.perf_counter()
    points = wh.read_months(TRAJECTORIES, columns=POINT_COLUMNS)
    times["read_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    dist, _ = compute_route_distances(points, ROUTE, config)
    times["matrix_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = cluster_route(dist, points, config)
    times["ward_silhouette_s"] = time.perf_counter() - t0
    labels = pd.DataFrame({"flight_id": result.flight_ids, "cluster_key": np.array(result.keys)[result.labels]})
    return {"times": times, "labels": labels, "k": result.k, "peak_rss_mib": peak_rss_mib()}


def _child(fn, root, config, queue):
    queue.put(fn(root, config))


def in_child(fn, root: Path, config: ClusterConfig) -> dict:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    t0 = time.perf_counter()
    proc = ctx.Process(target=_child, args=(fn, str(root), config, queue))
    proc.start()
    out = queue.get()
    proc.join()
    if proc.exitcode != 0:
        raise RuntimeError(f"{fn.__name__} failed in its child process (exit {proc.exitcode})")
    out["wall_s"] = time.perf_counter() - t0  # includes the child's start and imports (~2 s)
    return out


# ---- report ------------------------------------------------------------------------------------------------------
def ari(a: pd.DataFrame, b: pd.DataFrame) -> float:
    m = a.merge(b, on="flight_id", validate="1:1")
    return float(adjusted_rand_score(m.iloc[:, 1], m.iloc[:, 2]))


def fmt_times(times: dict) -> str:
    return ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in times.items())


def bench_size(n: int, args, config: ClusterConfig) -> dict:
    with tempfile.TemporaryDirectory(prefix="scale-bench-") as tmp:
        world = write_world(Path(tmp), n, args)
        print(f"\n== {n:,} flights, {args.families} families, ~{args.mean_points} points each, {world['n_months']} "
              f"month(s): generated in {world['generate_s']:.1f} s "
              f"({world['generate_s'] / world['n_months']:.1f} s per month), written in {world['write_s']:.1f} s",
              flush=True)
        sampled = in_child(run_sampled, Path(tmp), config)
        s = sampled["summary"]
        a = s["assignment"]
        truth = world["truth"][["flight_id", "family"]]
        row = {"n": n, "sampled_s": sampled["wall_s"], "sampled_rss_mib": sampled["peak_rss_mib"], "k": s["k"],
               "ari_truth": ari(sampled["labels"][["flight_id", "cluster_key"]], truth)}
        print(f"sampled: {sampled['wall_s']:.1f} s wall ({fmt_times(sampled['times'])}), peak RSS "
              f"{sampled['peak_rss_mib']:.0f} MiB; sample {sampled['n_sample']:,}, K={s['k']}, sizes "
              f"{list(s['sizes'].values())}; assigned {a['n_flights']:,} flights: {a['n_pairs']:,} flight×prototype "
              f"pairs, {a['n_dtw_completed']:,} DTWs completed ({100 * a['fraction_of_exact_dtw_completed']:.1f} %), "
              f"{a['n_dtw_abandoned']:,} abandoned early, {a['n_pruned_by_bound']:,} pruned by the lower bound; "
              f"ARI vs generating family {row['ari_truth']:.4f}; outliers {s['n_outliers']}", flush=True)
        if n <= args.exact_up_to:
            exact = in_child(run_exact, Path(tmp), config)
            row.update(exact_s=exact["wall_s"], exact_rss_mib=exact["peak_rss_mib"],
                       ari_exact=ari(sampled["labels"][["flight_id", "cluster_key"]], exact["labels"]),
                       exact_ari_truth=ari(exact["labels"], truth))
            print(f"exact:   {exact['wall_s']:.1f} s wall ({fmt_times(exact['times'])}), peak RSS "
                  f"{exact['peak_rss_mib']:.0f} MiB, K={exact['k']}; ARI vs generating family "
                  f"{row['exact_ari_truth']:.4f}", flush=True)
            print(f"sampled vs exact: ARI {row['ari_exact']:.4f}, time ×{exact['wall_s'] / sampled['wall_s']:.2f} "
                  f"faster, peak RSS ×{exact['peak_rss_mib'] / sampled['peak_rss_mib']:.2f} smaller", flush=True)
        return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="600 and 3,000 flights, exact at 600, sample 300")
    ap.add_argument("--sizes", type=int, nargs="*", default=None)
    ap.add_argument("--exact-up-to", type=int, default=None, help="largest size with the exact reference")
    ap.add_argument("--exact-max-flights", type=int, default=None, help="ClusterConfig.exact_max_flights")
    ap.add_argument("--families", type=int, default=4)
    ap.add_argument("--mean-points", type=int, default=700)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    quick = {"sizes": [600, 3000], "exact_up_to": 600, "exact_max_flights": 300}
    full = {"sizes": [528, 6000, 20000, 100000], "exact_up_to": 6000, "exact_max_flights": None}
    for k, v in (quick if args.quick else full).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    config = ClusterConfig()
    if args.exact_max_flights is not None:
        config = replace(config, exact_max_flights=args.exact_max_flights)
    print(f"ClusterConfig: exact_max_flights {config.exact_max_flights}, prototypes_per_cluster "
          f"{config.prototypes_per_cluster}, stride {config.dtw_stride}, features {config.dtw_features}, "
          f"k_max {config.k_max}; this machine: {mp.cpu_count()} CPU(s), shared with other work "
          f"(load average {' '.join(f'{x:.1f}' for x in os.getloadavg())})", flush=True)
    rows = [bench_size(n, args, config) for n in args.sizes]
    print("\nsummary (wall s, peak RSS MiB, ARI):")
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda x: f"{x:.4g}"))


if __name__ == "__main__":
    main()
