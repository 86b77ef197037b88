"""The ingest chain on one synthetic world per feed profile (same seed, same flights), against the default profile.

For each profile (``default``, ``tracking_export``, ``adsb_noisy``, ``merged``) the world is generated, then read →
``select_route_flights`` → ``clean_flights`` → resampled to 5 s (as the ingest assets do, default
``IngestConfig``). Printed per profile:

* the share of the generator's complete landings kept per runway direction, and the kept segments that are not a
  complete flight (false keeps), with the statuses of the missed landings' segments;
* the largest step speed and vertical rate between consecutive points of the kept 5 s trajectories;
* against the default: the kept flights matched (same icao24, last points within 10 min) and the median lateral
  distance: for each matched flight, the median over the default trajectory's points inside the other's time
  span of the distance to the other trajectory's polyline, then the median (and 90th percentile) over flights.

The target the ingest is built to meet (``tests/ingest/test_feed_profiles.py``): ≥ 95 % kept per runway direction in
every profile, no false keep, no step above 320 m/s or vertical rate above 60 m/s, median lateral ≤ 300 m.

Usage: ``python bench/feed_profiles.py [--seed 0] [--world tiny|paper] [--root DIR]`` (worlds are generated into
DIR/<profile> unless they exist there; default: a temporary directory).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.feed_score import cross_profile, ingest_world, profile_scores
from pipeline.synth.spec import FEEDS


def _missed(run) -> Counter:
    """Statuses of the segments of complete landings that were not kept ('unseen': no segment at all)."""
    tid = run.scores["truth_id"]
    complete = set(run.truth.loc[run.truth["is_complete"], "flight_id"])
    kept = set(tid[run.summary["status"] == "kept"].dropna())
    out = Counter()
    for fid in sorted(complete - kept):
        statuses = run.summary.loc[tid == fid, "status"]
        out.update(statuses.tolist() if len(statuses) else ["unseen"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", choices=("tiny", "paper"), default="tiny",
                    help="tiny: 3 days, 40 LEBL→LEMD flights; paper: April 2016, 528 flights")
    ap.add_argument("--root", type=Path, default=None)
    args = ap.parse_args()
    root = args.root or Path(tempfile.mkdtemp(prefix="feed-profiles-"))
    base = WorldSpec.tiny(seed=args.seed) if args.world == "tiny" else WorldSpec(seed=args.seed)
    runs, timing = {}, {}
    for feed in FEEDS:
        out = root / feed
        t = time.perf_counter()
        if not (out / "truth" / "flights.parquet").exists():
            generate_world(out, replace(base, feed=feed))
        t_gen = time.perf_counter() - t
        t = time.perf_counter()
        runs[feed] = ingest_world(out)
        timing[feed] = (t_gen, time.perf_counter() - t)
    print(f"worlds under {root} ({args.world}, seed {args.seed})\n")
    print("profile           runway  complete  kept  share   false  max step m/s  max vrate m/s  matched  "
          "median lateral m  p90 m   gen s  ingest s")
    scores = {feed: profile_scores(run) for feed, run in runs.items()}
    cross = {feed: cross_profile(runs["default"], runs[feed]) for feed in FEEDS[1:]}
    for feed in FEEDS:
        s, c = scores[feed], cross.get(feed)
        for k, r in s["per_runway"].iterrows():
            head = (f"{feed:16s}  {r['config'][0]}/{r['runway']:3s}  {r['complete']:8d}  {r['kept']:4d}  "
                    f"{r['kept_share']:5.1%}")
            if k == 0:
                lat = (f"{len(c['matched']):7d}  {c['median_lateral_m']:16.1f}  {c['p90_lateral_m']:6.1f}" if c
                       else f"{'—':>7s}  {'—':>16s}  {'—':>6s}")
                print(f"{head}  {s['false_keeps']:6d}  {s['max_step_mps']:12.1f}  {s['max_vrate_mps']:13.1f}  {lat}"
                      f"  {timing[feed][0]:6.1f}  {timing[feed][1]:8.1f}")
            else:
                print(head)
        missed = _missed(runs[feed])
        if missed:
            print(f"{'':16s}  missed landings' segments: {dict(missed)}")
    print("\ntarget: share ≥ 95.0 % per runway, 0 false keeps, max step ≤ 320 m/s, max vrate ≤ 60 m/s, "
          "median lateral ≤ 300 m")
    fails = []
    for feed in FEEDS:
        s = scores[feed]
        if (s["per_runway"]["kept_share"] < 0.95).any():
            fails.append(f"{feed}: kept share")
        if s["false_keeps"]:
            fails.append(f"{feed}: false keeps")
        if not s["max_step_mps"] <= 320.0 or not s["max_vrate_mps"] <= 60.0:
            fails.append(f"{feed}: step speed / vertical rate")
        if feed in cross and not cross[feed]["median_lateral_m"] <= 300.0:
            fails.append(f"{feed}: lateral distance")
    print("misses: " + ("; ".join(fails) if fails else "none"))


if __name__ == "__main__":
    main()
