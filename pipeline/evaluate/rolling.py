"""How each setting turns start states into predicted tracks (paper §5.1 and the baselines).

A policy setting rolls its policy out ``n_runs`` times from every start, all starts that share a policy in one
batched call (``pipeline.predict.policies.roll_policy``); the mean-action settings take the policy mean once;
a median-track setting summarises another setting's runs; ``MultPolicies-TrueCluster`` reuses the
``MultPolicies`` runs where the classifier was right; the model-free baselines (medoid, analogue, constant
velocity) place one track per start. The predicted points of a run are its points after the start.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from pipeline.config import REGION_MARGIN_DEG
from pipeline.evaluate.baselines import AnalogueLibrary, arrived, constant_velocity_tracks
from pipeline.evaluate.config import (
    ANALOGUE,
    CONSENSUS,
    CONSENSUS_PRIOR,
    CONSTANT_VELOCITY,
    MEDIAN_OF,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_BC,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_TRUE_CLUSTER,
    MULTI_MODEL_FORECAST,
    MULTI_MODEL_FORECAST_PRIOR,
    ONE_POLICY,
    ONE_POLICY_BC,
    ONE_POLICY_FORECAST,
    ONE_POLICY_FORECAST_MEDIAN,
    ONE_POLICY_MEAN,
    STOCHASTIC_SETTINGS,
    EvaluationConfig,
)
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet, Starts
from pipeline.features import METAR_FEATURES
from pipeline.forecast.forecaster import (
    MEAN_OF,
    ForecastBatch,
    ForecastError,
    ForecastModels,
    ForecastStarts,
    forecast_starts,
    pooled_runs,
    start_seed,
)
from pipeline.forecast.spec import CONSENSUS_MEMBERS, ForecastSpec
from pipeline.gail.rollout import StartBatch
from pipeline.predict.policies import DEFAULT_MAX_POINTS, roll_policy
from pipeline.predict.settings import MULTI_MODEL_MEMBERS
from pipeline.predict.tracks import median_track, medoid_continuation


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
_COMBINED: dict[str, frozenset[str] | tuple[str, ...]] = {CONSENSUS: CONSENSUS_MEMBERS, CONSENSUS_PRIOR: CONSENSUS_MEMBERS,
                                                         MULTI_MODEL_FORECAST_PRIOR: MULTI_MODEL_MEMBERS,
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


FORECAST_FAMILY = frozenset({MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST, MULTI_MODEL_FORECAST, CONSENSUS,
                             MULT_POLICIES_MEAN, ONE_POLICY_MEAN, MULT_POLICIES_FORECAST_MEDIAN,
                             ONE_POLICY_FORECAST_MEDIAN})
"""Settings whose tracks come from the forecast (``pipeline.forecast.forecaster``): its runs, their pooled ensemble,
their median tracks, the mean-action tracks and the consensus: exactly what ``pipeline.predict`` hands out."""
_PIPELINE_OF = {MULT_POLICIES_FORECAST: MULT_POLICIES, ONE_POLICY_FORECAST: ONE_POLICY,
                MULT_POLICIES_MEAN: MULT_POLICIES, ONE_POLICY_MEAN: ONE_POLICY,
                MULT_POLICIES_FORECAST_MEDIAN: MULT_POLICIES, ONE_POLICY_FORECAST_MEDIAN: ONE_POLICY}


def forecast_models(bank: PolicyBank, route: str) -> ForecastModels:
    """The bank's models of one route as the forecaster takes them."""
    return ForecastModels(cluster=bank.cluster, one=bank.one.get(route), medoids=bank.medoids,
                          approach_speeds=bank.approach_speeds)


def start_seeds(test: RouteTestSet, starts: Starts, config: EvaluationConfig) -> np.ndarray:
    """Each start's random-stream seed: ``config.seed``, the route, the flight and M (``start_seed``), so a start's
    runs do not depend on which other starts are evaluated with it, and ``pipeline.predict`` reproduces them."""
    t = starts.table
    return np.array([start_seed(config.seed, test.route.name, f, f"{m:g}")
                     for f, m in zip(t["flight_id"].astype(str), t["M"].astype(float), strict=True)], dtype=np.int64)


