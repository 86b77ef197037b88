"""The consensus track: several single-track forecasts of one flight combined after DTW alignment.

The medoid of the predicted cluster and the policies' mean-action rollouts fly nearly the same path at
different times; their mean at equal times cuts corners between them. The consensus instead aligns every
member to a reference track (the medoid) by DTW on metres — the alignment the evaluation scores with
(``pipeline.evaluate.matching``) — and takes, at each reference point, the weighted mean of the members'
points matched to it (a member point paired with several reference points counts at each; a reference point
paired with several member points takes their mean). This is one step of DTW barycentre averaging (Petitjean et
al. 2011) started from the reference. The result has the reference's points, so its timing and ETA are the
reference's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from dtaidistance import dtw_ndim

from pipeline.geo import local_projection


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
