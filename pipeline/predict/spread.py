"""The forecast's runs spread out about their own centre, along the track and in altitude.

With the forecast's noise, smoothing and envelope the runs' lateral corridor is calibrated, but they agree too
closely in two other ways (docs/decisions.md): their 10–90 % ETA interval holds about half the actual arrivals, and
their 10–90 % altitude band about two thirds of the actual altitudes. Two inflations, standard for an ensemble
that is right on average and too narrow (multiplicative inflation of the members' deviations from the ensemble's
centre), widen them without moving the centre:

* ``timing_spread``: each run is re-timed uniformly along its path so that its number of steps deviates from the
  runs' median by ``factor`` × its own deviation; its path is kept, so it flies a little faster or slower;
* ``altitude_spread``: at each step (time-aligned, runs that ended held at their last point) each run's altitude
  deviates from the runs' median altitude by ``factor`` × its own deviation; its position is kept.

``result_spread`` applies both (timing first) to a rollout's runs, start by start; the result is to be flown
within the envelope again, which keeps the vertical rates and the floor near the destination.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from pipeline.predict.approach import retimed


def timing_spread(runs: Sequence[np.ndarray], factor: float, dt_s: float) -> list[np.ndarray]:
    """Runs (each (n_r, 3) lon_deg, lat_deg, alt_m, its start first) re-timed so that run r takes
    max(1, m + ``factor`` · (n_r − 1 − m)) steps, m the median of the runs' steps (a run without a step stays as it
    is); returns every run with its start."""
    if not factor > 0:
        raise ValueError(f"timing_spread: factor must be > 0, got {factor}")
    steps = np.array([len(r) - 1 for r in runs], dtype=float)
    if not len(steps) or (steps < 0).any():
        raise ValueError("timing_spread: no runs, or an empty run")
    median = float(np.median(steps))
    out = []
    for run, n in zip(runs, steps, strict=True):
        x = np.asarray(run, dtype=float)
        target = max(1.0, median + factor * (n - median))
        out.append(x if n == 0 or target == n else
                   np.vstack([x[:1], retimed(x, np.full(int(n), dt_s * target / n), dt_s)]))
    return out


def altitude_spread(runs: Sequence[np.ndarray], factor: float) -> list[np.ndarray]:
    """Runs (each (n_r, 3), its start first) whose altitude at each step is the runs' median there plus
    ``factor`` × its own deviation from it; the median is over all runs, those that ended held at their last point."""
    if not factor > 0:
        raise ValueError(f"altitude_spread: factor must be > 0, got {factor}")
    if not len(runs) or any(len(r) == 0 for r in runs):
        raise ValueError("altitude_spread: no runs, or an empty run")
    width = max(len(r) for r in runs)
    alt = np.stack([np.concatenate([r[:, 2], np.full(width - len(r), r[-1, 2])]) for r in runs])
    median = np.median(alt, axis=0)
    out = []
    for r in runs:
        x = np.array(r, dtype=float)
        m = median[:len(x)]
        x[:, 2] = m + factor * (x[:, 2] - m)
        out.append(x)
    return out


def result_spread(result, n_runs: int, time_factor: float, alt_factor: float, dt_s: float):
    """A ``pipeline.gail.rollout.RolloutResult`` of starts × ``n_runs`` with each start's runs spread by
    ``timing_spread(time_factor)`` then ``altitude_spread(alt_factor)`` (a factor of 1 leaves that dimension as it
    is). Outcomes and start times are the rollout's; lengths and positions are the new runs'."""
    pos = np.asarray(result.positions, dtype=float)
    lengths = np.asarray(result.lengths)
    if n_runs < 1 or len(pos) % n_runs:
        raise ValueError(f"result_spread: {len(pos)} rows are not whole starts of {n_runs} runs")
    new: list[np.ndarray] = []
    for i in range(len(pos) // n_runs):
        runs = [pos[r, :int(lengths[r])] for r in range(i * n_runs, (i + 1) * n_runs)]
        if time_factor != 1.0:
            runs = timing_spread(runs, time_factor, dt_s)
        if alt_factor != 1.0:
            runs = altitude_spread(runs, alt_factor)
        new.extend(runs)
    n_max = max(len(x) for x in new)
    out = np.full((len(new), n_max, 3), np.nan)
    for r, x in enumerate(new):
        out[r, :len(x)] = x
    return dataclasses.replace(result, positions=out, lengths=np.array([len(x) for x in new], dtype=lengths.dtype))
