"""Clusters of a route that grows month by month: assign new flights, re-cluster on drift, keep the keys.

The state between runs is a :class:`ClusterModel` per route: the cluster keys, each cluster's prototype
series (standardised and strided as the DTW sees them), the standardisation they were made with, the
distribution of assignment distances at clustering time, and the content hash of every flight already
placed. A run then

1. keeps the cluster of every known, unchanged flight;
2. assigns every new (or changed) flight to the nearest prototype (``pipeline.cluster.assign``);
3. re-clusters only when asked (``force_recluster``) or when the new flights drift away from the prototypes:
   their median assignment nDTW exceeds ``drift_median_ratio`` × the clustering's median, or more than
   ``drift_outlier_fraction`` of them lie beyond the clustering's ``outlier_quantile``;
4. after a re-clustering, matches new clusters to old ones by the nDTW between their medoids (Hungarian
   assignment): a matched cluster keeps its old key ``{route}-c{k}``, an unmatched one gets the next unused
   index, and old keys left without a partner are reported as vanished. Partitions (and the policies trained
   on them) therefore do not churn when the clusters merely shift.

Without a previous model the clustering is the exact one of ``cluster_route`` on the sample, keys in its
order: at or below ``exact_max_flights`` flights it is exactly the paper's clustering of every flight.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from .assign import (
    AssignStats,
    PrototypeIndex,
    assign_to_prototypes,
    cluster_prototypes,
    dtw_input,
    ndtw_pair,
    sample_assignment_ndtw,
)
from .clustering import ClusteringError, cluster_key, cluster_name, cluster_route, entry_direction
from .config import ClusterConfig
from .distances import DistanceInputError, DistanceMatrix, _sha, route_series

CLUSTER_COLUMNS = ["flight_id", "route", "cluster_key", "is_medoid", "assignment_ndtw"]


def key_index(key: str) -> int:
    return int(key.rsplit("-c", 1)[1])


@dataclass(frozen=True)
class ClusterModel:
    """What a later run needs to place flights into this route's clusters without re-clustering."""

    route: str
    keys: tuple[str, ...]
    medoid_ids: tuple[str, ...]
    approach_course_deg: tuple[float, ...]
    silhouette_by_k: dict[int, float]
    proto_ids: tuple[str, ...]
    proto_cluster: np.ndarray
    """Index into ``keys`` of each prototype; the first prototype of a cluster is its medoid."""
    proto_series: tuple[np.ndarray, ...]
    feature_mean: np.ndarray
    feature_std: np.ndarray
    settings: dict
    reference_median_ndtw: float
    """Median assignment nDTW of the flights (prototypes excepted) when the clusters were made."""
    outlier_ndtw: float
    """That distribution's ``outlier_quantile``: beyond it a flight is an outlier."""
    next_index: int
    """The next unused cluster index (indices of vanished clusters are never reused)."""
    flight_ids: np.ndarray
    flight_sha: np.ndarray
    """Every placed flight and the hash of its DTW input; a changed flight is placed again."""

    def index(self, window_frac: float | None) -> PrototypeIndex:
        return PrototypeIndex(list(self.proto_series), self.proto_cluster, window_frac)

    def medoid_series(self) -> list[np.ndarray]:
        first = {}
        for p, c in enumerate(self.proto_cluster):
            first.setdefault(int(c), self.proto_series[p])
        return [first[c] for c in range(len(self.keys))]

    def to_bytes(self) -> bytes:
        meta = {k: getattr(self, k) for k in ("route", "keys", "medoid_ids", "approach_course_deg", "proto_ids",
                                              "settings", "reference_median_ndtw", "outlier_ndtw", "next_index")}
        meta["silhouette_by_k"] = {str(k): v for k, v in self.silhouette_by_k.items()}
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(meta, sort_keys=True)), proto_cluster=self.proto_cluster,
                 proto_lengths=np.array([len(s) for s in self.proto_series]),
                 proto_points=np.concatenate(self.proto_series), feature_mean=self.feature_mean,
                 feature_std=self.feature_std, flight_ids=self.flight_ids.astype(str),
                 flight_sha=self.flight_sha.astype(str))
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> ClusterModel:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            bounds = np.cumsum(np.r_[0, z["proto_lengths"]])
            points = z["proto_points"]
            return cls(
                route=meta["route"], keys=tuple(meta["keys"]), medoid_ids=tuple(meta["medoid_ids"]),
                approach_course_deg=tuple(meta["approach_course_deg"]),
                silhouette_by_k={int(k): v for k, v in meta["silhouette_by_k"].items()},
                proto_ids=tuple(meta["proto_ids"]), proto_cluster=z["proto_cluster"],
                proto_series=tuple(np.ascontiguousarray(points[a:b]) for a, b in zip(bounds[:-1], bounds[1:],
                                                                                       strict=True)),
                feature_mean=z["feature_mean"], feature_std=z["feature_std"], settings=meta["settings"],
                reference_median_ndtw=meta["reference_median_ndtw"], outlier_ndtw=meta["outlier_ndtw"],
                next_index=meta["next_index"], flight_ids=z["flight_ids"].astype(str),
                flight_sha=z["flight_sha"].astype(str),
            )


