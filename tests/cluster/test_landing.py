"""The landing-direction rule on synthetic course sets: circular gaps, parallel and crossing runways, the wrap at
north, unmeasurable courses, and where a new course is placed."""

import numpy as np
import pandas as pd
import pytest

from pipeline.cluster.landing import (
    LandingDirectionError,
    direction_name,
    group_landing_directions,
    landing_course_deg,
    landing_courses,
)

GAP = 20.0


def _spread(course: float, n: int, sd: float, seed: int) -> np.ndarray:
    return (course + np.random.default_rng(seed).normal(0.0, sd, n)) % 360.0


def test_two_opposite_directions():
    courses = np.r_[_spread(85.0, 12, 1.5, 0), _spread(265.0, 9, 1.5, 1)]
    d = group_landing_directions(courses, GAP)
    assert d.n_directions == 2 and d.names() == ["final 085°", "final 265°"]
    assert d.counts().tolist() == [12, 9]
    assert (d.direction[:12] == 0).all() and (d.direction[12:] == 1).all()
    assert d.mean_course_deg[0] == pytest.approx(85.0, abs=1.5) and d.mean_course_deg[1] == pytest.approx(265.0, abs=1.5)


def test_a_parallel_pair_is_one_direction_and_an_interpolated_outlier_still_joins_it():
    # 27L and 27R (269.7° and 270.3°), spread by a few degrees, one track 13.5° off (interpolated over a gap:
    # the largest spread measured on the real London samples)
    courses = np.r_[_spread(269.7, 10, 1.0, 2), _spread(270.3, 10, 1.0, 3), 283.5]
    d = group_landing_directions(courses, GAP)
    assert d.n_directions == 1 and (d.direction == 0).all()
    assert d.mean_course_deg[0] == pytest.approx(270.6, abs=1.0) and d.arc_deg[0][1] == 283.5


def test_crossing_runways_thirty_degrees_apart_are_two_directions():
    # e.g. landing 27 and 30 at one hub, plus the opposite 09
    courses = np.r_[_spread(270.0, 15, 1.5, 4), _spread(300.0, 6, 1.5, 5), _spread(90.0, 4, 1.5, 6)]
    d = group_landing_directions(courses, GAP)
    assert d.names() == ["final 090°", "final 270°", "final 300°"]
    assert d.counts().tolist() == [4, 15, 6]


def test_courses_either_side_of_north_are_one_direction_named_000():
    courses = np.array([357.0, 358.5, 359.9, 0.4, 1.2, 2.8, 181.0, 179.5])
    d = group_landing_directions(courses, GAP)
    # ordered by mean course in [0, 360): the northern one's mean is 359.97°, named 000°
    assert d.n_directions == 2 and d.names() == ["final 180°", "final 000°"]
    assert (d.direction[:6] == 1).all() and (d.direction[6:] == 0).all()
    assert d.arc_deg[1] == (357.0, 2.8)  # clockwise across north
    assert direction_name(359.6) == "final 000°"


def test_one_flight_without_a_measurable_course_is_in_no_direction():
    courses = np.r_[_spread(85.0, 5, 1.0, 7), np.nan, _spread(265.0, 5, 1.0, 8)]
    d = group_landing_directions(courses, GAP)
    assert d.direction[5] == -1 and d.counts().tolist() == [5, 5]
    assert (d.direction[:5] == 0).all() and (d.direction[6:] == 1).all()


def test_the_gap_must_be_wider_than_the_threshold_to_cut():
    assert group_landing_directions(np.array([100.0, 120.0]), GAP).n_directions == 1  # exactly 20°: one direction
    assert group_landing_directions(np.array([100.0, 120.5]), GAP).n_directions == 2
    # single linkage: neighbours 12° apart chain into one direction
    assert group_landing_directions(np.array([250.0, 262.0, 274.0, 286.0]), GAP).n_directions == 1


def test_no_wide_gap_round_the_circle_is_one_direction_covering_it():
    d = group_landing_directions(np.arange(0.0, 360.0, 15.0), GAP)
    assert d.n_directions == 1 and d.arc_deg == ((0.0, 360.0),)
    assert d.locate([123.0]).tolist() == [0]


