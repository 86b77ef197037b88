"""Scoring every run of a setting (``metrics.score_predictions``) and assembling its tables, optionally in
worker processes behind the rollouts.

DTW and geodesy are numpy/C and need no torch, so while the next setting rolls out, the previous one is
scored in ``EvaluationConfig.scoring_workers`` processes (each takes a contiguous chunk of the runs; the
chunks concatenate in order). Results are the same with or without workers.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.metrics import METRIC_COLUMNS, score_predictions
from pipeline.evaluate.rolling import Rolled
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet, Starts

PREDICTION_COLUMNS = ("setting", "route", "flight_id", "M", "run", "step", "time_s", "lon_deg", "lat_deg", "alt_m")


@dataclass
class SettingResult:
    setting: str
    predictions: pd.DataFrame
    metrics: pd.DataFrame


@dataclass(frozen=True)
class _ScoreJob:
    """The runs of one setting that are scored here, in run order (the shared ones are scored by their base)."""

    tracks: list
    start_rows: np.ndarray
    start_times_s: np.ndarray


def score_setting(rolled: Rolled, test: RouteTestSet, starts: Starts, config: EvaluationConfig,
                  base_scores: pd.DataFrame | None = None) -> SettingResult:
    """Score every run of ``rolled`` in this process and assemble its predictions and metrics."""
    scored = _score_chunk(_job(rolled, starts), starts, test.route.dt_s, config)
    return _assemble(rolled, test, starts, _with_shared(rolled, scored, base_scores))


class ScoringQueue:
    """Settings' runs scored in submission order, one setting in flight behind the rollouts.

    ``submit`` hands in a rolled setting and returns the settings whose scoring has finished since; ``drain``
    returns the rest. A setting that reuses another's runs (``Rolled.shared_from``) must be submitted after
    it, on the same route: the queue keeps each route's finished scores of such a base until it is used."""

    def __init__(self, config: EvaluationConfig, bases: frozenset[str] = frozenset()):
        self._config = config
        self._bases = bases
        self._pool = (ProcessPoolExecutor(config.scoring_workers, mp_context=multiprocessing.get_context("spawn"))
                      if config.scoring_workers > 0 else None)
        self._pending: list[tuple[RouteTestSet, Starts, Rolled, list[Future] | pd.DataFrame]] = []
        self._submitted: set[tuple[str, str]] = set()
        self._base_scores: dict[tuple[str, str], pd.DataFrame] = {}

    def __enter__(self) -> ScoringQueue:
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)

    def submit(self, test: RouteTestSet, starts: Starts, rolled: Rolled) -> list[SettingResult]:
        if rolled.shared_from is not None and (test.route.name, rolled.shared_from) not in self._submitted:
            raise EvaluationInputError(f"{rolled.setting} reuses {rolled.shared_from}'s runs on route "
                                       f"{test.route.name}: submit {rolled.shared_from} first")
        job = _job(rolled, starts)
        dt_s = test.route.dt_s
        if self._pool is None:
            work: list[Future] | pd.DataFrame = _score_chunk(job, starts, dt_s, self._config)
        else:
            work = self._submit_chunks(job, starts, dt_s)
        self._pending.append((test, starts, rolled, work))
        self._submitted.add((test.route.name, rolled.setting))
        done = []
        while len(self._pending) > 1:  # one setting stays in flight while the next one rolls out
            done.append(self._finish(*self._pending.pop(0)))
        return done

    def drain(self) -> list[SettingResult]:
        done = [self._finish(*item) for item in self._pending]
        self._pending.clear()
        return done

    def _submit_chunks(self, job: _ScoreJob, starts: Starts, dt_s: float) -> list[Future]:
        n = len(job.tracks)
        n_chunks = max(1, min(self._config.scoring_workers, n))
        bounds = np.linspace(0, n, n_chunks + 1).astype(int)
        return [self._pool.submit(_score_chunk, _ScoreJob(job.tracks[a:b], job.start_rows[a:b], job.start_times_s[a:b]),
                                  starts, dt_s, self._config)
                for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]

    def _finish(self, test: RouteTestSet, starts: Starts, rolled: Rolled, work) -> SettingResult:
        if isinstance(work, pd.DataFrame):
            scored = work
        else:
            scored = (pd.concat([f.result() for f in work], ignore_index=True) if work
                      else pd.DataFrame(columns=list(METRIC_COLUMNS)))
        base = None
        if rolled.shared_from is not None:
            base = self._base_scores.pop((test.route.name, rolled.shared_from))
        if rolled.setting in self._bases:
            self._base_scores[(test.route.name, rolled.setting)] = scored
        return _assemble(rolled, test, starts, _with_shared(rolled, scored, base))


