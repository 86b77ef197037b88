"""Accuracy measures of paper §5.1 / Tables 1–2, computed on DTW-matched point pairs.

For every predicted point p (after the start state) and its DTW-matched actual point t
(``pipeline.evaluate.matching``):

* ``east_m``, ``north_m``: offset of p from t in metres (WGS84 local radii) → RMSE "Long" and "Lat";
* ``alt_err_m`` = alt_p − alt_t → RMSE "Alt" and the signed vertical error V (positive = predicted above);
* 3-D distance ``hypot(geodesic_m, Δalt_m)`` → RMSE "3D";
* along-/cross-track errors (Gong & McNally 2004), geodesic: with ``d`` the geodesic distance t→p and
  ``β`` the azimuth of t→p at p minus the course Ψ (clockwise from north),
  ATE = d·cos β (**positive = prediction ahead** of the actual point along Ψ),
  CTE = d·sin β (**positive = prediction to the right** of the actual point, looking along Ψ).
  Ψ is the **predicted** course at p, as the paper states ("measured parallel to the predicted
  trajectory"); ``course="actual"`` uses the actual track's course at t instead.

Per prediction run: RMSEs over its points, signed means of ATE/CTE/V (what the paper's Table 2 shows)
and mean absolute values, and the ETA error (paper §4: ETA = Δt × |T_π|): predicted arrival
= start time + Δt × number of predicted points, error = predicted − actual arrival (s, positive = late).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from pipeline.evaluate.matching import dtw_match
from pipeline.geo import GEOD, course_deg, east_north_m, local_projection

METRIC_COLUMNS = (
    "rmse_lon_m", "rmse_lat_m", "rmse_alt_m", "rmse_3d_m",
    "ate_mean_m", "cte_mean_m", "ve_mean_m",
    "ate_abs_mean_m", "cte_abs_mean_m", "ve_abs_mean_m",
    "eta_error_s", "eta_abs_error_s", "dtw_mean_m", "n_pred_points", "n_actual_points",
)


def point_errors(lon_p, lat_p, alt_p, lon_t, lat_t, alt_t, course_deg_at_p) -> dict[str, np.ndarray]:
    """Errors of predicted points p against their matched actual points t (arrays of equal length)."""
    lon_p, lat_p, alt_p, lon_t, lat_t, alt_t = (np.asarray(x, dtype=float) for x in (lon_p, lat_p, alt_p, lon_t, lat_t, alt_t))
    east, north = east_north_m(lon_p, lat_p, lon_t, lat_t)
    _, az_p_to_t, dist = GEOD.inv(lon_t, lat_t, lon_p, lat_p)  # back azimuth: at p, pointing to t
    dist = np.asarray(dist, dtype=float)
    beta = np.radians(np.asarray(az_p_to_t) + 180.0 - np.asarray(course_deg_at_p, dtype=float))
    alt_err = alt_p - alt_t
    return {
        "east_m": east,
        "north_m": north,
        "alt_err_m": alt_err,
        "dist_3d_m": np.hypot(dist, alt_err),
        "ate_m": dist * np.cos(beta),
        "cte_m": dist * np.sin(beta),
        "ve_m": alt_err,
    }


def _reduce(values: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    return np.add.reduceat(values, starts) / counts


def score_predictions(
    predicted: Sequence[np.ndarray],
    actual: Sequence[np.ndarray],
    actual_index: Sequence[int],
    pred_start_time_s: Sequence[float],
    actual_arrival_time_s: Sequence[float],
    dt_s: float,
    course: str = "predicted",
    matching: str = "dtw",
    window_steps: int | None = None,
) -> pd.DataFrame:
    """Score many predictions at once; one row per prediction, columns ``METRIC_COLUMNS``.

    ``predicted[k]`` is an (n_k, 3) array (lon_deg, lat_deg, alt_m) of the points after the start state;
    ``actual[actual_index[k]]`` the actual points after the same start state, and
    ``actual_arrival_time_s[actual_index[k]]`` its last time. ``pred_start_time_s[k]`` is the start time.
    ``matching="dtw"`` is the paper's; ``"time"`` pairs predicted step i with actual step i (Gong & McNally's
    same-time comparison; steps past the actual end pair with its last point). ``dtw_mean_m`` is then the
    mean 3-D distance of those pairs.
    """
    if matching not in ("dtw", "time"):
        raise ValueError(f"matching must be 'dtw' or 'time', got {matching!r}")
    if course not in ("predicted", "actual"):
        raise ValueError(f"course must be 'predicted' or 'actual', got {course!r}")
    n_pred = len(predicted)
    actual_index = np.asarray(actual_index, dtype=np.int64)
    if len(actual_index) != n_pred or len(pred_start_time_s) != n_pred:
        raise ValueError("score_predictions: predicted, actual_index and pred_start_time_s differ in length")
    if n_pred == 0:
        return pd.DataFrame(columns=list(METRIC_COLUMNS))
    for k, p in enumerate(predicted):
        if len(p) == 0 or not np.isfinite(p).all():
            raise ValueError(f"score_predictions: prediction {k} is empty or has NaN points")
    for k, a in enumerate(actual):
        if len(a) == 0 or not np.isfinite(a).all():
            raise ValueError(f"score_predictions: actual track {k} is empty or has NaN points")
    centre_lon = float(np.mean([a[:, 0].mean() for a in actual]))
    centre_lat = float(np.mean([a[:, 1].mean() for a in actual]))
    proj = local_projection(centre_lon, centre_lat)

    def to_xyz(track: np.ndarray) -> np.ndarray:
        x, y = proj.transform(track[:, 0], track[:, 1])
        return np.column_stack([x, y, track[:, 2]])

    actual_xyz = [to_xyz(a) for a in actual]
    # MATCH: one DTW per prediction (C), then every error in one vectorised pass
    pred_cat = np.concatenate(predicted)
    pred_xyz_cat = to_xyz(pred_cat)
    counts = np.array([len(p) for p in predicted], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    matched = np.empty(len(pred_cat), dtype=np.int64)
    dtw_mean = np.empty(n_pred)
    for k in range(n_pred):
        sl = slice(starts[k], starts[k] + counts[k])
        target = actual_xyz[actual_index[k]]
        if matching == "dtw":
            j, dtw_mean[k] = dtw_match(pred_xyz_cat[sl], target, window_steps)
        else:
            j = np.minimum(np.arange(counts[k]), len(target) - 1)
            dtw_mean[k] = float(np.linalg.norm(pred_xyz_cat[sl] - target[j], axis=1).mean())
        matched[sl] = j
    actual_offsets = np.concatenate([[0], np.cumsum([len(a) for a in actual])[:-1]])
    actual_cat = np.concatenate(actual)
    t_rows = actual_cat[actual_offsets[np.repeat(actual_index, counts)] + matched]
    if course == "predicted":
        psi = course_deg(pred_cat[:, 0], pred_cat[:, 1], starts)
    else:
        psi_actual = course_deg(actual_cat[:, 0], actual_cat[:, 1], actual_offsets)
        psi = psi_actual[actual_offsets[np.repeat(actual_index, counts)] + matched]
    err = point_errors(pred_cat[:, 0], pred_cat[:, 1], pred_cat[:, 2], t_rows[:, 0], t_rows[:, 1], t_rows[:, 2], psi)
    # REDUCE per prediction run
    out = {
        "rmse_lon_m": np.sqrt(_reduce(err["east_m"] ** 2, starts, counts)),
        "rmse_lat_m": np.sqrt(_reduce(err["north_m"] ** 2, starts, counts)),
        "rmse_alt_m": np.sqrt(_reduce(err["alt_err_m"] ** 2, starts, counts)),
        "rmse_3d_m": np.sqrt(_reduce(err["dist_3d_m"] ** 2, starts, counts)),
    }
    for name in ("ate", "cte", "ve"):
        out[f"{name}_mean_m"] = _reduce(err[f"{name}_m"], starts, counts)
    for name in ("ate", "cte", "ve"):
        out[f"{name}_abs_mean_m"] = _reduce(np.abs(err[f"{name}_m"]), starts, counts)
    eta = np.asarray(pred_start_time_s, dtype=float) + dt_s * counts
    out["eta_error_s"] = eta - np.asarray(actual_arrival_time_s, dtype=float)[actual_index]
    out["eta_abs_error_s"] = np.abs(out["eta_error_s"])
    out["dtw_mean_m"] = dtw_mean
    out["n_pred_points"] = counts
    out["n_actual_points"] = np.array([len(a) for a in actual])[actual_index]
    return pd.DataFrame(out, columns=list(METRIC_COLUMNS))