def test_no_measurable_course_at_all_gives_no_direction():
    d = group_landing_directions(np.array([np.nan, np.nan]), GAP)
    assert d.n_directions == 0 and (d.direction == -1).all()
    assert d.locate([90.0, np.nan]).tolist() == [-1, -3]


def test_a_new_course_is_placed_in_the_direction_within_the_gap_or_in_none():
    d = group_landing_directions(np.array([84.0, 86.0, 264.0, 266.0, 300.0]), GAP)
    assert d.names() == ["final 085°", "final 265°", "final 300°"]
    # inside an arc, within 20° of one, farther from all, bridging two (266 … 300 is 34° wide), not measurable
    assert d.locate([85.0, 104.0, 180.0, 283.0, np.nan]).tolist() == [0, 0, -1, -2, -3]


def test_bad_gap_and_shape_are_clear_errors():
    with pytest.raises(LandingDirectionError, match="landing_gap_deg must be in"):
        group_landing_directions(np.array([1.0]), 0.0)
    with pytest.raises(LandingDirectionError, match="one value per flight"):
        group_landing_directions(np.zeros((2, 2)), GAP)


# ---- the course of one flight ------------------------------------------------------------------------------------
def _track(course_deg: float, duration_s: float, dt_s: float = 5.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration_s + dt_s / 2, dt_s)
    s = 0.0007 * t / dt_s  # ~70 m/s in degrees of latitude
    lat = 50.0 + s * np.cos(np.radians(course_deg))
    lon = 0.0 + s * np.sin(np.radians(course_deg)) / np.cos(np.radians(50.0))
    return t, lon, lat


@pytest.mark.parametrize("course", [0.0, 85.0, 180.0, 265.0, 359.0])
def test_the_landing_course_is_the_chord_over_the_last_window(course):
    t, lon, lat = _track(course, 600.0)
    assert landing_course_deg(t, lon, lat, 120.0) == pytest.approx(course, abs=0.05)
    # a turn onto final 150 s before the end does not show in a 120 s window
    t2, lon2, lat2 = _track(course, 600.0)
    turn = t2 < t2[-1] - 150.0
    lon2[turn] += 0.01 * (t2[turn] - t2[-1]) / 100.0
    assert landing_course_deg(t2, lon2, lat2, 120.0) == pytest.approx(course, abs=0.05)


def test_an_unmeasurable_course_is_nan():
    t, lon, lat = _track(90.0, 100.0)
    assert np.isnan(landing_course_deg(t, lon, lat, 120.0))  # shorter than the window
    t, lon, lat = _track(90.0, 600.0)
    lon[-1] = np.nan
    assert np.isnan(landing_course_deg(t, lon, lat, 120.0))  # a non-finite position
    assert np.isnan(landing_course_deg(t, np.zeros_like(t), np.zeros_like(t), 120.0))  # not moving
    assert np.isnan(landing_course_deg(t[:1], lon[:1], lat[:1], 0.0))


def test_landing_courses_of_a_points_table_by_flight():
    rows = []
    for fid, course, duration in (("b", 265.0, 600.0), ("a", 85.0, 600.0), ("c", 10.0, 60.0)):
        t, lon, lat = _track(course, duration)
        rows.append(pd.DataFrame({"flight_id": fid, "step": np.arange(len(t)), "time_s": t + 1e9, "lon_deg": lon,
                                  "lat_deg": lat}))
    points = pd.concat(rows, ignore_index=True).sample(frac=1.0, random_state=0)  # any row order
    out = landing_courses(points, 120.0)
    assert list(out.index) == ["a", "b", "c"]
    assert out["a"] == pytest.approx(85.0, abs=0.05) and out["b"] == pytest.approx(265.0, abs=0.05)
    assert np.isnan(out["c"])
    with pytest.raises(LandingDirectionError, match=r"points lack columns \['time_s'\]"):
        landing_courses(points.drop(columns="time_s"), 120.0)