@dataclass(frozen=True)
class RouteDtwInputs:
    """Every flight of a route as the DTW sees it (standardised with the distance matrix's statistics)."""

    route: str
    flight_ids: np.ndarray
    """Sorted."""
    sha: np.ndarray
    series: list[np.ndarray]

    def by_id(self) -> dict[str, np.ndarray]:
        return dict(zip(self.flight_ids, self.series, strict=True))


def route_dtw_inputs(
    point_chunks: Iterable[pd.DataFrame], standardisation: dict[str, DistanceMatrix], config: ClusterConfig
) -> dict[str, RouteDtwInputs]:
    """Prepare every flight of every route in ``standardisation`` from ``point_chunks`` (e.g. one month at a
    time, so only one month of full-resolution points is in memory; a flight must lie in one chunk)."""
    parts: dict[str, list] = {r: [] for r in standardisation}
    seen: set[str] = set()
    for chunk in point_chunks:
        routes = [str(r) for r in pd.unique(chunk["route"]) if str(r) in standardisation]
        for route in sorted(routes):
            # one route (the common case) is used in place: a copy of a month of points is what memory cannot afford
            group = chunk if len(routes) == chunk["route"].nunique() == 1 else chunk[chunk["route"] == route]
            dist = standardisation[str(route)]
            ids, raw = route_series(group, tuple(config.dtw_features))
            dup = seen.intersection(ids)
            if dup:
                raise DistanceInputError(f"route {route}: flight {sorted(dup)[0]} appears in two chunks (months)")
            seen.update(ids)
            parts[str(route)].append((ids, [_sha(s) for s in raw],
                                      [dtw_input(s, dist.feature_mean, dist.feature_std, config.dtw_stride)
                                       for s in raw]))
    out = {}
    for route, chunks in parts.items():
        ids = np.concatenate([c[0] for c in chunks]) if chunks else np.array([], dtype=str)
        sha = np.concatenate([np.asarray(c[1], dtype=str) for c in chunks]) if chunks else np.array([], dtype=str)
        series = [s for c in chunks for s in c[2]]
        order = np.argsort(ids, kind="stable")
        out[route] = RouteDtwInputs(route, ids[order], sha[order], [series[i] for i in order])
    return out


# ---- one route -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RouteClusters:
    table: pd.DataFrame
    summary: dict
    model: ClusterModel


def _reference(dist_ndtw: np.ndarray, is_proto: np.ndarray, config: ClusterConfig) -> tuple[float, float]:
    d = dist_ndtw[~is_proto] if (~is_proto).any() else dist_ndtw
    return float(np.median(d)), float(np.quantile(d, config.outlier_quantile))


