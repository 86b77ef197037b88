"""The ground floor no forecast point goes below, anywhere along a route.

Track altitudes are pressure altitudes; the ground under them is only known at the route's aerodromes, from
their field elevations (``pipeline.airports``). The project has no terrain model, so the floor is:

* within ``radius_m`` of the destination, the destination's floor: its field pressure altitude under the
  forecast QNH (``pipeline.weather.isa.field_pressure_altitude_m``), or its field elevation without a QNH;
* within ``radius_m`` of the route's other aerodromes (the origin, when the route has one), their field
  elevation;
* everywhere, ``base_m``: sea level, or the lowest of those field elevations where one lies below sea level.

Sea level is a lower bound of the ground on almost every route, not the ground itself: over a plateau a point
can be above this floor and still below the terrain. The floor only rules out what no terrain allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.config import RouteConfig
from pipeline.geo import haversine_term_of, within_m

__all__ = ["GroundFloor"]


@dataclass(frozen=True, kw_only=True)
class GroundFloor:
    """The ground floor of one route (see the module docstring); ``at`` on numpy arrays, ``at_torch`` on
    tensors."""

    destination_lon_lat: tuple[float, float]
    destination_elevation_m: float
    """The destination's field elevation: its floor where no per-point floor is given."""
    aerodromes: tuple[tuple[float, float, float], ...] = ()
    """(lon_deg, lat_deg, field elevation m) of the route's other aerodromes: the origin when it has one."""
    base_m: float
    """The floor away from the aerodromes."""
    radius_m: float = 30_000.0
    """Each aerodrome's floor holds within this distance of its reference point."""

    def __post_init__(self) -> None:
        if not self.radius_m > 0.0:
            raise ValueError(f"GroundFloor.radius_m must be positive, got {self.radius_m}")

    @classmethod
    def for_route(cls, route: RouteConfig, radius_m: float = 30_000.0) -> GroundFloor:
        """The route's floor: the destination's and the origin's (if any) within ``radius_m`` of them, and
        elsewhere sea level, or the lowest of the route's field elevations where it lies below sea level.
        The project has no terrain model: away from the aerodromes sea level is the floor, a lower bound of the
        ground on almost every route, not the terrain itself."""
        dest = route.destination
        others = () if route.origin is None else (
            (float(route.origin.lon_deg), float(route.origin.lat_deg), float(route.origin.elevation_m)),)
        lowest = min([float(dest.elevation_m), *(z for _, _, z in others)])
        return cls(destination_lon_lat=(float(dest.lon_deg), float(dest.lat_deg)),
                   destination_elevation_m=float(dest.elevation_m), aerodromes=others,
                   base_m=min(0.0, lowest), radius_m=float(radius_m))

    def at(self, lon_deg, lat_deg, destination_floor_m=None) -> np.ndarray:
        """The floor (m) at each point (numpy, broadcasting): max(``base_m``, ``destination_floor_m`` within
        ``radius_m`` of the destination, each aerodrome's elevation within ``radius_m`` of it).
        ``destination_floor_m``: one value or one per point; None = the destination's field elevation."""
        return self.at_terms(self.zone_terms(lon_deg, lat_deg), destination_floor_m)

    def zone_terms(self, lon_deg, lat_deg) -> np.ndarray:
        """The haversine terms h = sin²(Δφ/2) + cos φ cos φ_z sin²(Δλ/2) of the points from the destination (row
        0), then from each of ``aerodromes``: [1 + len(aerodromes), *the points' broadcast shape]. A point lies
        within r of zone z where h ≤ sin²(r / 2R) (``within_terms``): the great-circle test without the inverse
        sine, as ``pipeline.geo.within_m``."""
        lon, lat = np.asarray(lon_deg, dtype=float), np.asarray(lat_deg, dtype=float)
        zones = np.array([self.destination_lon_lat, *((a_lon, a_lat) for a_lon, a_lat, _ in self.aerodromes)])
        shape = (-1,) + (1,) * len(np.broadcast_shapes(lon.shape, lat.shape))
        z_lon, z_lat = zones[:, 0].reshape(shape), zones[:, 1].reshape(shape)
        half_dlat = np.square(np.sin((lat - z_lat) * (math.pi / 360.0)))
        half_dlon = np.square(np.sin((lon - z_lon) * (math.pi / 360.0)))
        return half_dlat + np.cos(lat * (math.pi / 180.0)) * np.cos(z_lat * (math.pi / 180.0)) * half_dlon

    @staticmethod
    def within_terms(terms: np.ndarray, radius_m: float) -> np.ndarray:
        """Where ``zone_terms`` put a point within ``radius_m`` of a zone (NaN: nowhere)."""
        return terms <= haversine_term_of(radius_m)

    def at_terms(self, terms: np.ndarray, destination_floor_m=None) -> np.ndarray:
        """``at`` from the points' ``zone_terms`` (a caller that also tests the points against another radius
        computes them once)."""
        dest_floor = np.asarray(self.destination_elevation_m if destination_floor_m is None else destination_floor_m,
                                dtype=float)
        near = self.within_terms(terms, self.radius_m)
        floor = np.maximum(np.full(np.broadcast_shapes(near.shape[1:], dest_floor.shape), self.base_m),
                           np.where(near[0], dest_floor, -np.inf))
        for z, (_, _, elev) in enumerate(self.aerodromes, start=1):
            floor = np.where(near[z], np.maximum(floor, elev), floor)
        return floor

    def at_torch(self, lon, lat, destination_floor_m=None, near_destination=None):
        """``at`` on float64 tensors (on their device): ``lon``, ``lat`` and ``destination_floor_m`` (a tensor
        per point, a number, or None = the destination's field elevation). ``near_destination``: the points within
        ``radius_m`` of the destination where the caller has tested that already (a boolean tensor), else None."""
        import torch

        d_lon, d_lat = self.destination_lon_lat
        dest_floor = torch.as_tensor(self.destination_elevation_m if destination_floor_m is None
                                     else destination_floor_m, dtype=torch.float64, device=lon.device)
        shape = lon.shape if lon.shape == lat.shape and dest_floor.shape in (lon.shape, ()) else \
            torch.broadcast_shapes(lon.shape, lat.shape, dest_floor.shape)
        floor = torch.full(shape, self.base_m, dtype=torch.float64, device=lon.device)
        near = within_m(lon, lat, d_lon, d_lat, self.radius_m) if near_destination is None else near_destination
        if bool(near.any()):
            floor = torch.where(near, torch.maximum(floor, dest_floor), floor)
        for a_lon, a_lat, elev in self.aerodromes:
            near = within_m(lon, lat, a_lon, a_lat, self.radius_m)
            if bool(near.any()):
                floor = torch.where(near, torch.clamp(floor, min=elev), floor)
        return floor
