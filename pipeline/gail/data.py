"""Training inputs from the data lake (docs/architecture.md): demonstrations, weather cubes, the route.

A cluster policy learns from the *training* flights of one cluster (``trajectory_clusters`` ∩
``train_test_split``; paper §5.1, MultPolicies); OnePolicy learns from every training flight of a route.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.config import RouteConfig, route_by_name
from pipeline.gail.expert import ExpertSet, expert_from_enriched
from pipeline.lake import DataLake, LakeError
from pipeline.weather.cube import WeatherCube

ENRICHED_TRAJECTORIES = "enriched_trajectories"
SPLIT = ("train_test_split", "split")
CLUSTERS = ("trajectory_clusters", "clusters")


def seed_of_key(key: str, replicate: int = 0) -> int:
    """A stable 31-bit seed derived from a partition key (reruns reproduce).

    ``replicate`` (``TRAINING_SEED``) > 0 draws an independent seed per key for a training replicate, so the
    spread between training seeds can be measured; 0 is the default stream."""
    text = key if replicate == 0 else f"{key}#replicate{int(replicate)}"
    return int(hashlib.sha256(text.encode()).hexdigest()[:8], 16) & 0x7FFFFFFF


@dataclass(frozen=True)
class TrainingData:
    expert: ExpertSet
    cube: WeatherCube
    route: RouteConfig
    months: tuple[str, ...]


def _read(lake: DataLake, asset: str, key: str) -> pd.DataFrame:
    path = lake.table_path(asset, key)
    if not path.is_file():
        raise LakeError(f"{path} does not exist (materialise {asset} first)")
    return pd.read_parquet(path)


def training_flight_ids(lake: DataLake, route: str, cluster_key: str | None) -> list[str]:
    """Training flights of a route, optionally only those of one cluster."""
    split = _read(lake, *SPLIT)
    train = split[(split["split"] == "train") & (split["route"] == route)]
    ids = set(train["flight_id"].astype(str))
    if cluster_key is not None:
        clusters = _read(lake, *CLUSTERS)
        members = clusters[clusters["cluster_key"] == cluster_key]
        if members.empty:
            raise LakeError(f"{lake.table_path(*CLUSTERS)}: no flights in cluster {cluster_key!r}")
        ids &= set(members["flight_id"].astype(str))
    if not ids:
        raise LakeError(f"no training flights for route {route!r}" + (f", cluster {cluster_key!r}" if cluster_key else ""))
    return sorted(ids)


def route_of_cluster(lake: DataLake, cluster_key: str) -> str:
    clusters = _read(lake, *CLUSTERS)
    routes = clusters.loc[clusters["cluster_key"] == cluster_key, "route"].unique()
    if len(routes) != 1:
        raise LakeError(f"{lake.table_path(*CLUSTERS)}: cluster {cluster_key!r} has routes {list(routes)}")
    return str(routes[0])


def load_training_data(lake: DataLake, routes: list[RouteConfig], route: str, cluster_key: str | None) -> TrainingData:
    """Demonstrations of the chosen flights and the weather cubes of the months they fly in."""
    ids = training_flight_ids(lake, route, cluster_key)
    files = lake.monthly_tables(ENRICHED_TRAJECTORIES)
    if not files:
        raise LakeError(f"{lake.asset_dir(ENRICHED_TRAJECTORIES)}: no monthly files (materialise it first)")
    parts = [pd.read_parquet(f, filters=[("flight_id", "in", ids)]) for f in files]
    df = pd.concat([p for p in parts if len(p)], ignore_index=True) if any(len(p) for p in parts) else parts[0]
    expert = expert_from_enriched(df, ids, source=str(lake.asset_dir(ENRICHED_TRAJECTORIES)))
    months = tuple(sorted(set(pd.to_datetime(expert.time_s, unit="s", utc=True).strftime("%Y-%m"))))
    cubes = [WeatherCube.load(lake.table_path("gfs_fields", m, "nc")) for m in months]
    return TrainingData(expert, WeatherCube.concat(cubes), route_by_name(routes, route), months)


def first_points(expert: ExpertSet, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the first point of up to ``n`` flights (with replacement when there are fewer)."""
    f = rng.choice(expert.n_flights, size=n, replace=expert.n_flights < n)
    return expert.offsets[f]
