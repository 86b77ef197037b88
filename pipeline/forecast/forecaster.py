"""The one code path from policies, start states and weather to the forecast: runs, single tracks, ensemble.

``forecast_starts`` rolls out both pipelines' policies from a batch of starts (each start with its own random
stream, ``start_seed``, so a start gives the same runs alone as among others) and applies the stack of a
``ForecastSpec``:

1. sample each policy's runs with the spec's noise (less near the destination), above the ground floor;
2. smooth them and re-fly them within the kinematic envelope above the ground (``pipeline.predict.envelope``);
3. re-time them on the approach to the predicted cluster's speed schedule (``pipeline.predict.approach``);
4. widen their arrival times and altitudes about their median (``pipeline.predict.spread``), and fly them
   within the envelope again;
5. pool both pipelines' runs (``MultiModel-Forecast``);
6. the single tracks: each pipeline's mean-action track (above the ground), the predicted cluster's medoid
   continued from the start, their consensus (``pipeline.predict.consensus``) re-timed towards the pooled runs'
   median arrival and flown within the envelope, and each pipeline's runs' median track flown within it.

The evaluation scores exactly these tracks (``pipeline.evaluate.rolling``) and ``pipeline.predict.api`` hands
them out for one start, so what is scored is what a user gets.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from pipeline.config import RouteConfig
from pipeline.features import METAR_FEATURES
from pipeline.forecast.ground import GroundFloor
from pipeline.forecast.spec import ForecastSpec
from pipeline.predict.approach import missing_bands, result_on_approach
from pipeline.predict.consensus import consensus_track, runs_eta_weight, timed_consensus
from pipeline.predict.envelope import fly_within, runs_within_many
from pipeline.predict.policies import roll_policies
from pipeline.predict.settings import (
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_MEAN,
    ONE_POLICY,
    ONE_POLICY_FORECAST,
    ONE_POLICY_MEAN,
)
from pipeline.predict.spread import result_spread
from pipeline.predict.tracks import median_track, medoid_continuation
from pipeline.weather.isa import field_pressure_altitude_m

RUNS_OF = {MULT_POLICIES: MULT_POLICIES_FORECAST, ONE_POLICY: ONE_POLICY_FORECAST}
"""Pipeline → the name of its forecast runs (the evaluation setting that scores them)."""
MEAN_OF = {MULT_POLICIES: MULT_POLICIES_MEAN, ONE_POLICY: ONE_POLICY_MEAN}
"""Pipeline → the name of its mean-action track."""
ALTIMETER = METAR_FEATURES[2]


class ForecastError(ValueError):
    """Models or starts the forecast cannot be made from; the message says what is missing."""


def start_seed(base_seed: int, *parts) -> int:
    """A start's random-stream seed from a base seed and what identifies the start (route, flight, M)."""
    key = "/".join(str(p) for p in parts).encode()
    return (int(base_seed) * 1_000_003 + zlib.crc32(key)) % (2**63 - 1)


@dataclass(frozen=True)
class ForecastModels:
    """What one route's forecast is made from."""

    cluster: Mapping[str, object] = field(default_factory=dict)
    """Cluster key → its MultPolicies GAIL policy."""
    one: object | None = None
    """The route's OnePolicy GAIL policy."""
    medoids: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Cluster key → the medoid trajectory (n, 3) lon_deg, lat_deg, alt_m."""
    approach_speeds: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Cluster key → its training flights' approach speed schedule, one median speed per ``APPROACH_BAND_M``
    band out to ``APPROACH_MAX_RADIUS_M`` (``pipeline.predict.approach.cluster_speed_schedule``)."""

    def policy(self, pipeline: str, key: str):
        if pipeline == MULT_POLICIES:
            if key not in self.cluster:
                raise ForecastError(f"no MultPolicies policy for cluster {key}")
            return self.cluster[key]
        if self.one is None:
            raise ForecastError("no OnePolicy policy for the route")
        return self.one


