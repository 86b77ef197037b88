"""Model-free forecasts the learned policies must beat: the nearest-neighbour analogue and constant velocity.

* **Analogue** (the standard analogue baseline of trajectory prediction): among the route's training flights,
  the one whose state at some point is closest to the start state, continued from that point. Distance
  between two states: ``sqrt((d_h / s_h)² + (Δalt / s_v)² [+ (Δelapsed / s_t)²])`` with d_h the horizontal
  distance in metres (azimuthal equidistant about the destination). The default scales are the radar
  separation minima, 5 NM horizontally and 1000 ft vertically: two aircraft that close share the airspace,
  so 1 km laterally weighs like 33 m vertically. The continuation is translated (lon, lat, alt) so that it
  starts exactly at the start state, and re-timed from the start time.
* **ConstantVelocity**: dead reckoning of the start velocity along the great circle (the course turns as a
  great circle does), with a constant vertical rate, the altitude kept between the route's ground floor
  (``pipeline.forecast.ground.GroundFloor``: the aerodromes' field elevations near them, sea level elsewhere)
  and an airliner ceiling, until within the arrival radius, at the point cap, or out of the region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from pipeline.config import BoundingBox, RouteConfig
from pipeline.forecast.ground import GroundFloor
from pipeline.geo import GEOD, haversine_m, local_projection

AIRLINER_CEILING_M = 12_500.0
"""Highest altitude the constant-velocity climb is continued to: about FL410, the service ceiling of the
common airliner types."""


def _scaled(centre: tuple[float, float], scales: tuple[float, ...], lon_deg, lat_deg, alt_m, elapsed_s) -> np.ndarray:
    """States as the analogue search compares them: projected metres, altitude and elapsed time over their scales."""
    x, y = local_projection(*centre).transform(np.asarray(lon_deg, dtype=float), np.asarray(lat_deg, dtype=float))
    cols = [np.asarray(x) / scales[0], np.asarray(y) / scales[0], np.asarray(alt_m, dtype=float) / scales[1]]
    if len(scales) == 3:
        cols.append(np.asarray(elapsed_s, dtype=float) / scales[2])
    return np.column_stack(cols)


@dataclass(frozen=True)
class AnalogueLibrary:
    """The training flights of one route, indexed by their states for nearest-neighbour look-ups."""

    route: str
    flight_ids: np.ndarray
    """Flight of every indexed point."""
    points: np.ndarray
    """(n, 3) lon_deg, lat_deg, alt_m of every training point, flights contiguous and in step order."""
    next_of_flight_end: np.ndarray
    """Per point: the index one past its flight's last point."""
    searchable: np.ndarray
    """Indices of the points that have a successor (a flight's last point cannot be continued)."""
    tree: cKDTree
    """Over the scaled states of ``searchable``."""
    projection_centre: tuple[float, float]
    scales: tuple[float, ...]
    """Horizontal (m), vertical (m) and, when elapsed time is used, elapsed-time (s) scale."""

    def nearest(self, lon_deg, lat_deg, alt_m, elapsed_s) -> np.ndarray:
        """Index (into ``points``) of the nearest continuable training point to each state."""
        _, i = self.tree.query(_scaled(self.projection_centre, self.scales, lon_deg, lat_deg, alt_m, elapsed_s))
        return self.searchable[np.asarray(i, dtype=np.int64)]

    def forecast(self, start: np.ndarray, elapsed_s: float) -> tuple[np.ndarray, str]:
        """(points after the start, the analogue's flight id) for one start state (lon_deg, lat_deg, alt_m)."""
        j = int(self.nearest([start[0]], [start[1]], [start[2]], [elapsed_s])[0])
        rest = self.points[j + 1:self.next_of_flight_end[j]]
        return rest + (np.asarray(start, dtype=float) - self.points[j]), str(self.flight_ids[j])


