"""Clusters nested in landing direction against the whole-track clustering they replace.

Per vendored real sample (``bench/real_sample.py``'s ingest chain, ``origin: any`` routes) and preset (``ci``:
k_max 4; ``paper``: the defaults): K and the purity in landing direction of the clusters before (whole-track nDTW,
Ward, K by silhouette over 2…min(k_max, n-1): the clustering without nesting) and after (``cluster_route``,
nested). Purity: the share of labelled complete landings whose cluster's majority direction is their own (runway
designators' two digits, so 27L and 27R are one direction). Also printed: each route's landing courses (the
largest gap between neighbours within one labelled direction, the smallest between two), the basis of
``landing_gap_deg``.

    .venv/bin/python bench/landing_directions.py
    .venv/bin/python bench/landing_directions.py --quickstart quickstart.json.gz   # the whole 3-hour Paris sample
                                        # (traffic wheel's collections/quickstart); direction: the ingest's final course
    .venv/bin/python bench/landing_directions.py --world DIR     # a generated world (python -m pipeline.synth):
                                        # K, sizes and ARI with and without nesting, against the truth's config
    .venv/bin/python bench/landing_directions.py --tiny          # the tiny world of the tests (seed 3), generated here
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.metrics import adjusted_rand_score, silhouette_score

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from real_sample import SAMPLES, load_labels, run_chain, sample_routes  # noqa: E402

from pipeline.cluster.clustering import cluster_route, ward_labels_by_k  # noqa: E402
from pipeline.cluster.config import ClusterConfig  # noqa: E402
from pipeline.cluster.distances import compute_route_distances  # noqa: E402
from pipeline.cluster.landing import angular_difference_deg, landing_courses  # noqa: E402

PRESETS = ("ci", "paper")


def whole_track_labels(ndtw: np.ndarray, config: ClusterConfig) -> np.ndarray:
    """The clustering without nesting: Ward on the whole matrix, K by silhouette over 2…min(k_max, n-1)."""
    n = len(ndtw)
    ks = range(2, min(config.k_max, n - 1) + 1)
    if not len(ks):
        return np.zeros(n, dtype=int)
    cuts = ward_labels_by_k(ndtw, ks)
    sil = {k: silhouette_score(ndtw, lab, metric="precomputed") for k, lab in cuts.items() if len(set(lab)) == k}
    return cuts[max(sil, key=lambda k: (sil[k], -k))] if sil else np.zeros(n, dtype=int)


def purity(labels: np.ndarray, truth: np.ndarray) -> float:
    ok = pd.notna(truth)
    lab, tr = np.asarray(labels)[ok], np.asarray(truth, dtype=object)[ok]
    if not len(lab):
        return float("nan")
    return sum(pd.Series(tr[lab == c]).value_counts().iloc[0] for c in np.unique(lab)) / len(lab)


def gaps(courses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Largest gap between neighbouring courses within one labelled direction, smallest between two."""
    ok = pd.notna(truth) & np.isfinite(courses)
    within, between = 0.0, float("nan")
    c, t = courses[ok], np.asarray(truth, dtype=object)[ok]
    for d in set(t):
        s = np.sort(c[t == d])
        if len(s) > 1:
            g = np.diff(np.r_[s, s[0] + 360.0])
            within = max(within, float(np.sort(g)[-2]) if len(g) > 1 else 0.0)  # all but the wrap-around gap
    ds = sorted(set(t))
    for i, a in enumerate(ds):
        for b in ds[i + 1:]:
            d = float(angular_difference_deg(c[t == a][:, None], c[t == b][None, :]).min())
            between = d if np.isnan(between) else min(between, d)
    return within, between


def report_route(name: str, route: str, pts: pd.DataFrame, truth_of: dict) -> None:
    for preset in PRESETS:
        config = ClusterConfig.from_preset(preset)
        dist, _ = compute_route_distances(pts, route, config)
        truth = np.array([truth_of.get(f) for f in dist.flight_ids], dtype=object)
        before = whole_track_labels(dist.ndtw, config)
        after = cluster_route(dist, pts, config)
        at = np.searchsorted(dist.flight_ids, after.flight_ids)
        courses = landing_courses(pts, config.landing_window_s).reindex(dist.flight_ids).to_numpy()
        within, between = gaps(courses, truth)
        print(f"{name:10s} {route:9s} {preset:5s} flights {len(dist.flight_ids):3d} labelled {int(pd.notna(truth).sum()):3d}"
              f" | before K {int(before.max()) + 1} purity {purity(before, truth):.2f}"
              f" | after K {after.k} purity {purity(after.labels, truth[at]):.2f} directions "
              f"{after.directions.names()} {after.directions.counts().tolist()} skipped {len(after.skipped_ids)}"
              f" | gap within {within:.1f}° between {between:.1f}°")


