"""Agglomerative Ward clustering of precomputed nDTW, K by maximum silhouette (paper §4.1).

Labels are made deterministic: clusters are ordered by the final-approach course of their medoid
(then by medoid id), so that ``{route}-c0`` names the same approach pattern across reruns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.cluster.hierarchy import fcluster, linkage
from sklearn.metrics import silhouette_score

from .config import ClusterConfig
from .distances import DistanceMatrix

CLUSTER_COLUMNS = ["flight_id", "route", "cluster_key", "is_medoid"]


class ClusteringError(ValueError):
    """The route cannot be clustered as configured; the message names the route."""


def cluster_key(route: str, k: int) -> str:
    if "," in route:
        raise ClusteringError(f"route name {route!r} contains a comma; dynamic partition keys cannot")
    return f"{route}-c{k}"


@dataclass(frozen=True)
class RouteClustering:
    route: str
    flight_ids: np.ndarray
    labels: np.ndarray
    """Ordered cluster index per flight (0…K-1)."""
    silhouette_by_k: dict[int, float]
    medoid_ids: tuple[str, ...]
    """Medoid flight of cluster 0…K-1."""
    approach_course_deg: tuple[float, ...]
    """Final-approach course of each medoid (the ordering key)."""

    @property
    def k(self) -> int:
        return len(self.medoid_ids)

    @property
    def keys(self) -> list[str]:
        return [cluster_key(self.route, k) for k in range(self.k)]

    def sizes(self) -> dict[str, int]:
        counts = np.bincount(self.labels, minlength=self.k)
        return {key: int(c) for key, c in zip(self.keys, counts, strict=True)}

    def table(self) -> pd.DataFrame:
        keys = np.array(self.keys, dtype=object)[self.labels]
        medoids = set(self.medoid_ids)
        return pd.DataFrame(
            {
                "flight_id": self.flight_ids,
                "route": self.route,
                "cluster_key": keys,
                "is_medoid": [f in medoids for f in self.flight_ids],
            }
        )[CLUSTER_COLUMNS]


def final_approach_course_deg(track: pd.DataFrame, window_s: float) -> float:
    """Course (° true, 0…360) from the point ``window_s`` before the last one to the last one."""
    t = track["time_s"].to_numpy()
    lon, lat = track["lon_deg"].to_numpy(), track["lat_deg"].to_numpy()
    i0 = int(np.searchsorted(t, t[-1] - window_s))
    i0 = min(i0, len(t) - 2)
    dx = (lon[-1] - lon[i0]) * np.cos(np.radians(0.5 * (lat[-1] + lat[i0])))
    dy = lat[-1] - lat[i0]
    return float(np.degrees(np.arctan2(dx, dy)) % 360.0)


COMPASS_8 = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")


def entry_direction(lon_deg: float, lat_deg: float, destination) -> str:
    """Compass sector (8 points) of a point seen from the destination: where the traffic comes from."""
    dx = (lon_deg - destination.lon_deg) * np.cos(np.radians(0.5 * (lat_deg + destination.lat_deg)))
    dy = lat_deg - destination.lat_deg
    bearing = float(np.degrees(np.arctan2(dx, dy)) % 360.0)
    return COMPASS_8[int(((bearing + 22.5) % 360.0) // 45.0)]


def cluster_name(entry: str, final_course_deg: float) -> str:
    """A cluster read without the data: its medoid's entry direction and final approach course."""
    return f"from {entry}, final {final_course_deg:03.0f}°"


def ward_labels_by_k(ndtw: np.ndarray, ks: range) -> dict[int, np.ndarray]:
    """Ward linkage on the condensed matrix, cut into each K of ``ks`` (labels 0…K-1, unordered)."""
    condensed = ndtw[np.triu_indices(len(ndtw), k=1)]
    tree = linkage(condensed, method="ward")
    return {k: fcluster(tree, t=k, criterion="maxclust") - 1 for k in ks}


def _medoid(ndtw: np.ndarray, members: np.ndarray) -> int:
    within = ndtw[np.ix_(members, members)].sum(axis=1)
    return int(members[int(np.argmin(within))])  # first (smallest id) on ties: ids are sorted


