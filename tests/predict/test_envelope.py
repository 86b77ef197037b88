"""Re-flying tracks within the kinematic envelope, checked by the evaluation's own plausibility checks."""

import numpy as np
import pytest

from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.plausibility import point_violations
from pipeline.gail.toyworld import toy_route
from pipeline.geo import GEOD, east_north_m
from pipeline.predict.envelope import KinematicEnvelope, fly_within

DT_S = 5.0


def _violations(start, points, route, floor_m=None):
    """Per-check counts of the plausibility checks over tracks start + points (NaN rows dropped)."""
    cfg = EvaluationConfig()
    totals = dict.fromkeys(("n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate"), 0)
    for s, p in zip(start, points, strict=True):
        p = p[np.isfinite(p).all(axis=1)]
        xyz = np.vstack([s[None], p])
        first = np.zeros(len(xyz), dtype=bool)
        first[0] = True
        v = point_violations(xyz[:, 0], xyz[:, 1], xyz[:, 2], DT_S * np.arange(len(xyz)), first, route, cfg, floor_m)
        for k in totals:
            totals[k] += int(v[k].sum())
    return totals


def _straight(lon0, lat0, alt0, az_deg, speed_mps, climb_mps, n):
    lon, lat, _ = GEOD.fwd(np.full(n, lon0), np.full(n, lat0), np.full(n, az_deg), speed_mps * DT_S * np.arange(1, n + 1))
    return np.column_stack([lon, lat, alt0 + climb_mps * DT_S * np.arange(1, n + 1)])


def test_a_feasible_track_is_flown_as_it_is():
    route = toy_route()
    start = np.array([[-3.0, 40.0, 8000.0]])
    track = _straight(-3.0, 40.0, 8000.0, 60.0, 220.0, -8.0, 80)[None]
    flown = fly_within(start, track, DT_S, KinematicEnvelope())
    assert np.allclose(flown, track, atol=1e-9, rtol=0)
    assert sum(_violations(start, track, route).values()) == 0


def test_an_implausible_track_is_pursued_without_a_single_violation():
    route = toy_route()
    rng = np.random.default_rng(3)
    start = np.array([[-3.0, 40.0, 8000.0], [-2.9, 40.1, 3000.0]])
    base = np.stack([_straight(-3.0, 40.0, 8000.0, 90.0, 230.0, -10.0, 120),
                     _straight(-2.9, 40.1, 3000.0, 200.0, 180.0, 5.0, 120)])
    noisy = base.copy()
    noisy[..., :2] += rng.normal(0.0, 0.02, size=noisy[..., :2].shape)  # ±2 km jumps every 5 s
    noisy[..., 2] += rng.normal(0.0, 400.0, size=noisy[..., 2].shape)
    noisy[1, 80:] = np.nan  # a track that ended early
    before = _violations(start, noisy, route)
    assert before["n_overspeed"] > 20 and before["n_vertical_rate"] > 20 and before["n_turn_rate"] > 20
    flown = fly_within(start, noisy, DT_S, KinematicEnvelope())
    assert np.isnan(flown[1, 80:]).all() and np.isfinite(flown[1, :80]).all() and np.isfinite(flown[0]).all()
    assert _violations(start, flown, route) == dict.fromkeys(before, 0)
    # it pursues the track: on average within the noise of the path the noisy points scatter about
    _, _, dist = GEOD.inv(flown[0, :, 0], flown[0, :, 1], base[0, :, 0], base[0, :, 1])
    _, _, noise = GEOD.inv(noisy[0, :, 0], noisy[0, :, 1], base[0, :, 0], base[0, :, 1])
    assert np.mean(dist) < np.mean(noise)


def test_a_start_far_from_the_track_is_joined_within_the_limits():
    route = toy_route()
    start = np.array([[-3.0, 40.0, 6000.0]])
    track = _straight(-3.0, 40.05, 7000.0, 90.0, 200.0, 0.0, 100)[None]  # 5.5 km north, 1 km higher
    flown = fly_within(start, track, DT_S, KinematicEnvelope())
    assert sum(_violations(start, flown, route).values()) == 0
    _, _, dist = GEOD.inv(flown[0, -20:, 0], flown[0, -20:, 1], track[0, -20:, 0], track[0, -20:, 1])
    assert dist.max() < 1.0 and np.allclose(flown[0, -20:, 2], 7000.0)  # rejoined


def test_the_floor_holds_near_the_destination_only():
    route = toy_route()
    dest = route.destination
    floor = dest.elevation_m + 500.0
    # descend straight onto the destination, ending 300 m below the floor
    lon, lat = np.linspace(dest.lon_deg - 0.4, dest.lon_deg, 60), np.full(60, dest.lat_deg)
    alt = np.linspace(floor + 1500.0, floor - 300.0, 60)
    track = np.column_stack([lon[1:], lat[1:], alt[1:]])[None]
    start = np.array([[lon[0], lat[0], alt[0]]])
    flown = fly_within(start, track, DT_S, KinematicEnvelope(), destination_lon_lat=(dest.lon_deg, dest.lat_deg),
                       floor_m=floor, floor_radius_m=30_000.0)
    assert flown[0, :, 2].min() >= floor - 1e-6
    assert _violations(start, flown, route, floor) == dict.fromkeys(
        ("n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate"), 0)
    far = fly_within(start, track, DT_S, KinematicEnvelope(), destination_lon_lat=(dest.lon_deg, dest.lat_deg),
                     floor_m=floor, floor_radius_m=100.0)
    assert far[0, -5:, 2].min() < floor  # the floor only holds within its radius


