"""Re-timing forecast runs on the approach to the cluster's speed schedule."""

import numpy as np
import pandas as pd
import pytest

from pipeline.gail.rollout import RolloutResult
from pipeline.gail.toyworld import toy_route
from pipeline.geo import GEOD, haversine_m
from pipeline.predict.approach import (
    APPROACH_BANDS_M,
    approach_retimed,
    cluster_speed_schedule,
    result_on_approach,
    retimed,
    speed_schedule_mps,
    step_speeds,
)

DT_S = 5.0


def _inbound(route, distance_m: float, speeds_mps, bearing_deg: float = 270.0, alt0_m: float = 3000.0) -> np.ndarray:
    """A straight track towards the destination from ``distance_m`` out on ``bearing_deg`` (from the destination),
    one step per entry of ``speeds_mps``; (n + 1, 3) with its start first."""
    d = route.destination
    lon0, lat0, _ = GEOD.fwd(d.lon_deg, d.lat_deg, bearing_deg, distance_m)
    az_in = (bearing_deg + 180.0) % 360.0
    s = np.concatenate([[0.0], np.cumsum(np.asarray(speeds_mps, dtype=float) * DT_S)])
    lon, lat, _ = GEOD.fwd(np.full(s.size, lon0), np.full(s.size, lat0), np.full(s.size, az_in), s)
    alt = np.linspace(alt0_m, d.elevation_m + 300.0, s.size)
    return np.column_stack([lon, lat, alt])


NEAR_M = 10_000.0
"""Inside this distance to go the test tracks fly their near speed, beyond it their far speed."""


def _speed_profile(distance_m: np.ndarray, near_mps: float, far_mps: float) -> np.ndarray:
    return np.where(distance_m < NEAR_M, near_mps, far_mps)


def _track_with_profile(route, start_m: float, near_mps: float, far_mps: float, bearing_deg: float = 270.0):
    speeds, d = [], start_m
    while d > route.arrival_radius_m:
        v = float(_speed_profile(np.array([d]), near_mps, far_mps)[0])
        speeds.append(v)
        d -= v * DT_S
    return _inbound(route, start_m, speeds, bearing_deg)


def test_the_schedule_is_the_median_speed_per_band_of_distance_to_go():
    route = toy_route()
    tracks = [_track_with_profile(route, 60_000.0, 80.0 + k, 150.0 + k) for k in range(3)]
    schedule = speed_schedule_mps(tracks, route.destination, DT_S)
    assert schedule.shape == (len(APPROACH_BANDS_M) - 1,)
    lo, hi = np.asarray(APPROACH_BANDS_M[:-1]), np.asarray(APPROACH_BANDS_M[1:])
    near, far = (hi <= NEAR_M) & (lo >= route.arrival_radius_m), lo >= NEAR_M
    assert near.any() and far.any()
    np.testing.assert_allclose(schedule[near], 81.0, atol=1.0)
    np.testing.assert_allclose(schedule[far], 151.0, atol=1.0)
    assert np.isnan(schedule[0])  # nobody flies inside the arrival circle: no steps in the 0-5 km band
    s, d = step_speeds(tracks[0], route.destination, DT_S)
    assert s.shape == d.shape == (len(tracks[0]) - 1,) and (np.diff(d) < 0).all()
    assert np.isnan(speed_schedule_mps([], route.destination, DT_S)).all()


def test_runs_too_fast_on_the_approach_take_the_clusters_time_there_and_keep_their_path():
    """Runs that fly the last 10 km at 110 m/s where the cluster flies 80 take 110/80 as long there; beyond the
    last band nothing changes; each run keeps its geometry and its speed relative to the other runs."""
    route = toy_route()
    cluster = speed_schedule_mps([_track_with_profile(route, 60_000.0, 80.0, 150.0)], route.destination, DT_S)
    runs = [_track_with_profile(route, 60_000.0, 110.0 * f, 150.0 * f) for f in (0.95, 1.0, 1.05)]
    out = approach_retimed(runs, cluster, route.destination, DT_S)
    dest = route.destination
    for run, new in zip(runs, out, strict=True):
        assert len(new) > len(run) - 1  # it takes longer
        np.testing.assert_allclose(new[-1], run[-1], atol=1e-9)
        d_old = haversine_m(run[:, 0], run[:, 1], dest.lon_deg, dest.lat_deg)
        d_new = haversine_m(new[:, 0], new[:, 1], dest.lon_deg, dest.lat_deg)
        n_far = int((d_old[1:] > APPROACH_BANDS_M[-1] + 2_000.0).sum())
        np.testing.assert_allclose(new[:n_far], run[1:n_far + 1], atol=1e-9)  # untouched before the bands
        # the path is the same: every new point lies on the old track, its altitude the old one there
        np.testing.assert_allclose(new[:, 2], np.interp(-d_new, -d_old, run[:, 2]), atol=1.0)
    s, d = step_speeds(np.vstack([runs[1][:1], out[1]]), route.destination, DT_S)
    assert np.median(s[(d < NEAR_M - 500.0) & (d > route.arrival_radius_m + 500.0)]) == pytest.approx(80.0, rel=0.03)
    assert np.median(s[(d > NEAR_M + 500.0) & (d < APPROACH_BANDS_M[-1] - 500.0)]) == pytest.approx(150.0, rel=0.03)
    # the runs' order in speed is kept: the faster run still arrives first
    assert len(out[2]) < len(out[1]) < len(out[0])


