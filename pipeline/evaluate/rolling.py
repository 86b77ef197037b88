"""How each setting turns start states into predicted tracks (paper §5.1 and the baselines).

A policy setting rolls its policy out ``n_runs`` times from every start, all starts that share a policy in one
batched call (``pipeline.predict.policies.roll_policy``); the mean-action settings take the policy mean once;
a median-track setting summarises another setting's runs; ``MultPolicies-TrueCluster`` reuses the
``MultPolicies`` runs where the classifier was right; the model-free baselines (medoid, analogue, constant
velocity) place one track per start. The predicted points of a run are its points after the start.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from pipeline.config import REGION_MARGIN_DEG
from pipeline.evaluate.baselines import AnalogueLibrary, arrived, constant_velocity_tracks
from pipeline.evaluate.config import (
    ANALOGUE,
    CONSENSUS,
    CONSENSUS_MEMBERS,
    CONSTANT_VELOCITY,
    FORECAST_SETTINGS,
    MEDIAN_OF,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_BC,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_TRUE_CLUSTER,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
    ONE_POLICY_BC,
    ONE_POLICY_FORECAST,
    ONE_POLICY_MEAN,
    STOCHASTIC_SETTINGS,
    EvaluationConfig,
)
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet, Starts
from pipeline.features import METAR_FEATURES
from pipeline.gail.rollout import StartBatch
from pipeline.predict.approach import result_on_approach
from pipeline.predict.consensus import consensus_track, timed_consensus
from pipeline.predict.envelope import fly_within, runs_within
from pipeline.predict.policies import DEFAULT_MAX_POINTS, roll_policy
from pipeline.predict.settings import MULTI_MODEL_MEMBERS
from pipeline.predict.spread import result_spread
from pipeline.predict.tracks import median_track, medoid_continuation
from pipeline.weather.isa import field_pressure_altitude_m

ALTIMETER = METAR_FEATURES[2]


@dataclass(frozen=True)
class PolicyBank:
    """Models by key: cluster key for the cluster policies and medoids, route name for OnePolicy and analogues."""

    cluster: Mapping[str, object] = field(default_factory=dict)
    cluster_bc: Mapping[str, object] = field(default_factory=dict)
    one: Mapping[str, object] = field(default_factory=dict)
    one_bc: Mapping[str, object] = field(default_factory=dict)
    medoids: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Cluster key → medoid trajectory (n, 3) lon_deg, lat_deg, alt_m."""
    analogues: Mapping[str, AnalogueLibrary] = field(default_factory=dict)
    """Route name → its training flights indexed for the analogue search."""
    approach_speeds: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Cluster key → its training flights' approach speed schedule (``pipeline.predict.approach``), which the
    forecast settings' runs are re-timed to."""


# setting → (bank attribute, starts column holding the key; None = the route name); no attribute = needs no model
_MODEL_OF: dict[str, tuple[str | None, str | None]] = {
    MULT_POLICIES: ("cluster", "predicted_cluster"),
    MULT_POLICIES_TRUE_CLUSTER: ("cluster", "true_cluster"),
    MULT_POLICIES_BC: ("cluster_bc", "predicted_cluster"),
    ONE_POLICY: ("one", None),
    ONE_POLICY_BC: ("one_bc", None),
    MEDOID: ("medoids", "predicted_cluster"),
    MULT_POLICIES_MEAN: ("cluster", "predicted_cluster"),
    MULT_POLICIES_FORECAST: ("cluster", "predicted_cluster"),
    ONE_POLICY_FORECAST: ("one", None),
    ONE_POLICY_MEAN: ("one", None),
    ANALOGUE: ("analogues", None),
    CONSTANT_VELOCITY: (None, None),
}
_MODEL_OF.update({median: _MODEL_OF[base] for median, base in MEDIAN_OF.items()})
_MEAN_ACTION = frozenset({MULT_POLICIES_MEAN, ONE_POLICY_MEAN})
_COMBINED: dict[str, frozenset[str] | tuple[str, ...]] = {CONSENSUS: CONSENSUS_MEMBERS,
                                                         MULTI_MODEL_FORECAST: MULTI_MODEL_MEMBERS}
