"""Baselines (analogue, constant velocity), probabilistic scores and plausibility counts on hand-built tracks."""

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod

from pipeline.evaluate.baselines import analogue_library, constant_velocity_tracks
from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.ensemble import energy_score_m, score_start
from pipeline.evaluate.plausibility import (
    plausibility_counts,
    summarise_plausibility,
    with_plausibility,
)
from pipeline.gail.toyworld import toy_route
from pipeline.geo import haversine_m
from pipeline.weather.isa import HPA_PER_INHG, field_pressure_altitude_m

G = Geod(ellps="WGS84")
ROUTE = toy_route()
DEST = ROUTE.destination
M_PER_DEG_LAT = 111_000.0


def line(lon0, lat0, course, n, spacing_m, alt0=9000.0, climb_m=0.0):
    lons, lats = [lon0], [lat0]
    for _ in range(n - 1):
        lo, la, _ = G.fwd(lons[-1], lats[-1], course, spacing_m)
        lons.append(lo)
        lats.append(la)
    return np.column_stack([lons, lats, alt0 + climb_m * np.arange(n)])


def frame(fid, xyz, t0=0.0, dt=5.0):
    return pd.DataFrame({"flight_id": fid, "step": np.arange(len(xyz)), "time_s": t0 + dt * np.arange(len(xyz)),
                         "lon_deg": xyz[:, 0], "lat_deg": xyz[:, 1], "alt_m": xyz[:, 2]})


# ---- analogue --------------------------------------------------------------------------------------------------

def test_analogue_picks_the_nearest_training_flight_and_starts_at_the_start_state():
    flights = {f"f{i}": line(DEST.lon_deg + 1.5, DEST.lat_deg - 0.3 + 0.3 * i, 270.0, 80, 1500.0, 9000.0 + 500 * i,
                             -40.0) for i in range(3)}
    train = pd.concat([frame(fid, xyz) for fid, xyz in flights.items()], ignore_index=True)
    lib = analogue_library(ROUTE, train, 9260.0, 304.8)
    target = flights["f1"]
    lo, la, _ = G.fwd(target[30, 0], target[30, 1], 0.0, 400.0)  # 400 m north and 30 m above f1's point 30
    start = np.array([lo, la, target[30, 2] + 30.0])
    track, fid = lib.forecast(start, 0.0)
    assert fid == "f1"
    assert np.allclose(track, target[31:] + (start - target[30]))
    assert haversine_m(track[0, 0], track[0, 1], start[0], start[1]) == pytest.approx(1500.0, rel=0.01)
    # elapsed time in the distance: the same state 150 s into the flight is f1's point 30; at 0 s it is not
    assert lib.nearest([target[30, 0]], [target[30, 1]], [target[30, 2]], [0.0])[0] == 80 + 30
    lib_t = analogue_library(ROUTE, train, 9260.0, 304.8, elapsed_scale_s=10.0)
    assert lib_t.nearest([target[30, 0]], [target[30, 1]], [target[30, 2]], [150.0])[0] == 80 + 30
    assert lib_t.nearest([target[30, 0]], [target[30, 1]], [target[30, 2]], [0.0])[0] != 80 + 30


def test_analogue_weighs_1000_ft_like_5_nm():
    a = line(DEST.lon_deg + 1.5, DEST.lat_deg, 270.0, 40, 1500.0, 9000.0)
    b = line(DEST.lon_deg + 1.5, DEST.lat_deg + 0.05, 270.0, 40, 1500.0, 10000.0)  # 5.6 km north, 1 km higher
    lib = analogue_library(ROUTE, pd.concat([frame("a", a), frame("b", b)], ignore_index=True), 9260.0, 304.8)
    assert lib.forecast(np.array([a[10, 0], a[10, 1], 9900.0]), 0.0)[1] == "b"   # 0.6 units from b, 3 from a
    assert lib.forecast(np.array([a[10, 0], a[10, 1], 9300.0]), 0.0)[1] == "a"


def test_analogue_never_continues_from_a_flight_end():
    xyz = line(DEST.lon_deg + 1.0, DEST.lat_deg, 270.0, 10, 1000.0)
    lib = analogue_library(ROUTE, frame("a", xyz), 9260.0, 304.8)
    track, _ = lib.forecast(xyz[-1], 0.0)  # the last point is not searched: its predecessor is continued
    assert len(track) == 1 and np.allclose(track[0], xyz[-1] + (xyz[-1] - xyz[-2]))
    with pytest.raises(ValueError, match="no training trajectories"):
        analogue_library(ROUTE, frame("a", xyz).iloc[:0], 9260.0, 304.8)


