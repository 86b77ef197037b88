"""Normalised DTW between all flights of a route (paper §4.1, equation nDTW), stored and incremental.

``nDTW(Ti, Tj) = DTW(Ti, Tj) / sqrt(d · max(|Ti|, |Tj|))`` on standardised per-point features, where
DTW is dtaidistance's multivariate distance (square root of the summed squared Euclidean point costs
along the optimal warping path) computed by its OpenMP C implementation. The standardisation
statistics are frozen at the first computation and stored with the matrix, so that a later month only
adds the pairs that involve new (or changed) flights and every stored entry stays valid.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from dtaidistance import dtw_ndim

from .config import ClusterConfig


class DistanceInputError(ValueError):
    """Trajectories unusable for DTW; the message names the flight and column."""


@dataclass(frozen=True)
class DistanceMatrix:
    """Symmetric nDTW matrix of one route, rows/columns in ``flight_ids`` order (sorted)."""

    route: str
    flight_ids: np.ndarray
    """Flight ids, sorted, dtype str."""
    ndtw: np.ndarray
    """(n, n) float64, zero diagonal."""
    content_sha: np.ndarray
    """Per flight, sha256 of its raw DTW input; a changed flight is recomputed."""
    feature_mean: np.ndarray
    feature_std: np.ndarray
    settings: dict
    """The parameters the entries depend on (features, stride, window); a change recomputes all."""

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(
            tmp,
            route=np.array(self.route),
            flight_ids=self.flight_ids.astype(str),
            ndtw=self.ndtw,
            content_sha=self.content_sha.astype(str),
            feature_mean=self.feature_mean,
            feature_std=self.feature_std,
            settings=np.array(json.dumps(self.settings, sort_keys=True)),
        )
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> DistanceMatrix:
        with np.load(path, allow_pickle=False) as z:
            return cls(
                route=str(z["route"]),
                flight_ids=z["flight_ids"].astype(str),
                ndtw=z["ndtw"],
                content_sha=z["content_sha"].astype(str),
                feature_mean=z["feature_mean"],
                feature_std=z["feature_std"],
                settings=json.loads(str(z["settings"])),
            )

    def condensed(self) -> np.ndarray:
        """Upper triangle as scipy's condensed vector."""
        iu = np.triu_indices(len(self.flight_ids), k=1)
        return self.ndtw[iu]


def dtw_settings(config: ClusterConfig) -> dict:
    return {
        "features": list(config.dtw_features),
        "stride": config.dtw_stride,
        "window_frac": config.dtw_window_frac,
    }


