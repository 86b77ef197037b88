"""Benchmark: landing detection with default ingest settings, per runway configuration, against the truth.

Generates (1) an any-origin month (LEMD arrivals over RBO/CJN/NVS, the long-runway layout: South-flow
landings end 5.4–6 km from the reference point) and (2) the paper month (LEBL→LEMD, real LEMD layout), both
with parked transponders and post-landing taxi; reads the radar files, selects flights with the defaults and
prints, per configuration and runway: complete landings, kept, kept share, what a single 5 km radius around
the reference point would have kept, and where the kept flights' last points lie (km from the reference
point). Then the not-a-flight segments and every status by truth kind.

    .venv/bin/python bench/landing_detection.py             # both months (April 2016, 528 flights each)
    .venv/bin/python bench/landing_detection.py --days 7    # quicker look
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.config import load_routes
from pipeline.ingest.clean import clean_flights
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import select_route_flights
from pipeline.ingest.geo import haversine_m
from pipeline.ingest.radar import read_radar_files
from pipeline.ingest.resample import resample_flights
from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.score import selection_scores


def score_world(root: Path, spec: WorldSpec, label: str) -> None:
    t0 = time.perf_counter()
    generate_world(root, spec)
    t_gen = time.perf_counter() - t0
    cfg = IngestConfig()
    t0 = time.perf_counter()
    read = read_radar_files(sorted((root / "landing" / "radar").rglob("*.parquet")), cfg)
    sel = select_route_flights(read.points, load_routes(root / "routes.yaml"), cfg)
    t_sel = time.perf_counter() - t0
    truth = pd.read_parquet(root / "truth" / "flights.parquet")
    sc = selection_scores(sel.summary, truth)
    kept = sel.summary["status"] == "kept"
    within5 = pd.Series((sel.summary["last_dist_to_arp_m"] <= 5000.0).to_numpy()[kept.to_numpy()],
                        index=sc["truth_id"][kept].to_numpy())
    per = sc["per_runway"]
    comp = truth[truth["is_complete"]]
    per["kept_if_5km_radius"] = [int(within5.reindex(comp.loc[(comp["config"] == c) & (comp["runway"] == r),
                                                                "flight_id"]).fillna(False).sum())
                                 for c, r in zip(per["config"], per["runway"], strict=True)]
    print(f"\n== {label}: generated in {t_gen:.1f} s, read + selected in {t_sel:.1f} s "
          f"({len(read.points)} points, {len(sel.summary)} segments) ==")
    by_cfg = per.groupby("config")[["complete", "kept", "kept_if_5km_radius"]].sum()
    by_cfg["kept_share"] = by_cfg["kept"] / by_cfg["complete"]
    print(by_cfg.to_string(float_format=lambda v: f"{v:.3f}"))
    print(per[["config", "runway", "complete", "kept", "kept_share", "kept_if_5km_radius", "last_km_min",
               "last_km_median", "last_km_max"]].to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    s = sel.summary[kept]
    print(f"kept flights' last points: height above field median {np.median(s['last_height_above_field_m']):.0f} m, "
          f"max {s['last_height_above_field_m'].max():.0f} m; final turn max {s['final_turn_deg'].max():.1f}°")
    print(f"wrongly kept (not a complete flight): {len(sc['wrongly_kept'])}")
    # Where the cleaned 5 s trajectories (what clustering and GAIL see) end, per runway.
    cleaned, _ = clean_flights(sel.points, cfg)
    traj = resample_flights(cleaned, {r.name: r.dt_s for r in load_routes(root / "routes.yaml")})
    last = traj.groupby("flight_id").tail(1)
    dest = load_routes(root / "routes.yaml")[0].destination
    d_km = pd.Series(haversine_m(last["lon_deg"], last["lat_deg"], dest.lon_deg, dest.lat_deg) / 1000.0,
                     index=last["flight_id"].to_numpy())
    truth_of = dict(zip(sel.summary["flight_id"], sc["truth_id"], strict=True))
    rw = truth.set_index("flight_id")["runway"]
    d = pd.DataFrame({"runway": [rw[truth_of[f]] for f in d_km.index], "km": d_km.to_numpy()})
    print("cleaned trajectories' last point, km from the reference point:")
    print(d.groupby("runway")["km"].describe(percentiles=[0.01, 0.5, 0.99]).to_string(float_format=lambda v: f"{v:.2f}"))
    print("status by truth kind:")
    print(sc["reasons"].to_string())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=None, help="only the first N days (default: the whole month)")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    flights = 528 if a.days is None else max(1, round(17.6 * a.days))
    with tempfile.TemporaryDirectory(prefix="landing-bench-") as tmp:
        score_world(Path(tmp) / "any", WorldSpec(seed=a.seed, days=a.days, flights=flights, origin="any",
                                                 runways="long"), "any-origin month, long-runway layout")
        score_world(Path(tmp) / "paper", WorldSpec(seed=a.seed, days=a.days, flights=flights),
                    "paper month (LEBL→LEMD, real LEMD layout)")


if __name__ == "__main__":
    main()