def _match_keys(route: str, new_medoids: list[np.ndarray], old_keys: list[str], old_medoids: list[np.ndarray],
                max_ndtw: float, next_index: int, window_frac: float | None) -> tuple[list[str], int]:
    """Keys of the new clusters (in their order) and the next free index: Hungarian assignment on the
    medoid-to-medoid nDTW; a pair farther apart than ``max_ndtw`` is not the same cluster."""
    keys: list[str | None] = [None] * len(new_medoids)
    if old_medoids:
        cost = np.array([[ndtw_pair(a, b, window_frac) for b in old_medoids] for a in new_medoids])
        for r, c in zip(*linear_sum_assignment(cost), strict=True):
            if cost[r, c] <= max_ndtw:
                keys[r] = old_keys[c]
    for i, k in enumerate(keys):
        if k is None:
            keys[i] = cluster_key(route, next_index)
            next_index += 1
    return keys, next_index


def _old_medoids(previous: ClusterModel, compatible: bool, by_id: dict) -> tuple[list[str], list[np.ndarray]]:
    """The previous clusters' keys and medoid series in today's standardisation: the stored series when
    nothing changed, else the medoid flights' current series (a medoid no longer in the data is dropped)."""
    if compatible:
        return list(previous.keys), previous.medoid_series()
    present = [(k, m) for k, m in zip(previous.keys, previous.medoid_ids, strict=True) if m in by_id]
    return [k for k, _ in present], [by_id[m] for _, m in present]


def _recluster(inputs: RouteDtwInputs, dist: DistanceMatrix, points_of: Callable, config: ClusterConfig,
               previous: ClusterModel | None, compatible: bool, stats: AssignStats) -> tuple[np.ndarray, np.ndarray, ClusterModel, dict]:
    """Exact clustering of the sample, prototypes, assignment of the rest, keys matched to ``previous``."""
    route = inputs.route
    exact = cluster_route(dist, points_of(list(dist.flight_ids)), config)
    index_of = {f: i for i, f in enumerate(dist.flight_ids)}
    medoids = [index_of[m] for m in exact.medoid_ids]
    protos = cluster_prototypes(dist.ndtw, exact.labels, medoids, config.prototypes_per_cluster)
    by_id = inputs.by_id()
    missing = [f for f in dist.flight_ids if f not in by_id]
    if missing:
        raise ClusteringError(f"route {route}: sampled flight {missing[0]} has no trajectory (distances stale?)")
    proto_idx = np.concatenate(protos)
    proto_cluster = np.concatenate([np.full(len(p), c) for c, p in enumerate(protos)])
    index = PrototypeIndex([by_id[dist.flight_ids[i]] for i in proto_idx], proto_cluster, config.dtw_window_frac)

    labels = np.empty(len(inputs.flight_ids), dtype=int)
    score = np.empty(len(inputs.flight_ids))
    in_sample = np.isin(inputs.flight_ids, dist.flight_ids)
    pos = np.searchsorted(dist.flight_ids, inputs.flight_ids[in_sample])
    labels[in_sample] = exact.labels[pos]
    score[in_sample] = sample_assignment_ndtw(dist, exact.labels, protos)[pos]
    rest = np.flatnonzero(~in_sample)
    labels[rest], score[rest], _ = assign_to_prototypes([inputs.series[i] for i in rest], index, stats=stats)

    is_proto = np.isin(inputs.flight_ids, dist.flight_ids[proto_idx])
    median, outlier = _reference(score, is_proto, config)
    if previous is None:
        keys, nxt, vanished = exact.keys, exact.k, []
    else:
        new_medoids = [index.series[int(np.flatnonzero(proto_cluster == c)[0])] for c in range(exact.k)]
        old_keys, old_medoids = _old_medoids(previous, compatible, by_id)
        keys, nxt = _match_keys(route, new_medoids, old_keys, old_medoids,
                                previous.outlier_ndtw if compatible else outlier, previous.next_index,
                                config.dtw_window_frac)
        vanished = [k for k in previous.keys if k not in keys]
    model = ClusterModel(
        route=route, keys=tuple(keys), medoid_ids=exact.medoid_ids, approach_course_deg=exact.approach_course_deg,
        silhouette_by_k=exact.silhouette_by_k, proto_ids=tuple(str(dist.flight_ids[i]) for i in proto_idx),
        proto_cluster=proto_cluster, proto_series=tuple(index.series), feature_mean=dist.feature_mean,
        feature_std=dist.feature_std, settings=dist.settings, reference_median_ndtw=median, outlier_ndtw=outlier,
        next_index=nxt, flight_ids=inputs.flight_ids, flight_sha=inputs.sha)
    return labels, score, model, {"keys_vanished": vanished}