def route_series(points: pd.DataFrame, features: tuple[str, ...]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per flight (sorted ids), the (n_points, d) float64 array of ``features`` in step order.

    Works on integer codes of the flight ids (no per-row string copies), so a month of points of a large route
    fits in memory a few times over."""
    missing = [c for c in ("flight_id", "step", *features) if c not in points.columns]
    if missing:
        raise DistanceInputError(f"enriched trajectories lack columns {missing}")
    fid = pd.Categorical(points["flight_id"])
    names = np.asarray(fid.categories, dtype=str)
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names, kind="stable")] = np.arange(len(names))  # codes in sorted-id order
    codes = rank[fid.codes]
    order = np.lexsort((points["step"].to_numpy(), codes))
    values = points[list(features)].to_numpy(dtype=np.float64)[order]
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        n_bad = int(bad.any(axis=1).sum())
        raise DistanceInputError(
            f"flight {points['flight_id'].iloc[order[row]]}: non-finite {features[col]} at step "
            f"{int(points['step'].iloc[order[row]])} ({n_bad} bad points in the route); DTW needs complete features"
        )
    c = codes[order]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
    ids = np.sort(names)[c[starts]]
    bounds = list(starts[1:]) + [len(c)]
    series = [values[a:b] for a, b in zip(starts, bounds, strict=True)]  # contiguous views of one array
    return ids, series


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes() + str(a.shape).encode()).hexdigest()


def ndtw_block(
    series: list[np.ndarray], *, window_frac: float | None, parallel: bool, first_new: int = 0
) -> np.ndarray:
    """nDTW matrix of (already standardised and strided) ``series``; with ``first_new = m`` only the
    pairs involving an index ≥ m are computed (the rest is NaN)."""
    n = len(series)
    d = series[0].shape[1]
    window = None
    if window_frac is not None:
        window = max(1, math.ceil(window_frac * max(len(s) for s in series)))
    block = None if first_new == 0 else ((0, n), (first_new, n))
    raw = dtw_ndim.distance_matrix_fast(series, ndim=d, window=window, block=block, parallel=parallel)
    raw = np.asarray(raw, dtype=np.float64)
    if block is not None:
        computed = np.zeros((n, n), dtype=bool)
        computed[:, first_new:] = True
        computed[first_new:, :] = True
        raw = np.where(computed, raw, np.nan)
    lengths = np.array([len(s) for s in series], dtype=np.float64)
    denom = np.sqrt(d * np.maximum(lengths[:, None], lengths[None, :]))
    out = raw / denom
    np.fill_diagonal(out, 0.0)
    return out


def compute_route_distances(
    points: pd.DataFrame,
    route: str,
    config: ClusterConfig,
    previous: DistanceMatrix | None = None,
) -> tuple[DistanceMatrix, dict]:
    """nDTW matrix of every flight in ``points`` (one route); reuses ``previous`` where still valid.

    Returns the matrix and stats ``{n_flights, n_pairs_computed, n_pairs_reused, reused}``.
    """
    features = tuple(config.dtw_features)
    ids, raw_series = route_series(points, features)
    if len(ids) < 2:
        raise DistanceInputError(f"route {route}: {len(ids)} flight(s), DTW clustering needs at least 2")
    sha = np.array([_sha(s) for s in raw_series])
    settings = dtw_settings(config)
    reuse = previous is not None and previous.settings == settings and previous.route == route
    if reuse:
        mean, std = previous.feature_mean, previous.feature_std
        prev_index = {f: i for i, f in enumerate(previous.flight_ids)}
        keep = np.array([f in prev_index and previous.content_sha[prev_index[f]] == h for f, h in zip(ids, sha, strict=True)])
    else:
        stacked = np.concatenate(raw_series)
        mean = stacked.mean(axis=0)
        std = stacked.std(axis=0)
        std = np.where(std > 0, std, 1.0)  # a constant feature contributes nothing either way
        keep = np.zeros(len(ids), dtype=bool)
    order = np.concatenate([np.flatnonzero(keep), np.flatnonzero(~keep)])
    m = int(keep.sum())
    scaled = [np.ascontiguousarray(((raw_series[i] - mean) / std)[:: config.dtw_stride]) for i in order]
    n = len(ids)
    if m < n:
        fresh = ndtw_block(scaled, window_frac=config.dtw_window_frac, parallel=config.dtw_parallel, first_new=m)
    else:
        fresh = np.full((n, n), np.nan)
    if m > 0:
        kept_prev = np.array([prev_index[ids[i]] for i in order[:m]])
        fresh[:m, :m] = previous.ndtw[np.ix_(kept_prev, kept_prev)]
    inv = np.empty(n, dtype=int)
    inv[order] = np.arange(n)
    ndtw = fresh[np.ix_(inv, inv)]
    if not np.isfinite(ndtw).all():
        raise DistanceInputError(f"route {route}: non-finite nDTW (is the warping window too narrow?)")
    n_pairs = n * (n - 1) // 2
    reused = m * (m - 1) // 2
    result = DistanceMatrix(route, ids, ndtw, sha, np.asarray(mean), np.asarray(std), settings)
    return result, {"n_flights": n, "n_pairs_computed": n_pairs - reused, "n_pairs_reused": reused, "reused": bool(reuse)}
