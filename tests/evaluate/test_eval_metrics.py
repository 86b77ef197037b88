"""Accuracy measures on hand-built trajectories (paper §5.1; Gong & McNally signs)."""

import numpy as np
import pytest
from pyproj import Geod

from pipeline.evaluate.matching import dtw_match
from pipeline.evaluate.metrics import point_errors, score_predictions
from pipeline.geo import course_deg

G = Geod(ellps="WGS84")


def straight_track(lon0, lat0, course, n, spacing_m, alt_m=9000.0):
    lons, lats = [lon0], [lat0]
    for _ in range(n - 1):
        lo, la, _ = G.fwd(lons[-1], lats[-1], course, spacing_m)
        lons.append(lo)
        lats.append(la)
    return np.column_stack([lons, lats, np.full(n, alt_m)])


def shifted(track, az_deg, dist_m):
    lo, la, _ = G.fwd(track[:, 0], track[:, 1], np.full(len(track), az_deg), np.full(len(track), dist_m))
    return np.column_stack([lo, la, track[:, 2]])


def score(pred, actual, dt_s=5.0, t_start=0.0, **kw):
    t_arrival = t_start + dt_s * len(actual)
    return score_predictions([pred], [actual], [0], [t_start], [t_arrival], dt_s, **kw).iloc[0]


def test_point_errors_reference_case():
    # the along/cross-track definition's reference case: westbound, prediction 1 km ahead and 500 m north, 30 m above
    lon_t, lat_t = np.array([-2.0]), np.array([40.5])
    lo, la, _ = G.fwd(lon_t, lat_t, [270.0], [1000.0])
    lo, la, _ = G.fwd(lo, la, [0.0], [500.0])
    e = point_errors(lo, la, [9030.0], lon_t, lat_t, [9000.0], [270.0])
    assert e["ate_m"][0] == pytest.approx(1000.2, abs=1.0)
    assert e["cte_m"][0] == pytest.approx(499.4, abs=1.0)  # north of a westbound course is its right
    assert e["ve_m"][0] == pytest.approx(30.0)


@pytest.mark.parametrize("matching", ["dtw", "time"])
def test_identical_trajectories_give_zero(matching):
    actual = straight_track(1.5, 41.2, 245.0, 60, 600.0)
    actual[:, 2] = np.linspace(3000, 9000, 60)
    row = score(actual.copy(), actual, matching=matching)
    for col in ("rmse_lon_m", "rmse_lat_m", "rmse_alt_m", "rmse_3d_m", "ate_mean_m", "cte_mean_m",
                "ve_mean_m", "ate_abs_mean_m", "cte_abs_mean_m", "eta_error_s", "dtw_mean_m"):
        assert abs(row[col]) < 1e-6, col


@pytest.mark.parametrize("course", [245.0, 10.0, 120.0])
def test_prediction_one_km_ahead(course):
    # points 5 km apart, so the DTW match of each predicted point is its own actual point
    actual = straight_track(1.0, 40.8, course, 30, 5000.0)
    pred = shifted(actual, course, 1000.0)
    row = score(pred, actual)
    assert row["ate_mean_m"] == pytest.approx(1000.0, abs=5.0)
    assert abs(row["cte_mean_m"]) < 5.0
    assert row["rmse_3d_m"] == pytest.approx(1000.0, abs=5.0)
    behind = score(shifted(actual, course + 180.0, 1000.0), actual)
    assert behind["ate_mean_m"] == pytest.approx(-1000.0, abs=5.0)
    assert behind["ate_abs_mean_m"] == pytest.approx(1000.0, abs=5.0)


@pytest.mark.parametrize("course", [0.0, 90.0, 245.0])
def test_prediction_to_the_right_has_positive_cte(course):
    actual = straight_track(0.0, 40.5, course, 40, 600.0)
    right = score(shifted(actual, course + 90.0, 800.0), actual)
    left = score(shifted(actual, course - 90.0, 800.0), actual)
    assert right["cte_mean_m"] == pytest.approx(800.0, abs=5.0)
    assert left["cte_mean_m"] == pytest.approx(-800.0, abs=5.0)
    assert abs(right["ate_mean_m"]) < 5.0
    assert right["cte_abs_mean_m"] == pytest.approx(800.0, abs=5.0)


