"""Cleaning (spikes, stale positions) and exact-Δt constant-velocity resampling (paper §5.1)."""

import numpy as np
import pandas as pd
import pytest

from pipeline.ingest.clean import clean_flights, smooth_local_quadratic
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.quality import check_trajectories
from pipeline.ingest.resample import TRAJECTORY_COLUMNS, resample_flights

T0 = 1459472401.7  # not a multiple of 5 s


def flight_points(fid, t, lon, lat, alt, route="R"):
    return pd.DataFrame({"flight_id": fid, "route": route, "time_s": t, "lon_deg": lon, "lat_deg": lat, "alt_m": alt})


def constant_velocity(fid, n, rng, t0=T0):
    t = t0 + np.cumsum(np.r_[0.0, rng.uniform(2.0, 9.0, n - 1)])  # irregular sampling
    return flight_points(fid, t, 2.0 - 1e-4 * (t - t0), 41.3 - 6e-5 * (t - t0), 300.0 + 8.0 * (t - t0))


@pytest.mark.parametrize("dt_s", [5.0, 4.0, 10.0])
def test_resampling_is_exact_on_constant_velocity_and_spacing_is_exactly_dt(dt_s):
    rng = np.random.default_rng(1)
    pts = pd.concat([constant_velocity("a", 200, rng), constant_velocity("b", 50, rng, t0=T0 + 77.3)], ignore_index=True)
    traj = resample_flights(pts, {"R": dt_s})
    assert tuple(traj.columns) == TRAJECTORY_COLUMNS
    for fid, g in traj.groupby("flight_id"):
        t = g["time_s"].to_numpy()
        assert np.array_equal(t, t[0] + g["step"].to_numpy() * dt_s)  # exactly, not approximately
        assert np.all(np.diff(t) == dt_s)
        assert t[0] % dt_s == 0.0
        raw = pts[pts["flight_id"] == fid]
        assert raw["time_s"].iloc[0] <= t[0] < raw["time_s"].iloc[0] + dt_s and t[-1] <= raw["time_s"].iloc[-1]
        np.testing.assert_allclose(g["lon_deg"], 2.0 - 1e-4 * (t - raw["time_s"].iloc[0]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(g["lat_deg"], 41.3 - 6e-5 * (t - raw["time_s"].iloc[0]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(g["alt_m"], 300.0 + 8.0 * (t - raw["time_s"].iloc[0]), rtol=0, atol=1e-7)
    ok, details = check_trajectories(traj, {"R": dt_s}, 1e-6)
    assert ok, details


def test_cleaning_keeps_constant_velocity_exact_through_the_smoother():
    rng = np.random.default_rng(2)
    pts = constant_velocity("a", 300, rng)
    cleaned, reasons = clean_flights(pts, IngestConfig())
    assert not reasons
    np.testing.assert_allclose(cleaned["lon_deg"], pts["lon_deg"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(cleaned["alt_m"], pts["alt_m"], rtol=0, atol=1e-7)


def test_smoother_reproduces_constant_acceleration_and_reduces_noise():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(3, 6, 500))
    x = 0.5 * 0.02 * t**2 - 3.0 * t
    codes = np.zeros(t.size, dtype=np.int64)
    (xs,) = smooth_local_quadratic(t, [x], codes, 7)
    np.testing.assert_allclose(xs, x, rtol=1e-10, atol=1e-6)
    noise = rng.normal(0, 1.0, t.size)
    (ns,) = smooth_local_quadratic(t, [noise], codes, 7)
    assert ns[10:-10].std() < 0.75 * noise.std()


def test_spikes_stale_positions_and_missing_altitudes_are_removed():
    rng = np.random.default_rng(4)
    pts = constant_velocity("a", 300, rng)
    truth = pts.copy()
    spikes = [40, 41, 150]  # a two-point and a single-point altitude spike (+1200 m, −900 m)
    pts.loc[[40, 41], "alt_m"] += 1200.0
    pts.loc[150, "alt_m"] -= 900.0
    stale = [80, 81, 82]  # the feed repeats position 79 three times, then jumps
    pts.loc[stale, ["lon_deg", "lat_deg"]] = pts.loc[79, ["lon_deg", "lat_deg"]].to_numpy()
    pos_spike = 200
    pts.loc[pos_spike, "lat_deg"] += 0.3
    pts.loc[230, "alt_m"] = np.nan
    cleaned, reasons = clean_flights(pts, IngestConfig())
    assert reasons == {"altitude_spike": 3, "stale_position": 3, "position_spike": 1, "missing_altitude": 1}
    kept = cleaned["time_s"].to_numpy()
    removed = set(np.round(truth["time_s"].to_numpy()[spikes + stale + [pos_spike, 230]], 6))
    assert removed.isdisjoint(np.round(kept, 6))
    traj = resample_flights(cleaned, {"R": 5.0})
    exp_lon = np.interp(traj["time_s"], truth["time_s"], truth["lon_deg"])
    exp_alt = np.interp(traj["time_s"], truth["time_s"], truth["alt_m"])
    np.testing.assert_allclose(traj["lon_deg"], exp_lon, atol=1e-10)
    np.testing.assert_allclose(traj["alt_m"], exp_alt, atol=1e-6)


def test_flights_too_short_after_cleaning_are_counted():
    pts = flight_points("x", T0 + np.arange(3) * 4.0, [1.0, 1.0, 1.0], [40.0, 40.0, 40.0], [1000.0, 1000.0, np.nan])
    cleaned, reasons = clean_flights(pts, IngestConfig())
    assert cleaned.empty and reasons["flights_too_short_after_cleaning"] == 1
    assert resample_flights(cleaned, {"R": 5.0}).empty


def test_quality_gate_rejects_wrong_spacing_and_schema():
    rng = np.random.default_rng(5)
    traj = resample_flights(constant_velocity("a", 50, rng), {"R": 5.0})
    bad = traj.copy()
    bad.loc[10, "time_s"] += 0.5
    ok, details = check_trajectories(bad, {"R": 5.0}, 1e-6)
    assert not ok and "deviates" in details["problems"][0]
    ok, details = check_trajectories(traj.drop(columns="alt_m"), {"R": 5.0}, 1e-6)
    assert not ok and "columns" in details["problems"][0]