def test_bad_inputs_are_named():
    start, pts = np.zeros((2, 3)), np.zeros((3, 4, 3))
    with pytest.raises(ValueError, match="do not match"):
        fly_within(start, pts, DT_S, KinematicEnvelope())
    with pytest.raises(ValueError, match="dt_s"):
        fly_within(start, pts[:2], 0.0, KinematicEnvelope())
    with pytest.raises(ValueError, match="destination"):
        fly_within(start, pts[:2], DT_S, KinematicEnvelope(), floor_m=600.0)
    with pytest.raises(ValueError, match="positive"):
        KinematicEnvelope(max_turn_rate_deg_s=0.0)


def test_smoothing_keeps_a_straight_track_to_its_ends_and_the_padding():
    from pipeline.predict.envelope import smoothed

    line = _straight(-3.0, 40.0, 8000.0, 60.0, 220.0, -8.0, 30)
    pts = np.stack([line, line])
    pts[1, 20:] = np.nan
    out = smoothed(pts, 5)
    # a uniform line is its own average (to 1 m) up to both ends: the ends are point-reflected, not repeated
    np.testing.assert_allclose(out[0], line, atol=1e-5)
    np.testing.assert_allclose(out[1, :20], line[:20], atol=1e-5)
    assert np.isnan(out[1, 20:]).all()
    step_m = np.hypot(*east_north_m(out[0, 1:, 0], out[0, 1:, 1], out[0, :-1, 0], out[0, :-1, 1]))
    np.testing.assert_allclose(step_m, 220.0 * DT_S, rtol=1e-3)  # the first step is as long as the others
    two = smoothed(line[None, :2], 5)  # shorter than the window: still its own average
    np.testing.assert_allclose(two[0], line[:2], atol=1e-5)
    zigzag = line.copy()
    zigzag[::2, 1] += 0.01
    assert np.abs(np.diff(smoothed(zigzag[None], 5)[0, 2:-2, 1], 2)).max() < np.abs(np.diff(zigzag[2:-2, 1], 2)).max() / 4
    with pytest.raises(ValueError, match="odd"):
        smoothed(pts, 4)


def test_runs_within_keeps_a_uniform_run_from_its_first_step():
    from pipeline.gail.rollout import RolloutResult
    from pipeline.predict.envelope import runs_within

    route = toy_route()
    start = np.array([-3.0, 40.0, 8000.0])
    pos = np.full((1, 41, 3), np.nan)
    pos[0, 0] = start
    pos[0, 1:31] = _straight(*start, 60.0, 220.0, -8.0, 30)
    result = RolloutResult(pos, np.array([31]), np.array([3], dtype=np.int8), np.array([0.0]))
    out = runs_within(result, route, KinematicEnvelope(), smooth_points=5)
    np.testing.assert_allclose(out.positions[0, :31], pos[0, :31], atol=1e-5)
    assert np.isnan(out.positions[0, 31:]).all()


def test_a_track_that_dips_below_the_floor_outside_the_radius_enters_it_above_the_floor():
    route = toy_route()
    dest = route.destination
    floor = dest.elevation_m + 500.0
    # at 40 km from the destination, 400 m below the floor, flying straight at it
    lon0 = dest.lon_deg - 40_000.0 / (111_320.0 * np.cos(np.radians(dest.lat_deg)))
    track = _straight(lon0, dest.lat_deg, floor - 400.0, 90.0, 200.0, 0.0, 45)[None]
    start = np.array([[lon0, dest.lat_deg, floor - 400.0]])
    flown = fly_within(start, track, DT_S, KinematicEnvelope(), destination_lon_lat=(dest.lon_deg, dest.lat_deg),
                       floor_m=floor, floor_radius_m=30_000.0)
    assert _violations(start, flown, route, floor) == dict.fromkeys(
        ("n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate"), 0)
    with pytest.raises(ValueError, match="positive"):
        KinematicEnvelope(floor_hold_factor=0.5)


def _origin_route(elevation_m):
    import dataclasses

    from pipeline.airports import Airport

    route = toy_route()
    dest = route.destination
    return dataclasses.replace(route, origin=Airport("TOYO", "toy origin", dest.lat_deg, dest.lon_deg + 1.5,
                                                     elevation_m))


