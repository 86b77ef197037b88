"""Agglomerative Ward clustering of precomputed nDTW, K by maximum silhouette (paper §4.1), nested in the flights'
landing directions.

Whole-track nDTW is dominated by where a flight enters the terminal area; the runway it lands on shows only in its
last tens of kilometres. So a route's flights are first grouped by landing direction (``pipeline.cluster.landing``:
the circular-gap groups of their final courses) and clustered within each direction: every cluster lands one
way by construction. The route's clusters are a cut of the forest of the directions' Ward trees (a merge across
two directions is never made), K chosen by the route's maximum silhouette as in the paper:

* a direction with fewer than ``2 × min_train_flights_per_cluster`` flights (two clusters of it could not both
  train a policy) is one cluster on its own, never split and never merged into another direction;
* the other directions are cut into clusters: starting from one cluster per direction, the next cluster is made
  by undoing the highest remaining Ward merge of any of them (at most ``k_max`` clusters per direction, and fewer
  than its flights), and K is the maximiser of the route's silhouette over these cuts (every flight scored, the
  small directions' clusters included; smallest K on ties). A route that lands one way is the paper's clustering,
  K over 2…k_max; with several directions the first cut is one cluster per direction, so a direction is split
  only where that raises the route's silhouette (whole-track nDTW within one direction still separates the
  entry streams).

A flight without a measurable landing course (track shorter than ``landing_window_s``) is left out and counted.
Labels are made deterministic: clusters are ordered by landing direction (its mean course), then by the
final-approach course of their medoid, then by medoid id, so that ``{route}-c0`` names the same approach pattern
across reruns.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.cluster.hierarchy import fcluster, linkage
from sklearn.metrics import silhouette_score

from .config import ClusterConfig
from .distances import DistanceMatrix
from .landing import (
    LandingDirections,
    group_landing_directions,
    landing_courses,
    rare_direction_mask,
    rare_summary,
)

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
    """The clustered flights (sorted): the route's flights with a measurable landing course."""
    labels: np.ndarray
    """Ordered cluster index per flight (0…K-1)."""
    silhouette_by_k: dict[int, float]
    """Route silhouette of each K tried (over the flights of the directions that were split; K counts every
    cluster of the route); empty when no direction was large enough to split."""
    medoid_ids: tuple[str, ...]
    """Medoid flight of cluster 0…K-1."""
    approach_course_deg: tuple[float, ...]
    """Final-approach course of each medoid (the ordering key within a landing direction)."""
    directions: LandingDirections | None = None
    """Landing directions of ``flight_ids`` (in their order)."""
    cluster_direction: tuple[int, ...] = ()
    """Landing direction of cluster 0…K-1 (index into ``directions``)."""
    unsplit_directions: tuple[int, ...] = ()
    """Directions too small to split (fewer than ``2 × min_train_flights_per_cluster`` flights): one cluster each."""
    skipped_ids: tuple[str, ...] = field(default=())
    """Flights left out: no measurable landing course."""
    rare_ids: tuple[str, ...] = field(default=())
    """Flights left out: their landing direction is too rare to learn from (``landing.rare_direction_mask``)."""
    rare_courses_deg: tuple[float, ...] = field(default=())
    """Landing course of each of ``rare_ids``."""

    @property
    def k(self) -> int:
        return len(self.medoid_ids)

    @property
    def keys(self) -> list[str]:
        return [cluster_key(self.route, k) for k in range(self.k)]

    def sizes(self) -> dict[str, int]:
        counts = np.bincount(self.labels, minlength=self.k)
        return {key: int(c) for key, c in zip(self.keys, counts, strict=True)}

    def direction_course_of_cluster(self) -> list[float]:
        """Mean landing course of each cluster's direction (what its name says after ``final``)."""
        return [self.directions.mean_course_deg[d] for d in self.cluster_direction]

    def landing_summary(self, min_split: int) -> list[dict]:
        """JSON-able, per landing direction: name, mean course, arc, flights, its cluster keys, and whether it was
        one cluster for being too small."""
        out = self.directions.summary()
        for d, row in enumerate(out):
            row["cluster_keys"] = [k for k, cd in zip(self.keys, self.cluster_direction, strict=True) if cd == d]
            row["one_cluster_too_small"] = d in self.unsplit_directions
            if row["one_cluster_too_small"]:
                row["note"] = (f"{row['n_flights']} flight(s), fewer than 2 × min_train_flights_per_cluster = "
                               f"{min_split}: one cluster on its own, never merged into another direction")
        return out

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