@dataclass(frozen=True)
class ForecastStarts:
    """A batch of start states with the forecast weather at the destination and the predicted cluster."""

    xyz: np.ndarray
    """(N, 3) lon_deg, lat_deg, alt_m."""
    time_s: np.ndarray
    elapsed_s: np.ndarray
    """Time since take-off (s) at the start."""
    metar: np.ndarray
    """(N, 5) the destination's forecast METAR features, ``METAR_FEATURES`` order (OnePolicy's input; the
    altimeter sets the destination's floor)."""
    cluster: np.ndarray
    """(N,) predicted cluster key."""
    seed: np.ndarray
    """(N,) each start's random-stream seed (``start_seed``)."""

    def __post_init__(self) -> None:
        n = len(self.xyz)
        sizes = {"time_s": len(self.time_s), "elapsed_s": len(self.elapsed_s), "metar": len(self.metar),
                 "cluster": len(self.cluster), "seed": len(self.seed)}
        if np.asarray(self.xyz).shape != (n, 3) or any(v != n for v in sizes.values()):
            raise ForecastError(f"ForecastStarts: {n} start positions but {sizes}")

    def __len__(self) -> int:
        return len(self.xyz)

    def subset(self, rows) -> ForecastStarts:
        """The starts ``rows`` (indices or a mask), in that order."""
        rows = np.asarray(rows)
        return ForecastStarts(self.xyz[rows], self.time_s[rows], self.elapsed_s[rows], self.metar[rows],
                              self.cluster[rows], self.seed[rows])

    @classmethod
    def from_table(cls, table, seeds) -> ForecastStarts:
        """From a starts table (lon_deg, lat_deg, alt_m, time_s, elapsed_s, predicted_cluster, the METAR columns;
        ``pipeline.evaluate.starts.Starts.table``)."""
        missing = [c for c in METAR_FEATURES if c not in table]
        metar = (np.full((len(table), len(METAR_FEATURES)), np.nan) if missing
                 else table[list(METAR_FEATURES)].to_numpy(dtype=float))
        return cls(table[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float), table["time_s"].to_numpy(dtype=float),
                   table["elapsed_s"].to_numpy(dtype=float), metar, table["predicted_cluster"].astype(str).to_numpy(),
                   np.asarray(seeds, dtype=np.int64))

    def destination_floor_m(self, route: RouteConfig) -> np.ndarray:
        """The destination's field pressure altitude under each start's forecast QNH (its field elevation without)."""
        return field_pressure_altitude_m(route.destination.elevation_m, self.metar[:, METAR_FEATURES.index(ALTIMETER)])


@dataclass
class Runs:
    """Runs of every start, start-major: ``n_runs`` per start, each its points after the start."""

    name: str
    tracks: list[np.ndarray]
    reached: np.ndarray
    n_runs: int

    def of(self, i: int) -> tuple[list[np.ndarray], np.ndarray]:
        k = self.n_runs
        return self.tracks[i * k:(i + 1) * k], self.reached[i * k:(i + 1) * k]


@dataclass
class ForecastBatch:
    """Everything the forecast made for a batch of starts (``forecast_starts``)."""

    spec: ForecastSpec
    runs: dict[str, Runs]
    """``MultPolicies-Forecast`` / ``OnePolicy-Forecast`` → that pipeline's runs (those rolled out)."""
    pooled: Runs | None
    """The ensemble the corridor and the ETA interval come from: both pipelines' runs pooled (lead pipeline first)
    with ``spec.multi_model``, else the lead pipeline's."""
    mean: dict[str, list[np.ndarray]]
    """``MultPolicies-MeanAction`` / ``OnePolicy-MeanAction`` → one track per start."""
    mean_reached: dict[str, np.ndarray]
    medians: dict[str, list[np.ndarray]]
    """``MultPolicies-Forecast`` / ``OnePolicy-Forecast`` → the median track of its runs per start (flown within the
    envelope with ``spec.envelope``)."""
    medians_reached: dict[str, np.ndarray]
    medoid: list[np.ndarray] | None
    consensus: list[np.ndarray] | None
    consensus_runs_weight: np.ndarray | None
    """Per start the weight of the runs' median arrival in the consensus's timing (NaN: kept the medoid's, no run
    arrived or no re-timing)."""
    notes: list[str]
    rollouts: Rollouts | None = None
    """The raw runs and mean-action tracks, for a later ``forecast_starts(reuse=…)`` with another spec."""


