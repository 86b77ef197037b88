"""Flying predicted tracks within an airliner's kinematic envelope.

A policy's runs (and a track combined from several) can step faster, climb or turn harder than an airliner
can, or dip below the ground. ``fly_within`` re-flies such tracks step by step: from the point reached so far
it heads for the track's next point, but with its ground speed, vertical rate and turn rate capped at
``safety`` × the envelope's limits and not below the floor: with a ``pipeline.forecast.ground.GroundFloor``
its floor everywhere along the route, else (``floor_m`` alone) the destination's floor within
``floor_radius_m`` of it. Where a track is feasible the result is that track; where it is not, the re-flown
track pursues it and rejoins it as soon as the limits allow. The number of points (so the ETA) is unchanged.

A policy's sampled runs zig-zag from step to step (the sampling noise is drawn independently per step), so
``runs_within`` first smooths each run, its start point included and kept, with a centred moving average of
``smooth_points`` points and then re-flies it: the zig-zag goes, the run's course, its speed from the first step on
and its spread from the other runs stay.

Distances and courses are WGS84 geodesics (``pipeline.geo.GEOD``), the definitions of the evaluation's
plausibility checks (``pipeline.evaluate.plausibility``): ground speed = the geodesic length of a step / Δt, turn
rate = the change of the step's forward azimuth between consecutive steps / Δt, checked only where both steps are
at least ``min_turn_step_m`` long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.geo import GEOD, haversine_m, haversine_term_of

if TYPE_CHECKING:
    from pipeline.forecast.ground import GroundFloor


@dataclass(frozen=True)
class KinematicEnvelope:
    """Limits a predicted step must respect (the defaults are the evaluation's plausibility limits)."""

    max_ground_speed_mps: float = 320.0
    max_vertical_rate_mps: float = 25.0
    max_turn_rate_deg_s: float = 6.0
    min_turn_step_m: float = 50.0
    """Steps shorter than this carry no course: the turn limit applies between two longer steps."""
    safety: float = 0.98
    """Fraction of each limit the re-flown track uses (headroom for rounding)."""
    floor_hold_factor: float = 2.0
    """The floor is held within this multiple of the radius it is checked in (about the destination and, with a
    ``GroundFloor``, each of its aerodromes), so that a track that went below it outside that radius has
    climbed back before it enters."""

    def __post_init__(self) -> None:
        if min(self.max_ground_speed_mps, self.max_vertical_rate_mps, self.max_turn_rate_deg_s) <= 0 or \
                self.floor_hold_factor < 1.0:
            raise ValueError(f"KinematicEnvelope: limits must be positive, got {self}")
        if not 0.0 < self.safety <= 1.0:
            raise ValueError(f"KinematicEnvelope.safety must be in (0, 1], got {self.safety}")


def fly_within(start_xyz: np.ndarray, points: np.ndarray, dt_s: float, envelope: KinematicEnvelope, *,
               destination_lon_lat: tuple[float, float] | None = None, floor_m=None,
               floor_radius_m: float = 30_000.0, ground: GroundFloor | None = None) -> np.ndarray:
    """Re-fly tracks within ``envelope``.

    ``start_xyz`` [R, 3] (lon_deg, lat_deg, alt_m) are the start states, ``points`` [R, T, 3] the points after
    them (NaN rows after a track's end stay NaN; after a pause of NaN rows a track goes on from where it had got
    to). ``floor_m`` (one value or one per track) with ``destination_lon_lat``: within ``floor_radius_m``
    (× ``envelope.floor_hold_factor``) of the destination no point goes below it (climbing to it within the
    vertical-rate limit). With ``ground``, no point goes below ``ground.at`` anywhere, ``floor_m`` (default the
    destination's field elevation) being the destination's floor, and within ``floor_hold_factor`` ×
    ``ground.radius_m`` of each of its aerodromes the track climbs toward that aerodrome's floor within the
    vertical-rate limit (``ground`` brings its own destination and radius: ``destination_lon_lat`` and
    ``floor_radius_m`` are then unused). Returns the re-flown points, same shape.

    Each track is re-flown on its own: a track's result does not depend on the tracks flown with it."""
    start = np.asarray(start_xyz, dtype=float).reshape(-1, 3)
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 3 or pts.shape[0] != len(start) or pts.shape[2] != 3:
        raise ValueError(f"fly_within: points {pts.shape} do not match {len(start)} start states")
    if dt_s <= 0:
        raise ValueError(f"fly_within: dt_s must be positive, got {dt_s}")
    n_rows = pts.shape[0]
    floor = None
    if ground is not None:
        floor = np.broadcast_to(np.asarray(ground.destination_elevation_m if floor_m is None else floor_m,
                                           dtype=float), (n_rows,))
    elif floor_m is not None:
        if destination_lon_lat is None:
            raise ValueError("fly_within: a floor needs the destination's position")
        floor = np.broadcast_to(np.asarray(floor_m, dtype=float), (n_rows,))
    step = _Stepper(envelope, dt_s, destination_lon_lat, floor_radius_m, ground)
    out = np.full_like(pts, np.nan)
    here = [start[:, c].copy() for c in range(3)]  # lon, lat, alt of every row: where it has got to
    prev_az = np.full(n_rows, np.nan)  # forward azimuth of the previous step where it was long enough
    finite = np.isfinite(pts).all(axis=2)  # [R, T]: the rows that step at k
    stepping = np.flatnonzero(finite.any(axis=0))
    go, idx, state, n_go = None, None, None, 0  # the stepping rows, their index and their state
    for k in range(int(stepping[-1]) + 1 if len(stepping) else 0):
        now = finite[:, k]
        if go is None or not np.array_equal(now, go):  # the rows that step changed: gather theirs
            if go is not None:
                _scatter(idx, here, prev_az, state)
            go = now
            n_go = int(np.count_nonzero(go))
            # every row steps (most steps): views instead of gathered copies
            idx = slice(None) if n_go == n_rows else np.flatnonzero(go)
            state = ([h[idx] for h in here], prev_az[idx], None if floor is None else floor[idx])
        if n_go == 0:  # a pause of every track: each goes on from where it got to
            continue
        (x, y, z), az, f = state
        x, y, z, az = step(x, y, z, pts[idx, k, 0], pts[idx, k, 1], pts[idx, k, 2], az, f)
        state = ([x, y, z], az, f)
        out[idx, k, 0], out[idx, k, 1], out[idx, k, 2] = x, y, z
    return out


def _scatter(idx, here: list[np.ndarray], prev_az: np.ndarray, state) -> None:
    (x, y, z), az, _ = state
    for h, v in zip(here, (x, y, z), strict=True):
        h[idx] = v
    prev_az[idx] = az


class _Stepper:
    """One step of ``fly_within`` for many aircraft, with its constants (the limits per step, the zones' terms) made
    once for a whole flight."""

    def __init__(self, envelope: KinematicEnvelope, dt_s: float, destination_lon_lat, floor_radius_m: float,
                 ground: GroundFloor | None):
        e = envelope
        self.envelope = e
        self.dist_max_m = e.safety * e.max_ground_speed_mps * dt_s
        self.turn_max_deg = e.safety * e.max_turn_rate_deg_s * dt_s
        self.climb_max_m = e.safety * e.max_vertical_rate_mps * dt_s
        self.ground = ground
        self.destination_lon_lat = destination_lon_lat
        self.hold_radius_m = floor_radius_m * e.floor_hold_factor
        if ground is not None:
            zones = np.array([ground.destination_lon_lat, *((lon, lat) for lon, lat, _ in ground.aerodromes)])
            self.zone_lon, self.zone_lat = zones[:, :1], zones[:, 1:]
            self.cos_zone_lat = np.cos(self.zone_lat * (math.pi / 180.0))
            self.hold_term = haversine_term_of(ground.radius_m * e.floor_hold_factor)
            self.near_term = haversine_term_of(ground.radius_m)
            self.aerodrome_m = [elev for _, _, elev in ground.aerodromes]

    def __call__(self, x0, y0, z0, tx, ty, tz, prev_az, floor_m):
        """One step from (``x0``, ``y0``, ``z0``) toward (``tx``, ``ty``, ``tz``), ``prev_az`` the previous step's
        forward azimuth (NaN: no course, the turn is free), ``floor_m`` the destination's floor (per aircraft or
        one value): the new lon, lat, alt and the azimuth to pass to the next step (NaN after a step shorter than
        ``min_turn_step_m``)."""
        e = self.envelope
        az, _, dist = GEOD.inv(x0, y0, tx, ty)
        dist = np.minimum(dist, self.dist_max_m)
        turn = (az - prev_az + 180.0) % 360.0 - 180.0
        sharp = np.abs(turn) > self.turn_max_deg  # NaN (no course before): False, the turn is free
        if sharp.any():
            az = np.where(sharp, prev_az + np.sign(turn) * self.turn_max_deg, az)
        x1, y1, _ = GEOD.fwd(x0, y0, az, dist)
        climb = self.climb_max_m
        z1 = z0 + np.clip(tz - z0, -climb, climb)
        g = self.ground
        if g is not None:
            dest_floor = g.destination_elevation_m if floor_m is None else floor_m
            terms = np.square(np.sin((y1 - self.zone_lat) * (math.pi / 360.0))) + np.cos(
                y1 * (math.pi / 180.0)) * self.cos_zone_lat * np.square(np.sin((x1 - self.zone_lon) * (math.pi / 360.0)))
            hold = terms <= self.hold_term  # [destination, then each aerodrome; aircraft]
            if hold.any():
                reach = z0 + climb
                for z, zone_floor in enumerate([dest_floor, *self.aerodrome_m]):
                    if hold[z].any():
                        z1 = np.where(hold[z], np.maximum(z1, np.minimum(zone_floor, reach)), z1)
                near = terms <= self.near_term  # within the hold radius of each zone (factor ≥ 1)
                floor = np.maximum(np.full(near.shape[1:], g.base_m), np.where(near[0], dest_floor, -np.inf))
                for z, elev in enumerate(self.aerodrome_m, start=1):
                    floor = np.where(near[z], np.maximum(floor, elev), floor)
                z1 = np.maximum(z1, floor)
            else:  # no point near any aerodrome: the floor is the base everywhere
                z1 = np.maximum(z1, g.base_m)
        elif floor_m is not None:
            lon0, lat0 = self.destination_lon_lat
            near = haversine_m(x1, y1, lon0, lat0) <= self.hold_radius_m
            if near.any():
                z1 = np.where(near, np.maximum(z1, np.minimum(floor_m, z0 + climb)), z1)
        # a short step carries no course (the turn check skips it); the next turn is then unconstrained
        return x1, y1, z1, np.where(dist >= e.min_turn_step_m, az, np.nan)


def smoothed(points: np.ndarray, n_points: int) -> np.ndarray:
    """Centred moving average of ``n_points`` (odd) points along each track of ``points`` [R, T, 3] (NaN after a
    track's end, kept). Each track's ends are padded by point reflection about its first and last point
    (2·p₀ − p_k), so both end points stay where they are and a track flown at constant velocity is its own average
    to its ends: padding with copies of the end point would pull the first points forward (the first step of a
    uniform track 1.6 × as long with 5 points). 1 = unchanged."""
    if n_points < 1 or n_points % 2 == 0:
        raise ValueError(f"smoothed: n_points must be odd and ≥ 1, got {n_points}")
    pts = np.asarray(points, dtype=float)
    if n_points == 1:
        return pts.copy()
    half = n_points // 2
    out = np.full_like(pts, np.nan)
    lengths = np.isfinite(pts).all(axis=2).sum(axis=1)
    for r, n in enumerate(lengths):
        if n == 0:
            continue
        track = pts[r, :n]
        if n == 1:
            out[r, :1] = track
            continue
        padded = np.pad(track, ((half, half), (0, 0)), mode="reflect", reflect_type="odd")
        c = np.cumsum(np.vstack([np.zeros((1, 3)), padded]), axis=0)
        out[r, :n] = (c[n_points:] - c[:-n_points]) / n_points
    return out


def runs_within(result, route, envelope: KinematicEnvelope, floor_m=None, floor_radius_m: float = 30_000.0,
                smooth_points: int = 1, ground: GroundFloor | None = None):
    """A ``pipeline.gail.rollout.RolloutResult`` with every run smoothed (``smoothed``) and re-flown within
    ``envelope`` (``fly_within``) from its start point; ``floor_m`` (one value or one per run) near ``route``'s
    destination, ``ground`` the floor everywhere (``fly_within``). Lengths, outcomes and start times are the
    rollout's."""
    return runs_within_many([result], route, envelope, [floor_m], floor_radius_m, smooth_points, ground=ground)[0]


def runs_within_many(results, route, envelope: KinematicEnvelope, floors, floor_radius_m: float = 30_000.0,
                     smooth_points: int = 1, ground: GroundFloor | None = None) -> list:
    """``runs_within`` of several ``RolloutResult`` (``floors``: each one's ``floor_m``) in one ``fly_within``
    call: each track is re-flown on its own, so each result is the one ``runs_within`` gives for it, while the
    step loop is paid once for all of them."""
    import dataclasses

    results = list(results)
    given = [f is not None for f in floors]
    if any(given) and not all(given):
        raise ValueError("runs_within_many: give a floor for every result or for none")
    width = max(np.asarray(r.positions).shape[1] for r in results)
    pos = np.concatenate([np.pad(np.asarray(r.positions, dtype=float), ((0, 0), (0, width - r.positions.shape[1]),
                                                                            (0, 0)), constant_values=np.nan)
                          for r in results])
    floor = np.concatenate([np.broadcast_to(np.asarray(np.nan if f is None else f, dtype=float), (len(r.positions),))
                            for r, f in zip(results, floors, strict=True)])
    dest = route.destination
    flown = fly_within(pos[:, 0], smoothed(pos, smooth_points)[:, 1:], route.dt_s, envelope,
                       destination_lon_lat=(dest.lon_deg, dest.lat_deg), floor_m=floor if all(given) else None,
                       floor_radius_m=floor_radius_m, ground=ground)
    out, row = [], 0
    for r in results:
        n, w = len(r.positions), r.positions.shape[1]
        out.append(dataclasses.replace(r, positions=np.concatenate([pos[row:row + n, :1], flown[row:row + n, :w - 1]],
                                                                   axis=1)))
        row += n
    return out
