"""Clusters of a route that grows month by month: assign new flights, re-cluster on drift, keep the keys.

The state between runs is a :class:`ClusterModel` per route: the cluster keys, each cluster's prototype
series (standardised and strided as the DTW sees them), the standardisation they were made with, the
distribution of assignment distances at clustering time, and the content hash of every flight already
placed. A run then

1. keeps the cluster of every known, unchanged flight;
2. gives every new (or changed) flight its landing direction (``pipeline.cluster.landing``: the stored direction
   whose arc of final courses lies within ``landing_gap_deg`` of its own) and assigns it to the nearest prototype
   of that direction's clusters only (``pipeline.cluster.assign``);
3. re-clusters only when asked (``force_recluster``) or when the new flights drift away from the prototypes:
   a new flight lands in a direction the clusters do not have (or bridges two of them), their median assignment
   nDTW exceeds ``drift_median_ratio`` × the clustering's median, or more than ``drift_outlier_fraction`` of them
   lie beyond the clustering's ``outlier_quantile``;
4. after a re-clustering, matches new clusters to old ones by the nDTW between their medoids (Hungarian
   assignment) among clusters of the same landing direction (mean courses within ``landing_gap_deg``): a matched
   cluster keeps its old key ``{route}-c{k}``, an unmatched one gets the next unused index, and old keys left
   without a partner are reported as vanished. Partitions (and the policies trained on them) therefore do not
   churn when the clusters merely shift, and a key never changes the way its flights land.

A re-clustering makes the landing directions from every flight of the route, clusters the sample exactly nested
in them (``cluster_route``); the flights of a direction that has no flight in the sample join the exactly
clustered set (their nDTW to it computed here), so every direction has clusters. Flights without a measurable
landing course are left out of the clusters and counted (``landing_skipped``).

Without a previous model the clustering is the exact one of ``cluster_route`` on the sample, keys in its
order: at or below ``exact_max_flights`` flights it is exactly the nested clustering of every flight.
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
    assign_within_directions,
    cluster_prototypes,
    dtw_input,
    ndtw_pair,
    sample_assignment_ndtw,
)
from .clustering import (
    ClusteringError,
    cluster_key,
    cluster_name,
    cluster_route,
    entry_direction,
    landing_rule,
    min_split_flights,
    skipped_summary,
    subset_distances,
)
from .config import ClusterConfig
from .distances import DistanceInputError, DistanceMatrix, _sha, ndtw_block, route_series
from .landing import (
    LandingDirections,
    angular_difference_deg,
    direction_name,
    group_landing_directions,
    landing_courses,
    rare_direction_mask,
    rare_summary,
)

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
    cluster_direction: tuple[int, ...] | None = None
    """Landing direction of each cluster (aligned with ``keys``); None: a model made before clusters were nested
    in landing directions (it is re-clustered)."""
    direction_course_deg: tuple[float, ...] = ()
    """Mean landing course of each direction."""
    direction_arc_deg: tuple[tuple[float, float], ...] = ()
    """First and last landing course of each direction, clockwise (where a new flight's course is placed)."""
    landing_rule: dict | None = None
    """``landing_window_s`` and ``landing_gap_deg`` the directions were made with."""
    unsplit_directions: tuple[int, ...] = ()
    """Directions that were one cluster for being too small to split."""

    def directions(self, gap_deg: float) -> LandingDirections:
        """The stored directions (without per-flight rows), to place new courses with ``locate``."""
        return LandingDirections(np.array([]), np.array([], dtype=int), tuple(self.direction_course_deg),
                                 tuple(tuple(a) for a in self.direction_arc_deg), float(gap_deg))

    def key_direction_course(self) -> dict[str, float]:
        """Mean landing course of each key's direction (empty for a model without directions)."""
        if self.cluster_direction is None:
            return {}
        return {k: self.direction_course_deg[d] for k, d in zip(self.keys, self.cluster_direction, strict=True)}

    def index(self, window_frac: float | None) -> PrototypeIndex:
        return PrototypeIndex(list(self.proto_series), self.proto_cluster, window_frac)

    def medoid_series(self) -> list[np.ndarray]:
        first = {}
        for p, c in enumerate(self.proto_cluster):
            first.setdefault(int(c), self.proto_series[p])
        return [first[c] for c in range(len(self.keys))]

    def to_bytes(self) -> bytes:
        meta = {k: getattr(self, k) for k in ("route", "keys", "medoid_ids", "approach_course_deg", "proto_ids",
                                              "settings", "reference_median_ndtw", "outlier_ndtw", "next_index",
                                              "cluster_direction", "direction_course_deg", "direction_arc_deg",
                                              "landing_rule", "unsplit_directions")}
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
                cluster_direction=(None if meta.get("cluster_direction") is None
                                   else tuple(int(d) for d in meta["cluster_direction"])),
                direction_course_deg=tuple(meta.get("direction_course_deg", ())),
                direction_arc_deg=tuple(tuple(a) for a in meta.get("direction_arc_deg", ())),
                landing_rule=meta.get("landing_rule"), unsplit_directions=tuple(meta.get("unsplit_directions", ())),
            )