# ---- constant velocity -----------------------------------------------------------------------------------------

def cv_start(lon, lat, alt, course, gs, vrate):
    return pd.DataFrame({"lon_deg": [lon], "lat_deg": [lat], "alt_m": [alt], "course_deg": [course],
                         "gs_mps": [gs], "vrate_mps": [vrate]})


def test_constant_velocity_keeps_speed_and_great_circle_course_and_stops_at_the_floor():
    start = cv_start(DEST.lon_deg + 2.0, DEST.lat_deg + 0.5, 3000.0, 300.0, 200.0, -8.0)
    (track,) = constant_velocity_tracks(start, ROUTE, ROUTE.bbox.padded(0.25), 200, floor_m=DEST.elevation_m)
    pts = np.vstack([start[["lon_deg", "lat_deg", "alt_m"]].to_numpy(), track])
    az, back, dist = G.inv(pts[:-1, 0], pts[:-1, 1], pts[1:, 0], pts[1:, 1])
    assert np.allclose(dist, 1000.0, atol=1e-3)                                      # 200 m/s × 5 s each step
    turn = (np.asarray(az[1:]) - np.asarray(back[:-1]) - 180.0 + 180.0) % 360.0 - 180.0
    assert np.allclose(turn, 0.0, atol=1e-6)  # each step leaves on the course it arrived with: one great circle
    lo, la, _ = G.fwd(pts[0, 0], pts[0, 1], 300.0, 1000.0 * len(track))
    assert haversine_m(track[-1, 0], track[-1, 1], lo, la) < 1.0
    assert np.allclose(track[:5, 2], 3000.0 - 40.0 * np.arange(1, 6))              # −8 m/s
    assert track[:, 2].min() == 0.0  # held at sea level: the ground floor far from the aerodromes
    assert len(track) == 199 or not ROUTE.bbox.padded(0.25).contains(track[-1, 0], track[-1, 1])


def test_constant_velocity_stays_above_the_ground_floor_everywhere():
    import dataclasses

    from pipeline.airports import Airport
    from pipeline.forecast.ground import GroundFloor

    # leaving the destination eastward from 10 km, 100 m down per step: held at its field elevation within 30 km
    start = cv_start(DEST.lon_deg + 0.12, DEST.lat_deg, 1000.0, 90.0, 50.0, -20.0)
    (track,) = constant_velocity_tracks(start, ROUTE, ROUTE.bbox.padded(0.25), 300, floor_m=DEST.elevation_m)
    near = haversine_m(track[:, 0], track[:, 1], DEST.lon_deg, DEST.lat_deg) <= 30_000.0
    assert near.sum() > 20 and track[near, 2].min() == pytest.approx(DEST.elevation_m)
    assert track[~near, 2].min() == 0.0
    # a start just after take-off from a sea-level origin is not lifted to the destination's elevation
    origin = Airport("TOYO", "toy origin", DEST.lat_deg, DEST.lon_deg + 1.5, 5.0)
    route = dataclasses.replace(ROUTE, origin=origin)
    climb = cv_start(origin.lon_deg, origin.lat_deg, 60.0, 270.0, 80.0, 10.0)
    (track,) = constant_velocity_tracks(climb, route, route.bbox.padded(0.25), 20, floor_m=DEST.elevation_m)
    np.testing.assert_allclose(track[:, 2], 60.0 + 50.0 * np.arange(1, 20))
    dive = cv_start(origin.lon_deg, origin.lat_deg, 300.0, 0.0, 150.0, -30.0)
    (track,) = constant_velocity_tracks(dive, route, route.bbox.padded(0.25), 100, floor_m=DEST.elevation_m)
    assert (track[:, 2] >= GroundFloor.for_route(route).at(track[:, 0], track[:, 1])).all()
    assert track[:, 2].min() == 0.0 and track[:3, 2].min() == 5.0  # the origin's floor, then sea level