def forecast_starts(spec: ForecastSpec, models: ForecastModels, route: RouteConfig, starts: ForecastStarts, weather,
                    n_runs: int, *, pipelines: Sequence[str] = (MULT_POLICIES, ONE_POLICY),
                    lead: str = MULT_POLICIES, means: Sequence[str] = (), consensus: bool = False,
                    medians: Sequence[str] = (), max_steps: int | None = None, device: str = "cpu",
                    batch_starts: int = 1000, compact_below: float = 0.75, roll: bool = True,
                    reuse: Rollouts | None = None) -> ForecastBatch:
    """The forecast of every start (module doc).

    ``pipelines``: whose runs to roll out (the lead's always; the other's too with ``spec.multi_model``);
    ``means``: whose mean-action tracks; ``consensus``: the consensus track (rolls out the mean-action tracks it
    weighs); ``medians``: whose runs' median tracks. ``batch_starts`` starts are rolled out per call; the result
    does not depend on it. ``roll`` False: no runs (only mean-action tracks, or a consensus without re-timing).
    ``reuse``: an earlier batch's ``rollouts`` of the same starts; where its ``rollout_key`` is this spec's, its
    runs and mean-action tracks are taken instead of rolled out again (the result is the same)."""
    if n_runs < 1:
        raise ForecastError(f"n_runs must be ≥ 1, got {n_runs}")
    if lead not in RUNS_OF:
        raise ForecastError(f"lead must be one of {tuple(RUNS_OF)}, got {lead!r}")
    other = ONE_POLICY if lead == MULT_POLICIES else MULT_POLICIES
    wanted = [lead] + ([other] if (spec.multi_model or other in pipelines or other in medians) else [])
    wanted = [p for p in (MULT_POLICIES, ONE_POLICY) if p in wanted]
    ground = GroundFloor.for_route(route, spec.floor_radius_m) if spec.ground_floor else None
    dest_floor = starts.destination_floor_m(route)
    notes: list[str] = []
    key = rollout_key(spec, n_runs, max_steps)
    rollouts = reuse if reuse is not None and reuse.key == key else Rollouts(key)
    if spec.approach and spec.envelope and roll:
        _approach_notes(spec, models, route, starts, notes)
    weights = dict(spec.consensus_weights)
    mean_of = sorted({*means, *([s for p, s in MEAN_OF.items() if consensus and weights.get(s, 0) > 0])})
    mean_pipes = [p for p, s in MEAN_OF.items() if s in mean_of]
    todo_runs = [p for p in wanted if p not in rollouts.raw] if roll else []
    todo_means = [p for p in mean_pipes if MEAN_OF[p] not in rollouts.mean]
    if todo_runs or todo_means:
        raw, mean_tracks = _rolled(todo_runs, todo_means, spec, models, route, starts, weather, n_runs, ground,
                                   dest_floor, max_steps, device, batch_starts, compact_below)
        rollouts.raw.update(raw)
        rollouts.mean.update(mean_tracks)
    runs = {}
    if roll:
        runs = _finished_runs(wanted, rollouts.raw, spec, models, route, starts, n_runs, ground, dest_floor,
                              batch_starts)
    pooled = None
    if roll:
        lead_runs = runs[RUNS_OF[lead]]
        pooled = pooled_runs([lead_runs, runs[RUNS_OF[other]]]) if spec.multi_model else lead_runs
    elif consensus and spec.consensus_eta_half_s is not None:
        raise ForecastError("the consensus's re-timing needs the runs (roll=True), or consensus_eta_half_s=None")
    mean = {MEAN_OF[p]: rollouts.mean[MEAN_OF[p]][0] for p in mean_pipes}
    mean_reached = {MEAN_OF[p]: rollouts.mean[MEAN_OF[p]][1] for p in mean_pipes}
    med, med_reached = {}, {}
    for p in medians:
        r = runs[RUNS_OF[p]]
        tracks = [median_track(r.of(i)[0]) for i in range(len(starts))]
        med[RUNS_OF[p]] = _within(tracks, starts, route, spec, ground, dest_floor) if spec.envelope else tracks
        med_reached[RUNS_OF[p]] = r.reached.reshape(len(starts), r.n_runs).mean(axis=1) >= 0.5
    medoid = cons = weight = None
    if consensus:
        medoid = [medoid_continuation(_medoid(models, k), s) for k, s in zip(starts.cluster, starts.xyz, strict=True)]
        cons, weight = _consensus(spec, medoid, mean, pooled, starts, route, ground, dest_floor)
        if spec.consensus_eta_half_s is not None and np.isnan(weight).any():
            notes.append(f"no run reached the destination at {int(np.isnan(weight).sum())} of {len(starts)} starts, "
                         "so the consensus keeps the medoid's timing there")
    return ForecastBatch(spec, runs, pooled, mean, mean_reached, med, med_reached, medoid, cons, weight, notes,
                         rollouts)


