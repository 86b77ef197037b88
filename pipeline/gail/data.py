"""Training inputs from the warehouse (``pipeline.warehouse``): demonstrations, weather cubes, the route.

A cluster policy learns from the *training* flights of one cluster (``trajectory_clusters`` ∩
``train_test_split``; paper §5.1, MultPolicies); OnePolicy learns from every training flight of a route.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass

import numpy as np

from pipeline.config import RouteConfig, route_by_name
from pipeline.gail.expert import ExpertSet, expert_from_enriched
from pipeline.geo import haversine_m
from pipeline.inputs import InputSet, WindowInputs, common_inputs
from pipeline.lake import DataLake
from pipeline.warehouse import ENRICHED_TRAJECTORIES, Warehouse, flight_months
from pipeline.weather.cube import WeatherCube

ARRIVAL_SLACK_M = 500.0
"""Added to the farthest expert arrival when it lies beyond the route's arrival radius: about one 5 s step of
an aircraft on final (~70 m/s), so a policy that follows the expert's last step still ends inside."""


def seed_of_key(key: str, replicate: int = 0) -> int:
    """A stable 31-bit seed derived from a partition key (reruns reproduce).

    ``replicate`` (``TRAINING_SEED``) > 0 draws an independent seed per key for a training replicate, so the
    spread between training seeds can be measured; 0 is the default stream."""
    text = key if replicate == 0 else f"{key}#replicate{int(replicate)}"
    return int(hashlib.sha256(text.encode()).hexdigest()[:8], 16) & 0x7FFFFFFF


@dataclass(frozen=True)
class TrainingData:
    expert: ExpertSet
    cube: WeatherCube | None
    """The months' weather; None without GRIB (the demonstrations then have no NOAA block)."""
    route: RouteConfig
    """The route as the episodes see it: its ``arrival_radius_m`` reaches every expert flight's last point
    (``arrival_radius_for``)."""
    months: tuple[str, ...]
    inputs: WindowInputs = WindowInputs(InputSet(), ())
    """The weather blocks present in every month of the training window (``pipeline.inputs.common_inputs``):
    what the policies of this lake take."""
    held_out: ExpertSet | None = None
    """The route's calibration flights of the same cluster (all the route's for OnePolicy): what the stopping rule
    scores the policy on (``pipeline.gail.validation``); None where there are none."""


def expert_arrival_distances_m(expert: ExpertSet, route: RouteConfig) -> np.ndarray:
    """Distance of each expert flight's last point from the destination's reference point."""
    last = expert.offsets[1:] - 1
    d = route.destination
    return haversine_m(expert.lon_deg[last], expert.lat_deg[last], d.lon_deg, d.lat_deg)


def arrival_radius_for(expert: ExpertSet, route: RouteConfig) -> float:
    """The episode's arrival radius (paper §5.1: 5 km), widened when some expert flight ends farther out.

    Landings in one runway direction end their airborne track at that direction's threshold, which at
    airports with 3–4 km runways lies 5–6 km from the reference point: with the paper's 5 km those experts
    could never "arrive", and an episode that follows them would fly on past the airport."""
    farthest = float(expert_arrival_distances_m(expert, route).max())
    return max(route.arrival_radius_m, farthest + ARRIVAL_SLACK_M) if farthest > route.arrival_radius_m else \
        route.arrival_radius_m


def load_training_data(lake: DataLake, routes: list[RouteConfig], route: str, cluster_key: str | None) -> TrainingData:
    """Demonstrations of the chosen flights and the weather cubes of the months they fly in.

    The weather blocks are those present in every enriched month of the training window (a lake with GRIB
    for some months and not others trains every policy without the NOAA block, so that all its policies take
    the same inputs); without GRIB there is no cube."""
    wh = Warehouse(lake)
    inputs = common_inputs(wh)
    ids = wh.training_flight_ids(route, cluster_key)
    df = wh.read_months(ENRICHED_TRAJECTORIES, filters=[("flight_id", "in", ids)])
    expert = expert_from_enriched(df, ids, source=str(lake.asset_dir(ENRICHED_TRAJECTORIES)), inputs=inputs.inputs)
    months = tuple(flight_months(expert.time_s))
    cfg = route_by_name(routes, route)
    episode_route = dataclasses.replace(cfg, arrival_radius_m=arrival_radius_for(expert, cfg))
    cube = wh.weather_cube(months) if inputs.inputs.noaa else None
    return TrainingData(expert, cube, episode_route, months, inputs,
                        _held_out(wh, route, cluster_key, str(lake.asset_dir(ENRICHED_TRAJECTORIES)), inputs))


def _held_out(wh: Warehouse, route: str, cluster_key: str | None, source: str, inputs: WindowInputs
              ) -> ExpertSet | None:
    """The calibration flights' demonstrations, in the training flights' layout; None where there are none."""
    ids = wh.calibration_flight_ids(route, cluster_key)
    if not ids:
        return None
    df = wh.read_months(ENRICHED_TRAJECTORIES, filters=[("flight_id", "in", ids)])
    return expert_from_enriched(df, ids, source=source, inputs=inputs.inputs) if len(df) else None


def first_points(expert: ExpertSet, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the first point of up to ``n`` flights (with replacement when there are fewer)."""
    f = rng.choice(expert.n_flights, size=n, replace=expert.n_flights < n)
    return expert.offsets[f]