def test_constant_velocity_ends_on_arrival_and_on_leaving_the_region():
    az, _, d = G.inv(DEST.lon_deg + 1.0, DEST.lat_deg, DEST.lon_deg, DEST.lat_deg)
    toward = cv_start(DEST.lon_deg + 1.0, DEST.lat_deg, 5000.0, az, 150.0, 0.0)
    away = cv_start(DEST.lon_deg + 1.0, DEST.lat_deg, 5000.0, az + 180.0, 150.0, 0.0)
    region = ROUTE.bbox.padded(0.25)
    arrive, leave = constant_velocity_tracks(pd.concat([toward, away], ignore_index=True), ROUTE, region, 1000,
                                             floor_m=DEST.elevation_m)
    assert haversine_m(arrive[-1, 0], arrive[-1, 1], DEST.lon_deg, DEST.lat_deg) <= ROUTE.arrival_radius_m
    assert haversine_m(arrive[-2, 0], arrive[-2, 1], DEST.lon_deg, DEST.lat_deg) > ROUTE.arrival_radius_m
    assert len(arrive) == int(np.ceil((d - ROUTE.arrival_radius_m) / 750.0))
    assert not region.contains(leave[-1, 0], leave[-1, 1]) and region.contains(leave[-2, 0], leave[-2, 1])


# ---- probabilistic scores --------------------------------------------------------------------------------------

def ensemble(rng, n_runs, n_steps, sigma_cross_m, sigma_alt_m, bias_m=0.0):
    """Runs heading east along 40.5 N, 1 km per step, with i.i.d. north and altitude offsets per step."""
    base_lon = -1.0 + np.arange(1, n_steps + 1) * 1000.0 / (M_PER_DEG_LAT * np.cos(np.radians(40.5)))
    north = bias_m + rng.normal(0, sigma_cross_m, (n_runs, n_steps))
    alt = 8000.0 + rng.normal(0, sigma_alt_m, (n_runs, n_steps))
    return [np.column_stack([base_lon, 40.5 + north[r] / M_PER_DEG_LAT, alt[r]]) for r in range(n_runs)]


def scores_over_starts(seed, sigma_runs, sigma_actual=1000.0, n_starts=60, n_runs=100):
    """Mean scores over starts whose actual flight is drawn like the runs but with ``sigma_actual``; the runs'
    lengths (their ETAs) spread like the actual arrival when ``sigma_runs == sigma_actual``."""
    rng = np.random.default_rng(seed)
    rows = []
    start = np.array([-1.0, 40.5, 8000.0])
    for _ in range(n_starts):
        runs = ensemble(rng, n_runs, 120, sigma_runs, sigma_runs / 10)
        actual = ensemble(rng, 1, 120, sigma_actual, sigma_actual / 10)[0]
        row = score_start(runs, start, actual, 0.0, 0.0, 5.0, (0.5, 0.8, 0.9))
        lengths = np.round(rng.normal(100, 12 * sigma_runs / sigma_actual, n_runs)).astype(int)
        arrival = 5.0 * round(rng.normal(100, 12))
        eta = score_start([r[:n] for r, n in zip(runs, lengths, strict=True)], start, actual, 0.0, arrival, 5.0,
                          (0.5, 0.8, 0.9))
        rows.append({**row, **{k: v for k, v in eta.items() if k.startswith("eta_")}})
    return pd.DataFrame(rows).mean()


def test_calibrated_ensemble_covers_near_nominal_and_overconfident_below():
    calibrated = scores_over_starts(0, sigma_runs=1000.0)
    for q in ("50", "80", "90"):
        assert calibrated[f"lateral_cover_{q}"] == pytest.approx(int(q) / 100, abs=0.05), q
        assert calibrated[f"alt_cover_{q}"] == pytest.approx(int(q) / 100, abs=0.05), q
        assert calibrated[f"eta_cover_{q}"] == pytest.approx(int(q) / 100, abs=0.15), q
    assert calibrated["corridor_width_m"] == pytest.approx(2 * 1.2816 * 1000.0, rel=0.1)  # 10–90 % of N(0, 1 km)
    assert calibrated["eta_width_s"] == pytest.approx(2 * 1.2816 * 12 * 5.0, rel=0.2)
    narrow = scores_over_starts(0, sigma_runs=300.0)
    for q in ("50", "80", "90"):
        assert narrow[f"lateral_cover_{q}"] < int(q) / 100 - 0.3
        assert narrow[f"alt_cover_{q}"] < int(q) / 100 - 0.3
        assert narrow[f"eta_cover_{q}"] < int(q) / 100 - 0.2
    assert narrow["corridor_width_m"] < 0.4 * calibrated["corridor_width_m"]
    assert narrow["energy_score_m"] > calibrated["energy_score_m"]  # proper: the calibrated ensemble scores better