def _medoid(models: ForecastModels, key: str) -> np.ndarray:
    if key not in models.medoids:
        raise ForecastError(f"no medoid track for cluster {key}")
    return np.asarray(models.medoids[key], dtype=float)


def _batches(starts: ForecastStarts, pipeline: str, batch_starts: int):
    """(policy key, start rows) per rolled-out batch: MultPolicies by predicted cluster, OnePolicy all together."""
    keys = starts.cluster if pipeline == MULT_POLICIES else np.full(len(starts), "")
    for key in sorted(set(keys)):
        rows = np.flatnonzero(keys == key)
        for b0 in range(0, len(rows), batch_starts):
            yield str(key), rows[b0:b0 + batch_starts]


def _start_batch(policy, starts: ForecastStarts, rows: np.ndarray):
    from pipeline.gail.rollout import StartBatch

    metar = starts.metar[rows] if policy.uses_metar else None
    if metar is not None and not np.isfinite(metar).all():
        raise ForecastError("OnePolicy needs the five destination METAR features at every start; some are missing")
    x = starts.xyz[rows]
    return StartBatch(x[:, 0], x[:, 1], x[:, 2], starts.time_s[rows], starts.elapsed_s[rows], metar)


def _generators(starts: ForecastStarts, rows: np.ndarray, name: str, device: str) -> list[torch.Generator]:
    return [torch.Generator(device=device).manual_seed(start_seed(int(starts.seed[i]), name)) for i in rows]


def rollout_key(spec: ForecastSpec, n_runs: int, max_steps) -> tuple:
    """The spec's fields that the rolled-out and envelope-flown runs depend on (stages 1–2): two specs with the
    same key share them, and differ only in the approach re-timing, the spread, the pooling and the consensus."""
    return (spec.sampling_log_std, spec.near_log_std, spec.near_radius_m, spec.noise_correlation, spec.smooth_points,
            spec.envelope, spec.limits, spec.ground_floor, spec.floor_radius_m, n_runs, max_steps)


@dataclass
class Rollouts:
    """The runs after stages 1–2 and the mean-action tracks of a batch of starts, by pipeline: what a spec with
    the same ``rollout_key`` reuses (``forecast_starts(reuse=…)``) instead of rolling out again."""

    key: tuple
    raw: dict[str, list] = field(default_factory=dict)
    """Pipeline → [(start rows, ``RolloutResult``)] per rolled-out batch."""
    mean: dict[str, tuple[list[np.ndarray], np.ndarray]] = field(default_factory=dict)
    """Mean-action track name → (one track per start, reached)."""


def _joint(batches: list, max_rows: int, rows_of) -> list[list]:
    """``batches`` in consecutive groups of at most ``max_rows`` rollout rows (``rows_of(batch)`` each; a larger
    batch alone), each rolled out or flown in one call: a group is never larger than one pipeline's batch of
    ``batch_starts`` starts, so joining batches does not raise the memory peak of a large evaluation."""
    groups: list[list] = []
    size = 0
    for b in batches:
        n = rows_of(b)
        if groups and size + n <= max_rows:
            groups[-1].append(b)
            size += n
        else:
            groups.append([b])
            size = n
    return groups