def _compatible(previous: ClusterModel | None, dist: DistanceMatrix) -> bool:
    return (previous is not None and previous.settings == dist.settings
            and np.array_equal(previous.feature_mean, dist.feature_mean)
            and np.array_equal(previous.feature_std, dist.feature_std))


def update_route_clusters(
    inputs: RouteDtwInputs,
    dist: DistanceMatrix,
    points_of: Callable[[list[str]], pd.DataFrame],
    config: ClusterConfig,
    previous: ClusterModel | None = None,
    previous_table: pd.DataFrame | None = None,
    destination=None,
) -> RouteClusters:
    """Cluster one route (see the module docstring). ``dist`` is the nDTW matrix of the sample;
    ``points_of(ids)`` returns those flights' trajectories (``flight_id, step, time_s, lon_deg, lat_deg``);
    ``previous``/``previous_table`` are the last run's model and clusters rows of this route."""
    route = inputs.route
    stats = AssignStats()
    series_ok = _compatible(previous, dist)
    compatible = series_ok and previous_table is not None
    reason, drift = "first clustering" if previous is None else "settings, standardisation or table changed", {}
    if compatible:
        known_sha = dict(zip(previous.flight_ids, previous.flight_sha, strict=True))
        prev_rows = previous_table.set_index("flight_id")
        known = np.array([known_sha.get(f) == h and f in prev_rows.index
                          for f, h in zip(inputs.flight_ids, inputs.sha, strict=True)], dtype=bool)
        new = np.flatnonzero(~known)
        new_labels, new_score, _ = assign_to_prototypes([inputs.series[i] for i in new],
                                                        previous.index(config.dtw_window_frac), stats=stats)
        drift = {"n_new_flights": int(len(new))}
        if len(new):
            drift["median_assignment_ndtw"] = float(np.median(new_score))
            drift["outlier_fraction"] = float(np.mean(new_score > previous.outlier_ndtw))
        drifted = len(new) > 0 and (
            drift["median_assignment_ndtw"] > config.drift_median_ratio * previous.reference_median_ndtw
            or drift["outlier_fraction"] > config.drift_outlier_fraction)
        reason = "forced" if config.force_recluster else "drift" if drifted else None
    if reason is None:
        keys = np.empty(len(inputs.flight_ids), dtype=object)
        score = np.empty(len(inputs.flight_ids))
        old = prev_rows.loc[inputs.flight_ids[known]]
        keys[known], score[known] = old["cluster_key"].to_numpy(), old["assignment_ndtw"].to_numpy()
        keys[new], score[new] = np.array(previous.keys, dtype=object)[new_labels], new_score
        model = replace(previous, flight_ids=inputs.flight_ids, flight_sha=inputs.sha)
        extra = {"keys_vanished": []}
    else:
        stats = AssignStats()  # the drift test's work is not the re-clustering's
        labels, score, model, extra = _recluster(inputs, dist, points_of, config, previous, series_ok, stats)
        keys = np.array(model.keys, dtype=object)[labels]
    table = pd.DataFrame({"flight_id": inputs.flight_ids, "route": route, "cluster_key": keys,
                          "is_medoid": np.isin(inputs.flight_ids, model.medoid_ids), "assignment_ndtw": score})
    return RouteClusters(table[CLUSTER_COLUMNS], _summary(model, table, dist, reason, drift, extra, stats,
                                                          points_of, destination), model)


