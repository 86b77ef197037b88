"""From N stochastic rollouts of one flight to a forecast with its spread.

Runs that have arrived stay at their last point, so at every step the N runs are "where the N
possible aircraft are at that time". Per step: the median position (component-wise), the 10/90 %
cross-track corridor about the median track (offsets of the runs perpendicular to its course), the
10/90 % altitude band; the median track stops at the median arrival step. ETA = start + Δt × steps
(paper §4), given as median and 10/90 % over the runs.

The single track handed to the user may instead be another estimator's (``pipeline.predict.estimators``: the
consensus, the mean-action rollout or the cluster medoid); the ETA's point value is then that track's arrival
while its 10/90 % interval stays the runs', and the corridor and the altitude band stay the runs' own, about their
median at each step: the band the evaluation's coverage measures (``pipeline.evaluate.ensemble``), drawn along the
handed-out track's steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from pyproj import Geod

from pipeline.geo import course_deg
from pipeline.predict.tracks import cross_track_m, median_track

GEOD = Geod(ellps="WGS84")
QUANTILES = (0.1, 0.9)


@dataclass(frozen=True)
class Forecast:
    """One flight's prediction: the per-step table, the cluster and the ETA distribution."""

    route: str
    setting: str
    cluster_key: str | None
    cluster_probability: float | None
    cluster_probabilities: dict[str, float]
    start_time_s: float
    dt_s: float
    steps: pd.DataFrame
    """step, time_s, lon_deg, lat_deg, alt_m (the handed-out track), alt_p10_m, alt_p90_m, cross_p10_m, cross_p90_m
    (the corridor's edges as cross-track offsets about the runs' median point of the step, positive = right of its
    course), left_lon_deg, left_lat_deg, right_lon_deg, right_lat_deg (the edges' positions), n_flying."""
    eta_s: dict[str, float]
    """median, p10, p90 (epoch s) and reached_fraction."""
    runs: pd.DataFrame = field(repr=False)
    """run, step, time_s, lon_deg, lat_deg, alt_m of every rollout (unpadded), and reached (whether the run arrived)."""
    weather: dict[str, float] = field(default_factory=dict)
    box_margin_deg: float | None = None
    """Margin of the region the runs went on in (the policy's training region, route box + this)."""
    estimator: str = "MedianTrack"
    """Which single track ``steps`` holds (``pipeline.predict.estimators.ESTIMATORS``)."""
    estimator_reason: str = ""
    """Why that estimator: the evaluated scores it was chosen by."""
    sampling_log_std: float | None = None
    """Log std (normalised action units) the runs were sampled with."""
    configuration: str | None = None
    """The training configuration of the policy (``paper`` or ``learned_std``), from its metadata."""
    ensemble: str | None = None
    """Whose runs the spread comes from: the setting's own, or ``MultiModel-Forecast`` (both pipelines' pooled)."""
    approach: bool = False
    """Whether the runs were re-timed on the approach to the cluster's speed schedule (``pipeline.predict.approach``)."""
    notes: tuple[str, ...] = ()
    """What the forecast could not do as configured, and what it did instead (e.g. no approach schedule)."""
    inputs: str = ""
    """The weather inputs the forecast used (``pipeline.inputs.InputSet.describe``: e.g. ``radar; no GRIB; no
    METAR``); empty when not said."""
    time_spread: float = 1.0
    """Factor the runs' arrival deviations from their median were widened by (``pipeline.predict.spread``)."""
    alt_spread: float = 1.0
    """Factor the runs' altitude deviations from their median were widened by (``pipeline.predict.spread``)."""
    track_runs_weight: float | None = None
    """Weight of the runs' median arrival in the handed-out consensus track's timing
    (``pipeline.predict.consensus.timed_consensus``); None = the track keeps its own timing."""
    spec: object | None = field(default=None, repr=False)
    """The ``pipeline.forecast.spec.ForecastSpec`` the forecast was made with (its ``source`` says whether it was
    calibrated on the route's flights or is the prior)."""


def runs_table(positions: np.ndarray, lengths: np.ndarray, start_time_s: float, dt_s: float,
               reached: np.ndarray | None = None) -> pd.DataFrame:
    """Long table of rollouts ``positions[r, 0..lengths[r]]`` (lon, lat, alt) with their times, and whether each
    run reached the destination (``reached``, per run; absent when not given)."""
    positions = np.asarray(positions, dtype=float)
    counts = np.minimum(np.asarray(lengths, dtype=int) + 1, positions.shape[1])  # points per run, the start first
    run = np.repeat(np.arange(len(counts)), counts)
    step = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    p = positions[run, step]
    return pd.DataFrame({"run": run, "step": step, "time_s": start_time_s + dt_s * step,
                         "lon_deg": p[:, 0], "lat_deg": p[:, 1], "alt_m": p[:, 2],
                         **({} if reached is None else {"reached": np.asarray(reached, dtype=bool)[run]})})


