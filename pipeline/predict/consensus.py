"""The consensus track: several single-track forecasts of one flight combined after DTW alignment.

The medoid of the predicted cluster and the policies' mean-action rollouts fly nearly the same path at
different times; their mean at equal times cuts corners between them. The consensus instead aligns every
member to a reference track (the medoid) by DTW on metres — the alignment the evaluation scores with
(``pipeline.evaluate.matching``) — and takes, at each reference point, the weighted mean of the members'
points matched to it (a member point paired with several reference points counts at each; a reference point
paired with several member points takes their mean). This is one step of DTW barycentre averaging (Petitjean et
al. 2011) started from the reference. The result has the reference's points, so its timing is the reference's.

The medoid's timing is good over a short remaining flight and poor over a long one (the flight it was drawn from
flew its own day); the forecast's runs err about as much at any horizon. ``timed_consensus`` therefore re-times
the consensus uniformly along its path so that it arrives at a weighted mean of its own arrival and the median
arrival of the runs that reached the destination, the runs' weight τ² / (τ² + τ½²) growing with the consensus's
own remaining time τ: the inverse-variance weight of two estimates whose errors are ∝ τ and constant, equal at
τ = τ½.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from dtaidistance import dtw_ndim

from pipeline.geo import local_projection
from pipeline.predict.approach import retimed


def aligned_onto(reference: np.ndarray, member: np.ndarray, proj) -> np.ndarray:
    """For every point of ``reference`` (n, 3: lon_deg, lat_deg, alt_m), the mean of the ``member`` points the
    DTW warping path (3-D metres under ``proj``) pairs with it; (n, 3)."""

    def metres(track: np.ndarray) -> np.ndarray:
        x, y = proj.transform(track[:, 0], track[:, 1])
        return np.ascontiguousarray(np.column_stack([x, y, track[:, 2]]), dtype=np.float64)

    path = np.asarray(dtw_ndim.warping_path(metres(reference), metres(member), use_c=True), dtype=np.int64)
    total = np.zeros((len(reference), 3))
    count = np.zeros(len(reference))
    np.add.at(total, path[:, 0], member[path[:, 1]])
    np.add.at(count, path[:, 0], 1.0)
    return total / count[:, None]


def consensus_track(reference: np.ndarray, members: Sequence[np.ndarray], member_weights: Sequence[float],
                    reference_weight: float) -> np.ndarray:
    """``reference_weight`` × the reference plus Σ ``member_weights`` × each member aligned onto it
    (``aligned_onto``); the weights must be non-negative and sum to 1. Tracks are points after the start,
    (n, 3) lon_deg, lat_deg, alt_m."""
    ref = np.asarray(reference, dtype=float).reshape(-1, 3)
    weights = np.asarray([reference_weight, *member_weights], dtype=float)
    if len(members) != len(member_weights):
        raise ValueError(f"consensus_track: {len(members)} members but {len(member_weights)} weights")
    if (weights < 0).any() or not np.isclose(weights.sum(), 1.0):
        raise ValueError(f"consensus_track: weights must be ≥ 0 and sum to 1, got {weights.tolist()}")
    if len(ref) == 0 or not np.isfinite(ref).all():
        raise ValueError("consensus_track: the reference track is empty or has NaN points")
    proj = local_projection(float(ref[:, 0].mean()), float(ref[:, 1].mean()))
    out = reference_weight * ref
    for track, w in zip(members, member_weights, strict=True):
        m = np.asarray(track, dtype=float).reshape(-1, 3)
        if len(m) == 0 or not np.isfinite(m).all():
            raise ValueError("consensus_track: a member track is empty or has NaN points")
        out = out + w * aligned_onto(ref, m, proj)
    return out


def runs_eta_weight(remaining_s: float, eta_half_s: float) -> float:
    """Weight of the runs' median arrival in the consensus's ETA at a remaining flight time ``remaining_s``:
    τ² / (τ² + τ½²) with τ½ = ``eta_half_s`` (> 0)."""
    if not eta_half_s > 0:
        raise ValueError(f"eta_half_s must be > 0, got {eta_half_s}")
    tau = max(float(remaining_s), 0.0)
    return tau * tau / (tau * tau + float(eta_half_s) ** 2)


def timed_consensus(start_xyz: np.ndarray, track: np.ndarray, run_steps: Sequence[int], eta_half_s: float,
                    dt_s: float) -> np.ndarray:
    """The consensus ``track`` (its n points after ``start_xyz``, (n, 3) lon_deg, lat_deg, alt_m) re-timed
    uniformly along its path to round(w · m + (1 − w) · n) steps, m the median of ``run_steps`` (the steps after
    the start of the forecast's runs that reached the destination; the callers leave the others out) and w = ``runs_eta_weight(n · dt_s, eta_half_s)``; resampled every ``dt_s``, it
    ends at the track's last point."""
    x = np.asarray(track, dtype=float).reshape(-1, 3)
    steps = np.asarray(run_steps, dtype=float)
    if len(x) == 0 or not len(steps) or not np.isfinite(x).all():
        raise ValueError("timed_consensus: an empty track, a NaN point, or no runs to time it by")
    w = runs_eta_weight(len(x) * dt_s, eta_half_s)
    n_new = max(1, int(round(w * float(np.median(steps)) + (1.0 - w) * len(x))))
    if n_new == len(x):
        return x
    path = np.vstack([np.asarray(start_xyz, dtype=float).reshape(1, 3), x])
    return retimed(path, np.full(len(x), dt_s * n_new / len(x)), dt_s)