def _summary(model: ClusterModel, table: pd.DataFrame, dist: DistanceMatrix, reason, drift: dict, extra: dict,
             stats: AssignStats, points_of: Callable, destination) -> dict:
    order = sorted(range(len(model.keys)), key=lambda c: key_index(model.keys[c]))
    keys = [model.keys[c] for c in order]
    counts = table["cluster_key"].value_counts()
    summary = {
        "k": len(keys),
        "sizes": {k: int(counts.get(k, 0)) for k in keys},
        "silhouette_by_k": {str(k): v for k, v in model.silhouette_by_k.items()},
        "medoid_ids": {model.keys[c]: model.medoid_ids[c] for c in order},
        "approach_course_deg": {model.keys[c]: model.approach_course_deg[c] for c in order},
        "n_flights": int(len(table)),
        "n_clustered_exactly": int(len(dist.flight_ids)) if reason is not None else 0,
        "reclustered": reason is not None,
        "recluster_reason": reason,
        "drift": drift,
        "reference_median_ndtw": model.reference_median_ndtw,
        "outlier_ndtw": model.outlier_ndtw,
        "n_outliers": int((table["assignment_ndtw"] > model.outlier_ndtw).sum()),
        "keys_vanished": extra["keys_vanished"],
        "assignment": stats.as_dict(),
    }
    if destination is not None:
        first = points_of(list(model.medoid_ids)).sort_values("time_s").groupby("flight_id").first()
        summary["names"] = {
            model.keys[c]: cluster_name(entry_direction(float(first.loc[m, "lon_deg"]), float(first.loc[m, "lat_deg"]),
                                                        destination), model.approach_course_deg[c])
            for c, m in ((c, model.medoid_ids[c]) for c in order) if m in first.index}
    return summary


# ---- every route -----------------------------------------------------------------------------------------------
def update_clusters(
    inputs: dict[str, RouteDtwInputs],
    distances: dict[str, DistanceMatrix],
    points_of: Callable[[list[str]], pd.DataFrame],
    config: ClusterConfig,
    previous_models: dict[str, ClusterModel | None],
    previous_table: pd.DataFrame | None,
    destinations: dict | None = None,
) -> tuple[pd.DataFrame, dict[str, dict], dict[str, ClusterModel]]:
    """:func:`update_route_clusters` for every route of ``distances``: the clusters table, the per-route
    summary (JSON-able) and the models to store for the next run."""
    tables, summary, models = [], {}, {}
    for route in sorted(distances):
        prev_rows = None if previous_table is None else previous_table[previous_table["route"] == route]
        result = update_route_clusters(inputs[route], distances[route], points_of, config,
                                       previous_models.get(route), prev_rows, (destinations or {}).get(route))
        tables.append(result.table)
        summary[route], models[route] = result.summary, result.model
    if not tables:  # no route with flights: an empty table of the same dtypes
        return empty_clusters_table(), summary, models
    return pd.concat(tables, ignore_index=True), summary, models


def empty_clusters_table() -> pd.DataFrame:
    """The clusters table without a row (``CLUSTER_COLUMNS`` with their dtypes)."""
    return pd.DataFrame({"flight_id": pd.Series(dtype=object), "route": pd.Series(dtype=object),
                         "cluster_key": pd.Series(dtype=object), "is_medoid": pd.Series(dtype=bool),
                         "assignment_ndtw": pd.Series(dtype=np.float64)})[CLUSTER_COLUMNS]


def outlier_rows(table: pd.DataFrame, n: int = 20) -> pd.DataFrame:
    """The ``n`` flights farthest from their cluster's prototypes (largest assignment nDTW)."""
    return table.nlargest(n, "assignment_ndtw")[["flight_id", "cluster_key", "assignment_ndtw"]]
