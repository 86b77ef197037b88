"""Probabilistic scores of the runs of one start: interval coverage, the energy score and sharpness.

The runs of a start (``n_runs`` of them for a stochastic setting) are a forecast distribution of where the
aircraft is at each future time. They are compared with the actual flight **time-aligned**: step i of every
run (start time + i·Δt) against the actual point i steps after the start, for i = 1 … the number of actual
points after the start. Runs that ended are held at their last point ("where the N possible aircraft are at
that time", as ``pipeline.predict.forecast`` holds them). Time alignment, not DTW, because an interval is a
statement about the position at a time, and each run would get its own DTW warping.

Per step, as ``pipeline.predict.forecast`` builds the corridor: the median point (component-wise median of
the runs), the course Ψ of the median track there, and every run's cross-track offset about the median point
(positive = right of Ψ). For a nominal level q the central interval is the (1 − q)/2 … (1 + q)/2 quantile of
the runs (numpy's linear rule):

* ``lateral_cover_Q``: fraction of steps whose actual cross-track offset lies in the offsets' interval;
* ``alt_cover_Q``: the same for the altitude band;
* ``eta_cover_Q``: 1 if the actual arrival lies in the interval of the runs' ETAs (start + Δt × points), else 0;
* ``energy_score_m``: mean over steps of ES = (1/m) Σ_r ‖X_r − y‖ − 1/(2m²) Σ_r Σ_s ‖X_r − X_s‖, X the runs'
  and y the actual 3-D position in metres (east, north, altitude) — a proper score of the ensemble as a
  distribution (Gneiting & Raftery 2007), lower is better; for one run it is the 3-D distance ‖x − y‖, so
  deterministic settings are scored on the same scale;
* ``fair_energy_score_m``: the same with 1/(2m(m − 1)) for the spread term (Ferro 2014): an unbiased estimate of
  the score of the distribution the runs are drawn from, whatever m, so ensembles of different sizes compare
  fairly (the plain ES of m runs exceeds it by the mean run-to-run distance / 2m); for one run, the distance;
* ``corridor_width_m``, ``alt_band_width_m``, ``eta_width_s``: sharpness, the mean width of the 10–90 %
  intervals.

Coverage and sharpness need at least two runs; with one they are NaN.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet, build_starts
from pipeline.geo import course_deg, east_north_m
from pipeline.predict.forecast import QUANTILES
from pipeline.predict.tracks import cross_track_m, held

KEYS = ["setting", "route", "flight_id", "M"]


def level_name(q: float) -> str:
    """Column suffix of a nominal level: 0.8 → ``80``."""
    return f"{100 * q:g}".replace(".", "_")


def coverage_columns(levels) -> list[str]:
    return [f"{kind}_cover_{level_name(q)}" for kind in ("lateral", "alt", "eta") for q in levels]


def _interval(samples: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.quantile(samples, [(1.0 - q) / 2.0, (1.0 + q) / 2.0], axis=0)
    return lo, hi


def energy_score_m(runs_xyz: np.ndarray, actual_xyz: np.ndarray, fair: bool = False) -> np.ndarray:
    """Energy score per step of runs [m, n, 3] (lon_deg, lat_deg, alt_m) against actual [n, 3], in metres;
    ``fair``: the spread term over the m(m − 1) pairs of distinct runs instead of m² (for one run, the distance).

    Positions are east/north/up metres about the actual point of the step (``east_north_m``: local radii,
    first order in the offset, < 0.1 % error below 50 km), so the run-to-run distances are differences there."""
    e, n = east_north_m(runs_xyz[..., 0], runs_xyz[..., 1], actual_xyz[None, :, 0], actual_xyz[None, :, 1])
    local = np.stack([e, n, runs_xyz[..., 2] - actual_xyz[None, :, 2]], axis=-1)  # [m, n, 3]
    to_actual = np.linalg.norm(local, axis=-1).mean(axis=0)
    m = len(runs_xyz)
    if m == 1:
        return to_actual
    spread = np.zeros(local.shape[1])
    for r in range(m - 1):  # each unordered pair once: Σ_r Σ_s = 2 Σ_{r<s}
        spread += np.linalg.norm(local[r + 1:] - local[r], axis=-1).sum(axis=0)
    return to_actual - spread / (m * (m - 1) if fair else m * m)


def score_start(runs: list[np.ndarray], start_xyz: np.ndarray, actual: np.ndarray, start_time_s: float,
                arrival_time_s: float, dt_s: float, levels) -> dict[str, float]:
    """The module's scores for the runs of one start against the actual points after it."""
    n_steps = len(actual)
    if n_steps == 0 or not runs or any(len(p) == 0 for p in runs):
        raise EvaluationInputError("score_start: empty runs or no actual point after the start")
    x = held(runs, n_steps)
    out: dict[str, float] = {"n_runs": len(runs), "n_steps": n_steps,
                             "energy_score_m": float(energy_score_m(x, actual).mean()),
                             "fair_energy_score_m": float(energy_score_m(x, actual, fair=True).mean())}
    cols = {c: np.nan for c in coverage_columns(levels)}
    cols.update(corridor_width_m=np.nan, alt_band_width_m=np.nan, eta_width_s=np.nan)
    out.update(cols)
    if len(runs) < 2:
        return out
    median = np.median(x, axis=0)
    psi = course_deg(*np.vstack([start_xyz[None, :], median])[:, :2].T)[1:]
    cross = cross_track_m(x[..., 0], x[..., 1], median[:, 0], median[:, 1], psi)
    cross_actual = cross_track_m(actual[:, 0], actual[:, 1], median[:, 0], median[:, 1], psi)
    eta = start_time_s + dt_s * np.array([len(p) for p in runs], dtype=float)
    for q in levels:
        name = level_name(q)
        lo, hi = _interval(cross, q)
        out[f"lateral_cover_{name}"] = float(((cross_actual >= lo) & (cross_actual <= hi)).mean())
        lo, hi = _interval(x[..., 2], q)
        out[f"alt_cover_{name}"] = float(((actual[:, 2] >= lo) & (actual[:, 2] <= hi)).mean())
        lo, hi = _interval(eta, q)
        out[f"eta_cover_{name}"] = float(lo <= arrival_time_s <= hi)
    lo, hi = np.quantile(cross, QUANTILES, axis=0)
    out["corridor_width_m"] = float((hi - lo).mean())
    lo, hi = np.quantile(x[..., 2], QUANTILES, axis=0)
    out["alt_band_width_m"] = float((hi - lo).mean())
    lo, hi = np.quantile(eta, QUANTILES)
    out["eta_width_s"] = float(hi - lo)
    return out