"""Settings made from other settings' tracks → the settings they may combine."""


@dataclass
class Rolled:
    """One setting's predictions before scoring: per start its key, per run its points after the start."""

    setting: str
    keys: np.ndarray
    """Policy / cluster key of every start (``starts.table`` order)."""
    tracks: list[np.ndarray]
    """Points after the start of every run, start-major then run."""
    reached: np.ndarray
    n_runs: int
    shared_from: str | None = None
    """Setting whose runs (and scores) this one reuses where ``shared`` is True (``share_true_cluster_runs``)."""
    shared: np.ndarray | None = None
    """Per run: True where the run is ``shared_from``'s run, so it is scored once."""


def available_settings(bank: PolicyBank, wanted) -> tuple[list[str], dict[str, str]]:
    """Settings that have models, and the reason each other wanted setting is skipped."""
    ok, skipped = [], {}
    for s in wanted:
        missing = [a for a in _needs(s) if not getattr(bank, a)]
        if missing:
            skipped[s] = f"no {' or '.join(missing)} models in the warehouse"
        else:
            ok.append(s)
    return ok, skipped


def _needs(setting: str) -> list[str]:
    """The bank attributes a setting's tracks need (the consensus: every possible member's)."""
    if setting in _COMBINED:
        return sorted({a for m in _COMBINED[setting] for a in _needs(m)})
    attr = _MODEL_OF[setting][0]
    return [] if attr is None else [attr]