def _rolled(run_pipes: Sequence[str], mean_pipes: Sequence[str], spec: ForecastSpec, models: ForecastModels,
            route: RouteConfig, starts: ForecastStarts, weather, n_runs: int, ground, dest_floor: np.ndarray,
            max_steps, device: str, batch_starts: int, compact_below: float) -> tuple[dict[str, list], dict]:
    """``run_pipes``' runs of every start through stages 1–2 of the module doc, per rolled-out batch (pipeline →
    [(start rows, ``RolloutResult``)]), and ``mean_pipes``' mean-action track of every start (above the ground
    with a ``ground``; ``MEAN_OF`` name → (one track per start, reached)).

    The batches of all of them are rolled out together, up to the rows of ``batch_starts`` starts' runs per joint
    rollout, and the runs of a joint rollout flown within the envelope together; each start's runs and track are
    those it gets alone (its own random streams, ``start_seed``)."""
    near = (None if spec.sampling_log_std is None or spec.near_log_std is None else
            (spec.near_radius_m, math.exp(spec.near_log_std - spec.sampling_log_std)))
    raw: dict[str, list] = {p: [] for p in run_pipes}
    tracks = {p: [None] * len(starts) for p in mean_pipes}
    reached = {p: np.zeros(len(starts), dtype=bool) for p in mean_pipes}
    batches = [(False, p, key, rows) for p in run_pipes for key, rows in _batches(starts, p, batch_starts)]
    batches += [(True, p, key, rows) for p in mean_pipes for key, rows in _batches(starts, p, batch_starts)]
    for group in _joint(batches, batch_starts * n_runs, lambda b: len(b[3]) * (1 if b[0] else n_runs)):
        jobs = []
        for mean, p, key, rows in group:
            policy = models.policy(p, key)
            jobs.append((policy, _start_batch(policy, starts, rows), dest_floor[rows] if ground else None,
                         _generators(starts, rows, MEAN_OF[p] if mean else RUNS_OF[p], device),
                         1 if mean else n_runs, mean))
        results = roll_policies(jobs, weather, route, n_runs, None, max_steps=max_steps, compact_below=compact_below,
                                sampling_log_std=spec.sampling_log_std, noise_correlation=spec.noise_correlation,
                                near_noise=near, ground=ground, device=device)
        sampled = [(b, res) for b, res in zip(group, results, strict=True) if not b[0]]
        if spec.envelope and sampled:
            flown = runs_within_many([res for _, res in sampled], route, spec.limits,
                                     [np.repeat(dest_floor[b[3]], n_runs) for b, _ in sampled],
                                     spec.floor_radius_m, spec.smooth_points, ground=ground)
            sampled = [(b, res) for (b, _), res in zip(sampled, flown, strict=True)]
        for (_, p, _, rows), res in sampled:
            raw[p].append((rows, res))
        for (mean, p, _, rows), res in zip(group, results, strict=True):
            if not mean:
                continue
            for local, i in enumerate(rows):
                n = int(res.lengths[local])
                tracks[p][i] = res.positions[local, 1:n] if n > 1 else res.positions[local, :1]
                reached[p][i] = bool(res.reached[local])
    return raw, {MEAN_OF[p]: (tracks[p], reached[p]) for p in mean_pipes}


def _finished_runs(pipelines: Sequence[str], raw: dict[str, list], spec: ForecastSpec, models: ForecastModels,
                   route: RouteConfig, starts: ForecastStarts, n_runs: int, ground, dest_floor: np.ndarray,
                   batch_starts: int) -> dict[str, Runs]:
    """Stages 3–4 of the module doc on the pipelines' raw runs (``RUNS_OF`` name → ``Runs``); the re-flights of
    all pipelines' batches are made together, up to ``batch_starts`` starts' runs per call."""
    approach = spec.approach and spec.envelope
    batches = []
    for p in pipelines:
        for rows, res in raw[p]:
            if approach:
                res = result_on_approach(res, route, n_runs,
                                         [_schedule(models, spec, k) for k in starts.cluster[rows]],
                                         spec.approach_edges_m)
            if spec.envelope and spec.spread:
                res = result_spread(res, n_runs, spec.time_spread, spec.alt_spread, route.dt_s)
            batches.append((p, res, rows))
    if approach or (spec.envelope and spec.spread):
        flown = []
        for group in _joint(batches, batch_starts * n_runs, lambda b: len(b[2]) * n_runs):
            results = runs_within_many([res for _, res, _ in group], route, spec.limits,
                                       [np.repeat(dest_floor[rows], n_runs) for _, _, rows in group],
                                       spec.floor_radius_m, 1, ground=ground)
            flown += [(p, res, rows) for (p, _, rows), res in zip(group, results, strict=True)]
        batches = flown
    out = {}
    for p in pipelines:
        tracks: list[np.ndarray | None] = [None] * (len(starts) * n_runs)
        reached = np.zeros(len(starts) * n_runs, dtype=bool)
        for _, res, rows in (b for b in batches if b[0] == p):
            for local, i in enumerate(rows):
                for r in range(n_runs):
                    row = local * n_runs + r
                    n = int(res.lengths[row])
                    tracks[i * n_runs + r] = res.positions[row, 1:n] if n > 1 else res.positions[row, :1]
                    reached[i * n_runs + r] = bool(res.reached[row])
        out[RUNS_OF[p]] = Runs(RUNS_OF[p], tracks, reached, n_runs)
    return out