def test_lon_lat_rmse_split_by_direction():
    actual = straight_track(-1.0, 40.5, 0.0, 40, 600.0)  # northbound: an eastward offset is pure longitude
    row = score(shifted(actual, 90.0, 700.0), actual)
    assert row["rmse_lon_m"] == pytest.approx(700.0, abs=3.0)
    assert row["rmse_lat_m"] < 3.0


def test_vertical_error_sign_and_eta():
    actual = straight_track(-1.0, 40.5, 200.0, 40, 600.0)
    pred = actual.copy()
    pred[:, 2] += 150.0
    pred = np.vstack([pred, pred[-1:], pred[-1:], pred[-1:]])  # three extra steps: 15 s late
    row = score(pred, actual, t_start=1000.0)
    assert row["ve_mean_m"] == pytest.approx(150.0)
    assert row["rmse_alt_m"] == pytest.approx(150.0)
    assert row["eta_error_s"] == pytest.approx(15.0)
    early = score(actual[:-4], actual, t_start=1000.0)
    assert early["eta_error_s"] == pytest.approx(-20.0)
    assert early["eta_abs_error_s"] == pytest.approx(20.0)


def test_course_actual_option_agrees_on_parallel_tracks():
    actual = straight_track(0.5, 40.2, 300.0, 30, 600.0)
    pred = shifted(actual, 30.0, 500.0)  # right of a 300° course
    a = score(pred, actual, course="actual")
    p = score(pred, actual, course="predicted")
    assert a["cte_mean_m"] == pytest.approx(p["cte_mean_m"], abs=2.0)
    assert a["cte_mean_m"] == pytest.approx(500.0, abs=5.0)


def test_course_deg_handles_many_tracks_and_stationary_points():
    t1 = straight_track(0.0, 40.0, 90.0, 4, 1000.0)
    t2 = straight_track(0.0, 40.0, 180.0, 3, 1000.0)
    t2 = np.vstack([t2[:1], t2])  # leading stationary point
    lon = np.concatenate([t1[:, 0], t2[:, 0]])
    lat = np.concatenate([t1[:, 1], t2[:, 1]])
    c = course_deg(lon, lat, [0, 4])
    assert np.allclose(c[:4] % 360, 90.0, atol=0.1)
    assert np.allclose(c[4:] % 360, 180.0, atol=0.1)


def brute_force_dtw_cost(a, b):
    n, m = len(a), len(b)
    cost = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            acc[i + 1, j + 1] = cost[i, j] + min(acc[i, j], acc[i, j + 1], acc[i + 1, j])
    return acc[n, m]


def test_dtw_match_is_optimal_and_maps_time_shifts():
    rng = np.random.default_rng(3)
    a = np.cumsum(rng.normal(size=(25, 3)), axis=0)
    b = np.cumsum(rng.normal(size=(31, 3)), axis=0)
    from dtaidistance import dtw_ndim

    path, dist = dtw_ndim.warping_path(a, b, use_c=True, include_distance=True)
    assert dist**2 == pytest.approx(brute_force_dtw_cost(a, b))
    j, mean_d = dtw_match(a, b)
    assert len(j) == len(a) and j[0] == 0 and j[-1] == len(b) - 1 and np.all(np.diff(j) >= 0)
    # a dense track delayed by 4 samples: interior points match 4 steps earlier
    base = np.column_stack([np.arange(100.0) * 600.0, np.zeros(100), np.zeros(100)])
    delayed = np.vstack([np.repeat(base[:1], 4, axis=0), base[:-4]])
    j, _ = dtw_match(delayed, base)
    assert np.all(j[10:-10] == np.arange(10, 90) - 4)


def test_bad_input_is_rejected():
    actual = straight_track(0.0, 40.0, 90.0, 5, 1000.0)
    bad = actual.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="prediction 0"):
        score(bad, actual)
    with pytest.raises(ValueError, match="matching"):
        score(actual, actual, matching="nearest")