def forecast_for(settings, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
                 spec: ForecastSpec, device: str = "cpu") -> ForecastBatch:
    """The forecast of every start of a route with what ``settings`` (of ``FORECAST_FAMILY``) score."""
    wanted = set(settings) & FORECAST_FAMILY
    consensus = CONSENSUS in wanted
    pipelines = {_PIPELINE_OF[s] for s in wanted & {MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST}}
    if MULTI_MODEL_FORECAST in wanted or (consensus and spec.consensus_eta_half_s is not None and spec.multi_model):
        pipelines |= {MULT_POLICIES, ONE_POLICY}
    medians = [_PIPELINE_OF[s] for s in wanted & {MULT_POLICIES_FORECAST_MEDIAN, ONE_POLICY_FORECAST_MEDIAN}]
    pipelines |= set(medians)
    if not pipelines and consensus and spec.consensus_eta_half_s is not None:
        pipelines = {MULT_POLICIES}
    means = [_PIPELINE_OF[s] for s in wanted & {MULT_POLICIES_MEAN, ONE_POLICY_MEAN}]
    lead = MULT_POLICIES if (MULT_POLICIES in pipelines or not pipelines) else ONE_POLICY
    if not (MULTI_MODEL_FORECAST in wanted or (consensus and spec.consensus_eta_half_s is not None)):
        spec = spec.replace(multi_model=False)  # nothing asked for needs the pooled ensemble: only what is asked
    try:
        return forecast_starts(spec, forecast_models(bank, test.route.name), test.route,
                               ForecastStarts.from_table(starts.table, start_seeds(test, starts, config)), weather,
                               config.n_runs, pipelines=sorted(pipelines), lead=lead,
                               means=[MEAN_OF[p] for p in means], consensus=consensus, medians=medians,
                               max_steps=config.max_steps, device=device, batch_starts=config.rollout_batch_starts,
                               compact_below=config.rollout_compact_below, roll=bool(pipelines))
    except ForecastError as exc:
        raise EvaluationInputError(f"route {test.route.name}: {exc}") from None


def rolled_from_forecast(setting: str, fc: ForecastBatch, test: RouteTestSet, starts: Starts) -> Rolled:
    """One ``FORECAST_FAMILY`` setting's tracks, read off the route's forecast."""
    table = starts.table
    cluster_keys = table["predicted_cluster"].astype(str).to_numpy()
    keys = cluster_keys if _PIPELINE_OF.get(setting, MULT_POLICIES) == MULT_POLICIES else \
        np.full(len(table), test.route.name)
    if setting in (MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST):
        r = fc.runs[setting]
        rolled = Rolled(setting, keys, list(r.tracks), r.reached.copy(), r.n_runs)
    elif setting == MULTI_MODEL_FORECAST:
        r = pooled_runs([fc.runs[MULT_POLICIES_FORECAST], fc.runs[ONE_POLICY_FORECAST]])
        rolled = Rolled(setting, cluster_keys, list(r.tracks), r.reached.copy(), r.n_runs)
    elif setting in (MULT_POLICIES_MEAN, ONE_POLICY_MEAN):
        rolled = Rolled(setting, keys, list(fc.mean[setting]), fc.mean_reached[setting].copy(), 1)
    elif setting in (MULT_POLICIES_FORECAST_MEDIAN, ONE_POLICY_FORECAST_MEDIAN):
        base = MEDIAN_OF[setting]
        rolled = Rolled(setting, keys, list(fc.medians[base]), fc.medians_reached[base].copy(), 1)
    elif setting == CONSENSUS:
        rolled = Rolled(setting, cluster_keys, list(fc.consensus), np.ones(len(table), dtype=bool), 1)
    else:
        raise ValueError(f"rolled_from_forecast: {setting} is not a forecast setting")
    _check_tracks(setting, rolled.tracks)
    return rolled


def roll_setting(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather,
                 config: EvaluationConfig, device: str = "cpu", spec: ForecastSpec | None = None) -> Rolled:
    """One setting's tracks for every start: rolled out (batched per policy), placed by a baseline, or (the
    ``FORECAST_FAMILY``) read off the route's forecast under ``spec`` (None = ``config.forecast``)."""
    if setting in FORECAST_FAMILY:
        fc = forecast_for([setting], test, starts, bank, weather, config, spec or config.forecast, device)
        return rolled_from_forecast(setting, fc, test, starts)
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
    """The median track of ``base``'s runs per start as one prediction (``MEDIAN_OF`` of the paper's settings; the
    forecast's median tracks come from the forecaster); it counts as reached when at least half of the runs
    reached the destination."""
    n_start = len(base.keys)
    if len(base.tracks) != n_start * base.n_runs:
        raise EvaluationInputError(f"{setting}: {len(base.tracks)} runs of {base.setting} for {n_start} starts")
    k = base.n_runs
    tracks = [median_track(base.tracks[i * k:(i + 1) * k]) for i in range(n_start)]
    reached = base.reached.reshape(n_start, k).mean(axis=1) >= 0.5
    return Rolled(setting, base.keys, tracks, reached, 1)


def _check_tracks(setting: str, tracks: list) -> None:
    too_short = [k for k, p in enumerate(tracks) if p is None or len(p) == 0]
    if too_short:
        raise EvaluationInputError(f"{setting}: {len(too_short)} runs produced no point after the start")


def _seed(base: int, *parts: str) -> int:
    return start_seed(base, *parts)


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
                              compact_below=config.rollout_compact_below, device=device)
            for local, i in enumerate(batch):
                for r in range(n_runs):
                    row = local * n_runs + r
                    n = int(res.lengths[row])
                    pred_tracks[i * n_runs + r] = res.positions[row, 1:n]
                    reached[i * n_runs + r] = bool(res.reached[row])
    return Rolled(setting, keys, pred_tracks, reached, n_runs)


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