def _schedule(models: ForecastModels, spec: ForecastSpec, key: str) -> np.ndarray | None:
    """Cluster ``key``'s approach schedule cut to the spec's bands (None: no schedule, the runs keep their timing)."""
    s = models.approach_speeds.get(str(key))
    if s is None:
        return None
    s = np.asarray(s, dtype=float)[:len(spec.approach_edges_m) - 1]
    return s if np.isfinite(s).any() else None


def _approach_notes(spec: ForecastSpec, models: ForecastModels, route: RouteConfig, starts: ForecastStarts,
                    notes: list[str]) -> None:
    for key in sorted(set(starts.cluster)):
        s = _schedule(models, spec, key)
        n = int((starts.cluster == key).sum())
        if s is None:
            notes.append(f"cluster {key}: no approach speed schedule from its training flights, so the runs of its "
                         f"{n} starts keep their own timing on the approach")
        elif missing_bands(s, spec.approach_edges_m):
            notes.append(f"cluster {key}: its training flights have too few steps within "
                         f"{', '.join(missing_bands(s, spec.approach_edges_m))} of {route.destination.icao}, so the "
                         f"runs of its {n} starts keep their own timing there")


def pooled_runs(members: Sequence[Runs]) -> Runs:
    """Per start the runs of every member in order (``MultiModel-Forecast``)."""
    n_start = len(members[0].tracks) // members[0].n_runs
    tracks, reached = [], []
    for i in range(n_start):
        for m in members:
            t, r = m.of(i)
            tracks += t
            reached.append(r)
    return Runs("MultiModel-Forecast", tracks, np.concatenate(reached), sum(m.n_runs for m in members))


def _within(tracks: list[np.ndarray], starts: ForecastStarts, route: RouteConfig, spec: ForecastSpec, ground,
            dest_floor: np.ndarray) -> list[np.ndarray]:
    """One track per start re-flown within the spec's envelope from its start state, above the ground."""
    n = max(len(t) for t in tracks)
    padded = np.full((len(tracks), n, 3), np.nan)
    for i, t in enumerate(tracks):
        padded[i, :len(t)] = t
    dest = route.destination
    flown = fly_within(starts.xyz, padded, route.dt_s, spec.limits, destination_lon_lat=(dest.lon_deg, dest.lat_deg),
                       floor_m=dest_floor, floor_radius_m=spec.floor_radius_m, ground=ground)
    return [flown[i, :len(t)] for i, t in enumerate(tracks)]


def _consensus(spec: ForecastSpec, medoid: list[np.ndarray], mean: dict[str, list[np.ndarray]], pooled: Runs,
               starts: ForecastStarts, route: RouteConfig, ground, dest_floor: np.ndarray):
    """The consensus track of every start and the weight of the runs' median arrival in its timing."""
    others = [(s, w) for s, w in spec.consensus_weights if s != MEDOID and w > 0]
    tracks = [consensus_track(medoid[i], [mean[s][i] for s, _ in others], [w for _, w in others],
                              spec.weight_of(MEDOID)) for i in range(len(starts))]
    weight = np.full(len(starts), np.nan)
    if spec.consensus_eta_half_s is not None:
        for i, t in enumerate(tracks):
            runs, ok = pooled.of(i)
            arrived = [len(r) for r, a in zip(runs, ok, strict=True) if a]
            if arrived:
                weight[i] = runs_eta_weight(len(t) * route.dt_s, spec.consensus_eta_half_s)
                tracks[i] = timed_consensus(starts.xyz[i], t, arrived, spec.consensus_eta_half_s, route.dt_s)
    if spec.envelope:
        tracks = _within(tracks, starts, route, spec, ground, dest_floor)
    return tracks, weight