def subset_distances(dist: DistanceMatrix, rows: np.ndarray) -> DistanceMatrix:
    """The matrix of the flights ``rows`` (a mask or sorted indices) only; ``dist`` itself when that is all."""
    rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, dtype=int)
    if len(rows) == len(dist.flight_ids):
        return dist
    return DistanceMatrix(dist.route, dist.flight_ids[rows], dist.ndtw[np.ix_(rows, rows)], dist.content_sha[rows],
                          dist.feature_mean, dist.feature_std, dist.settings)


def min_split_flights(config: ClusterConfig) -> int:
    """Fewest flights of a landing direction that is split into clusters: two clusters that could each train a
    policy (``2 × min_train_flights_per_cluster``), and never fewer than 3 (silhouette needs K < n)."""
    return max(2 * config.min_train_flights_per_cluster, 3)


def _forest_cut(ndtw: np.ndarray, direction: np.ndarray, n_directions: int, config: ClusterConfig, route: str,
                names: list[str]) -> tuple[np.ndarray, dict[int, float], tuple[int, ...]]:
    """Raw labels (unordered, each cluster within one direction), silhouette by K (K counting every cluster), and
    the directions too small to split (see the module docstring). ``direction`` ≥ 0 for every flight."""
    min_split = min_split_flights(config)
    counts = np.bincount(direction, minlength=n_directions)
    split = [d for d in range(n_directions) if counts[d] >= min_split]
    small = tuple(d for d in range(n_directions) if 0 < counts[d] < min_split)
    trees, merges = {}, []
    for d in split:
        idx = np.flatnonzero(direction == d)
        tree = linkage(ndtw[np.ix_(idx, idx)][np.triu_indices(len(idx), k=1)], method="ward")
        cap = min(config.k_max, len(idx) - 1)
        trees[d] = (idx, tree)
        merges += [(-float(tree[-1 - j, 2]), d, j) for j in range(cap - 1)]  # its top merges, highest first
    merges.sort()  # across directions: the next cluster undoes the highest merge left (ties: direction order)

    def cut(k_split: int) -> np.ndarray:
        per = dict.fromkeys(split, 1)
        for _, d, _ in merges[: k_split - len(split)]:
            per[d] += 1
        labels = np.empty(len(direction), dtype=int)
        offset = 0
        for d in split:
            idx, tree = trees[d]
            labels[idx] = offset + (fcluster(tree, t=per[d], criterion="maxclust") - 1 if per[d] > 1 else 0)
            offset += per[d]
        for i, d in enumerate(small):  # one cluster each, after the split directions' clusters
            labels[direction == d] = offset + i
        return labels

    silhouette, best, best_labels = {}, None, None
    for k_split in range(max(len(split), 2 - len(small)), len(split) + len(merges) + 1):
        labels = cut(k_split)
        k = k_split + len(small)
        if len(np.unique(labels)) != k:  # Ward could not produce that many groups (duplicate series)
            continue
        score = float(silhouette_score(ndtw, labels, metric="precomputed"))
        silhouette[k] = score
        if best is None or score > best:  # strict: the smallest K on ties
            best, best_labels = score, labels
    if best_labels is None:
        if len(split) == 1 and not small:
            raise ClusteringError(f"route {route}: all {counts[split[0]]} trajectories landing {names[split[0]]} "
                                  f"are identical, nothing to cluster")
        best_labels = cut(len(split))  # nothing to score (one direction, too small to split): one cluster
    return best_labels, silhouette, small


