"""The forecast's runs on the approach: re-timed to the predicted cluster's speed schedule.

The policies' state is position, time and weather (paper §3), not their own speed, and they fly the last
20 km to the destination faster than the flights they learnt from: on the paper month about 100–108 m/s where the
flights slow from 89 to 76 m/s, so their runs arrive about 55 s early at every start fraction M; beyond 20 km their
speeds are the flights' to a few per cent (docs/decisions.md). Approach speeds are set by procedure (speed limits
on the arrival and the final approach), so the flights of the predicted cluster — one runway configuration and
entry — give the schedule:

* ``speed_schedule_mps``: the median ground speed of a set of tracks' steps in each band of distance to go
  (``APPROACH_BANDS_M``; a step's distance is its midpoint's great-circle distance to the destination);
* ``approach_retimed``: a step in band b of a run takes Δt · P_b / E_b instead of Δt, P_b the median speed of the
  runs of the same forecast in that band and E_b the cluster's flights', clipped to [1/2, 2]: the runs' median
  speed is mapped onto the cluster's, each run keeps its speed relative to the others and its geometry, and it
  is resampled every Δt along the new times (linear in lon, lat and altitude). Steps beyond the last band, or in
  a band without enough steps on either side, keep Δt.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import numpy as np

from pipeline.airports import Airport
from pipeline.config import RouteConfig
from pipeline.geo import haversine_m

APPROACH_BANDS_M: tuple[float, ...] = (0.0, 5_000.0, 10_000.0, 15_000.0, 20_000.0)
"""Edges of the bands of distance to go (m) the approach speeds are compared in by default; beyond the last edge
a run's timing is its own (``pipeline.forecast.spec.ForecastSpec.approach_radius_m`` picks how far out)."""
BAND_WIDTH_M = 5_000.0
"""Width of every band (m)."""
SCHEDULE_EDGES_M: tuple[float, ...] = tuple(BAND_WIDTH_M * k for k in range(9))
"""Edges out to 40 km: the bands a cluster's schedule is stored for, so that a forecast may re-time its runs
within any multiple of ``BAND_WIDTH_M`` up to that (its schedule cut to its own bands)."""
MIN_STEPS_PER_BAND = 5
"""Steps a band needs, in the runs and in the cluster's flights, to be re-timed."""
FACTOR_LIMITS = (0.5, 2.0)
"""Bounds of a step's duration relative to Δt."""