def test_a_band_without_enough_steps_keeps_the_runs_timing():
    route = toy_route()
    runs = [_track_with_profile(route, 60_000.0, 110.0, 150.0)]
    empty = np.full(len(APPROACH_BANDS_M) - 1, np.nan)
    out = approach_retimed(runs, empty, route.destination, DT_S)
    np.testing.assert_allclose(out[0], runs[0][1:], atol=1e-9)
    # a factor beyond the limits is clipped: 4× too fast takes twice as long, not four times
    slow = np.full(len(APPROACH_BANDS_M) - 1, 110.0 / 4.0)
    out = approach_retimed(runs, slow, route.destination, DT_S)
    s, d = step_speeds(np.vstack([runs[0][:1], out[0]]), route.destination, DT_S)
    assert np.median(s[(d < NEAR_M - 500.0) & (d > route.arrival_radius_m + 500.0)]) == pytest.approx(55.0, rel=0.03)


def test_retimed_resamples_every_step_and_ends_on_the_last_point():
    track = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    out = retimed(track, np.full(4, 2 * DT_S), DT_S)  # every step twice as long
    np.testing.assert_allclose(out[:, 0], np.arange(1, 9) * 0.5)
    out = retimed(track, np.full(4, 0.5 * DT_S), DT_S)  # twice as fast: every other point
    np.testing.assert_allclose(out[:, 0], [2.0, 4.0])


def test_result_on_approach_retimes_each_starts_runs_and_keeps_outcomes():
    route = toy_route()
    schedule = speed_schedule_mps([_track_with_profile(route, 40_000.0, 80.0, 120.0)], route.destination, DT_S)
    runs = [_track_with_profile(route, 40_000.0, 100.0, 120.0), _track_with_profile(route, 40_000.0, 105.0, 120.0)]
    n = max(len(r) for r in runs)
    pos = np.full((2, n, 3), np.nan)
    for i, r in enumerate(runs):
        pos[i, :len(r)] = r
    res = RolloutResult(pos, np.array([len(r) for r in runs]), np.array([1, 3], dtype=np.int8), np.zeros(2))
    out = result_on_approach(res, route, 2, [schedule])
    assert (out.outcome == res.outcome).all() and (out.time_s == res.time_s).all()
    expected = approach_retimed(runs, schedule, route.destination, DT_S)
    for i in range(2):
        assert out.lengths[i] == len(expected[i]) + 1 > res.lengths[i]
        np.testing.assert_allclose(out.positions[i, 0], pos[i, 0])  # the start stays
        np.testing.assert_allclose(out.positions[i, 1:out.lengths[i]], expected[i])
        assert np.isnan(out.positions[i, out.lengths[i]:]).all()
    kept = result_on_approach(res, route, 2, [None])
    np.testing.assert_allclose(np.nan_to_num(kept.positions), np.nan_to_num(pos))
    with pytest.raises(ValueError, match="starts"):
        result_on_approach(res, route, 1, [schedule])


def test_cluster_schedule_reads_the_named_flights_only():
    route = toy_route()
    rows = []
    for fid, near in (("a", 80.0), ("b", 82.0), ("c", 140.0)):
        t = _track_with_profile(route, 60_000.0, near, 150.0)
        rows.append(pd.DataFrame({"flight_id": fid, "step": np.arange(len(t)), "lon_deg": t[:, 0],
                                  "lat_deg": t[:, 1], "alt_m": t[:, 2]}))
    table = pd.concat(rows).sample(frac=1.0, random_state=0)  # row order must not matter
    ab = cluster_speed_schedule(table, {"a", "b"}, route)
    assert 79.0 < ab[1] < 82.5  # a's and b's steps, not c's
    assert cluster_speed_schedule(table, {"c"}, route)[1] == pytest.approx(140.0, rel=0.01)


def test_missing_bands_names_the_bands_without_a_speed():
    from pipeline.predict.approach import missing_bands

    assert missing_bands(np.array([70.0, 80.0, 90.0, 95.0])) == []
    assert missing_bands(np.array([np.nan, 80.0, np.nan, 95.0])) == ["0–5 km", "10–15 km"]
