"""An airliner's kinematic envelope, and one step flown within it.

``envelope_step`` moves many aircraft one Δt toward the points they would reach unconstrained, with ground
speed, vertical rate and turn rate capped at ``safety`` × the envelope's limits and, within a radius of the
destination, not below a floor. Distances and courses are WGS84 geodesics (``pipeline.geo.GEOD``), the
definitions of the evaluation's plausibility checks: ground speed = the geodesic length of a step / Δt, turn
rate = the change of the step's forward azimuth between consecutive steps / Δt, checked only where both steps
are at least ``min_turn_step_m`` long. The rollout flies the forecast's runs this way
(``pipeline.gail.rollout``), and ``pipeline.predict.envelope`` re-flies whole tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geo import GEOD, haversine_m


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

    def __post_init__(self) -> None:
        if min(self.max_ground_speed_mps, self.max_vertical_rate_mps, self.max_turn_rate_deg_s) <= 0:
            raise ValueError(f"KinematicEnvelope: limits must be positive, got {self}")
        if not 0.0 < self.safety <= 1.0:
            raise ValueError(f"KinematicEnvelope.safety must be in (0, 1], got {self.safety}")


def envelope_step(here_xyz: np.ndarray, target_xyz: np.ndarray, prev_az_deg: np.ndarray, dt_s: float,
                  envelope: KinematicEnvelope, destination_lon_lat: tuple[float, float] | None = None, floor_m=None,
                  floor_radius_m: float = 30_000.0) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``fly_within`` for many aircraft: from ``here_xyz`` [N, 3] toward ``target_xyz`` [N, 3], the
    previous step's forward azimuth ``prev_az_deg`` [N] (NaN: no course, the turn is free). Returns the new
    points [N, 3] and the azimuth to pass to the next step (NaN after a step shorter than ``min_turn_step_m``)."""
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
    if floor_m is not None:
        near = haversine_m(x1, y1, destination_lon_lat[0], destination_lon_lat[1]) <= floor_radius_m
        z1 = np.where(near, np.maximum(z1, np.minimum(floor_m, z0 + climb_max_m)), z1)
    # a short step carries no course (the turn check skips it); the next turn is then unconstrained
    return np.column_stack([x1, y1, z1]), np.where(dist >= e.min_turn_step_m, az, np.nan)