@dataclass(frozen=True)
class RouteDtwInputs:
    """Every flight of a route as the DTW sees it (standardised with the distance matrix's statistics)."""

    route: str
    flight_ids: np.ndarray
    """Sorted."""
    sha: np.ndarray
    series: list[np.ndarray]
    landing_course_deg: np.ndarray
    """Each flight's landing course (``pipeline.cluster.landing``; NaN: not measurable)."""

    def by_id(self) -> dict[str, np.ndarray]:
        return dict(zip(self.flight_ids, self.series, strict=True))


def route_dtw_inputs(
    point_chunks: Iterable[pd.DataFrame], standardisation: dict[str, DistanceMatrix], config: ClusterConfig
) -> dict[str, RouteDtwInputs]:
    """Prepare every flight of every route in ``standardisation`` from ``point_chunks`` (e.g. one month at a
    time, so only one month of full-resolution points is in memory; a flight must lie in one chunk). The chunks
    need ``time_s``, ``lon_deg`` and ``lat_deg`` besides the DTW features: they give each landing course."""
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
            lack = [c for c in ("time_s", "lon_deg", "lat_deg") if c not in group.columns]
            if lack:
                raise DistanceInputError(f"route {route}: points lack {lack}; each flight's landing direction "
                                         f"needs time_s, lon_deg and lat_deg")
            courses = landing_courses(group, config.landing_window_s).reindex(ids).to_numpy()
            parts[str(route)].append((ids, [_sha(s) for s in raw],
                                      [dtw_input(s, dist.feature_mean, dist.feature_std, config.dtw_stride)
                                       for s in raw], courses))
    out = {}
    for route, chunks in parts.items():
        ids = np.concatenate([c[0] for c in chunks]) if chunks else np.array([], dtype=str)
        sha = np.concatenate([np.asarray(c[1], dtype=str) for c in chunks]) if chunks else np.array([], dtype=str)
        series = [s for c in chunks for s in c[2]]
        courses = np.concatenate([c[3] for c in chunks]) if chunks else np.array([], dtype=np.float64)
        order = np.argsort(ids, kind="stable")
        out[route] = RouteDtwInputs(route, ids[order], sha[order], [series[i] for i in order], courses[order])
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
                max_ndtw: float, next_index: int, window_frac: float | None,
                new_direction: list[float] | None = None, old_direction: list[float | None] | None = None,
                gap_deg: float = 180.0) -> tuple[list[str], int]:
    """Keys of the new clusters (in their order) and the next free index: Hungarian assignment on the
    medoid-to-medoid nDTW; a pair farther apart than ``max_ndtw`` is not the same cluster, nor is a pair whose
    landing directions' mean courses (``new_direction``, ``old_direction``; None: unknown) differ by more than
    ``gap_deg``."""
    keys: list[str | None] = [None] * len(new_medoids)
    if old_medoids:
        cost = np.array([[ndtw_pair(a, b, window_frac) for b in old_medoids] for a in new_medoids])
        allowed = np.ones_like(cost, dtype=bool)
        if new_direction is not None and old_direction is not None:
            for r, nd in enumerate(new_direction):
                for c, od in enumerate(old_direction):
                    allowed[r, c] = od is None or angular_difference_deg(nd, od) <= gap_deg
        barred = np.where(allowed, cost, 2.0 * max(float(cost.max()), max_ndtw) + 1.0)
        for r, c in zip(*linear_sum_assignment(barred), strict=True):
            if allowed[r, c] and cost[r, c] <= max_ndtw:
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