def cluster_route(dist: DistanceMatrix, points: pd.DataFrame, config: ClusterConfig,
                  directions: LandingDirections | None = None) -> RouteClustering:
    """Cluster one route's flights nested in their landing directions (see the module docstring).

    ``points`` (the route's trajectories: ``flight_id, step, time_s, lon_deg, lat_deg``) give the landing courses
    and medoid courses. ``directions``, aligned with ``dist.flight_ids``, gives the directions when they were made
    from more flights than the matrix holds (a sampled route); by default they are made from these flights."""
    n = len(dist.flight_ids)
    tracks = {fid: g.sort_values("step") for fid, g in points.groupby("flight_id", sort=False)}
    if directions is None:
        missing = [f for f in dist.flight_ids if f not in tracks]
        if missing:
            raise ClusteringError(f"route {dist.route}: flight {missing[0]} has no trajectory points "
                                  f"({len(missing)} of {n}); its landing direction cannot be measured")
        courses = landing_courses(points[points["flight_id"].isin(dist.flight_ids)], config.landing_window_s)
        courses = courses.reindex(dist.flight_ids).to_numpy()
        rare = rare_direction_mask(courses, config.landing_gap_deg, config.min_train_flights_per_cluster)
        rare_ids = tuple(str(f) for f in dist.flight_ids[rare])
        rare_courses = tuple(float(c) for c in courses[rare])
        directions = group_landing_directions(np.where(rare, np.nan, courses), config.landing_gap_deg)
    elif len(directions.direction) != n:
        raise ClusteringError(f"route {dist.route}: landing directions of {len(directions.direction)} flights for a "
                              f"matrix of {n}")
    else:
        rare_ids, rare_courses = (), ()
    measured = directions.direction >= 0
    rare_set = set(rare_ids)
    skipped = tuple(str(f) for f in dist.flight_ids[~measured] if str(f) not in rare_set)
    if measured.sum() < 2:
        raise ClusteringError(
            f"route {dist.route}: {int(measured.sum())} of {n} flights have a measurable landing course (a track "
            f"of at least landing_window_s = {config.landing_window_s:g} s) in a landing direction with at least "
            f"min_train_flights_per_cluster = {config.min_train_flights_per_cluster} flights ({len(rare_ids)} in "
            f"rarer directions); clustering needs at least 2")
    dist = subset_distances(dist, measured)
    directions = directions.take(measured)
    raw, silhouette, small = _forest_cut(dist.ndtw, directions.direction, directions.n_directions, config, dist.route,
                                         directions.names())
    n_clusters = int(raw.max()) + 1
    medoids = [_medoid(dist.ndtw, np.flatnonzero(raw == c)) for c in range(n_clusters)]
    courses = []
    for m in medoids:
        fid = dist.flight_ids[m]
        if fid not in tracks:
            raise ClusteringError(f"route {dist.route}: medoid flight {fid} has no trajectory points")
        courses.append(final_approach_course_deg(tracks[fid], config.approach_window_s))
    cluster_dir = [int(directions.direction[m]) for m in medoids]
    order = sorted(range(n_clusters), key=lambda c: (cluster_dir[c], courses[c], dist.flight_ids[medoids[c]]))
    remap = np.empty(n_clusters, dtype=int)
    for new, old in enumerate(order):
        remap[old] = new
    return RouteClustering(
        route=dist.route,
        flight_ids=dist.flight_ids,
        labels=remap[raw],
        silhouette_by_k=silhouette,
        medoid_ids=tuple(str(dist.flight_ids[medoids[c]]) for c in order),
        approach_course_deg=tuple(courses[c] for c in order),
        directions=directions,
        cluster_direction=tuple(cluster_dir[c] for c in order),
        unsplit_directions=small,
        skipped_ids=skipped,
        rare_ids=rare_ids,
        rare_courses_deg=rare_courses,
    )


def skipped_summary(skipped, config: ClusterConfig) -> dict:
    """JSON-able count and ids of the flights left out for want of a measurable landing course."""
    ids = sorted(str(f) for f in skipped)
    return {"n_flights": len(ids), "flight_ids": ids,
            "reason": f"no measurable landing course (a track shorter than landing_window_s = "
                      f"{config.landing_window_s:g} s, a non-finite position in it, or no movement over it): not "
                      f"clustered"}


def landing_rule(config: ClusterConfig) -> dict:
    """The landing-direction rule a clustering was made with (stored with it; a change re-clusters)."""
    return {"window_s": float(config.landing_window_s), "gap_deg": float(config.landing_gap_deg)}


def cluster_trajectories(
    distances: dict[str, DistanceMatrix], points: pd.DataFrame, config: ClusterConfig,
    destinations: dict | None = None,
) -> tuple[pd.DataFrame, dict[str, dict]]:
    """Cluster every route; returns the clusters table and a per-route JSON-able summary.

    ``destinations`` (route → ``pipeline.airports.Airport``) names each cluster by its medoid's entry
    direction seen from the destination and its landing direction's mean course (``names`` in the summary).
    The summary lists the landing directions (course, flights, cluster keys) and the flights left out."""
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
            "landing_directions": result.landing_summary(min_split_flights(config)),
            "landing_rule": landing_rule(config),
            "landing_skipped": skipped_summary(result.skipped_ids, config),
            "landing_rare": rare_summary(result.rare_ids, result.rare_courses_deg, config.min_train_flights_per_cluster),
        }
        dest = (destinations or {}).get(route)
        if dest is not None:
            first = route_points.sort_values("time_s").groupby("flight_id").first()
            summary[route]["names"] = {
                key: cluster_name(entry_direction(float(first.loc[fid, "lon_deg"]), float(first.loc[fid, "lat_deg"]),
                                                  dest), course)
                for key, fid, course in zip(result.keys, result.medoid_ids, result.direction_course_of_cluster(),
                                            strict=True)}
    if not tables:  # no route: an empty table of the same dtypes
        return pd.DataFrame({"flight_id": pd.Series(dtype=object), "route": pd.Series(dtype=object),
                             "cluster_key": pd.Series(dtype=object), "is_medoid": pd.Series(dtype=bool)}), summary
    return pd.concat(tables, ignore_index=True), summary