def consensus_of(members: Mapping[str, Rolled], test: RouteTestSet, starts: Starts,
                 config: EvaluationConfig, timing: Rolled | None = None) -> Rolled:
    """``Consensus``: per start, the medoid's track with the other members' tracks aligned onto it and averaged
    with ``config.consensus_weights`` (``pipeline.predict.consensus``), re-timed towards the median arrival of
    ``timing``'s runs that reached the destination when ``config.consensus_eta_half_s`` (``timed_consensus``; a
    start none of whose runs arrived keeps the medoid's timing, which the report counts), re-flown within the
    envelope from the start state when ``config.forecast_envelope``. It reaches the destination when the medoid
    does."""
    weights = dict(config.consensus_weights)
    others = [s for s in weights if s != MEDOID]
    for s in weights:
        if s not in members or members[s].n_runs != 1:
            raise EvaluationInputError(f"{CONSENSUS}: needs the single tracks of {s}")
    ref = members[MEDOID]
    tracks = [consensus_track(ref.tracks[i], [members[s].tracks[i] for s in others], [weights[s] for s in others],
                              weights[MEDOID]) for i in range(len(ref.tracks))]
    if config.consensus_eta_half_s is not None:
        if timing is None or len(timing.tracks) != len(tracks) * timing.n_runs:
            raise EvaluationInputError(f"{CONSENSUS}: the re-timing (consensus_eta_half_s) needs the runs of "
                                       f"{MULTI_MODEL_FORECAST} for every start; set consensus_eta_half_s=None to "
                                       "keep the medoid's timing")
        xyz = starts.table[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
        k = timing.n_runs
        for i, t in enumerate(tracks):
            arrived = [len(r) for r, ok in zip(timing.tracks[i * k:(i + 1) * k], timing.reached[i * k:(i + 1) * k],
                                               strict=True) if ok]
            if arrived:
                tracks[i] = timed_consensus(xyz[i], t, arrived, config.consensus_eta_half_s, test.route.dt_s)
    if config.forecast_envelope:
        tracks = _within_envelope(tracks, starts.table, test, config)
    return Rolled(CONSENSUS, ref.keys, tracks, ref.reached.copy(), 1)


def pooled_of(members: Mapping[str, Rolled]) -> Rolled:
    """``MultiModel-Forecast``: per start, the runs of every ``MULTI_MODEL_MEMBERS`` setting in that order (their
    tracks as they are, already flown within the envelope); the keys are the first member's."""
    rolled = []
    for s in MULTI_MODEL_MEMBERS:
        if s not in members:
            raise EvaluationInputError(f"{MULTI_MODEL_FORECAST}: needs the runs of {s}")
        rolled.append(members[s])
    n_start = len(rolled[0].keys)
    for r in rolled:
        if len(r.keys) != n_start or len(r.tracks) != n_start * r.n_runs:
            raise EvaluationInputError(f"{MULTI_MODEL_FORECAST}: {r.setting} has {len(r.tracks)} runs for "
                                       f"{len(r.keys)} starts, expected {n_start} starts")
    tracks, reached = [], []
    for i in range(n_start):
        for r in rolled:
            k = r.n_runs
            tracks += r.tracks[i * k:(i + 1) * k]
            reached.append(r.reached[i * k:(i + 1) * k])
    return Rolled(MULTI_MODEL_FORECAST, rolled[0].keys, tracks, np.concatenate(reached),
                  sum(r.n_runs for r in rolled))


def _floors(sub, test: RouteTestSet) -> np.ndarray:
    """The destination's field pressure altitude under each start's forecast QNH (the floor near it)."""
    qnh = sub[ALTIMETER].to_numpy(dtype=float) if ALTIMETER in sub else np.full(len(sub), np.nan)
    return field_pressure_altitude_m(test.route.destination.elevation_m, qnh)


def _within_envelope(tracks: list[np.ndarray], table, test: RouteTestSet, config: EvaluationConfig) -> list[np.ndarray]:
    """One track per start (``table`` order) re-flown within ``config.envelope()`` from its start state."""
    n = max(len(t) for t in tracks)
    padded = np.full((len(tracks), n, 3), np.nan)
    for i, t in enumerate(tracks):
        padded[i, :len(t)] = t
    dest = test.route.destination
    flown = fly_within(table[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float), padded, test.route.dt_s,
                       config.envelope(), destination_lon_lat=(dest.lon_deg, dest.lat_deg),
                       floor_m=_floors(table, test), floor_radius_m=config.floor_radius_m)
    return [flown[i, :len(t)] for i, t in enumerate(tracks)]


def roll_setting(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather,
                 config: EvaluationConfig, device: str = "cpu") -> Rolled:
    """One setting's tracks for every start: rolled out (batched per policy), placed by a baseline, or (the
    consensus, the multi-model ensemble) combined from its members' tracks, rolled out here."""
    if setting == CONSENSUS:
        members = {m: roll_setting(m, test, starts, bank, weather, config, device) for m, _ in config.consensus_weights}
        timing = (roll_setting(MULTI_MODEL_FORECAST, test, starts, bank, weather, config, device)
                  if config.consensus_eta_half_s is not None else None)
        return consensus_of(members, test, starts, config, timing)
    if setting == MULTI_MODEL_FORECAST:
        return pooled_of({m: roll_setting(m, test, starts, bank, weather, config, device) for m in MULTI_MODEL_MEMBERS})
    rolled = _roll(setting, test, starts, bank, weather, config, device, None)
    _check_tracks(setting, rolled.tracks)
    return rolled


def share_true_cluster_runs(test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
                            mult: Rolled, device: str = "cpu") -> Rolled:
    """``MultPolicies-TrueCluster`` from the ``MultPolicies`` runs ``mult``: where the classifier picked the true
    cluster the two settings roll out the same policy from the same start, so those runs are reused as they are
    (common random numbers: the two settings then differ only on the misclassified flights, which is what the
    baseline is for, and the paired comparison is sharper); only the misclassified starts are rolled out, with
    the true cluster's policy and this setting's own seed."""
    table = starts.table
    same = table["true_cluster"].astype(str).to_numpy() == table["predicted_cluster"].astype(str).to_numpy()
    own = _roll(MULT_POLICIES_TRUE_CLUSTER, test, starts, bank, weather, config, device, ~same)
    k = mult.n_runs
    shared = np.repeat(same, k)
    tracks = [m if sh else o for m, o, sh in zip(mult.tracks, own.tracks, shared, strict=True)]
    _check_tracks(MULT_POLICIES_TRUE_CLUSTER, tracks)
    reached = np.where(shared, mult.reached, own.reached)
    return Rolled(MULT_POLICIES_TRUE_CLUSTER, own.keys, tracks, reached, k, MULT_POLICIES, shared)


def median_of(setting: str, base: Rolled, test: RouteTestSet, starts: Starts, config: EvaluationConfig) -> Rolled:
    """The median track of ``base``'s runs per start as one prediction (``MEDIAN_OF``); it counts as reached
    when at least half of the runs reached the destination. The median of a forecast setting's runs is flown
    within the envelope too when ``config.forecast_envelope`` (a median of feasible runs need not be feasible)."""
    n_start = len(base.keys)
    if len(base.tracks) != n_start * base.n_runs:
        raise EvaluationInputError(f"{setting}: {len(base.tracks)} runs of {base.setting} for {n_start} starts")
    k = base.n_runs
    tracks = [median_track(base.tracks[i * k:(i + 1) * k]) for i in range(n_start)]
    if base.setting in FORECAST_SETTINGS and config.forecast_envelope:
        tracks = _within_envelope(tracks, starts.table, test, config)
    reached = base.reached.reshape(n_start, k).mean(axis=1) >= 0.5
    return Rolled(setting, base.keys, tracks, reached, 1)


def _check_tracks(setting: str, tracks: list) -> None:
    too_short = [k for k, p in enumerate(tracks) if p is None or len(p) == 0]
    if too_short:
        raise EvaluationInputError(f"{setting}: {len(too_short)} runs produced no point after the start")


def _seed(base: int, *parts: str) -> int:
    return (base * 1_000_003 + zlib.crc32("/".join(parts).encode())) % (2**63 - 1)


def _keys(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank) -> tuple[np.ndarray, Mapping]:
    """The model key of every start and the models they index; a key without a model is an error."""
    attr, key_col = _MODEL_OF[setting]
    table = starts.table
    keys = table[key_col].astype(str).to_numpy() if key_col else np.full(len(table), test.route.name)
    source = {} if attr is None else getattr(bank, attr)
    missing = sorted(set(keys) - set(source)) if attr is not None else []
    if missing:
        raise EvaluationInputError(f"{setting}: no {attr} model for {missing} (route {test.route.name})")
    return keys, source


def _roll(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
          device: str, only: np.ndarray | None) -> Rolled:
    """``roll_setting`` for the starts where ``only`` is True (None = all); the other runs' tracks are None."""
    keys, source = _keys(setting, test, starts, bank)
    if setting in (MEDOID, ANALOGUE, CONSTANT_VELOCITY):
        tracks, reached = _place(setting, test, starts, keys, source, config)
        return Rolled(setting, keys, tracks, reached, 1)
    table = starts.table
    n_runs = config.n_runs if setting in STOCHASTIC_SETTINGS else 1
    pred_tracks: list[np.ndarray | None] = [None] * (len(table) * n_runs)
    reached = np.zeros(len(table) * n_runs, dtype=bool)
    for key in sorted(set(keys)):
        rows = np.flatnonzero((keys == key) if only is None else (keys == key) & only)
        if not len(rows):
            continue
        policy = source[key]
        gen = torch.Generator(device=device).manual_seed(_seed(config.seed, setting, key))
        for b0 in range(0, len(rows), config.rollout_batch_starts):
            batch = rows[b0:b0 + config.rollout_batch_starts]
            sub = table.iloc[batch]
            metar = sub[list(METAR_FEATURES)].to_numpy(dtype=float) if policy.uses_metar else None
            sb = StartBatch(sub["lon_deg"].to_numpy(), sub["lat_deg"].to_numpy(), sub["alt_m"].to_numpy(),
                            sub["time_s"].to_numpy(), sub["elapsed_s"].to_numpy(), metar)
            res = roll_policy(policy, weather, test.route, sb, n_runs, gen, max_steps=config.max_steps,
                              deterministic=setting in _MEAN_ACTION, compact_below=config.rollout_compact_below,
                              **(_forecast_options(sub, test, config) if setting in FORECAST_SETTINGS else {}))
            if setting in FORECAST_SETTINGS and config.forecast_envelope:
                floors = np.repeat(_floors(sub, test), n_runs)
                res = runs_within(res, test.route, config.envelope(), floors, config.floor_radius_m,
                                  config.forecast_smooth_points)
                if config.forecast_approach:
                    res = _on_approach(res, sub, test, bank, n_runs, setting)
                spread = (config.forecast_time_spread, config.forecast_alt_spread) != (1.0, 1.0)
                if spread:
                    res = result_spread(res, n_runs, config.forecast_time_spread, config.forecast_alt_spread,
                                        test.route.dt_s)
                if config.forecast_approach or spread:
                    res = runs_within(res, test.route, config.envelope(), floors, config.floor_radius_m, 1)
            for local, i in enumerate(batch):
                for r in range(n_runs):
                    row = local * n_runs + r
                    n = int(res.lengths[row])
                    pred_tracks[i * n_runs + r] = res.positions[row, 1:n]
                    reached[i * n_runs + r] = bool(res.reached[row])
    return Rolled(setting, keys, pred_tracks, reached, n_runs)


def _on_approach(res, sub, test: RouteTestSet, bank: PolicyBank, n_runs: int, setting: str):
    """The forecast runs of the starts ``sub`` re-timed to their predicted cluster's approach speed schedule
    (``pipeline.predict.approach.result_on_approach``)."""
    clusters = sub["predicted_cluster"].astype(str).tolist()
    missing = sorted({k for k in clusters if k not in bank.approach_speeds})
    if missing:
        raise EvaluationInputError(f"{setting}: no approach speed schedule for clusters {missing} (route "
                                   f"{test.route.name}); set EvaluationConfig.forecast_approach=False to keep the "
                                   "runs' own timing")
    return result_on_approach(res, test.route, n_runs, [bank.approach_speeds[k] for k in clusters])


def _forecast_options(sub, test: RouteTestSet, config: EvaluationConfig) -> dict:
    """``roll_policy`` options of the forecast settings for the starts ``sub``: sampling noise and the floor."""
    floor = _floors(sub, test) if config.forecast_floor else None
    near = (None if config.forecast_near_log_std is None else
            (config.forecast_near_radius_m, math.exp(config.forecast_near_log_std - config.forecast_log_std)))
    return {"sampling_log_std": config.forecast_log_std, "noise_correlation": config.forecast_noise_correlation,
            "floor_m": floor, "near_noise": near}


def _place(setting: str, test: RouteTestSet, starts: Starts, keys: np.ndarray, source: Mapping,
           config: EvaluationConfig) -> tuple[list[np.ndarray], np.ndarray]:
    """One track per start for a model-free baseline, and whether it ends at the destination."""
    table = starts.table
    xyz = table[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
    if setting == MEDOID:  # a medoid ends at the destination by construction: its flight arrived
        tracks = [medoid_continuation(np.asarray(source[key], dtype=float), s) for key, s in zip(keys, xyz, strict=True)]
        return tracks, np.ones(len(tracks), dtype=bool)
    if setting == ANALOGUE:
        lib = source[test.route.name]
        tracks = [lib.forecast(s, e)[0] for s, e in zip(xyz, table["elapsed_s"].to_numpy(dtype=float), strict=True)]
    else:
        region = test.route.bbox.padded(REGION_MARGIN_DEG)
        tracks = constant_velocity_tracks(table, test.route, region, config.max_steps or DEFAULT_MAX_POINTS,
                                          floor_m=test.route.destination.elevation_m)
    return tracks, np.array([arrived(t, test.route) for t in tracks], dtype=bool)
