"""Landing direction of each flight: its final course, grouped by circular gaps (no airport table).

A flight's **landing course** is the course (° true) of the chord from its position ``window_s`` before its last
point to its last point (``ClusterConfig.landing_window_s``, 120 s: at an approach speed of ~70 m/s the last
~8 km, inside the final approach segment, which begins at the final approach fix some 5 NM out, so the chord lies
on the runway axis). A flight whose track is shorter than the window, whose last window holds a non-finite
position, or which does not move over it has no measurable landing course (NaN): it is never put in a group.

The **landing directions** of a route are the groups of its flights' landing courses: sort them on the circle and
cut at every gap between neighbours wider than ``gap_deg`` (``ClusterConfig.landing_gap_deg``, 20°). The final
courses of one runway direction spread a few degrees (more where a track is interpolated over a gap or the feed
has artefacts); parallel runways share a course; opposite directions are 180° apart and crossing runways at real
hubs at least 30°. No gap wider than ``gap_deg``: one direction (a route that lands one way). Each direction is
named by the circular mean of its courses (``final 265°``); directions are ordered by that mean, 0…360.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


class LandingDirectionError(ValueError):
    """Landing courses unusable as given; the message names what and where."""


def landing_course_deg(time_s: np.ndarray, lon_deg: np.ndarray, lat_deg: np.ndarray, window_s: float) -> float:
    """Course (° true, [0, 360)) from the point ``window_s`` before the last one to the last one, of one flight's
    points in time order; NaN when it cannot be measured (track shorter than ``window_s``, a non-finite time or
    position in the window, or no displacement over it)."""
    t = np.asarray(time_s, dtype=np.float64)
    if len(t) < 2 or not np.isfinite(t[-1]) or not np.isfinite(t[0]) or t[-1] - t[0] < window_s:
        return float("nan")
    i0 = int(np.searchsorted(t, t[-1] - window_s, side="right")) - 1  # last point at or before the window's start
    i0 = max(i0, 0)
    lon = np.asarray(lon_deg, dtype=np.float64)[[i0, -1]]
    lat = np.asarray(lat_deg, dtype=np.float64)[[i0, -1]]
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        return float("nan")
    dx = (lon[1] - lon[0]) * np.cos(np.radians(0.5 * (lat[0] + lat[1])))
    dy = lat[1] - lat[0]
    if dx == 0.0 and dy == 0.0:
        return float("nan")
    return float(np.degrees(np.arctan2(dx, dy)) % 360.0)


def landing_courses(points: pd.DataFrame, window_s: float) -> pd.Series:
    """Landing course of every flight of ``points`` (``flight_id, step, time_s, lon_deg, lat_deg``), indexed by
    flight id (sorted); NaN where it cannot be measured."""
    missing = [c for c in ("flight_id", "step", "time_s", "lon_deg", "lat_deg") if c not in points.columns]
    if missing:
        raise LandingDirectionError(f"points lack columns {missing}: the landing direction needs them")
    if points.empty:
        return pd.Series(dtype=np.float64, name="landing_course_deg")
    fid = pd.Categorical(points["flight_id"])
    codes = fid.codes
    order = np.lexsort((points["step"].to_numpy(), codes))
    c = codes[order]
    t = points["time_s"].to_numpy(dtype=np.float64)[order]
    lon = points["lon_deg"].to_numpy(dtype=np.float64)[order]
    lat = points["lat_deg"].to_numpy(dtype=np.float64)[order]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
    ends = np.r_[starts[1:], len(c)]
    out = np.array([landing_course_deg(t[a:b], lon[a:b], lat[a:b], window_s) for a, b in zip(starts, ends, strict=True)])
    ids = np.asarray(fid.categories, dtype=str)[c[starts]]
    return pd.Series(out, index=pd.Index(ids, name="flight_id"), name="landing_course_deg").sort_index()


def angular_difference_deg(a, b):
    """Smallest absolute difference of two courses (°), 0…180."""
    return np.abs((np.asarray(a, dtype=np.float64) - b + 180.0) % 360.0 - 180.0)


def circular_mean_deg(courses: np.ndarray) -> float:
    r = np.radians(np.asarray(courses, dtype=np.float64))
    return float(np.degrees(np.arctan2(np.sin(r).mean(), np.cos(r).mean())) % 360.0)


def direction_name(course_deg: float) -> str:
    """``final 265°``: a landing direction named by its mean course (rounded, 360 written as 000)."""
    return f"final {int(round(course_deg)) % 360:03d}°"


@dataclass(frozen=True)
class LandingDirections:
    """Landing directions of a set of flights (see the module docstring)."""

    course_deg: np.ndarray
    """Per flight, its landing course (NaN: not measurable)."""
    direction: np.ndarray
    """Per flight, its direction 0…D-1, or -1 where the course is not measurable."""
    mean_course_deg: tuple[float, ...]
    """Per direction, the circular mean of its courses (ascending: the directions' order)."""
    arc_deg: tuple[tuple[float, float], ...]
    """Per direction, its first and last course going clockwise (``(0, 360)``: one direction round the circle)."""
    gap_deg: float

    @property
    def n_directions(self) -> int:
        return len(self.mean_course_deg)

    def names(self) -> list[str]:
        return [direction_name(c) for c in self.mean_course_deg]

    def counts(self) -> np.ndarray:
        return np.bincount(self.direction[self.direction >= 0], minlength=self.n_directions)

    def take(self, rows: np.ndarray) -> LandingDirections:
        """The same directions for the flights ``rows`` (indices or a mask) only."""
        return LandingDirections(self.course_deg[rows], self.direction[rows], self.mean_course_deg, self.arc_deg,
                                 self.gap_deg)

    def locate(self, courses) -> np.ndarray:
        """Direction of new courses under the gap rule: the one whose arc lies within ``gap_deg`` of the course;
        -1 where none does (a new landing direction), -2 where two do (the course bridges two directions), -3
        where the course is not measurable."""
        c = np.atleast_1d(np.asarray(courses, dtype=np.float64))
        out = np.full(len(c), -3, dtype=int)
        ok = np.isfinite(c)
        if not self.n_directions:
            out[ok] = -1
            return out
        near = np.zeros((len(c), self.n_directions), dtype=bool)
        for d, (first, last) in enumerate(self.arc_deg):
            if (first, last) == (0.0, 360.0):
                near[:, d] = True
                continue
            span = (last - first) % 360.0
            inside = (c - first) % 360.0 <= span
            gap = np.minimum(angular_difference_deg(c, first), angular_difference_deg(c, last))
            near[:, d] = inside | (gap <= self.gap_deg)
        hits = near.sum(axis=1)
        out[ok & (hits == 0)] = -1
        out[ok & (hits > 1)] = -2
        one = ok & (hits == 1)
        out[one] = np.argmax(near[one], axis=1)
        return out

    def summary(self) -> list[dict]:
        """JSON-able: per direction its name, mean course, arc and number of flights."""
        counts = self.counts()
        return [{"name": direction_name(m), "course_deg": round(m, 2), "arc_deg": [round(a, 2), round(b, 2)],
                 "n_flights": int(n)} for m, (a, b), n in zip(self.mean_course_deg, self.arc_deg, counts, strict=True)]


def group_landing_directions(courses, gap_deg: float) -> LandingDirections:
    """Group landing courses (NaN: not measurable, left out as direction -1) by the circular-gap rule: sorted
    on the circle, cut at every gap between neighbours wider than ``gap_deg``; directions ordered by mean course."""
    if not 0 < gap_deg < 180:
        raise LandingDirectionError(f"landing_gap_deg must be in (0, 180), got {gap_deg}")
    c = np.asarray(courses, dtype=np.float64)
    if c.ndim != 1:
        raise LandingDirectionError(f"landing courses must be one value per flight, got shape {c.shape}")
    direction = np.full(len(c), -1, dtype=int)
    ok = np.flatnonzero(np.isfinite(c))
    if not len(ok):
        return LandingDirections(c, direction, (), (), float(gap_deg))
    c = c.copy()
    c[ok] %= 360.0
    order = ok[np.argsort(c[ok], kind="stable")]
    s = c[order]
    gaps = np.diff(np.r_[s, s[0] + 360.0])  # gaps[i]: from s[i] clockwise to the next course (the last wraps)
    cuts = np.flatnonzero(gaps > gap_deg)
    if not len(cuts):
        direction[ok] = 0
        return LandingDirections(c, direction, (circular_mean_deg(s),), ((0.0, 360.0),), float(gap_deg))
    groups = []
    for j, cut in enumerate(cuts):  # a group runs from just after one cut to the next cut (inclusive)
        prev = cuts[j - 1]
        members = np.arange(prev + 1, cut + 1) if j else np.r_[np.arange(cuts[-1] + 1, len(s)), np.arange(0, cut + 1)]
        groups.append(members)
    means = [circular_mean_deg(s[m]) for m in groups]
    rank = np.argsort(means, kind="stable")
    for d, g in enumerate(rank):
        direction[order[groups[g]]] = d
    arcs = tuple((float(s[groups[g][0]]), float(s[groups[g][-1]])) for g in rank)
    return LandingDirections(c, direction, tuple(float(means[g]) for g in rank), arcs, float(gap_deg))


def rare_direction_mask(courses, gap_deg: float, min_flights: int, counted=None) -> np.ndarray:
    """Flights of a landing direction too rare to learn from: fewer than ``min_flights`` of its flights count
    (``counted``: a mask of the flights that do, e.g. the training flights; default all). A partial track (its final
    approach missing) or a lone go-around can make a direction of one or two flights; a policy needs at least
    ``min_train_flights_per_cluster`` demonstrations, so such flights are left out of the clusters and counted,
    never merged into another direction. NaN courses are not rare (they are unmeasurable). A route whose every
    direction is that rare keeps them all (it is too small to train at all: its clusters are kept for the record and
    the training-flights gate names them)."""
    c = np.asarray(courses, dtype=np.float64)
    grouped = group_landing_directions(c, gap_deg)
    weight = np.ones(len(c), dtype=bool) if counted is None else np.asarray(counted, dtype=bool)
    if len(weight) != len(c):
        raise LandingDirectionError(f"{len(weight)} counted flags for {len(c)} landing courses")
    placed = grouped.direction >= 0
    per = np.bincount(grouped.direction[placed & weight], minlength=grouped.n_directions)
    rare = np.zeros(len(c), dtype=bool)
    rare[placed] = per[grouped.direction[placed]] < min_flights
    if rare[placed].all():
        rare[:] = False
    return rare


def rare_summary(flight_ids, courses, min_flights: int) -> dict:
    """JSON-able count, ids and landing courses of the flights left out for a too rare landing direction."""
    ids = [str(f) for f in flight_ids]
    return {"n_flights": len(ids), "flight_ids": ids,
            "landing_course_deg": [round(float(x), 1) for x in np.asarray(courses, dtype=float)],
            "reason": f"their landing direction has fewer than min_train_flights_per_cluster = {min_flights} "
                      f"training flights: too few to learn a policy from; not clustered"}
