"""Predict one new flight from the latest models in the warehouse (paper §4, the Figure 2 pipeline).

Start state: pre-tactical (take-off time; position = the origin airport, elapsed 0) or tactical
(current lon/lat/alt and time; elapsed time since take-off given, or else read off the predicted
cluster's medoid at its point nearest the start). The destination's forecast weather (a METAR/TAF-like
string or the five features) feeds the classifier (MultPolicies) or the policy itself (OnePolicy).
The month's ``gfs_fields`` cube supplies the en-route weather (times past its end are clamped).

The single track handed out is the estimator the evaluation scored best for the setting
(``pipeline.predict.estimators``: the runs' median, the mean-action rollout, the cluster medoid or their
consensus), unless the caller names one; the forecast says which and why. With ``envelope`` (the default) the
runs and the consensus are flown within the airliner envelope of the evaluation's plausibility checks
(``pipeline.predict.envelope``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from pipeline.cluster.classifier import ClassifierError
from pipeline.config import ConfigError, load_routes, route_by_name
from pipeline.features import METAR_FEATURES
from pipeline.lake import DataLake, LakeError
from pipeline.predict.approach import (
    APPROACH_BANDS_M,
    MIN_STEPS_PER_BAND,
    cluster_speed_schedule,
    missing_bands,
    result_on_approach,
)
from pipeline.predict.consensus import consensus_track, runs_eta_weight, timed_consensus
from pipeline.predict.envelope import KinematicEnvelope, fly_within, runs_within
from pipeline.predict.estimators import (
    CANDIDATES,
    MEAN_ACTION,
    MEDIAN_TRACK,
    EstimatorChoice,
    choose_estimator,
)
from pipeline.predict.forecast import Forecast, summarise_runs
from pipeline.predict.policies import load_pipeline_policy, policy_margin_deg, roll_policy
from pipeline.predict.settings import (
    CONSENSUS,
    CONSENSUS_ETA_HALF_S,
    CONSENSUS_WEIGHTS,
    FORECAST_ALT_SPREAD,
    FORECAST_APPROACH,
    FORECAST_ENVELOPE,
    FORECAST_FLOOR,
    FORECAST_LOG_STD,
    FORECAST_MULTI_MODEL,
    FORECAST_NEAR_LOG_STD,
    FORECAST_NEAR_RADIUS_M,
    FORECAST_NOISE_CORRELATION,
    FORECAST_SMOOTH_POINTS,
    FORECAST_TIME_SPREAD,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_MEAN,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
    ONE_POLICY_MEAN,
    PIPELINES,
)
from pipeline.predict.spread import result_spread
from pipeline.predict.tracks import median_track, medoid_continuation
from pipeline.predict.weather import features_from_report, features_from_values
from pipeline.warehouse import ENRICHED_TRAJECTORIES, TRAIN_TEST_SPLIT, TRAJECTORY_CLUSTERS, Warehouse
from pipeline.weather.isa import field_pressure_altitude_m


class PredictionError(ValueError):
    """A prediction request that cannot be served; the message says what to change."""


@dataclass(frozen=True)
class StartState:
    """Where the prediction starts. ``lon_deg``/``lat_deg``/``alt_m`` None = pre-tactical (take-off)."""

    time_s: float
    lon_deg: float | None = None
    lat_deg: float | None = None
    alt_m: float | None = None
    elapsed_s: float | None = None

    @property
    def tactical(self) -> bool:
        return self.lon_deg is not None


def _load_models(wh: Warehouse, route, setting: str, features: dict, device: str):
    try:
        clf = wh.classifier(route.name)
    except ClassifierError as exc:
        raise PredictionError(f"missing models: {exc}") from None
    proba = clf.predict_proba(pd.DataFrame([features]))
    probs = {k: float(v) for k, v in proba.iloc[0].items()}
    key = max(probs, key=probs.get)
    try:
        policy = load_pipeline_policy(wh, setting, key if setting == MULT_POLICIES else route.name, device)
    except (LakeError, FileNotFoundError) as exc:
        raise PredictionError(f"missing models: {exc}") from None
    return clf, key, probs, policy


def _medoid(wh: Warehouse, key: str) -> pd.DataFrame | None:
    try:
        return wh.medoid_tracks().get(key)
    except LakeError:
        return None


def _estimator(wh: Warehouse, setting: str, route: str, wanted: str | None) -> EstimatorChoice:
    if wanted is not None:
        if wanted not in CANDIDATES[setting]:
            raise PredictionError(f"estimator for {setting} must be one of {tuple(CANDIDATES[setting])}, got {wanted!r}")
        return EstimatorChoice(wanted, "chosen by the caller")
    try:
        metrics = wh.prediction_metrics()
    except LakeError:
        metrics = None
    return choose_estimator(metrics, setting, route)


def predict_flight(data_root, route_name: str, start: StartState, weather, *, n_runs: int = 20, seed: int = 0,
                   setting: str = MULT_POLICIES, device: str = "cpu", max_steps: int | None = None,
                   estimator: str | None = None, sampling_log_std: float | None = FORECAST_LOG_STD,
                   noise_correlation: float = FORECAST_NOISE_CORRELATION, floor: bool = FORECAST_FLOOR,
                   envelope: bool = FORECAST_ENVELOPE, smooth_points: int = FORECAST_SMOOTH_POINTS,
                   near_log_std: float | None = FORECAST_NEAR_LOG_STD, near_radius_m: float = FORECAST_NEAR_RADIUS_M,
                   consensus_weights: tuple[tuple[str, float], ...] = CONSENSUS_WEIGHTS,
                   multi_model: bool = FORECAST_MULTI_MODEL, approach: bool | None = None,
                   consensus_eta_half_s: float | None = CONSENSUS_ETA_HALF_S,
                   time_spread: float | None = None, alt_spread: float | None = None) -> Forecast:
    """N stochastic rollouts of the chosen setting; returns the track, its spread, cluster and ETA.

    Runs end on arrival, at the policy's point cap, or on leaving the region the policy was trained in
    (``pipeline.predict.policies.roll_policy``, as in the evaluation). ``estimator`` (None = the evaluation's
    best, ``pipeline.predict.estimators``) picks the track handed out. The runs are sampled with
    ``sampling_log_std`` (default: the forecast's ``FORECAST_LOG_STD``; None = the policy's own, the paper's;
    ``near_log_std`` within ``near_radius_m`` of the destination, unless the paper's noise is asked for),
    ``noise_correlation`` and, with ``floor``, kept above the field's pressure altitude under the forecast QNH
    near the destination (``pipeline.gail.rollout``). ``envelope`` re-flies the runs (smoothed over
    ``smooth_points``) and the consensus within ``KinematicEnvelope()`` and above that floor near the destination;
    ``consensus_weights`` and ``consensus_eta_half_s`` (the consensus re-timed towards the runs' median arrival,
    ``pipeline.predict.consensus.timed_consensus``; None = the medoid's timing) as in
    ``pipeline.evaluate.config.EvaluationConfig``. ``multi_model`` (with the forecast's
    noise, not the paper's) adds ``n_runs`` runs of the other pipeline's policy, sampled and flown the same way,
    and the spread is that of all 2 × ``n_runs`` (``MultiModel-Forecast``); ``Forecast.ensemble`` says which.
    ``approach`` (needs ``envelope``; None = ``FORECAST_APPROACH`` when ``envelope``, else off) re-times the runs on
    the approach to the predicted cluster's speed schedule (``pipeline.predict.approach``), then flies them within
    the envelope again; where the cluster's training flights give no schedule, True is an error and None keeps the
    runs' own timing and says so in ``Forecast.notes``. ``time_spread`` and ``alt_spread`` (need ``envelope``;
    None = ``FORECAST_TIME_SPREAD`` / ``FORECAST_ALT_SPREAD`` when ``envelope``, else 1) widen the runs' arrival
    times and altitudes about their median (``pipeline.predict.spread``), then fly them within the envelope again."""
    from pipeline.gail.rollout import StartBatch
    from pipeline.gail.weather_torch import TorchWeather

    lake = DataLake(data_root)
    wh = Warehouse(lake)
    if setting not in PIPELINES:
        raise PredictionError(f"setting must be one of {PIPELINES}, got {setting!r}")
    if n_runs < 1:
        raise PredictionError(f"n_runs must be ≥ 1, got {n_runs}")
    asked_approach = bool(approach)
    if approach is None:
        approach = FORECAST_APPROACH and envelope
    if approach and not envelope:
        raise PredictionError("the approach re-timing needs the envelope (envelope=True), or ask for approach=False")
    if time_spread is None:
        time_spread = FORECAST_TIME_SPREAD if envelope else 1.0
    if alt_spread is None:
        alt_spread = FORECAST_ALT_SPREAD if envelope else 1.0
    if not (time_spread > 0 and alt_spread > 0):
        raise PredictionError(f"time_spread and alt_spread must be > 0, got {time_spread} and {alt_spread}")
    if (time_spread, alt_spread) != (1.0, 1.0) and not envelope:
        raise PredictionError("the runs' spread factors need the envelope (envelope=True), or ask for time_spread=1 "
                              "and alt_spread=1")
    try:
        route = route_by_name(load_routes(lake.routes_path), route_name)
    except ConfigError as exc:
        raise PredictionError(str(exc)) from None
    if start.tactical:
        if start.lat_deg is None or start.alt_m is None:
            raise PredictionError("a tactical start needs lon, lat and altitude")
        if not bool(route.bbox.contains(start.lon_deg, start.lat_deg)):
            b = route.bbox
            raise PredictionError(f"start ({start.lon_deg:.4f}, {start.lat_deg:.4f}) is outside route {route.name}'s "
                                  f"bounding box lon [{b.lon_min}, {b.lon_max}] lat [{b.lat_min}, {b.lat_max}]")
    elif route.origin is None:
        raise PredictionError(f"route {route.name} has origin 'any': give a tactical start (position and altitude)")
    choice = _estimator(wh, setting, route.name, estimator)
    features = features_from_report(weather, start.time_s) if isinstance(weather, str) else features_from_values(weather)
    clf, key, probs, policy = _load_models(wh, route, setting, features, device)
    medoid = _medoid(wh, key)
    if start.tactical:
        lon, lat, alt = float(start.lon_deg), float(start.lat_deg), float(start.alt_m)
        elapsed = start.elapsed_s
        if elapsed is None and medoid is not None:
            d2 = ((medoid["lon_deg"] - lon) * np.cos(np.radians(lat))) ** 2 + (medoid["lat_deg"] - lat) ** 2
            j = int(np.argmin(d2.to_numpy()))
            elapsed = float(medoid["time_s"].iloc[j] - medoid["time_s"].iloc[0])
        elapsed = 0.0 if elapsed is None else float(elapsed)
    else:
        lon, lat, alt, elapsed = route.origin.lon_deg, route.origin.lat_deg, route.origin.elevation_m, 0.0
        if medoid is not None:  # the training flights start airborne: use the medoid's first point
            lon, lat, alt = (float(medoid[c].iloc[0]) for c in ("lon_deg", "lat_deg", "alt_m"))
    month = pd.Timestamp(start.time_s, unit="s", tz="UTC").strftime("%Y-%m")
    try:
        cube = wh.weather_cube([month])
    except LakeError as exc:
        raise PredictionError(f"{exc} (weather cubes available for {wh.weather_months()})") from None
    tw = TorchWeather(cube, device)
    metar = np.array([[features[c] for c in clf.feature_names]]) if policy.uses_metar else None
    batch = StartBatch(np.array([lon]), np.array([lat]), np.array([alt]), np.array([start.time_s]),
                       np.array([elapsed]), metar)
    gen = torch.Generator(device=device).manual_seed(int(seed))
    qnh_floor_m = field_pressure_altitude_m(route.destination.elevation_m, np.array([features[METAR_FEATURES[2]]]))
    floor_m = qnh_floor_m if floor else None
    def sampled_runs(p, b):
        runs = roll_policy(p, tw, route, b, n_runs, gen, max_steps=max_steps, sampling_log_std=sampling_log_std,
                           noise_correlation=noise_correlation, floor_m=floor_m,
                           near_noise=None if sampling_log_std is None or near_log_std is None else
                           (near_radius_m, float(np.exp(near_log_std - sampling_log_std))))
        if envelope:
            floors = np.repeat(qnh_floor_m, n_runs)
            runs = runs_within(runs, route, KinematicEnvelope(), floors, smooth_points=smooth_points)
            if approach:
                runs = result_on_approach(runs, route, n_runs, [schedule])
            spread = (time_spread, alt_spread) != (1.0, 1.0)
            if spread:
                runs = result_spread(runs, n_runs, time_spread, alt_spread, route.dt_s)
            if approach or spread:
                runs = runs_within(runs, route, KinematicEnvelope(), floors)
        return runs

    schedule, notes = None, []
    if approach:
        schedule, why = _approach_schedule(wh, route, key)
        if schedule is None and asked_approach:
            raise PredictionError(f"{why}; or ask for approach=False (--no-approach)")
        if schedule is None:
            approach = False
            notes.append(f"the runs keep their own timing on the approach: {why}")
        elif missing_bands(schedule):
            notes.append(f"the runs keep their own timing within {', '.join(missing_bands(schedule))} of "
                         f"{route.destination.icao}: cluster {key}'s training flights have fewer than "
                         f"{MIN_STEPS_PER_BAND} steps there")

    res = sampled_runs(policy, batch)
    pooled = multi_model and sampling_log_std is not None
    if pooled:
        other, other_batch = _other_pipeline(wh, route, setting, key, features, batch, device)
        res = pool_runs(res, sampled_runs(other, other_batch))
    start_xyz = np.array([lon, lat, alt])

    def mean_action(p, b) -> np.ndarray:
        mean = roll_policy(p, tw, route, b, 1, gen, max_steps=max_steps, deterministic=True, floor_m=floor_m)
        n = int(mean.lengths[0]) - 1
        return mean.positions[0, 1:n + 1] if n else mean.positions[0, :1]

    def medoid_line() -> np.ndarray:
        if medoid is None:
            raise PredictionError(f"estimator {choice.estimator}: no medoid track for cluster {key} in the warehouse")
        return medoid_continuation(medoid[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float), start_xyz)

    line, runs_weight = None, None
    if choice.estimator == MEDIAN_TRACK and envelope:  # the median of feasible runs need not be feasible
        after = [res.positions[i, 1:n + 1] if n else res.positions[i, :1] for i, n in enumerate(res.lengths - 1)]
        dest = route.destination
        line = fly_within(start_xyz[None], median_track(after)[None], route.dt_s, KinematicEnvelope(),
                          destination_lon_lat=(dest.lon_deg, dest.lat_deg), floor_m=qnh_floor_m)[0]
    elif choice.estimator == MEAN_ACTION:
        line = mean_action(policy, batch)
    elif choice.estimator == MEDOID:
        line = medoid_line()
    elif choice.estimator == CONSENSUS:
        line = _consensus(wh, route, key, features, batch, policy, dict(consensus_weights), medoid_line, mean_action,
                          device)
        arrived = (res.lengths - 1)[np.asarray(res.reached, dtype=bool)]
        if consensus_eta_half_s is not None and len(arrived):
            runs_weight = runs_eta_weight(len(line) * route.dt_s, consensus_eta_half_s)
            line = timed_consensus(start_xyz, line, arrived, consensus_eta_half_s, route.dt_s)
        elif consensus_eta_half_s is not None:
            notes.append("no run reached the destination, so the consensus track keeps the medoid's timing")
        if envelope:
            dest = route.destination
            line = fly_within(start_xyz[None], line[None], route.dt_s, KinematicEnvelope(),
                              destination_lon_lat=(dest.lon_deg, dest.lat_deg), floor_m=qnh_floor_m)[0]
    forecast = summarise_runs(res.positions, res.lengths - 1, res.reached, start_time_s=start.time_s,
                              dt_s=route.dt_s, route=route.name, setting=setting, cluster_key=key,
                              cluster_probabilities=probs, weather=features, line=line,
                              estimator=choice.estimator if line is not None else MEDIAN_TRACK,
                              estimator_reason=choice.reason)
    return dataclasses.replace(forecast, ensemble=MULTI_MODEL_FORECAST if pooled else setting, approach=approach,
                               track_runs_weight=runs_weight, notes=tuple(notes), time_spread=float(time_spread),
                               alt_spread=float(alt_spread),
                               box_margin_deg=policy_margin_deg(policy), sampling_log_std=(
                                   float(policy.log_std.mean()) if sampling_log_std is None else float(sampling_log_std)),
                               configuration=getattr(policy, "meta", {}).get("configuration"))


def _approach_schedule(wh: Warehouse, route, key: str) -> tuple[np.ndarray | None, str]:
    """(the approach speed schedule of cluster ``key``'s training flights, ``pipeline.predict.approach``; or None
    and why there is none)."""
    clusters, split = wh.clusters_if_any(), wh.split_if_any()
    if clusters is None or split is None:
        return None, f"the approach re-timing needs {TRAJECTORY_CLUSTERS} and {TRAIN_TEST_SPLIT} in the warehouse"
    members = set(clusters.loc[clusters["cluster_key"] == key, "flight_id"])
    ids = sorted(members & set(split.loc[split["split"] == "train", "flight_id"]))
    rows = wh.read_months(ENRICHED_TRAJECTORIES, ["flight_id", "step", "lon_deg", "lat_deg", "alt_m"],
                          filters=[("flight_id", "in", ids)]) if ids else None
    schedule = cluster_speed_schedule(rows, set(ids), route) if rows is not None and len(rows) else None
    if schedule is None or not np.isfinite(schedule).any():
        return None, (f"cluster {key}: no training flight has {MIN_STEPS_PER_BAND} steps in any approach band "
                      f"(within {APPROACH_BANDS_M[-1] / 1000:g} km of {route.destination.icao})")
    return schedule, ""


def pool_runs(a, b):
    """Two ``RolloutResult``s of one start as one: ``a``'s runs then ``b``'s (positions NaN-padded to one width)."""
    width = max(a.positions.shape[1], b.positions.shape[1])

    def padded(p: np.ndarray) -> np.ndarray:
        return np.pad(p, ((0, 0), (0, width - p.shape[1]), (0, 0)), constant_values=np.nan)

    return dataclasses.replace(a, positions=np.concatenate([padded(a.positions), padded(b.positions)]),
                               lengths=np.concatenate([a.lengths, b.lengths]),
                               outcome=np.concatenate([a.outcome, b.outcome]), time_s=np.concatenate([a.time_s, b.time_s]))


def _other_pipeline(wh: Warehouse, route, setting: str, key: str, features: dict, batch, device: str):
    """The other pipeline's policy (OnePolicy for MultPolicies, the predicted cluster's for OnePolicy) and the start
    batch for it (with or without the METAR inputs)."""
    from pipeline.gail.rollout import StartBatch

    other = ONE_POLICY if setting == MULT_POLICIES else MULT_POLICIES
    try:
        policy = load_pipeline_policy(wh, other, key if other == MULT_POLICIES else route.name, device)
    except (LakeError, FileNotFoundError) as exc:
        raise PredictionError(f"the multi-model forecast needs the {other} model ({exc}); "
                              "or ask for the single-pipeline one (multi_model=False, --no-multi-model)") from None
    metar = np.array([[features[c] for c in METAR_FEATURES]]) if policy.uses_metar else None
    return policy, StartBatch(batch.lon_deg, batch.lat_deg, batch.alt_m, batch.time_s, batch.elapsed_s, metar)


def _consensus(wh: Warehouse, route, key: str, features: dict, batch, cluster_policy, weights: dict[str, float],
               medoid_line, mean_action, device: str) -> np.ndarray:
    """The consensus track (``pipeline.predict.consensus``) of the medoid and the members ``weights`` names."""
    from pipeline.gail.rollout import StartBatch

    if MEDOID not in weights or set(weights) - {MEDOID, MULT_POLICIES_MEAN, ONE_POLICY_MEAN}:
        raise PredictionError(f"consensus_weights must name the medoid and mean-action settings, got {weights}")
    members, member_weights = [], []
    for name, w in weights.items():
        if name == MULT_POLICIES_MEAN:
            members.append(mean_action(cluster_policy, batch))
        elif name == ONE_POLICY_MEAN:
            try:
                one = load_pipeline_policy(wh, ONE_POLICY, route.name, device)
            except (LakeError, FileNotFoundError) as exc:
                raise PredictionError(f"estimator {CONSENSUS} needs the OnePolicy model: {exc}") from None
            metar = np.array([[features[c] for c in METAR_FEATURES]]) if one.uses_metar else None
            members.append(mean_action(one, StartBatch(batch.lon_deg, batch.lat_deg, batch.alt_m, batch.time_s,
                                                       batch.elapsed_s, metar)))
        else:
            continue
        member_weights.append(w)
    return consensus_track(medoid_line(), members, member_weights, weights[MEDOID])