def summarise_runs(
    positions: np.ndarray, lengths: np.ndarray, reached: np.ndarray, *, start_time_s: float, dt_s: float,
    route: str, setting: str, cluster_key: str | None = None, cluster_probabilities: dict[str, float] | None = None,
    weather: dict[str, float] | None = None, line: np.ndarray | None = None, estimator: str = "MedianTrack",
    estimator_reason: str = "",
) -> Forecast:
    """Median track, corridor, altitude band and ETA of one flight's runs (``positions`` [N, T+1, 3]).

    ``line`` (points after the start, (n, 3)): the single track to hand out instead of the runs' median
    (``estimator`` names it); the table has its steps and the ETA's point value is its arrival, while the corridor
    and the altitude band at each step are the runs' own, about their median point."""
    positions = np.asarray(positions, dtype=float)
    lengths = np.asarray(lengths, dtype=int)
    n_runs = len(lengths)
    if positions.ndim != 3 or positions.shape[0] != n_runs or positions.shape[2] != 3 or n_runs == 0:
        raise ValueError(f"summarise_runs: positions {positions.shape} do not match {n_runs} run lengths")
    # the start state, then the evaluation's median-track rule (``MultPolicies-MedianTrack`` scores this line)
    after = [positions[i, 1:n + 1] if n else positions[i, :1] for i, n in enumerate(lengths)]
    track = median_track(after) if line is None else np.asarray(line, dtype=float).reshape(-1, 3)
    t_max = max(int(lengths.max()), len(track))
    # hold arrived runs at their last point
    step_idx = np.minimum(np.arange(t_max + 1)[None, :], lengths[:, None])
    held = np.take_along_axis(positions, step_idx[:, :, None], axis=1)  # [N, t_max+1, 3]
    med = np.vstack([np.median(held[:, :1], axis=0), track])
    n_steps = len(med) - 1
    centre = np.median(held[:, : n_steps + 1], axis=0)  # the runs' median point per step (``med`` without a line)
    psi = course_deg(centre[:, 0], centre[:, 1])
    # cross-track offsets of every run about the runs' median point (positive = right of its course)
    cross = cross_track_m(held[:, : n_steps + 1, 0], held[:, : n_steps + 1, 1], centre[None, :, 0],
                          centre[None, :, 1], psi[None, :])
    c_lo, c_hi = np.quantile(cross, QUANTILES, axis=0)
    a_lo, a_hi = np.quantile(held[:, : n_steps + 1, 2], QUANTILES, axis=0)
    right_lon, right_lat, _ = GEOD.fwd(centre[:, 0], centre[:, 1], psi + 90.0, c_hi)
    left_lon, left_lat, _ = GEOD.fwd(centre[:, 0], centre[:, 1], psi + 90.0, c_lo)  # c_lo ≤ 0 usually: left
    steps = np.arange(n_steps + 1)
    table = pd.DataFrame({
        "step": steps, "time_s": start_time_s + dt_s * steps,
        "lon_deg": med[:, 0], "lat_deg": med[:, 1], "alt_m": med[:, 2],
        "alt_p10_m": a_lo, "alt_p90_m": a_hi, "cross_p10_m": c_lo, "cross_p90_m": c_hi,
        "left_lon_deg": left_lon, "left_lat_deg": left_lat, "right_lon_deg": right_lon, "right_lat_deg": right_lat,
        "n_flying": (lengths[:, None] >= np.maximum(steps, 1)[None, :]).sum(axis=0),
    })
    eta = start_time_s + dt_s * lengths
    eta_point = float(np.median(eta)) if line is None else start_time_s + dt_s * n_steps
    probs = dict(cluster_probabilities or {})
    return Forecast(
        route=route, setting=setting, cluster_key=cluster_key,
        cluster_probability=probs.get(cluster_key) if cluster_key is not None else None,
        cluster_probabilities=probs, start_time_s=float(start_time_s), dt_s=float(dt_s), steps=table,
        eta_s={"median": eta_point, "p10": float(np.quantile(eta, 0.1)),
               "p90": float(np.quantile(eta, 0.9)), "reached_fraction": float(np.mean(reached))},
        runs=runs_table(positions, lengths, start_time_s, dt_s, np.asarray(reached, dtype=bool)),
        weather=dict(weather or {}),
        estimator=estimator, estimator_reason=estimator_reason,
    )