def cluster_route(dist: DistanceMatrix, points: pd.DataFrame, config: ClusterConfig) -> RouteClustering:
    """Cluster one route's flights; ``points`` (the route's enriched trajectories) give medoid courses."""
    n = len(dist.flight_ids)
    k_hi = config.k_max
    if n <= k_hi:
        raise ClusteringError(
            f"route {dist.route}: {n} flights but up to K={k_hi} clusters requested "
            f"(silhouette needs more flights than clusters; lower k_max or add months)"
        )
    ks = range(2, k_hi + 1)
    labels_by_k = ward_labels_by_k(dist.ndtw, ks)
    silhouette = {}
    for k, lab in labels_by_k.items():
        if len(np.unique(lab)) != k:  # Ward could not produce k distinct groups (duplicate series)
            continue
        silhouette[k] = float(silhouette_score(dist.ndtw, lab, metric="precomputed"))
    if not silhouette:
        raise ClusteringError(f"route {dist.route}: all {n} trajectories are identical, nothing to cluster")
    best_k = max(silhouette, key=lambda k: (silhouette[k], -k))  # smallest K on ties
    raw = labels_by_k[best_k]
    medoids = [_medoid(dist.ndtw, np.flatnonzero(raw == c)) for c in range(best_k)]
    tracks = {fid: g.sort_values("step") for fid, g in points.groupby("flight_id", sort=False)}
    courses = []
    for m in medoids:
        fid = dist.flight_ids[m]
        if fid not in tracks:
            raise ClusteringError(f"route {dist.route}: medoid flight {fid} has no trajectory points")
        courses.append(final_approach_course_deg(tracks[fid], config.approach_window_s))
    order = sorted(range(len(medoids)), key=lambda c: (courses[c], dist.flight_ids[medoids[c]]))
    remap = np.empty(best_k, dtype=int)
    for new, old in enumerate(order):
        remap[raw[medoids[old]]] = new
    return RouteClustering(
        route=dist.route,
        flight_ids=dist.flight_ids,
        labels=remap[raw],
        silhouette_by_k=silhouette,
        medoid_ids=tuple(str(dist.flight_ids[medoids[c]]) for c in order),
        approach_course_deg=tuple(courses[c] for c in order),
    )


def cluster_trajectories(
    distances: dict[str, DistanceMatrix], points: pd.DataFrame, config: ClusterConfig,
    destinations: dict | None = None,
) -> tuple[pd.DataFrame, dict[str, dict]]:
    """Cluster every route; returns the clusters table and a per-route JSON-able summary.

    ``destinations`` (route → ``pipeline.airports.Airport``) names each cluster by its medoid's entry
    direction seen from the destination and its final approach course (``names`` in the summary)."""
    tables, summary = [], {}
    for route in sorted(distances):
        route_points = points[points["route"] == route]
        result = cluster_route(distances[route], route_points, config)
        tables.append(result.table())
        summary[route] = {
            "k": result.k,
            "sizes": result.sizes(),
            "silhouette_by_k": {str(k): v for k, v in result.silhouette_by_k.items()},
            "medoid_ids": dict(zip(result.keys, result.medoid_ids, strict=True)),
            "approach_course_deg": dict(zip(result.keys, result.approach_course_deg, strict=True)),
        }
        dest = (destinations or {}).get(route)
        if dest is not None:
            first = route_points.sort_values("time_s").groupby("flight_id").first()
            summary[route]["names"] = {
                key: cluster_name(entry_direction(float(first.loc[fid, "lon_deg"]), float(first.loc[fid, "lat_deg"]),
                                                  dest), course)
                for key, fid, course in zip(result.keys, result.medoid_ids, result.approach_course_deg, strict=True)}
    if not tables:  # no route: an empty table of the same dtypes
        return pd.DataFrame({"flight_id": pd.Series(dtype=object), "route": pd.Series(dtype=object),
                             "cluster_key": pd.Series(dtype=object), "is_medoid": pd.Series(dtype=bool)}), summary
    return pd.concat(tables, ignore_index=True), summary
