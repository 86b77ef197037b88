"""The flown track as evidence of a flight's cluster (tactical starts, M > 0).

Once a flight is airborne, the part it has flown already says which stream it is in. The evidence for cluster c
is the normalised DTW of the paper (§4.1: ``nDTW = DTW / sqrt(d · max(|Ti|, |Tj|))``, on the clustering's
standardised position features, every ``stride``-th point, as ``pipeline.cluster.distances``) between the flown
part and the prefix of c's medoid it matches best: **open-end** alignment, i.e. the medoid prefix of the same
along-track progress as found by the DTW itself, ``min_j nDTW(flown, medoid[:j])``. The same elapsed fraction
would need the flight's total duration, which is not known in flight (and differs by cluster).

The likelihood is ``exp(−nDTW_c / tau)`` and the posterior ``∝ (prior_c + eps) · exp(−nDTW_c / tau)``, the prior
being the strategic classifier's probability (METAR and/or runway in use) or, alone, the training clusters'
frequencies; ``tau`` and ``eps`` are chosen on the training flights (log-loss of the true cluster, priors out of
fold) at the progress fractions ``FIT_FRACTIONS``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from dtaidistance import dtw_ndim

TAU_GRID = tuple(float(x) for x in np.geomspace(0.003, 3.0, 19))
"""Candidates for the likelihood's temperature (nDTW units: standardised position per point)."""
EPS_GRID = (0.001, 0.01, 0.05, 0.2)
"""Candidates for the prior's floor (a prior of 0 would veto any track evidence)."""
FIT_FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
"""Progress fractions M of the training flights at which tau and eps are fitted (point round(M (n − 1)), as the
evaluation's starts)."""


class FlownTrackError(ValueError):
    """A flown track or medoid that cannot be compared; the message says which."""


def open_end_ndtw(flown: np.ndarray, medoid: np.ndarray) -> np.ndarray:
    """For every prefix ``flown[:i]`` (i = 1 … len(flown)): ``min_j nDTW(flown[:i], medoid[:j])`` (both already
    standardised and strided, (n, d) and (m, d)). One DTW table gives every prefix: the DP's row i depends on the
    flown part's first i points only."""
    a, b = np.ascontiguousarray(flown, dtype=np.float64), np.ascontiguousarray(medoid, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or not len(a) or not len(b):
        raise FlownTrackError(f"open_end_ndtw: shapes {a.shape} and {b.shape} cannot be aligned")
    _, paths = dtw_ndim.warping_paths_fast(a, b)  # paths[i, j] = DTW(a[:i], b[:j]), sqrt of the summed squares
    d = a.shape[1]
    i = np.arange(1, len(a) + 1, dtype=np.float64)[:, None]
    j = np.arange(1, len(b) + 1, dtype=np.float64)[None, :]
    return (np.asarray(paths)[1:, 1:] / np.sqrt(d * np.maximum(i, j))).min(axis=1)


def softmax_rows(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def posterior(prior: np.ndarray, ndtw: np.ndarray, tau: float, eps: float) -> np.ndarray:
    """(n, K) posterior from the (n, K) prior and the (n, K) open-end nDTW of each start to each medoid."""
    prior = np.asarray(prior, dtype=np.float64)
    k = prior.shape[1]
    floored = (prior + eps) / (1.0 + k * eps)
    return softmax_rows(np.log(floored) - np.asarray(ndtw, dtype=np.float64) / tau)


def fit_temperature(prior: np.ndarray, ndtw: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """(tau, eps, mean log-loss) minimising the log-loss of the true cluster index ``y``; ties keep the first
    candidate (grid order)."""
    if not len(y):
        raise FlownTrackError("fit_temperature: no training start")
    best = (np.inf, TAU_GRID[0], EPS_GRID[0])
    rows = np.arange(len(y))
    for eps in EPS_GRID:
        for tau in TAU_GRID:
            p = posterior(prior, ndtw, tau, eps)[rows, y]
            loss = float(-np.log(np.maximum(p, 1e-300)).mean())
            if loss < best[0] - 1e-12:
                best = (loss, tau, eps)
    return best[1], best[2], best[0]


@dataclass(frozen=True)
class FlownTrackModel:
    """The medoids and standardisation the flown part is compared with, and the fitted likelihood constants."""

    cluster_keys: tuple[str, ...]
    medoids: Mapping[str, np.ndarray]
    """Cluster key → its medoid's raw positions (lon_deg, lat_deg, alt_m), every point."""
    mean: np.ndarray
    std: np.ndarray
    stride: int
    tau: Mapping[str, float]
    """Prior name ('frequency', or a strategic forest's name) → its fitted temperature."""
    eps: Mapping[str, float]
    fit_loss: Mapping[str, float]

    def __post_init__(self) -> None:
        missing = sorted(set(self.cluster_keys) - set(self.medoids))
        if missing:
            raise FlownTrackError(f"clusters {missing} have no medoid track")
        if self.stride < 1:
            raise FlownTrackError(f"stride must be ≥ 1, got {self.stride}")

    def scaled(self, xyz: np.ndarray) -> np.ndarray:
        xyz = np.asarray(xyz, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != len(self.mean) or not len(xyz):
            raise FlownTrackError(f"flown track: expected (n ≥ 1, {len(self.mean)}) positions, got shape {xyz.shape}")
        if not np.isfinite(xyz).all():
            raise FlownTrackError("flown track: non-finite positions")
        return ((xyz - self.mean) / self.std)[:: self.stride]

    def prefix_ndtw(self, xyz: np.ndarray) -> np.ndarray:
        """(len of the strided track, K): the open-end nDTW of every strided prefix of ``xyz`` to every medoid;
        row r is the flown part up to point r · stride."""
        a = self.scaled(xyz)
        return np.column_stack([open_end_ndtw(a, self.scaled(self.medoids[k])) for k in self.cluster_keys])

    def ndtw(self, flown: np.ndarray) -> np.ndarray:
        """(K,) the open-end nDTW of the flown part (points up to the start, oldest first) to every medoid."""
        return self.prefix_ndtw(flown)[-1]

    def to_dict(self) -> dict:
        return {"cluster_keys": list(self.cluster_keys),
                "medoids": {k: np.asarray(v, dtype=float).round(6).tolist() for k, v in self.medoids.items()},
                "mean": [float(x) for x in self.mean], "std": [float(x) for x in self.std], "stride": self.stride,
                "tau": dict(self.tau), "eps": dict(self.eps), "fit_loss": dict(self.fit_loss)}

    @classmethod
    def from_dict(cls, d: dict) -> FlownTrackModel:
        return cls(tuple(d["cluster_keys"]), {k: np.asarray(v, dtype=float) for k, v in d["medoids"].items()},
                   np.asarray(d["mean"], dtype=float), np.asarray(d["std"], dtype=float), int(d["stride"]),
                   {k: float(v) for k, v in d["tau"].items()}, {k: float(v) for k, v in d["eps"].items()},
                   {k: float(v) for k, v in d["fit_loss"].items()})


def start_index(n_points: int, m: float) -> int:
    """The start point of progress fraction ``m`` of an ``n_points`` track (``pipeline.evaluate.starts``)."""
    return min(int(round(m * (n_points - 1))), n_points - 2)
