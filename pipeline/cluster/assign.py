"""Clustering past n² flights: the exact clustering (paper §4.1) of a sample, then nearest-prototype assignment.

Clusters are nested in landing directions (``pipeline.cluster.clustering``), so a flight is compared only with
the prototypes of its own landing direction (:func:`assign_within_directions`).

A route with more than ``exact_max_flights`` flights is clustered exactly (nDTW matrix, Ward, silhouette) on
the flights of lowest seeded id hash, a uniform sample that is the same on every run. Each cluster is
represented by a few prototypes (its medoid and the medoids of a Ward sub-cut of its members), and every
flight is given the cluster of its nearest prototype in nDTW. The work is O(n · prototypes), and most of the
exact DTWs are never finished:

* a lower bound of each (flight, prototype) DTW is computed in numpy first; prototypes are tried in order of
  increasing bound and the search stops once the next bound exceeds the best distance found;
* every DTW that is computed gets the best distance so far as dtaidistance's ``max_dist``, so the C code
  abandons it as soon as a whole row of the cost matrix exceeds it.

The lower bound (valid for unconstrained and windowed DTW, unequal lengths): the warping path contains the
cells (0, 0) and (n-1, m-1) and at least one cell in every other row, all distinct, so the squared DTW is at
least ``|a₀-b₀|² + |aₙ₋₁-bₘ₋₁|² + Σ₀<ᵢ<ₙ₋₁ dist²(aᵢ, box(b))`` where ``box(b)`` is the per-feature min/max
envelope of ``b``; the same holds with the roles swapped, and the larger of the two is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from dtaidistance import dtw_ndim

from .clustering import ward_labels_by_k
from .config import ClusterConfig
from .distances import DistanceMatrix
from .split import flight_hash_unit


def sample_mask(flight_ids: np.ndarray, config: ClusterConfig) -> np.ndarray:
    """True for the flights clustered exactly: all of them up to ``exact_max_flights``, else that many of
    lowest ``sha256(seed:flight_id)`` (uniform, reproducible, independent of row order)."""
    n = len(flight_ids)
    if n <= config.exact_max_flights:
        return np.ones(n, dtype=bool)
    u = flight_hash_unit(flight_ids, config.seed + 1)  # not the split's hash: the sample is not the test set
    keep = np.zeros(n, dtype=bool)
    keep[np.argsort(u, kind="stable")[: config.exact_max_flights]] = True
    return keep


def dtw_input(raw: np.ndarray, mean: np.ndarray, std: np.ndarray, stride: int) -> np.ndarray:
    """The series the DTW sees: standardised with the route's frozen statistics, every ``stride``-th point
    (exactly as ``compute_route_distances`` prepares it)."""
    return np.ascontiguousarray(((raw - mean) / std)[::stride])


def ndtw_pair(a: np.ndarray, b: np.ndarray, window_frac: float | None) -> float:
    """nDTW of two prepared series (paper §4.1: DTW / sqrt(d · max(|a|, |b|)))."""
    n = max(len(a), len(b))
    window = None if window_frac is None else max(1, math.ceil(window_frac * n))
    return float(dtw_ndim.distance_fast(a, b, window=window)) / math.sqrt(a.shape[1] * n)


def medoid_index(ndtw: np.ndarray, members: np.ndarray) -> int:
    """The member of least summed nDTW to the others (first on ties; ids are sorted)."""
    within = ndtw[np.ix_(members, members)].sum(axis=1)
    return int(members[int(np.argmin(within))])


def cluster_prototypes(ndtw: np.ndarray, labels: np.ndarray, medoids: list[int], per_cluster: int) -> list[np.ndarray]:
    """Per cluster, indices (into the matrix) of its prototypes: the medoid first, then the medoids of the
    other groups when its members' Ward tree is cut into ``per_cluster`` groups (so an elongated or
    two-lobed cluster is covered along its extent, not only at its centre)."""
    out = []
    for c, med in enumerate(medoids):
        members = np.flatnonzero(labels == c)
        protos = [med]
        if per_cluster > 1 and len(members) > per_cluster:
            sub = ward_labels_by_k(ndtw[np.ix_(members, members)], range(per_cluster, per_cluster + 1))[per_cluster]
            for g in range(per_cluster):
                group = members[sub == g]
                if len(group) and med not in group:
                    protos.append(medoid_index(ndtw, group))
        out.append(np.array(protos, dtype=int))
    return out


@dataclass
class AssignStats:
    """How much DTW work the assignment did (the pruning's effect)."""

    n_flights: int = 0
    n_pairs: int = 0
    """flights × prototypes: what brute force computes."""
    n_dtw_completed: int = 0
    n_dtw_abandoned: int = 0
    """Started but stopped by ``max_dist`` (the best distance so far)."""
    n_pruned_by_bound: int = 0
    """Never started: the lower bound already exceeded the best distance."""
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        done = self.n_dtw_completed + self.n_dtw_abandoned
        return {"n_flights": self.n_flights, "n_pairs": self.n_pairs, "n_dtw_completed": self.n_dtw_completed,
                "n_dtw_abandoned": self.n_dtw_abandoned, "n_pruned_by_bound": self.n_pruned_by_bound,
                "fraction_of_exact_dtw_completed": (self.n_dtw_completed / self.n_pairs) if self.n_pairs else 0.0,
                "fraction_started": (done / self.n_pairs) if self.n_pairs else 0.0}


class PrototypeIndex:
    """Prototypes of one route's clusters, with the envelopes the lower bound needs."""

    def __init__(self, series: list[np.ndarray], cluster_of: np.ndarray, window_frac: float | None):
        if not series:
            raise ValueError("no prototypes")
        self.series = series
        self.cluster_of = np.asarray(cluster_of, dtype=int)
        self.window_frac = window_frac
        self.lengths = np.array([len(s) for s in series])
        self.d = series[0].shape[1]
        self.lo = np.stack([s.min(axis=0) for s in series])  # (P, d)
        self.hi = np.stack([s.max(axis=0) for s in series])
        self.first = np.stack([s[0] for s in series])
        self.last = np.stack([s[-1] for s in series])
        # each prototype's interior points, padded with NaN to one (P, L, d) block for the reverse bound
        width = max(int(self.lengths.max()) - 2, 0)
        self.interior = np.full((len(series), width, self.d), np.nan)
        for p, s in enumerate(series):
            self.interior[p, : len(s) - 2] = s[1:-1]

    def lower_bounds_ndtw(self, a: np.ndarray) -> np.ndarray:
        """Lower bound of nDTW(a, prototype p) for every p (see the module docstring)."""
        ends = ((a[0] - self.first) ** 2).sum(axis=1) + ((a[-1] - self.last) ** 2).sum(axis=1)
        inner = a[1:-1][None, :, :]
        out_a = np.maximum(self.lo[:, None, :] - inner, 0.0) + np.maximum(inner - self.hi[:, None, :], 0.0)
        fwd = (out_a**2).sum(axis=(1, 2))
        lo_a, hi_a = a.min(axis=0), a.max(axis=0)
        out_p = np.maximum(lo_a - self.interior, 0.0) + np.maximum(self.interior - hi_a, 0.0)
        rev = np.nansum(out_p**2, axis=(1, 2))
        if len(a) == 1:  # one row: (0, 0) and (0, m-1) coincide when m is 1 too; keep only what is sure
            fwd = rev = np.zeros(len(self.series))
            ends = ((a[0] - self.first) ** 2).sum(axis=1)
        lb_sq = ends + np.maximum(fwd, rev)
        return np.sqrt(lb_sq) / np.sqrt(self.d * np.maximum(len(a), self.lengths))

    def subset(self, rows: np.ndarray) -> PrototypeIndex:
        """The index of the prototypes ``rows`` only (their clusters kept)."""
        rows = np.asarray(rows, dtype=int)
        return PrototypeIndex([self.series[i] for i in rows], self.cluster_of[rows], self.window_frac)

    def _window(self, n: int, m: int) -> int | None:
        return None if self.window_frac is None else max(1, math.ceil(self.window_frac * max(n, m)))

    def nearest(self, a: np.ndarray, stats: AssignStats, prune: bool = True) -> tuple[int, float]:
        """(prototype index, nDTW) of the prototype nearest to ``a``; ties go to the lower index, with or
        without pruning, so both give the same answer."""
        stats.n_flights += 1
        stats.n_pairs += len(self.series)
        if not prune:
            nd = [ndtw_pair(a, s, self.window_frac) for s in self.series]
            stats.n_dtw_completed += len(nd)
            best = int(np.argmin(nd))
            return best, float(nd[best])
        lb = self.lower_bounds_ndtw(a)
        best_p, best = -1, math.inf
        for rank, p in enumerate(np.lexsort((np.arange(len(lb)), lb))):
            if lb[p] > best or (lb[p] == best and p > best_p):
                stats.n_pruned_by_bound += len(lb) - rank
                break
            denom = math.sqrt(self.d * max(len(a), self.lengths[p]))
            # a hair of slack so rounding never abandons a DTW that would tie the best
            max_dist = None if best == math.inf else best * denom * (1 + 1e-9)
            raw = dtw_ndim.distance_fast(a, self.series[p], window=self._window(len(a), self.lengths[p]),
                                         max_dist=max_dist)
            if not math.isfinite(raw):
                stats.n_dtw_abandoned += 1
                continue
            stats.n_dtw_completed += 1
            nd = raw / denom
            if nd < best or (nd == best and p < best_p):
                best_p, best = int(p), float(nd)
        return best_p, best


def assign_to_prototypes(
    series: list[np.ndarray], index: PrototypeIndex, *, prune: bool = True, stats: AssignStats | None = None
) -> tuple[np.ndarray, np.ndarray, AssignStats]:
    """Cluster (``index.cluster_of`` of the nearest prototype) and its nDTW, per prepared series."""
    stats = stats if stats is not None else AssignStats()
    labels = np.empty(len(series), dtype=int)
    dist = np.empty(len(series), dtype=np.float64)
    for i, a in enumerate(series):
        p, d = index.nearest(a, stats, prune=prune)
        labels[i], dist[i] = index.cluster_of[p], d
    return labels, dist, stats


def assign_within_directions(
    series: list[np.ndarray], flight_direction: np.ndarray, index: PrototypeIndex, cluster_direction,
    *, prune: bool = True, stats: AssignStats | None = None
) -> tuple[np.ndarray, np.ndarray, AssignStats]:
    """:func:`assign_to_prototypes`, each flight compared only with the prototypes of the clusters of its own
    landing direction (``cluster_direction[c]``: the direction of cluster ``c``), so that no flight joins a
    cluster that lands another way. A flight whose direction has no cluster is a ``ValueError``."""
    stats = stats if stats is not None else AssignStats()
    flight_direction = np.asarray(flight_direction, dtype=int)
    proto_direction = np.asarray(cluster_direction, dtype=int)[index.cluster_of]
    labels = np.empty(len(series), dtype=int)
    dist = np.empty(len(series), dtype=np.float64)
    for d in np.unique(flight_direction):
        rows = np.flatnonzero(flight_direction == d)
        protos = np.flatnonzero(proto_direction == d)
        if not len(protos):
            raise ValueError(f"{len(rows)} flight(s) of landing direction {d} but no cluster lands that way")
        labels[rows], dist[rows], _ = assign_to_prototypes([series[i] for i in rows], index.subset(protos),
                                                           prune=prune, stats=stats)
    return labels, dist, stats


def sample_assignment_ndtw(dist: DistanceMatrix, labels: np.ndarray, prototypes: list[np.ndarray]) -> np.ndarray:
    """For the exactly clustered flights, the nDTW to the nearest prototype of their own cluster (read from
    the matrix; the same score the assigned flights get, 0 for a prototype itself)."""
    out = np.empty(len(labels))
    for c, protos in enumerate(prototypes):
        members = np.flatnonzero(labels == c)
        out[members] = dist.ndtw[np.ix_(members, protos)].min(axis=1)
    return out