def ensemble_scores(predictions: pd.DataFrame, tests: list[RouteTestSet], config: EvaluationConfig) -> pd.DataFrame:
    """One row per (setting, route, flight_id, M) of ``predictions`` (``run_evaluation``'s long table)."""
    actual = {}
    for test in tests:
        starts = build_starts(test, config.start_fractions)
        t = starts.table
        for i, (fid, m) in enumerate(zip(t["flight_id"], t["M"], strict=True)):
            actual[(test.route.name, str(fid), round(float(m), 6))] = (
                starts.future[i], float(t["time_s"].iat[i]), float(t["arrival_time_s"].iat[i]), test.route.dt_s)
    p = predictions
    codes = [p[c].astype("category").cat.codes.to_numpy() if c != "M" else p[c].to_numpy() for c in KEYS]
    order = np.lexsort((p["step"].to_numpy(), p["run"].to_numpy(), *codes[::-1]))
    keys = [p[c].to_numpy()[order] for c in KEYS]
    xyz = p[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)[order]
    step = p["step"].to_numpy()[order]
    change = np.zeros(len(order), dtype=bool)
    change[0] = len(order) > 0
    for k in keys:
        change[1:] |= k[1:] != k[:-1]
    bounds = np.r_[np.flatnonzero(change), len(order)]
    rows = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        setting, route, fid, m = (k[a] for k in keys)
        key = (str(route), str(fid), round(float(m), 6))
        if key not in actual:
            raise EvaluationInputError(f"predictions of {setting} for flight {fid} at M={m:g} on route {route}: "
                                       "no such test flight and start")
        future, t0, arrival, dt_s = actual[key]
        parts = np.split(xyz[a:b], np.flatnonzero(step[a:b] == 0)[1:])
        scores = score_start([q[1:] for q in parts], parts[0][0], future, t0, arrival, dt_s, config.coverage_levels)
        rows.append({"setting": str(setting), "route": str(route), "flight_id": str(fid), "M": float(m), **scores})
    return pd.DataFrame(rows)