def _with_flights(sample: DistanceMatrix, extra: np.ndarray, inputs: RouteDtwInputs, by_id: dict,
                  config: ClusterConfig) -> DistanceMatrix:
    """The sample's matrix grown by the flights ``extra`` (their nDTW to the sample and to each other computed)."""
    m = len(sample.flight_ids)
    series = [by_id[f] for f in sample.flight_ids] + [by_id[f] for f in extra]
    block = ndtw_block(series, window_frac=config.dtw_window_frac, parallel=config.dtw_parallel, first_new=m)
    block[:m, :m] = sample.ndtw
    ids = np.concatenate([sample.flight_ids, extra]).astype(str)
    sha_of = dict(zip(inputs.flight_ids, inputs.sha, strict=True))
    sha = np.concatenate([sample.content_sha, np.array([sha_of[f] for f in extra], dtype=str)])
    order = np.argsort(ids, kind="stable")
    return DistanceMatrix(sample.route, ids[order], block[np.ix_(order, order)], sha[order], sample.feature_mean,
                          sample.feature_std, sample.settings)


def _recluster(inputs: RouteDtwInputs, dist: DistanceMatrix, points_of: Callable, config: ClusterConfig,
               previous: ClusterModel | None, compatible: bool, stats: AssignStats) -> tuple[np.ndarray, np.ndarray, ClusterModel, dict]:
    """Landing directions of every measurable flight, exact nested clustering of the sample (grown by the flights
    of any direction it misses), prototypes, assignment of the rest within their direction, keys matched to
    ``previous``. Labels and scores are over the measurable flights of ``inputs`` (in their order)."""
    route = inputs.route
    by_id = inputs.by_id()
    missing = [f for f in dist.flight_ids if f not in by_id]
    if missing:
        raise ClusteringError(f"route {route}: sampled flight {missing[0]} has no trajectory (distances stale?)")
    measured = np.isfinite(inputs.landing_course_deg)
    ids = inputs.flight_ids[measured]
    directions = group_landing_directions(inputs.landing_course_deg[measured], config.landing_gap_deg)
    in_ids = np.isin(dist.flight_ids, ids)
    sample = subset_distances(dist, in_ids)
    sampled = set(directions.direction[np.searchsorted(ids, sample.flight_ids)].tolist())
    extra = ids[~np.isin(directions.direction, list(sampled))]
    if len(extra):
        sample = _with_flights(sample, extra, inputs, by_id, config)
    rows = np.searchsorted(ids, sample.flight_ids)
    exact = cluster_route(sample, points_of(list(sample.flight_ids)), config, directions.take(rows))
    index_of = {f: i for i, f in enumerate(sample.flight_ids)}
    medoids = [index_of[m] for m in exact.medoid_ids]
    protos = cluster_prototypes(sample.ndtw, exact.labels, medoids, config.prototypes_per_cluster)
    proto_idx = np.concatenate(protos)
    proto_cluster = np.concatenate([np.full(len(p), c) for c, p in enumerate(protos)])
    index = PrototypeIndex([by_id[sample.flight_ids[i]] for i in proto_idx], proto_cluster, config.dtw_window_frac)

    labels = np.empty(len(ids), dtype=int)
    score = np.empty(len(ids))
    in_sample = np.isin(ids, sample.flight_ids)
    pos = np.searchsorted(sample.flight_ids, ids[in_sample])
    labels[in_sample] = exact.labels[pos]
    score[in_sample] = sample_assignment_ndtw(sample, exact.labels, protos)[pos]
    rest = np.flatnonzero(~in_sample)
    labels[rest], score[rest], _ = assign_within_directions(
        [by_id[ids[i]] for i in rest], directions.direction[rest], index, exact.cluster_direction, stats=stats)

    is_proto = np.isin(ids, sample.flight_ids[proto_idx])
    median, outlier = _reference(score, is_proto, config)
    new_direction = exact.direction_course_of_cluster()
    if previous is None:
        keys, nxt, vanished = exact.keys, exact.k, []
    else:
        new_medoids = [index.series[int(np.flatnonzero(proto_cluster == c)[0])] for c in range(exact.k)]
        old_keys, old_medoids = _old_medoids(previous, compatible, by_id)
        old_course = previous.key_direction_course()
        keys, nxt = _match_keys(route, new_medoids, old_keys, old_medoids,
                                previous.outlier_ndtw if compatible else outlier, previous.next_index,
                                config.dtw_window_frac, new_direction, [old_course.get(k) for k in old_keys],
                                config.landing_gap_deg)
        vanished = [k for k in previous.keys if k not in keys]
    model = ClusterModel(
        route=route, keys=tuple(keys), medoid_ids=exact.medoid_ids, approach_course_deg=exact.approach_course_deg,
        silhouette_by_k=exact.silhouette_by_k, proto_ids=tuple(str(sample.flight_ids[i]) for i in proto_idx),
        proto_cluster=proto_cluster, proto_series=tuple(index.series), feature_mean=dist.feature_mean,
        feature_std=dist.feature_std, settings=dist.settings, reference_median_ndtw=median, outlier_ndtw=outlier,
        next_index=nxt, flight_ids=ids, flight_sha=inputs.sha[measured],
        cluster_direction=tuple(exact.cluster_direction), direction_course_deg=directions.mean_course_deg,
        direction_arc_deg=directions.arc_deg, landing_rule=landing_rule(config),
        unsplit_directions=exact.unsplit_directions)
    return labels, score, model, {"keys_vanished": vanished, "n_clustered_exactly": len(sample.flight_ids),
                                  "n_added_to_sample": len(extra)}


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
    train_ids=None,
) -> RouteClusters:
    """Cluster one route (see the module docstring). ``dist`` is the nDTW matrix of the sample;
    ``points_of(ids)`` returns those flights' trajectories (``flight_id, step, time_s, lon_deg, lat_deg``);
    ``previous``/``previous_table`` are the last run's model and clusters rows of this route. ``train_ids`` (the
    route's training flights; default every flight) decide which landing directions are too rare to cluster
    (``landing.rare_direction_mask``): their flights are left out and counted (``landing_rare``)."""
    route = inputs.route
    stats = AssignStats()
    counted = None if train_ids is None else np.isin(inputs.flight_ids, list(train_ids))
    rare = rare_direction_mask(inputs.landing_course_deg, config.landing_gap_deg,
                               config.min_train_flights_per_cluster, counted)
    rare_info = rare_summary(inputs.flight_ids[rare], inputs.landing_course_deg[rare],
                             config.min_train_flights_per_cluster)
    if rare.any():
        inputs = replace(inputs, landing_course_deg=np.where(rare, np.nan, inputs.landing_course_deg))
    measured = np.isfinite(inputs.landing_course_deg)
    at = np.flatnonzero(measured)  # rows of inputs that are placed
    ids, sha, courses = inputs.flight_ids[at], inputs.sha[at], inputs.landing_course_deg[at]
    series_ok = _compatible(previous, dist)
    nested = previous is not None and previous.cluster_direction is not None \
        and previous.landing_rule == landing_rule(config)
    compatible = series_ok and previous_table is not None and nested
    if previous is None:
        reason = "first clustering"
    elif not (series_ok and previous_table is not None):
        reason = "settings, standardisation or table changed"
    else:
        reason = "landing-direction rule changed, or clusters not nested in landing directions"
    drift = {}
    if compatible:
        known_sha = dict(zip(previous.flight_ids, previous.flight_sha, strict=True))
        prev_rows = previous_table.set_index("flight_id")
        known = np.array([known_sha.get(f) == h and f in prev_rows.index
                          for f, h in zip(ids, sha, strict=True)], dtype=bool)
        new = np.flatnonzero(~known)
        new_dir = previous.directions(config.landing_gap_deg).locate(courses[new])
        inside = new_dir >= 0
        new_labels = np.zeros(len(new), dtype=int)
        new_score = np.full(len(new), np.nan)
        if inside.any():
            new_labels[inside], new_score[inside], _ = assign_within_directions(
                [inputs.series[at[i]] for i in new[inside]], new_dir[inside], previous.index(config.dtw_window_frac),
                previous.cluster_direction, stats=stats)
        drift = {"n_new_flights": int(len(new))}
        if len(new):
            drift["n_new_flights_outside_landing_directions"] = int((~inside).sum())
            if (~inside).any():
                drift["new_landing_courses_deg"] = sorted(round(float(c), 1) for c in courses[new][~inside])[:20]
        if inside.any():
            drift["median_assignment_ndtw"] = float(np.median(new_score[inside]))
            drift["outlier_fraction"] = float(np.mean(new_score[inside] > previous.outlier_ndtw))
        drifted = bool((~inside).any()) or (inside.any() and (
            drift["median_assignment_ndtw"] > config.drift_median_ratio * previous.reference_median_ndtw
            or drift["outlier_fraction"] > config.drift_outlier_fraction))
        reason = "forced" if config.force_recluster else "drift" if drifted else None
    extra = {"keys_vanished": []}
    if reason is None:
        keys = np.empty(len(ids), dtype=object)
        score = np.empty(len(ids))
        old = prev_rows.loc[ids[known]]
        keys[known], score[known] = old["cluster_key"].to_numpy(), old["assignment_ndtw"].to_numpy()
        keys[new], score[new] = np.array(previous.keys, dtype=object)[new_labels], new_score
        model = replace(previous, flight_ids=ids, flight_sha=sha)
    else:
        stats = AssignStats()  # the drift test's work is not the re-clustering's
        labels, score, model, extra = _recluster(inputs, dist, points_of, config, previous, series_ok, stats)
        keys = np.array(model.keys, dtype=object)[labels]
    table = pd.DataFrame({"flight_id": ids, "route": route, "cluster_key": keys,
                          "is_medoid": np.isin(ids, model.medoid_ids), "assignment_ndtw": score})
    summary = _summary(model, table, reason, drift, extra, stats, points_of, destination, config,
                       inputs.flight_ids[~measured & ~rare])
    summary["landing_rare"] = rare_info
    return RouteClusters(table[CLUSTER_COLUMNS], summary, model)