def test_energy_score_is_lower_for_a_sharper_correct_ensemble_and_is_the_distance_for_one_run():
    rng = np.random.default_rng(3)
    actual = ensemble(rng, 1, 50, 0.0, 0.0)[0]
    sharp = np.stack(ensemble(rng, 30, 50, 200.0, 20.0))
    broad = np.stack(ensemble(rng, 30, 50, 1500.0, 150.0))
    biased = np.stack(ensemble(rng, 30, 50, 200.0, 20.0, bias_m=3000.0))
    es = {k: energy_score_m(v, actual).mean() for k, v in (("sharp", sharp), ("broad", broad), ("biased", biased))}
    assert es["sharp"] < es["broad"] < es["biased"]
    one = actual.copy()
    one[:, 1] += 500.0 / M_PER_DEG_LAT
    one[:, 2] += 120.0
    assert energy_score_m(one[None], actual) == pytest.approx(np.hypot(500.0, 120.0), rel=0.01)
    row = score_start([one], np.array([-1.0, 40.5, 8000.0]), actual, 0.0, 250.0, 5.0, (0.8,))
    assert np.isnan(row["lateral_cover_80"]) and np.isnan(row["corridor_width_m"])
    assert row["energy_score_m"] == pytest.approx(np.hypot(500.0, 120.0), rel=0.01)


def test_the_fair_energy_score_does_not_reward_a_larger_ensemble_of_the_same_distribution():
    """Runs drawn like the actual flight: the plain energy score of 5 runs exceeds that of 60 by about the mean
    run-to-run distance × (1/10 − 1/120); the fair one is the same for both sizes; one run: both are the distance."""
    rng = np.random.default_rng(8)
    plain, fair = {5: [], 60: []}, {5: [], 60: []}
    for _ in range(300):
        actual = ensemble(rng, 1, 10, 1000.0, 100.0)[0]
        for m in (5, 60):
            runs = np.stack(ensemble(rng, m, 10, 1000.0, 100.0))
            plain[m].append(energy_score_m(runs, actual).mean())
            fair[m].append(energy_score_m(runs, actual, fair=True).mean())
    spread = 2 * 1000.0 / np.sqrt(np.pi) * 1.005  # E|X − X'| of N(0, 1 km) offsets (altitude adds ~0.5 %)
    assert np.mean(plain[5]) - np.mean(plain[60]) == pytest.approx(spread * (1 / 10 - 1 / 120), rel=0.25)
    assert np.mean(fair[5]) == pytest.approx(np.mean(fair[60]), rel=0.03)
    one = np.stack(ensemble(rng, 1, 10, 1000.0, 100.0))
    np.testing.assert_allclose(energy_score_m(one, actual, fair=True), energy_score_m(one, actual))


# ---- plausibility ----------------------------------------------------------------------------------------------

def predictions_of(tracks):
    rows = []
    for run, xyz in enumerate(tracks):
        f = frame("t1", xyz)
        rows.append(f.assign(setting="S", route=ROUTE.name, M=np.float32(0.0), run=run))
    return pd.concat(rows, ignore_index=True)


def test_plausibility_catches_an_underground_point_a_900_kt_step_a_dive_and_a_sharp_turn():
    cfg = EvaluationConfig()
    clean = line(DEST.lon_deg + 0.25, DEST.lat_deg, 270.0, 30, 1000.0, DEST.elevation_m + 300.0, -20.0)
    clean[:, 2] = np.maximum(clean[:, 2], DEST.elevation_m + 10.0)  # 4 m/s down to 10 m above the field
    underground = clean.copy()
    underground[20, 2] = DEST.elevation_m - 80.0                      # 18 m/s down and back: only the floor
    fast = np.vstack([clean[:10], line(*clean[9, :2], 270.0, 21, 1000.0, clean[9, 2])[1:]])
    lo, la, _ = G.fwd(fast[10:, 0], fast[10:, 1], np.full(20, 270.0), np.full(20, 1315.0))
    fast[10:, 0], fast[10:, 1] = lo, la                                # one step of 2315 m in 5 s ≈ 900 kt
    dive = clean.copy()
    dive[:, 2] = 5000.0
    dive[15:, 2] -= 200.0                                              # 40 m/s for one step, then level
    corner = np.vstack([clean[:10], line(*clean[9, :2], 0.0, 21, 1000.0, clean[9, 2])[1:]])  # 90° in 5 s
    corner[:, 2] = clean[9, 2]
    preds = predictions_of([clean, underground, fast, dive, corner])
    counts = plausibility_counts(preds, {ROUTE.name: ROUTE}, cfg).set_index("run")
    cols = ["n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate"]
    assert counts.loc[0, cols].tolist() == [0, 0, 0, 0]
    assert counts.loc[1, cols].tolist() == [1, 0, 0, 0]
    assert counts.loc[2, cols].tolist() == [0, 1, 0, 0]
    assert counts.loc[3, cols].tolist() == [0, 0, 1, 0]
    assert counts.loc[4, cols].tolist() == [0, 0, 0, 1]
    assert (counts["n_pred_points"] == 29).all()
    summary = summarise_plausibility(counts.reset_index()).iloc[0]
    assert summary["runs_violating"] == pytest.approx(4 / 5)
    assert summary["below_floor_per_1000_points"] == pytest.approx(1000.0 / (5 * 29))
    # the counts join the per-run metrics (M stored as float32 in the predictions, float64 in the metrics)
    metrics = pd.DataFrame({"setting": "S", "route": ROUTE.name, "flight_id": "t1", "M": 0.0, "run": range(5),
                            "rmse_3d_m": 1.0})
    joined = with_plausibility(metrics, counts.reset_index())
    assert joined["n_overspeed"].tolist() == [0, 0, 1, 0, 0]
    with pytest.raises(ValueError, match="without plausibility counts"):
        with_plausibility(metrics.assign(run=range(1, 6)), counts.reset_index())


