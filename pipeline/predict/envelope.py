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

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.geo import GEOD, haversine_m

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
    them (NaN rows after a track's end stay NaN). ``floor_m`` (one value or one per track) with
    ``destination_lon_lat``: within ``floor_radius_m`` (× ``envelope.floor_hold_factor``) of the destination no
    point goes below it (climbing to it within the vertical-rate limit). With ``ground``, no point goes below
    ``ground.at`` anywhere, ``floor_m`` (default the destination's field elevation) being the destination's
    floor, and within ``floor_hold_factor`` × ``ground.radius_m`` of each of its aerodromes the track climbs
    toward that aerodrome's floor within the vertical-rate limit (``ground`` brings its own destination and
    radius: ``destination_lon_lat`` and ``floor_radius_m`` are then unused). Returns the re-flown points, same
    shape."""
    start = np.asarray(start_xyz, dtype=float).reshape(-1, 3)
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 3 or pts.shape[0] != len(start) or pts.shape[2] != 3:
        raise ValueError(f"fly_within: points {pts.shape} do not match {len(start)} start states")
    if dt_s <= 0:
        raise ValueError(f"fly_within: dt_s must be positive, got {dt_s}")
    n_rows, n_steps = pts.shape[:2]
    floor = None
    if ground is not None:
        floor = np.broadcast_to(np.asarray(ground.destination_elevation_m if floor_m is None else floor_m,
                                           dtype=float), (n_rows,))
    elif floor_m is not None:
        if destination_lon_lat is None:
            raise ValueError("fly_within: a floor needs the destination's position")
        floor = np.broadcast_to(np.asarray(floor_m, dtype=float), (n_rows,))
    out = np.full_like(pts, np.nan)
    here = start.copy()
    prev_az = np.full(n_rows, np.nan)  # forward azimuth of the previous step where it was long enough
    finite = np.isfinite(pts).all(axis=2)  # [R, T]: the rows that step at k
    for k in range(n_steps):
        go = finite[:, k]
        n_go = int(np.count_nonzero(go))
        if n_go == 0:
            break
        # every row steps (most steps): views instead of gathered copies
        idx = slice(None) if n_go == n_rows else np.flatnonzero(go)
        here[idx], prev_az[idx] = envelope_step(here[idx], pts[idx, k], prev_az[idx], dt_s, envelope,
                                                destination_lon_lat, None if floor is None else floor[idx],
                                                floor_radius_m, ground)
        out[idx, k] = here[idx]
    return out


def envelope_step(here_xyz: np.ndarray, target_xyz: np.ndarray, prev_az_deg: np.ndarray, dt_s: float,
                  envelope: KinematicEnvelope, destination_lon_lat: tuple[float, float] | None = None, floor_m=None,
                  floor_radius_m: float = 30_000.0, ground: GroundFloor | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``fly_within`` for many aircraft: from ``here_xyz`` [N, 3] toward ``target_xyz`` [N, 3], the
    previous step's forward azimuth ``prev_az_deg`` [N] (NaN: no course, the turn is free). Returns the new
    points [N, 3] and the azimuth to pass to the next step (NaN after a step shorter than ``min_turn_step_m``).
    The floor as in ``fly_within``: ``floor_m`` the destination's (per aircraft or one value), ``ground`` the
    floor everywhere."""
    e = envelope
    x0, y0, z0 = here_xyz[:, 0], here_xyz[:, 1], here_xyz[:, 2]
    az, _, dist = GEOD.inv(x0, y0, target_xyz[:, 0], target_xyz[:, 1])
    az = np.asarray(az, dtype=float)
    dist = np.minimum(np.asarray(dist, dtype=float), e.safety * e.max_ground_speed_mps * dt_s)
    turn_max_deg = e.safety * e.max_turn_rate_deg_s * dt_s
    turn = (az - prev_az_deg + 180.0) % 360.0 - 180.0
    sharp = np.isfinite(turn) & (np.abs(turn) > turn_max_deg)
    az = np.where(sharp, prev_az_deg + np.sign(turn) * turn_max_deg, az)
    x1, y1, _ = GEOD.fwd(x0, y0, az, dist)
    x1, y1 = np.asarray(x1, dtype=float), np.asarray(y1, dtype=float)
    climb_max_m = e.safety * e.max_vertical_rate_mps * dt_s
    z1 = z0 + np.clip(target_xyz[:, 2] - z0, -climb_max_m, climb_max_m)
    if ground is not None:
        dest_floor = ground.destination_elevation_m if floor_m is None else floor_m
        hold_m = ground.radius_m * e.floor_hold_factor
        terms = ground.zone_terms(x1, y1)  # [destination, then each aerodrome; aircraft]
        hold = ground.within_terms(terms, hold_m)
        for z, zone_floor in enumerate([dest_floor, *(elev for _, _, elev in ground.aerodromes)]):
            if hold[z].any():
                z1 = np.where(hold[z], np.maximum(z1, np.minimum(zone_floor, z0 + climb_max_m)), z1)
        z1 = np.maximum(z1, ground.at_terms(terms, dest_floor))
    elif floor_m is not None:
        near = haversine_m(x1, y1, destination_lon_lat[0], destination_lon_lat[1]) <= floor_radius_m * e.floor_hold_factor
        if near.any():
            z1 = np.where(near, np.maximum(z1, np.minimum(floor_m, z0 + climb_max_m)), z1)
    # a short step carries no course (the turn check skips it); the next turn is then unconstrained
    return np.column_stack([x1, y1, z1]), np.where(dist >= e.min_turn_step_m, az, np.nan)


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