def step_speeds(track: np.ndarray, destination: Airport, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(ground speed m/s, distance to go m of the step's midpoint) of each step of ``track`` (n, 3: lon_deg,
    lat_deg, alt_m; n − 1 steps of ``dt_s``)."""
    x = np.asarray(track, dtype=float)
    speed = haversine_m(x[:-1, 0], x[:-1, 1], x[1:, 0], x[1:, 1]) / dt_s
    mid = 0.5 * (x[:-1] + x[1:])
    return speed, haversine_m(mid[:, 0], mid[:, 1], destination.lon_deg, destination.lat_deg)


def _band(distance_m: np.ndarray, edges: tuple[float, ...]) -> np.ndarray:
    """Band index of each distance; −1 beyond the last edge."""
    b = np.searchsorted(np.asarray(edges), distance_m, side="right") - 1
    return np.where(distance_m < edges[-1], b, -1)


def speed_schedule_mps(tracks: Iterable[np.ndarray], destination: Airport, dt_s: float,
                       edges: tuple[float, ...] = APPROACH_BANDS_M,
                       min_steps: int = MIN_STEPS_PER_BAND) -> np.ndarray:
    """Median ground speed (m/s) of the steps of ``tracks`` in each distance band (len(edges) − 1 values); NaN
    where fewer than ``min_steps`` steps fall in a band."""
    speeds, distances = [], []
    for t in tracks:
        if len(t) >= 2:
            s, d = step_speeds(t, destination, dt_s)
            speeds.append(s)
            distances.append(d)
    out = np.full(len(edges) - 1, np.nan)
    if not speeds:
        return out
    s, b = np.concatenate(speeds), _band(np.concatenate(distances), edges)
    for k in range(len(out)):
        inside = s[b == k]
        if len(inside) >= min_steps:
            out[k] = float(np.median(inside))
    return out


def missing_bands(schedule_mps: np.ndarray, edges: tuple[float, ...] = APPROACH_BANDS_M) -> list[str]:
    """The bands (e.g. ``"0–5 km"``) where ``schedule_mps`` has no speed, so a run keeps its own timing there."""
    v = np.asarray(schedule_mps, dtype=float)
    return [f"{edges[k] / 1000:g}–{edges[k + 1] / 1000:g} km" for k in range(len(edges) - 1) if not np.isfinite(v[k])]


def cluster_speed_schedule(trajectories, flight_ids, route: RouteConfig,
                           edges: tuple[float, ...] = APPROACH_BANDS_M) -> np.ndarray:
    """``speed_schedule_mps`` of the flights ``flight_ids`` among ``trajectories`` (rows: flight_id, step, lon_deg,
    lat_deg, alt_m, one flight's rows ``route.dt_s`` apart)."""
    rows = trajectories[trajectories["flight_id"].isin(flight_ids)].sort_values(["flight_id", "step"], kind="stable")
    tracks = [g[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float) for _, g in rows.groupby("flight_id", sort=False)]
    return speed_schedule_mps(tracks, route.destination, route.dt_s, edges)


def retimed(track: np.ndarray, step_duration_s: np.ndarray, dt_s: float) -> np.ndarray:
    """The points after the start of ``track`` (n, 3, its first point the start) when its steps take
    ``step_duration_s`` (n − 1) instead of ``dt_s``, resampled every ``dt_s`` (linear in each coordinate); the
    last sample is the track's last point."""
    x = np.asarray(track, dtype=float)
    t = np.concatenate([[0.0], np.cumsum(step_duration_s)])
    n_new = max(1, int(round(t[-1] / dt_s)))
    at = np.minimum(np.arange(1, n_new + 1) * dt_s, t[-1])
    at[-1] = t[-1]
    return np.column_stack([np.interp(at, t, x[:, c]) for c in range(3)])


def approach_retimed(runs: list[np.ndarray], cluster_schedule_mps: np.ndarray, destination: Airport,
                     dt_s: float, edges: tuple[float, ...] = APPROACH_BANDS_M,
                     min_steps: int = MIN_STEPS_PER_BAND) -> list[np.ndarray]:
    """The runs of one forecast (each (n_r, 3) with its start as first point) re-timed on the approach (module
    doc); returns each run's points after the start."""
    own = speed_schedule_mps(runs, destination, dt_s, edges, min_steps)
    ratio = own / np.asarray(cluster_schedule_mps, dtype=float)
    ratio = np.where(np.isfinite(ratio), np.clip(ratio, *FACTOR_LIMITS), 1.0)
    out = []
    for run in runs:
        x = np.asarray(run, dtype=float)
        if len(x) < 2:
            out.append(x[1:])
            continue
        _, d = step_speeds(x, destination, dt_s)
        b = _band(d, edges)
        factor = np.where(b >= 0, ratio[np.maximum(b, 0)], 1.0)
        out.append(retimed(x, dt_s * factor, dt_s))
    return out


def result_on_approach(result, route: RouteConfig, n_runs: int, schedules: Sequence[np.ndarray | None],
                       edges: tuple[float, ...] = APPROACH_BANDS_M):
    """A ``pipeline.gail.rollout.RolloutResult`` of len(schedules) starts × ``n_runs`` with each start's runs
    re-timed on the approach to ``schedules[i]`` (``approach_retimed`` in the bands ``edges``, one speed per band;
    None = as they are). Outcomes and start times are the rollout's; lengths and positions are the new runs'."""
    pos = np.asarray(result.positions, dtype=float)
    lengths = np.asarray(result.lengths)
    if len(schedules) * n_runs != len(pos):
        raise ValueError(f"result_on_approach: {len(pos)} rows for {len(schedules)} starts × {n_runs} runs")
    new: list[np.ndarray] = []
    for i, schedule in enumerate(schedules):
        runs = [pos[r, :int(lengths[r])] for r in range(i * n_runs, (i + 1) * n_runs)]
        after = (approach_retimed(runs, schedule, route.destination, route.dt_s, edges) if schedule is not None
                 else [x[1:] for x in runs])
        new.extend(np.vstack([x[:1], y]) for x, y in zip(runs, after, strict=True))
    n_max = max(len(x) for x in new)
    out = np.full((len(new), n_max, 3), np.nan)
    for r, x in enumerate(new):
        out[r, :len(x)] = x
    return dataclasses.replace(result, positions=out, lengths=np.array([len(x) for x in new], dtype=lengths.dtype))