def analogue_library(route: RouteConfig, training: pd.DataFrame, horizontal_scale_m: float, vertical_scale_m: float,
                     elapsed_scale_s: float | None = None) -> AnalogueLibrary:
    """Index the route's training trajectories (flight_id, step, time_s, lon_deg, lat_deg, alt_m)."""
    if training.empty:
        raise ValueError(f"analogue_library: no training trajectories for route {route.name}")
    traj = training.sort_values(["flight_id", "step"], kind="stable")
    xyz = traj[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
    if not np.isfinite(xyz).all():
        bad = traj.loc[~np.isfinite(xyz).all(axis=1), "flight_id"].unique()[:5]
        raise ValueError(f"analogue_library: route {route.name}: NaN positions in training flights {list(bad)}")
    fid = traj["flight_id"].astype(str).to_numpy()
    first = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])
    ends = np.r_[first[1:], len(fid)]
    end_of = np.repeat(ends, np.diff(np.r_[first, len(fid)]))
    t = traj["time_s"].to_numpy(dtype=float)
    elapsed = t - np.repeat(t[first], np.diff(np.r_[first, len(fid)]))
    searchable = np.flatnonzero(np.arange(len(fid)) + 1 < end_of)
    if not len(searchable):
        raise ValueError(f"analogue_library: route {route.name}: every training flight has a single point")
    scales = (float(horizontal_scale_m), float(vertical_scale_m))
    if elapsed_scale_s is not None:
        scales += (float(elapsed_scale_s),)
    centre = (route.destination.lon_deg, route.destination.lat_deg)
    s = searchable
    tree = cKDTree(_scaled(centre, scales, xyz[s, 0], xyz[s, 1], xyz[s, 2], elapsed[s]))
    return AnalogueLibrary(route.name, fid, xyz, end_of, searchable, tree, centre, scales)


def constant_velocity_tracks(start: pd.DataFrame, route: RouteConfig, region: BoundingBox, max_points: int,
                             floor_m: float, ceiling_m: float = AIRLINER_CEILING_M,
                             floor_radius_m: float = 30_000.0) -> list[np.ndarray]:
    """Dead-reckoned points after each start (columns lon_deg, lat_deg, alt_m, course_deg, gs_mps, vrate_mps).

    Every step of ``route.dt_s`` moves ``gs_mps·dt`` along the great circle and ``vrate_mps·dt`` vertically,
    the altitude clipped to [the ground floor at the new point, max(ceiling_m, start altitude)]: the route's
    ``GroundFloor`` with ``floor_radius_m``, ``floor_m`` the destination's floor. A track ends at its first point
    within the arrival radius, outside ``region``, or at ``max_points`` points (start included), that point
    included — the rules a policy rollout ends by (``pipeline.gail.env.outcome_after_step``)."""
    n = len(start)
    lon, lat, alt = (start[c].to_numpy(dtype=float).copy() for c in ("lon_deg", "lat_deg", "alt_m"))
    az = start["course_deg"].to_numpy(dtype=float).copy()
    step_m = start["gs_mps"].to_numpy(dtype=float) * route.dt_s
    climb_m = start["vrate_mps"].to_numpy(dtype=float) * route.dt_s
    top = np.maximum(ceiling_m, alt)
    dest = route.destination
    ground = GroundFloor.for_route(route, floor_radius_m)
    points = np.full((n, max(max_points - 1, 0), 3), np.nan)
    length = np.zeros(n, dtype=np.int64)
    going = np.ones(n, dtype=bool)
    for k in range(max_points - 1):
        if not going.any():
            break
        g = np.flatnonzero(going)
        lo, la, back = GEOD.fwd(lon[g], lat[g], az[g], step_m[g])
        lon[g], lat[g], az[g] = lo, la, (np.asarray(back) + 180.0) % 360.0
        alt[g] = np.clip(alt[g] + climb_m[g], ground.at(lon[g], lat[g], floor_m), top[g])
        points[g, k] = np.column_stack([lon[g], lat[g], alt[g]])
        length[g] += 1
        arrived = haversine_m(lon[g], lat[g], dest.lon_deg, dest.lat_deg) <= route.arrival_radius_m
        left = ~np.asarray(region.contains(lon[g], lat[g]))
        going[g[arrived | left]] = False
    return [points[i, :length[i]] for i in range(n)]


def arrived(track: np.ndarray, route: RouteConfig) -> bool:
    """Whether a track's last point lies within the route's arrival radius."""
    return bool(haversine_m(track[-1, 0], track[-1, 1], route.destination.lon_deg, route.destination.lat_deg)
                <= route.arrival_radius_m)
