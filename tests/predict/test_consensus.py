"""The DTW consensus of single-track forecasts."""

import numpy as np
import pytest

from pipeline.geo import GEOD
from pipeline.predict.consensus import consensus_track
from pipeline.predict.tracks import mean_track


def _line(lat0_deg, speed_mps, n, alt0=9000.0):
    lon, lat, _ = GEOD.fwd(np.full(n, -3.0), np.full(n, lat0_deg), np.full(n, 90.0), speed_mps * 5.0 * np.arange(1, n + 1))
    return np.column_stack([lon, lat, np.linspace(alt0, alt0 - 3000.0, n)])


def test_identical_members_give_the_reference():
    ref = _line(40.0, 200.0, 50)
    assert np.allclose(consensus_track(ref, [ref.copy(), ref.copy()], [0.3, 0.2], 0.5), ref, atol=1e-12)


def test_the_same_path_flown_at_another_speed_is_averaged_across_track_not_along_it():
    ref = _line(40.0, 200.0, 60)  # 60 km east at 200 m/s
    north = _line(40.009, 240.0, 50)  # ~1 km north, the same 60 km flown faster
    cons = consensus_track(ref, [north], [0.5], 0.5)
    assert cons.shape == ref.shape  # the reference's points, so its timing
    _, _, offset_m = GEOD.inv(ref[:, 0], ref[:, 1], cons[:, 0], cons[:, 1])
    assert np.median(offset_m) == pytest.approx(500.0, abs=60.0)  # halfway across the ~1 km
    assert np.allclose(cons[:, 2], ref[:, 2], atol=80.0)  # the same descent profile, aligned
    # the per-step mean at equal times is off along the track instead (the faster member is ahead)
    m = mean_track([ref, north])
    _, _, along = GEOD.inv(ref[30:40, 0], ref[30:40, 1], m[30:40, 0], m[30:40, 1])
    assert np.median(along) > 2000.0


def test_weights_must_be_a_distribution():
    ref = _line(40.0, 200.0, 10)
    with pytest.raises(ValueError, match="sum to 1"):
        consensus_track(ref, [ref], [0.6], 0.6)
    with pytest.raises(ValueError, match="weights"):
        consensus_track(ref, [ref, ref], [0.5], 0.5)
    with pytest.raises(ValueError, match="NaN"):
        consensus_track(ref, [np.full((3, 3), np.nan)], [0.5], 0.5)


def test_the_runs_weigh_in_the_consensus_timing_more_the_longer_the_flight_left():
    from pipeline.predict.consensus import runs_eta_weight

    assert runs_eta_weight(0.0, 1800.0) == 0.0
    assert runs_eta_weight(1800.0, 1800.0) == pytest.approx(0.5)
    assert runs_eta_weight(3600.0, 1800.0) == pytest.approx(0.8)
    w = [runs_eta_weight(t, 900.0) for t in (60.0, 600.0, 1800.0, 3600.0)]
    assert w == sorted(w) and w[-1] < 1.0
    with pytest.raises(ValueError, match="eta_half_s"):
        runs_eta_weight(600.0, 0.0)


def test_the_timed_consensus_keeps_its_path_and_arrives_at_the_weighted_arrival():
    from pipeline.predict.consensus import timed_consensus

    start = np.array([-3.0, 40.0, 9000.0])
    track = _line(40.0, 200.0, 60)  # 60 steps of 1 km east, descending 3 km
    runs = [36, 40, 40, 44, 90]  # median 40
    out = timed_consensus(start, track, runs, eta_half_s=300.0, dt_s=5.0)  # τ = 300 s: weight 1/2
    assert len(out) == 50  # round(0.5 · 40 + 0.5 · 60)
    np.testing.assert_allclose(out[-1], track[-1], atol=1e-9)  # it still ends where the track ends
    path = np.vstack([start, track])
    on_path_lat = np.interp(out[:, 0], path[:, 0], path[:, 1])
    assert np.abs(out[:, 1] - on_path_lat).max() < 1e-9  # on the track's path
    _, _, step = GEOD.inv(out[:-1, 0], out[:-1, 1], out[1:, 0], out[1:, 1])
    np.testing.assert_allclose(step, 1000.0 * 60 / 50, rtol=2e-3)  # flown uniformly faster: 60 km in 50 steps
    np.testing.assert_allclose(np.diff(out[:, 2]), np.diff(out[:, 2]).mean(), atol=1e-6)  # the same descent profile
    same = timed_consensus(start, track, runs, eta_half_s=1e9, dt_s=5.0)  # the runs weigh nothing: unchanged
    np.testing.assert_array_equal(same, track)
    slower = timed_consensus(start, track, [120] * 5, eta_half_s=1e-3, dt_s=5.0)  # the runs weigh all
    assert len(slower) == 120 and np.allclose(slower[-1], track[-1])
    with pytest.raises(ValueError, match="empty track"):
        timed_consensus(start, track[:0], runs, 300.0, 5.0)
    with pytest.raises(ValueError, match="no runs"):
        timed_consensus(start, track, [], 300.0, 5.0)