def _job(rolled: Rolled, starts: Starts) -> _ScoreJob:
    """The runs of ``rolled`` that are not shared with another setting, with their start rows and times."""
    start_rows = np.repeat(np.arange(len(starts.table)), rolled.n_runs)
    tracks = rolled.tracks
    if rolled.shared is not None:
        own = np.flatnonzero(~rolled.shared)
        tracks, start_rows = [tracks[i] for i in own], start_rows[own]
    return _ScoreJob(tracks, start_rows, starts.table["time_s"].to_numpy()[start_rows])


def _score_chunk(job: _ScoreJob, starts: Starts, dt_s: float, config: EvaluationConfig) -> pd.DataFrame:
    return score_predictions(job.tracks, starts.future, job.start_rows, job.start_times_s,
                             starts.table["arrival_time_s"].to_numpy(), dt_s,
                             course=config.course, window_steps=config.dtw_window_steps)


def _with_shared(rolled: Rolled, own_scored: pd.DataFrame, base_scored: pd.DataFrame | None) -> pd.DataFrame:
    """All runs' scores in run order: the shared runs' rows from the setting they are shared with."""
    if rolled.shared is None:
        return own_scored
    if base_scored is None:
        raise EvaluationInputError(f"{rolled.setting}: the scores of {rolled.shared_from}, whose runs it reuses, "
                                   "are not available")
    shared, own = np.flatnonzero(rolled.shared), np.flatnonzero(~rolled.shared)
    parts = [base_scored.iloc[shared]]
    if len(own):
        parts.append(own_scored)
    both = pd.concat(parts, ignore_index=True)
    return both.iloc[np.argsort(np.concatenate([shared, own]), kind="stable")].reset_index(drop=True)


def _assemble(rolled: Rolled, test: RouteTestSet, starts: Starts, scored: pd.DataFrame) -> SettingResult:
    table = starts.table
    start_rows = np.repeat(np.arange(len(table)), rolled.n_runs)
    runs = np.tile(np.arange(rolled.n_runs), len(table))
    meta = pd.DataFrame({
        "setting": rolled.setting, "route": test.route.name, "flight_id": table["flight_id"].to_numpy()[start_rows],
        "M": table["M"].to_numpy()[start_rows], "run": runs, "cluster_key": rolled.keys[start_rows],
        "true_cluster": table["true_cluster"].to_numpy()[start_rows], "reached": rolled.reached,
    })
    metrics = pd.concat([meta, scored], axis=1)
    predictions = _predictions_table(rolled.setting, test.route.name, table, start_rows, runs, rolled.tracks,
                                     test.route.dt_s)
    return SettingResult(rolled.setting, predictions, metrics)


def _predictions_table(setting, route, table, start_rows, runs, tracks, dt_s) -> pd.DataFrame:
    """Long table of every run, the start state as step 0 followed by the predicted points."""
    counts = np.array([len(p) + 1 for p in tracks])
    starts_xyz = table[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)[start_rows]
    xyz = np.concatenate([np.vstack([s[None, :], p]) for s, p in zip(starts_xyz, tracks, strict=True)])
    step = np.concatenate([np.arange(c) for c in counts]).astype(np.int32)
    rep = np.repeat(np.arange(len(tracks)), counts)
    t0 = table["time_s"].to_numpy(dtype=float)[start_rows][rep]
    return pd.DataFrame({
        "setting": pd.Categorical([setting] * len(step)),
        "route": pd.Categorical([route] * len(step)),
        "flight_id": pd.Categorical(table["flight_id"].to_numpy()[start_rows][rep]),
        "M": table["M"].to_numpy(dtype=np.float32)[start_rows][rep],
        "run": runs[rep].astype(np.int16),
        "step": step,
        "time_s": t0 + dt_s * step,
        "lon_deg": xyz[:, 0], "lat_deg": xyz[:, 1], "alt_m": xyz[:, 2],
    })
