"""Benchmark: nDTW distances + Ward/silhouette clustering for a paper-scale month (528 flights, 5 s).

Baseline in the same process: one plain ``dtaidistance`` distance-matrix call (C, OpenMP) on the
full-resolution standardised series. The pipeline's configured path (``ClusterConfig`` paper preset:
every ``dtw_stride``-th point) is timed end to end, and its clusters are compared with the clusters of
the full-resolution matrix by the adjusted Rand index (target ≥ 0.99), and with the hidden family.

    .venv/bin/python bench/clustering.py                 # 528 flights, ~700 points, stride 6 (+ 2, 3)
    .venv/bin/python bench/clustering.py --n-flights 120 # quicker look
    .venv/bin/python bench/clustering.py --world DATA_ROOT # an ingested synthetic world (paper month):
        # python -m pipeline.synth --out DATA_ROOT, then materialise the ingest assets for 2016-04
        # (ingest_job); the hidden family is the world's LEMD configuration (truth/flights.parquet)
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import pandas as pd
from dtaidistance import dtw_ndim
from sklearn.metrics import adjusted_rand_score

from pipeline.cluster.classifier import train_cluster_classifier
from pipeline.cluster.clustering import cluster_route
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import DistanceMatrix, compute_route_distances, route_series
from pipeline.cluster.split import update_split
from pipeline.cluster.synthetic import two_family_flights
from pipeline.lake import DataLake
from pipeline.warehouse import ENRICHED_FLIGHTS, ENRICHED_TRAJECTORIES, FLIGHTS, Warehouse

ROUTE = "LEBL-LEMD"


def load_world(root: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Enriched points and flights of an ingested synthetic world; ``flights.family`` = LEMD configuration."""
    lake = DataLake(root)
    points = Warehouse(lake).read_months(ENRICHED_TRAJECTORIES)
    points = points[points["route"] == ROUTE]
    flights = Warehouse(lake).read_months(ENRICHED_FLIGHTS)
    flights = flights[flights["route"] == ROUTE]
    seg = Warehouse(lake).read_months(FLIGHTS, columns=["flight_id", "icao24", "t_first_s", "t_last_s"])
    truth = pd.read_parquet(lake.truth / "flights.parquet", columns=["icao24", "config", "first_time_s",
                                                                     "arrival_time_s"])
    m = flights[["flight_id"]].merge(seg, on="flight_id").merge(truth, on="icao24")
    m = m[(m["t_first_s"] <= m["arrival_time_s"] + 600) & (m["t_last_s"] >= m["first_time_s"] - 600)]
    family = m.drop_duplicates("flight_id").set_index("flight_id")["config"].map({"North": 0, "South": 1})
    flights = flights.assign(family=flights["flight_id"].map(family).fillna(-1).astype(int))
    return points, flights


def purity(labels: np.ndarray, truth: np.ndarray) -> float:
    table = pd.crosstab(labels, truth)
    return float(table.max(axis=1).sum() / table.to_numpy().sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-flights", type=int, default=528)
    ap.add_argument("--mean-points", type=int, default=700, help="points per flight at 5 s (~58 min)")
    ap.add_argument("--fix-noise-deg", type=float, default=0.08, help="spread of each family's entry fix")
    ap.add_argument("--extra-strides", type=int, nargs="*", default=[2, 3])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", default=None, help="DATA_ROOT of an ingested synthetic world instead")
    args = ap.parse_args()

    if args.world:
        points, flights = load_world(args.world)
    else:
        points, flights = two_family_flights(args.n_flights, np.random.default_rng(args.seed),
                                             mean_points=args.mean_points, fix_noise_deg=args.fix_noise_deg)
    config = ClusterConfig()
    n_pts = flights["n_points"]
    print(f"{len(flights)} flights, {n_pts.mean():.0f} points each on average ({n_pts.min()}–{n_pts.max()}), "
          f"features {config.dtw_features}")

    # ---- baseline: one plain dtaidistance call on the full-resolution standardised series ----------
    ids, raw = route_series(points, config.dtw_features)
    stacked = np.concatenate(raw)
    mean, std = stacked.mean(axis=0), stacked.std(axis=0)
    full = [np.ascontiguousarray((s - mean) / std) for s in raw]
    t = time.perf_counter()
    dtw_full = np.asarray(dtw_ndim.distance_matrix_fast(full, ndim=full[0].shape[1], parallel=True))
    t_base = time.perf_counter() - t
    lengths = np.array([len(s) for s in full], float)
    ndtw_full = dtw_full / np.sqrt(len(mean) * np.maximum(lengths[:, None], lengths[None, :]))
    np.fill_diagonal(ndtw_full, 0.0)
    full_dm = DistanceMatrix(ROUTE, ids, ndtw_full, np.array([""] * len(ids)), mean, std, {})
    full_clusters = cluster_route(full_dm, points, config)
    print(f"baseline  full resolution, plain distance_matrix_fast: {t_base:7.1f} s  "
          f"(K={full_clusters.k}, sizes {list(full_clusters.sizes().values())})")

    truth = flights.set_index("flight_id").loc[ids, "family"].to_numpy()
    for stride in [config.dtw_stride, *[s for s in args.extra_strides if s != config.dtw_stride]]:
        cfg = replace(config, dtw_stride=stride)
        t = time.perf_counter()
        dist, _ = compute_route_distances(points, ROUTE, cfg)
        t_dist = time.perf_counter() - t
        result = cluster_route(dist, points, cfg)
        t_total = time.perf_counter() - t
        ari = adjusted_rand_score(full_clusters.labels, result.labels)
        ari_truth = adjusted_rand_score(truth, result.labels)
        tag = "pipeline" if stride == config.dtw_stride else "variant "
        print(f"{tag}  stride {stride} ({5 * stride:>2d} s): distances {t_dist:6.1f} s + clustering "
              f"{t_total - t_dist:4.1f} s = {t_total:6.1f} s  speed-up ×{t_base / t_total:5.1f}  "
              f"K={result.k}  ARI vs full-res {ari:.4f}  ARI vs hidden family {ari_truth:.4f}  "
              f"max |ΔnDTW| {np.abs(dist.ndtw - ndtw_full).max():.4f}")
        if stride == config.dtw_stride:
            pipeline_result = result

    # ---- acceptance: K, purity vs the hidden family, classifier accuracy (paper preset) ------------
    clusters = pipeline_result.table()
    split, _ = update_split(flights, holdout=config.holdout(), calibration=config.calibration(), seed=config.seed,
                            previous=None, previous_meta=None)  # the paper's 50 of 528 test flights, 50 calibration
    t = time.perf_counter()
    clf = train_cluster_classifier(flights, clusters, split, config)
    m = clf.metrics
    print(f"K={pipeline_result.k}  silhouette {({k: round(v, 3) for k, v in pipeline_result.silhouette_by_k.items()})}")
    print(f"purity vs hidden family {purity(pipeline_result.labels, truth):.4f}  sizes {pipeline_result.sizes()}")
    print(f"classifier: {m['n_grid_candidates']} grid candidates × {config.cv_folds} folds, best {clf.params}; "
          f"accuracy {m['accuracy_mean']:.4f} ± {m['accuracy_std']:.4f} over {m['n_accuracy_repeats']} splits "
          f"(paper 0.976 ± 0.0094), held-out test {m['heldout_test_accuracy']:.3f} "
          f"(calibration {m['heldout_calibration_accuracy']:.3f})  "
          f"[{time.perf_counter() - t:.1f} s]")


if __name__ == "__main__":
    main()