def test_the_floor_is_the_fields_pressure_altitude_under_the_destination_qnh():
    assert field_pressure_altitude_m(600.0, 1013.25 / HPA_PER_INHG) == pytest.approx(600.0, abs=0.01)
    high = field_pressure_altitude_m(600.0, 1030.0 / HPA_PER_INHG)
    assert high == pytest.approx(600.0 - 16.75 * 8.4, abs=10.0)  # ≈ 8.4 m per hPa near the surface
    assert field_pressure_altitude_m(600.0, np.nan) == 600.0
    low = line(DEST.lon_deg + 0.1, DEST.lat_deg, 270.0, 5, 1000.0, DEST.elevation_m - 100.0)
    preds = predictions_of([low])
    cfg = EvaluationConfig()
    normal = plausibility_counts(preds, {ROUTE.name: ROUTE}, cfg)          # no QNH: the field elevation
    on_high_day = plausibility_counts(preds, {ROUTE.name: ROUTE}, cfg,
                                      {(ROUTE.name, "t1"): float(field_pressure_altitude_m(DEST.elevation_m, 30.42))})
    assert normal["n_below_floor"].iloc[0] == 4 and on_high_day["n_below_floor"].iloc[0] == 0
    assert plausibility_counts(preds, {ROUTE.name: ROUTE}, EvaluationConfig(floor_margin_m=150.0))[
        "n_below_floor"].iloc[0] == 0


def test_the_destinations_floor_holds_near_it_and_sea_level_elsewhere():
    far = line(DEST.lon_deg + 1.5, DEST.lat_deg, 270.0, 10, 1000.0, DEST.elevation_m - 100.0)
    counts = plausibility_counts(predictions_of([far]), {ROUTE.name: ROUTE}, EvaluationConfig())
    assert counts["n_below_floor"].iloc[0] == 0  # 125 km out: above sea level, the floor without terrain
    near = plausibility_counts(predictions_of([far]), {ROUTE.name: ROUTE}, EvaluationConfig(floor_radius_m=200_000.0))
    assert near["n_below_floor"].iloc[0] == 9


def test_a_point_below_the_ground_counts_anywhere_along_the_route():
    import dataclasses

    from pipeline.airports import Airport

    # 100 km from the destination (the floor was only checked within 30 km of it): 50 m above, 60 m below sea level
    lon0 = DEST.lon_deg + 100_000.0 / (111_320.0 * np.cos(np.radians(DEST.lat_deg)))
    above, below = (line(lon0, DEST.lat_deg, 0.0, 6, 1000.0, z) for z in (50.0, -60.0))
    counts = plausibility_counts(predictions_of([above, below]), {ROUTE.name: ROUTE}, EvaluationConfig())
    assert counts["n_below_floor"].tolist() == [0, 5]
    # near the route's origin its field elevation is the floor
    origin = Airport("TOYO", "toy origin", DEST.lat_deg, lon0, 400.0)
    with_origin = dataclasses.replace(ROUTE, origin=origin)
    counts = plausibility_counts(predictions_of([above, line(lon0, DEST.lat_deg, 0.0, 6, 1000.0, 380.0)]),
                                 {ROUTE.name: with_origin}, EvaluationConfig())
    assert counts["n_below_floor"].tolist() == [5, 0]  # 350 m below it; 20 m below, within the margin
