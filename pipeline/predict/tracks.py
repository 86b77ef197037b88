"""The single track a forecast hands a user, from N stochastic runs of one flight."""

from __future__ import annotations

import numpy as np


def median_track(runs: list[np.ndarray]) -> np.ndarray:
    """Per-step component-wise median of runs (points after the start, (n_r, 3) each): runs that ended are
    held at their last point — "where the N possible aircraft are at that time" — and the track is cut at
    the median run length."""
    lengths = np.array([len(r) for r in runs])
    t_max = int(lengths.max())
    held = np.stack([np.vstack([r, np.repeat(r[-1:], t_max - len(r), axis=0)]) for r in runs])
    n = max(1, int(np.round(np.median(lengths))))
    return np.median(held[:, :n], axis=0)