def test_with_the_ground_no_re_flown_point_is_below_it_anywhere():
    from pipeline.forecast.ground import GroundFloor

    route = _origin_route(150.0)
    ground = GroundFloor.for_route(route)
    dest, origin = route.destination, route.origin
    # dives to 1,500 m below sea level: north from the origin, and west from 68 km east of the destination
    start = np.array([[origin.lon_deg, origin.lat_deg, 300.0], [dest.lon_deg + 0.8, dest.lat_deg, 800.0]])
    tracks = np.stack([_straight(origin.lon_deg, origin.lat_deg, 300.0, 0.0, 200.0, -20.0, 90),
                       _straight(dest.lon_deg + 0.8, dest.lat_deg, 800.0, 270.0, 200.0, -20.0, 90)])
    assert tracks[..., 2].min() < -1000.0
    flown = fly_within(start, tracks, DT_S, KinematicEnvelope(), floor_m=np.array([dest.elevation_m - 30.0] * 2),
                       ground=ground)
    pts = flown.reshape(-1, 3)
    assert (pts[:, 2] >= ground.at(pts[:, 0], pts[:, 1], dest.elevation_m - 30.0)).all()
    assert flown[0, :10, 2].min() >= 150.0 and flown[0, -1, 2] == 0.0  # the origin's floor; in the open
    assert flown[1, -1, 2] == dest.elevation_m - 30.0  # the destination's
    assert _violations(start, flown, route, dest.elevation_m - 30.0)["n_below_floor"] == 0
    assert _violations(start, tracks, route)["n_below_floor"] > 100  # counted everywhere, not near the destination
    # without the ground: as before, no floor away from the destination
    assert fly_within(start, tracks, DT_S, KinematicEnvelope())[..., 2].min() < -1000.0


def test_with_the_ground_a_track_climbs_into_an_aerodromes_radius_without_a_jump():
    from pipeline.forecast.ground import GroundFloor

    route = _origin_route(900.0)  # a high origin
    ground = GroundFloor.for_route(route)
    origin = route.origin
    # 45 km west of the origin at 300 m (above sea level, the floor out there), level, flying straight at it
    lon0 = origin.lon_deg - 45_000.0 / (111_320.0 * np.cos(np.radians(origin.lat_deg)))
    start = np.array([[lon0, origin.lat_deg, 300.0]])
    track = _straight(lon0, origin.lat_deg, 300.0, 90.0, 200.0, 0.0, 60)[None]
    flown = fly_within(start, track, DT_S, KinematicEnvelope(), ground=ground)
    inside = ground.at(flown[0, :, 0], flown[0, :, 1]) == 900.0
    assert inside.sum() > 10 and (flown[0, inside, 2] >= 900.0).all()
    assert np.abs(np.diff(np.r_[300.0, flown[0, :, 2]])).max() <= 0.98 * 25.0 * DT_S + 1e-9  # climbed, no jump
    assert _violations(start, flown, route) == dict.fromkeys(
        ("n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate"), 0)
    assert _violations(start, track, route)["n_below_floor"] > 10


def test_each_track_is_flown_as_it_is_alone_whatever_tracks_end_or_pause_beside_it():
    """``fly_within`` re-flies each track on its own: tracks of different lengths, one with a gap of NaN points
    (it resumes from where it had got to), with the ground and per-track floors, give each exactly what it gives
    alone."""
    from pipeline.forecast.ground import GroundFloor

    route = _origin_route(150.0)
    ground = GroundFloor.for_route(route)
    dest, origin = route.destination, route.origin
    rng = np.random.default_rng(3)
    starts, tracks = [], []
    for i, (lon0, lat0, az) in enumerate([(origin.lon_deg, origin.lat_deg, 0.0), (dest.lon_deg + 0.8, dest.lat_deg, 270.0),
                                          (dest.lon_deg - 0.3, dest.lat_deg + 0.2, 120.0)]):
        track = _straight(lon0, lat0, 900.0, az, 250.0 + 60.0 * i, -12.0, 70)
        track += rng.normal(scale=(0.004, 0.004, 60.0), size=track.shape)  # zig-zags, dives and climbs
        starts.append([lon0, lat0, 900.0])
        tracks.append(track)
    points = np.stack(tracks)
    points[0, 40:] = np.nan  # ends early
    points[2, 20:26] = np.nan  # pauses, then goes on
    start = np.array(starts)
    floors = np.array([dest.elevation_m - 30.0, dest.elevation_m, dest.elevation_m + 20.0])
    together = fly_within(start, points, DT_S, KinematicEnvelope(), floor_m=floors, ground=ground)
    for r in range(len(start)):
        alone = fly_within(start[r:r + 1], points[r:r + 1], DT_S, KinematicEnvelope(), floor_m=floors[r:r + 1],
                           ground=ground)
        np.testing.assert_array_equal(together[r:r + 1], alone)
    assert np.isnan(together[0, 40:]).all() and np.isnan(together[2, 20:26]).all()
    assert np.isfinite(together[2, 26:]).all() and np.isfinite(together[1]).all()
    # after the gap the track goes on from the last point it reached, within the limits
    step = GEOD.inv(together[2, 19, 0], together[2, 19, 1], together[2, 26, 0], together[2, 26, 1])[2]
    assert step <= 0.98 * 320.0 * DT_S + 1e-6
