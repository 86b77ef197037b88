"""DTW matching of a predicted trajectory to the actual one (paper §5.1: "All measures are computed for
each predicted trajectory point after computing its corresponding point in the test trajectory using
the DTW method. Trajectories are not segmented.").

Definition used here (stated in docs/evaluation.md):
* points are projected to metres (azimuthal equidistant about one centre per call; altitude in metres
  as is), so the point distance is the 3-D distance ``hypot(horizontal_m, Δalt_m)``;
* classic unconstrained DTW (steps (1,0), (0,1), (1,1), both ends anchored) with the squared 3-D
  distance as cell cost — the convention of dtaidistance's C implementation, which is what runs;
* each predicted point i is matched to the actual point j, among those paired with i on the optimal
  warping path, that is closest to it (a predicted point paired with several actual points keeps one).
"""

from __future__ import annotations

import numpy as np
from dtaidistance import dtw_ndim


def dtw_match(pred_xyz_m: np.ndarray, actual_xyz_m: np.ndarray, window_steps: int | None = None):
    """Return (matched actual index per predicted point, mean 3-D distance along the warping path in m).

    ``window_steps`` optionally adds a Sakoe–Chiba band (|i − j| ≤ window, widened by dtaidistance to
    the length difference); None is the unconstrained DTW of the paper.
    """
    a = np.ascontiguousarray(pred_xyz_m, dtype=np.float64)
    b = np.ascontiguousarray(actual_xyz_m, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"dtw_match: expected two (n, d) arrays with equal d, got {a.shape} and {b.shape}")
    if len(a) == 0 or len(b) == 0:
        raise ValueError("dtw_match: empty trajectory")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("dtw_match: trajectories contain NaN/inf")
    kwargs = {"use_c": True}
    if window_steps is not None:
        kwargs["window"] = int(window_steps)
    path = np.asarray(dtw_ndim.warping_path(a, b, **kwargs), dtype=np.int64)
    pi, pj = path[:, 0], path[:, 1]
    dist = np.linalg.norm(a[pi] - b[pj], axis=1)
    order = np.lexsort((dist, pi))
    first = np.unique(pi[order], return_index=True)[1]
    matched = pj[order][first]
    if len(matched) != len(a):  # cannot happen for an anchored path; guard against a library change
        raise RuntimeError(f"dtw_match: warping path covers {len(matched)} of {len(a)} predicted points")
    return matched, float(dist.mean())