def real_samples() -> None:
    print("== vendored real samples (tests/data), labelled runway directions ==")
    for sample in SAMPLES:
        chain = run_chain(sample)
        lab = load_labels(sample)
        kept = chain.sel.summary[chain.sel.summary["status"] == "kept"].set_index("flight_id")
        truth_of = {}
        for fid in chain.traj["flight_id"].unique():
            seg = kept.loc[fid]
            m = lab[(lab["icao24"] == seg["icao24"]) & (lab["first_time_s"] <= seg["t_last_s"])
                    & (lab["last_time_s"] >= seg["t_first_s"])]
            if len(m) == 1 and m["complete_landing"].iloc[0]:
                truth_of[fid] = m["runway"].iloc[0][:2]
        for route in sorted(chain.traj["route"].unique()):
            report_route(sample.key, route, chain.traj[chain.traj["route"] == route], truth_of)


def quickstart(path: Path) -> None:
    from pipeline.ingest.clean import clean_flights
    from pipeline.ingest.config import IngestConfig
    from pipeline.ingest.flights import select_route_flights
    from pipeline.ingest.radar import TRAFFIC, to_canonical
    from pipeline.ingest.resample import resample_flights

    print(f"== {path.name}: direction of each landing = the ingest's final course (selection summary), to 10° ==")
    cfg = IngestConfig()
    routes = sample_routes(SAMPLES[0])
    raw = pd.read_json(path, dtype={"icao24": str})
    points, _ = to_canonical(raw, TRAFFIC, path, cfg)
    sel = select_route_flights(points, routes, cfg)
    traj = resample_flights(clean_flights(sel.points, cfg)[0], {r.name: r.dt_s for r in routes})
    kept = sel.summary[sel.summary["status"] == "kept"].set_index("flight_id")
    truth_of = {f: f"{int(round(c / 10.0)) % 36:02d}" for f, c in kept["final_course_deg"].items() if np.isfinite(c)}
    for route in sorted(traj["route"].unique()):
        report_route(path.name, route, traj[traj["route"] == route], truth_of)


def world(root: Path) -> None:
    from pipeline.config import load_routes
    from pipeline.ingest.clean import clean_flights
    from pipeline.ingest.config import IngestConfig
    from pipeline.ingest.flights import select_route_flights
    from pipeline.ingest.radar import read_radar_files
    from pipeline.ingest.resample import resample_flights

    t0 = time.perf_counter()
    cfg = IngestConfig()
    routes = load_routes(root / "routes.yaml")
    read = read_radar_files(sorted((root / "landing" / "radar").rglob("*.parquet")), cfg)
    sel = select_route_flights(read.points, routes, cfg)
    traj = resample_flights(clean_flights(sel.points, cfg)[0], {r.name: r.dt_s for r in routes})
    seg = sel.summary[sel.summary["status"] == "kept"][["flight_id", "icao24", "t_first_s", "t_last_s"]]
    truth = pd.read_parquet(root / "truth" / "flights.parquet")
    m = seg.merge(truth[["icao24", "config", "runway", "first_time_s", "arrival_time_s"]], on="icao24")
    m = m[(m["t_first_s"] <= m["arrival_time_s"] + 600) & (m["t_last_s"] >= m["first_time_s"] - 600)]
    config_of = m.set_index("flight_id")["config"]
    print(f"== world {root.name}: {traj['flight_id'].nunique()} flights ingested in {time.perf_counter() - t0:.0f} s ==")
    for route in sorted(traj["route"].unique()):
        pts = traj[traj["route"] == route]
        for preset in PRESETS:
            config = ClusterConfig.from_preset(preset)
            dist, _ = compute_route_distances(pts, route, config)
            before = whole_track_labels(dist.ndtw, config)
            after = cluster_route(dist, pts, config)
            at = np.searchsorted(dist.flight_ids, after.flight_ids)
            truth = config_of.reindex(dist.flight_ids).to_numpy()
            print(f"{route} {preset:5s} before K {int(before.max()) + 1} sizes {np.bincount(before).tolist()} "
                  f"ARI vs config {adjusted_rand_score(truth, before):.3f}"
                  f" | after K {after.k} sizes {list(after.sizes().values())} directions "
                  f"{after.directions.names()} {after.directions.counts().tolist()} skipped {len(after.skipped_ids)}"
                  f" ARI vs config {adjusted_rand_score(truth[at], after.labels):.3f}"
                  f" | ARI after vs before {adjusted_rand_score(before[at], after.labels):.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quickstart", type=Path, help="the traffic wheel's collections/quickstart.json.gz")
    ap.add_argument("--world", type=Path, action="append", default=[], help="a generated data root")
    ap.add_argument("--tiny", action="store_true", help="generate and cluster the tests' tiny world (seed 3)")
    args = ap.parse_args(argv)
    real_samples()
    if args.quickstart:
        quickstart(args.quickstart)
    for root in args.world:
        world(root)
    if args.tiny:
        from pipeline.synth import WorldSpec, generate_world

        with tempfile.TemporaryDirectory(prefix="tiny-world-") as tmp:
            generate_world(Path(tmp), WorldSpec.tiny(seed=3))
            world(Path(tmp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