def _landing_summary(model: ClusterModel, table: pd.DataFrame, config: ClusterConfig) -> list[dict]:
    counts = table["cluster_key"].value_counts()
    out = []
    for d, (course, (first, last)) in enumerate(zip(model.direction_course_deg, model.direction_arc_deg, strict=True)):
        keys = sorted((k for k, cd in zip(model.keys, model.cluster_direction, strict=True) if cd == d), key=key_index)
        row = {"name": direction_name(course), "course_deg": round(course, 2), "arc_deg": [round(first, 2),
                                                                                            round(last, 2)],
               "n_flights": int(sum(counts.get(k, 0) for k in keys)), "cluster_keys": keys,
               "one_cluster_too_small": d in model.unsplit_directions}
        if row["one_cluster_too_small"]:
            row["note"] = (f"fewer than 2 × min_train_flights_per_cluster = {min_split_flights(config)} flights when "
                           f"clustered: one cluster on its own, never merged into another direction")
        out.append(row)
    return out


def _summary(model: ClusterModel, table: pd.DataFrame, reason, drift: dict, extra: dict, stats: AssignStats,
             points_of: Callable, destination, config: ClusterConfig, skipped: np.ndarray) -> dict:
    order = sorted(range(len(model.keys)), key=lambda c: key_index(model.keys[c]))
    keys = [model.keys[c] for c in order]
    counts = table["cluster_key"].value_counts()
    summary = {
        "k": len(keys),
        "sizes": {k: int(counts.get(k, 0)) for k in keys},
        "silhouette_by_k": {str(k): v for k, v in model.silhouette_by_k.items()},
        "medoid_ids": {model.keys[c]: model.medoid_ids[c] for c in order},
        "approach_course_deg": {model.keys[c]: model.approach_course_deg[c] for c in order},
        "landing_directions": _landing_summary(model, table, config),
        "landing_rule": model.landing_rule,
        "landing_skipped": skipped_summary(skipped, config),
        "n_flights": int(len(table)),
        "n_clustered_exactly": int(extra.get("n_clustered_exactly", 0)) if reason is not None else 0,
        "n_added_to_sample": int(extra.get("n_added_to_sample", 0)),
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
        course = model.key_direction_course()
        summary["names"] = {
            model.keys[c]: cluster_name(entry_direction(float(first.loc[m, "lon_deg"]), float(first.loc[m, "lat_deg"]),
                                                        destination), course[model.keys[c]])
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
    train_ids=None,
) -> tuple[pd.DataFrame, dict[str, dict], dict[str, ClusterModel]]:
    """:func:`update_route_clusters` for every route of ``distances``: the clusters table, the per-route
    summary (JSON-able) and the models to store for the next run. ``train_ids``: the training flights of every
    route (None: every flight counts toward a landing direction's minimum)."""
    tables, summary, models = [], {}, {}
    for route in sorted(distances):
        prev_rows = None if previous_table is None else previous_table[previous_table["route"] == route]
        result = update_route_clusters(inputs[route], distances[route], points_of, config,
                                       previous_models.get(route), prev_rows, (destinations or {}).get(route),
                                       train_ids)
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
