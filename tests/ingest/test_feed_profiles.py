"""The ingest's target on every feed profile of one tiny world (seed 0): read → select → clean → 5 s resample keeps
≥ 95 % of the complete landings per runway direction and nothing else, its trajectories are flyable (no 5 s step
above 320 m/s, no vertical rate above 60 m/s), and the same flight lies within 300 m of itself across profiles.

Lateral distance, precisely: for each flight kept in both the default and the other profile (same icao24, last
points within 10 min), the median over the default trajectory's points inside the other's time span of the
distance to the other trajectory's polyline; then the median over the flights. 300 m is what the physics allows:
both are the same truth with 6–55 m noise, and 20–60 s sampling cuts the corners of turns only.
"""

from __future__ import annotations

import pytest

from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.feed_score import cross_profile, ingest_world, profile_scores

FEEDS = ("default", "tracking_export", "adsb_noisy", "merged")
MIN_KEPT_SHARE = 0.95
MAX_STEP_MPS = 320.0
MAX_VRATE_MPS = 60.0
MAX_MEDIAN_LATERAL_M = 300.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for feed in FEEDS:
        root = tmp_path_factory.mktemp(f"ingest_{feed}")
        generate_world(root, WorldSpec.tiny(seed=0, feed=feed))
        out[feed] = ingest_world(root)
    return out


@pytest.mark.parametrize("feed", FEEDS)
def test_complete_landings_are_kept_per_runway_direction_and_nothing_else(runs, feed):
    s = profile_scores(runs[feed])
    per = s["per_runway"]
    assert (per["complete"] >= 5).all(), per
    assert (per["kept_share"] >= MIN_KEPT_SHARE).all(), per.to_string()
    assert s["false_keeps"] == 0, runs[feed].scores["wrongly_kept"][["flight_id", "truth_id", "truth_kind"]]


@pytest.mark.parametrize("feed", FEEDS)
def test_kept_trajectories_are_flyable(runs, feed):
    s = profile_scores(runs[feed])
    assert s["max_step_mps"] <= MAX_STEP_MPS, s["max_step_mps"]
    assert s["max_vrate_mps"] <= MAX_VRATE_MPS, s["max_vrate_mps"]


@pytest.mark.parametrize("feed", FEEDS[1:])
def test_the_same_flights_are_kept_and_lie_close_to_the_default(runs, feed):
    c = cross_profile(runs["default"], runs[feed])
    kept_default = int((runs["default"].summary["status"] == "kept").sum())
    assert c["matched"]["same_truth"].all()
    assert len(c["matched"]) >= MIN_KEPT_SHARE * kept_default, (len(c["matched"]), kept_default)
    assert c["median_lateral_m"] <= MAX_MEDIAN_LATERAL_M, c["median_lateral_m"]
