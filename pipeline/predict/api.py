"""Predict one new flight from the latest models in the warehouse (paper §4, the Figure 2 pipeline).

Start state: pre-tactical (take-off time; position = the origin airport, elapsed 0) or tactical
(current lon/lat/alt and time; elapsed time since take-off given, or else read off the predicted
cluster's medoid at its point nearest the start). The destination's forecast weather (a METAR/TAF-like
string or the five features) feeds the classifier (MultPolicies) or the policy itself (OnePolicy).
The month's ``gfs_fields`` cube supplies the en-route weather (times past its end are clamped).

Weather is optional (``pipeline.inputs``): a policy trained without GRIB is rolled out with no weather cube;
the METAR may be left out (``weather`` None) where neither the classifier nor the policy takes it, and METAR
given to models that take none is noted and not used (the destination's floor is then its field elevation, as
in the evaluation of such models). A model that needs METAR and gets none is an error naming the flags.

The forecast itself is ``pipeline.forecast.forecaster.forecast_starts`` for the one start, under the route's
calibrated ``ForecastSpec`` (``forecast_calibration``; the prior where there is none): the same code path the
evaluation scores. The single track handed out is the estimator the evaluation scored best for the setting
(``pipeline.predict.estimators``: the runs' median, the mean-action rollout, the cluster medoid or their
consensus), unless the caller names one; the forecast says which and why.

Loading is apart from forecasting: :func:`load_route_models` reads once everything a route's forecasts take from
the warehouse (classifier, every cluster's and the route's policies, medoids, spec, estimator metrics, approach
schedules; weather cubes at first use) into a :class:`RouteModels`, and :func:`forecast_flight` forecasts one
start from it, choosing the cluster, policy and medoid for that start. :func:`predict_flight` is both in one call.
A model that is missing or unreadable is kept as the error it raised and reported by the forecast that needs it,
with the message and in the order a single call would give.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pipeline.cluster.classifier import ClassifierError, cluster_of_start, route_landings
from pipeline.config import ConfigError, RouteConfig, load_routes, route_by_name
from pipeline.features import METAR_FEATURES
from pipeline.forecast.forecaster import (
    MEAN_OF,
    RUNS_OF,
    ForecastError,
    ForecastModels,
    ForecastStarts,
    forecast_starts,
)
from pipeline.forecast.spec import PRIOR_SPEC, ForecastSpec, ForecastSpecError
from pipeline.gail.policy_io import PolicyInputError, check_policy_inputs
from pipeline.gail.weather_torch import TorchWeather
from pipeline.inputs import InputSet
from pipeline.lake import DataLake, LakeError
from pipeline.predict.approach import MIN_STEPS_PER_BAND, SCHEDULE_EDGES_M, cluster_speed_schedule
from pipeline.predict.estimators import (
    CANDIDATES,
    MEAN_ACTION,
    MEDIAN_TRACK,
    EstimatorChoice,
    choose_estimator,
)
from pipeline.predict.forecast import Forecast, summarise_runs
from pipeline.predict.policies import load_pipeline_policy, policy_margin_deg
from pipeline.predict.settings import (
    CONSENSUS,
    MEDOID,
    MULT_POLICIES,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
    PIPELINES,
)
from pipeline.predict.tracks import medoid_continuation
from pipeline.predict.weather import features_from_report, features_from_values
from pipeline.warehouse import (
    ENRICHED_TRAJECTORIES,
    FORECAST_CALIBRATION,
    TRAIN_TEST_SPLIT,
    TRAJECTORY_CLUSTERS,
    Warehouse,
)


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


METAR_FLAGS = "--metar or --features (predict_flight's weather argument)"
"""How a caller gives the destination METAR; named by the error when a model needs it."""


class WeatherCubes:
    """The months' weather cubes on one device, read from the warehouse at first use and kept (thread-safe)."""

    def __init__(self, wh: Warehouse, device: str):
        self._wh, self._device = wh, device
        self._lock = threading.Lock()
        self._by_month: dict[str, TorchWeather] = {}

    def get(self, month: str) -> TorchWeather:
        """The month's cube (``YYYY-MM``), or PredictionError naming the months there are."""
        with self._lock:
            tw = self._by_month.get(month)
            if tw is None:
                try:
                    cube = self._wh.weather_cube([month])
                except LakeError as exc:
                    raise PredictionError(f"{exc} (weather cubes available for {self._wh.weather_months()}); the "
                                          "policies were trained with GRIB and need the month's weather") from None
                tw = self._by_month[month] = TorchWeather(cube, self._device)
            return tw

    def preload(self) -> list[str]:
        """Read every month the warehouse has; returns them."""
        months = self._wh.weather_months()
        for m in months:
            self.get(m)
        return months


@dataclass(frozen=True)
class Loaded:
    """One thing read from the warehouse: its value, or the exception reading it raised."""

    value: object = None
    error: BaseException | None = None

    def get(self):
        if self.error is not None:
            raise self.error.with_traceback(None)
        return self.value


def _attempt(load) -> Loaded:
    try:
        return Loaded(load())
    except Exception as exc:  # kept and re-raised by the forecast that needs it
        return Loaded(error=exc)


@dataclass(frozen=True)
class RouteModels:
    """Everything a route's forecasts read from the warehouse, loaded once (:func:`load_route_models`)."""

    route: RouteConfig
    device: str
    classifier: Loaded
    """The route's cluster classifier."""
    landings: Loaded
    """The route's landings (``route_landings``): the runway in use before a start."""
    policies: Mapping[tuple[str, str], Loaded]
    """(pipeline, cluster key or route name) → its GAIL policy: MultPolicies of every cluster the classifier
    predicts, OnePolicy of the route."""
    medoids: Mapping[str, pd.DataFrame]
    """Cluster key → the medoid flight's track (``time_s``, lon_deg, lat_deg, alt_m)."""
    spec: Loaded
    """(the route's calibrated forecast spec or the prior, why) (``route_spec``)."""
    metrics: pd.DataFrame | None
    """The evaluation's ``prediction_metrics`` (which estimator scored best), None where there are none."""
    schedules: Loaded
    """Cluster key → (its approach speed schedule or None, why there is none)."""
    weather: WeatherCubes = field(compare=False)

    def policy(self, pipeline: str, key: str):
        found = self.policies.get((pipeline, key))
        if found is None:
            raise FileNotFoundError(f"no {pipeline} policy for {key!r} among route {self.route.name}'s models")
        return found.get()

    @property
    def cluster_keys(self) -> tuple[str, ...]:
        clf = self.classifier.value
        return tuple(clf.cluster_keys) if clf is not None else ()


def load_route_models(data_root, route_name: str, device: str = "cpu", *, routes=None,
                      weather: WeatherCubes | None = None) -> RouteModels:
    """Read route ``route_name``'s models from the warehouse (``routes``: the lake's routes, read from its
    ``routes.yaml`` when None; ``weather``: cubes to share with other routes, new ones when None). An unknown route
    is a PredictionError naming the known ones; a missing model is kept and reported by :func:`forecast_flight`
    where it is needed."""
    lake = DataLake(data_root)
    wh = Warehouse(lake)
    try:
        route = route_by_name(load_routes(lake.routes_path) if routes is None else routes, route_name)
    except ConfigError as exc:
        raise PredictionError(str(exc)) from None
    classifier = _attempt(lambda: wh.classifier(route.name))
    keys = () if classifier.error is not None else tuple(classifier.value.cluster_keys)
    policies = {(MULT_POLICIES, k): _attempt(lambda k=k: load_pipeline_policy(wh, MULT_POLICIES, k, device))
                for k in keys}
    policies[(ONE_POLICY, route.name)] = _attempt(lambda: load_pipeline_policy(wh, ONE_POLICY, route.name, device))
    medoids: dict[str, pd.DataFrame] = {}
    if keys:
        try:
            medoids = {k: t for k, t in wh.medoid_tracks().items() if k in keys}
        except LakeError:
            pass
    try:
        metrics = wh.prediction_metrics()
    except LakeError:
        metrics = None
    return RouteModels(
        route=route, device=device, classifier=classifier,
        landings=_attempt(lambda: route_landings(wh, route.name)) if keys else Loaded(None),
        policies=policies, medoids=medoids, spec=_attempt(lambda: route_spec(wh, route.name)), metrics=metrics,
        schedules=_attempt(lambda: _approach_schedules(wh, route, keys)),
        weather=WeatherCubes(wh, device) if weather is None else weather)


def _pipeline_policy(models: RouteModels, pipeline: str, key: str):
    try:
        return models.policy(pipeline, key)
    except (LakeError, FileNotFoundError) as exc:
        raise PredictionError(f"missing models: {exc}") from None


def _cluster_and_policy(models: RouteModels, setting: str, features: dict | None, time_s: float, flown=None):
    route = models.route
    try:
        clf = models.classifier.get()
    except ClassifierError as exc:
        raise PredictionError(f"missing models: {exc}") from None
    needs = [c for c in getattr(clf, "feature_names", ()) if c in METAR_FEATURES]
    if needs and features is None:
        raise PredictionError(f"the cluster classifier of route {route.name} was trained on the destination METAR "
                              f"({', '.join(needs)}): give it with {METAR_FLAGS}")
    # the runway in use before the start and, where given, the flown track (pipeline.cluster.classifier)
    key, probs, _ = cluster_of_start(clf, time_s, features, flown, models.landings.get())
    policy = _pipeline_policy(models, setting, key if setting == MULT_POLICIES else route.name)
    return clf, key, probs, policy


def _estimator(metrics: pd.DataFrame | None, setting: str, route: str, wanted: str | None) -> EstimatorChoice:
    if wanted is not None:
        if wanted not in CANDIDATES[setting]:
            raise PredictionError(f"estimator for {setting} must be one of {tuple(CANDIDATES[setting])}, got {wanted!r}")
        return EstimatorChoice(wanted, "chosen by the caller")
    return choose_estimator(metrics, setting, route)


def route_spec(wh: Warehouse, route: str) -> tuple[ForecastSpec, str]:
    """The route's calibrated forecast spec (``forecast_calibration``), or the prior and why."""
    try:
        spec = wh.forecast_spec_if_any(route)
    except ForecastSpecError as exc:
        raise PredictionError(f"the route's calibrated forecast spec cannot be read: {exc}") from None
    if spec is None:
        return PRIOR_SPEC, (f"no calibrated forecast spec for {route} in the warehouse (materialise "
                            f"{FORECAST_CALIBRATION}): the prior constants, chosen on {PRIOR_SPEC.fitted_on}")
    return spec, f"the forecast spec {spec.source} on {spec.fitted_on}"


def check_request(setting: str, n_runs: int) -> None:
    """PredictionError where the setting or the number of runs cannot be served."""
    if setting not in PIPELINES:
        raise PredictionError(f"setting must be one of {PIPELINES}, got {setting!r}")
    if n_runs < 1:
        raise PredictionError(f"n_runs must be ≥ 1, got {n_runs}")


def check_start(route: RouteConfig, start: StartState) -> None:
    """PredictionError where the start cannot be a start of ``route``: a tactical start without lat/alt or outside
    the route's box; a pre-tactical start on a route without an origin."""
    if start.tactical:
        if start.lat_deg is None or start.alt_m is None:
            raise PredictionError("a tactical start needs lon, lat and altitude")
        if not bool(route.bbox.contains(start.lon_deg, start.lat_deg)):
            b = route.bbox
            raise PredictionError(f"start ({start.lon_deg:.4f}, {start.lat_deg:.4f}) is outside route {route.name}'s "
                                  f"bounding box lon [{b.lon_min}, {b.lon_max}] lat [{b.lat_min}, {b.lat_max}]")
    elif route.origin is None:
        raise PredictionError(f"route {route.name} has origin 'any': give a tactical start (position and altitude)")


def predict_flight(data_root, route_name: str, start: StartState, weather, *, n_runs: int = 20, seed: int = 0,
                   setting: str = MULT_POLICIES, device: str = "cpu", max_steps: int | None = None,
                   estimator: str | None = None, spec: ForecastSpec | None = None,
                   flown_track: np.ndarray | None = None) -> Forecast:
    """N stochastic runs of the chosen pipeline made into a forecast; returns the track, its spread, cluster, ETA.

    The forecast is ``pipeline.forecast.forecaster.forecast_starts`` for this one start, the code path the
    evaluation scores: ``spec`` (None = the route's calibrated spec from the warehouse, or the prior where there
    is none; ``Forecast.notes`` says which) sets every constant of its stack. Runs end on arrival, at the
    policy's point cap, or on leaving the region the policy was trained in. ``seed`` is the start's random-stream
    seed (``pipeline.forecast.forecaster.start_seed`` gives the evaluation's). ``estimator`` (None = the
    evaluation's best, ``pipeline.predict.estimators``) picks the track handed out. ``flown_track`` (optional, (n, 3)
    lon_deg, lat_deg, alt_m at the route's Δt from take-off up to the start) lets the classifier read the cluster
    off the track flown so far (``pipeline.cluster.classifier.cluster_of_start``). ``weather``: the destination's
    forecast METAR (a report string or the five features), or None where the models take none (module doc);
    ``Forecast.inputs`` says which inputs the forecast used, and a note (``inputs: …``) too where one was absent.

    :func:`load_route_models` then :func:`forecast_flight`: a caller forecasting many starts loads once."""
    check_request(setting, n_runs)
    models = load_route_models(data_root, route_name, device)
    return forecast_flight(models, start, weather, n_runs=n_runs, seed=seed, setting=setting, max_steps=max_steps,
                           estimator=estimator, spec=spec, flown_track=flown_track)


def forecast_flight(models: RouteModels, start: StartState, weather, *, n_runs: int = 20, seed: int = 0,
                    setting: str = MULT_POLICIES, max_steps: int | None = None, estimator: str | None = None,
                    spec: ForecastSpec | None = None, flown_track: np.ndarray | None = None) -> Forecast:
    """The forecast of one start from loaded models (arguments as :func:`predict_flight`'s); the cluster, its
    policy and medoid are chosen for this start among ``models``. ``models`` is only read: concurrent calls
    may share it."""
    check_request(setting, n_runs)
    route, device = models.route, models.device
    notes = []
    if spec is None:
        spec, why = models.spec.get()
        notes.append(why)
    check_start(route, start)
    choice = _estimator(models.metrics, setting, route.name, estimator)
    if weather is None:
        features = None
    else:
        features = (features_from_report(weather, start.time_s) if isinstance(weather, str)
                    else features_from_values(weather))
    clf, key, probs, policy = _cluster_and_policy(models, setting, features, start.time_s, flown_track)
    medoid = models.medoids.get(key)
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
    other = ONE_POLICY if setting == MULT_POLICIES else MULT_POLICIES
    consensus = choice.estimator == CONSENSUS
    needs_other = spec.multi_model or (consensus and spec.weight_of(MEAN_OF[other]) > 0)
    fmodels = _models(models, setting, key, policy, other if needs_other else None, medoid, spec)
    used = _used_policies(fmodels)
    for name, p in used.items():
        try:
            check_policy_inputs(p, weather=True, metar=features is not None, where=f"the {name} policy",
                                metar_hint=f"the destination METAR: give it with {METAR_FLAGS}")
        except PolicyInputError as exc:
            raise PredictionError(str(exc)) from None
    takes_metar = any(p.uses_metar for p in used.values()) or any(c in METAR_FEATURES for c in
                                                                  getattr(clf, "feature_names", ())) or (
        "metar" in getattr(clf, "inputs", ()))
    if features is not None and not takes_metar:
        notes.append("destination METAR given, but neither the classifier nor the policies were trained with it: "
                     "not used (the destination's floor is its field elevation, as in the evaluation)")
        features = None
    takes_noaa = any(p.uses_noaa for p in used.values())
    tw = None
    if takes_noaa:
        tw = models.weather.get(pd.Timestamp(start.time_s, unit="s", tz="UTC").strftime("%Y-%m"))
    used_inputs = InputSet(noaa=takes_noaa, metar=features is not None)
    if not used_inputs.complete:  # the paper's inputs go without saying
        notes.append(f"inputs: {used_inputs.describe()}")
    starts = ForecastStarts(np.array([[lon, lat, alt]]), np.array([float(start.time_s)]), np.array([elapsed]),
                            np.array([[(features or {}).get(c, np.nan) for c in METAR_FEATURES]], dtype=float),
                            np.array([key]), np.array([int(seed)], dtype=np.int64))
    try:
        fc = forecast_starts(spec, fmodels, route, starts, tw, n_runs, pipelines=(setting,), lead=setting,
                             means=[MEAN_OF[setting]] if choice.estimator == MEAN_ACTION else [],
                             consensus=consensus, medians=[setting] if choice.estimator == MEDIAN_TRACK else [],
                             max_steps=max_steps, device=device)
    except ForecastError as exc:
        raise PredictionError(f"{exc}; or ask for another spec or estimator") from None
    notes += fc.notes
    if choice.estimator == MEDIAN_TRACK:
        line = fc.medians[RUNS_OF[setting]][0]
    elif choice.estimator == MEAN_ACTION:
        line = fc.mean[MEAN_OF[setting]][0]
    elif choice.estimator == MEDOID:
        if medoid is None:
            raise PredictionError(f"estimator {MEDOID}: no medoid track for cluster {key} in the warehouse")
        line = medoid_continuation(medoid[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float),
                                   starts.xyz[0])
    else:
        line = fc.consensus[0]
    runs_weight = None
    if consensus and fc.consensus_runs_weight is not None and np.isfinite(fc.consensus_runs_weight[0]):
        runs_weight = float(fc.consensus_runs_weight[0])
    pooled = fc.pooled
    positions, lengths = _padded(starts.xyz[0], pooled.tracks)
    forecast = summarise_runs(positions, lengths, pooled.reached, start_time_s=start.time_s,
                              dt_s=route.dt_s, route=route.name, setting=setting, cluster_key=key,
                              cluster_probabilities=probs, weather=features or {}, line=line,
                              estimator=choice.estimator, estimator_reason=choice.reason)
    approached = spec.approach and spec.envelope and key in fmodels.approach_speeds
    return dataclasses.replace(forecast, ensemble=MULTI_MODEL_FORECAST if spec.multi_model else setting,
                               approach=approached, track_runs_weight=runs_weight, notes=tuple(notes),
                               time_spread=float(spec.time_spread), alt_spread=float(spec.alt_spread),
                               box_margin_deg=policy_margin_deg(policy), sampling_log_std=(
                                   float(policy.log_std.mean()) if spec.sampling_log_std is None
                                   else float(spec.sampling_log_std)),
                               configuration=getattr(policy, "meta", {}).get("configuration"), spec=spec,
                               inputs=used_inputs.describe())


def _used_policies(models: ForecastModels) -> dict[str, object]:
    """The policies the forecast rolls out, by pipeline name (and cluster key)."""
    out = {f"{MULT_POLICIES} {k}": p for k, p in models.cluster.items()}
    if models.one is not None:
        out[ONE_POLICY] = models.one
    return out


def _padded(start_xyz: np.ndarray, tracks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Runs (points after the start) as ``positions`` [R, T+1, 3] with the start first, NaN-padded, and lengths
    (steps after the start)."""
    width = 1 + max(len(t) for t in tracks)
    out = np.full((len(tracks), width, 3), np.nan)
    out[:, 0] = start_xyz
    for r, t in enumerate(tracks):
        out[r, 1:1 + len(t)] = t
    return out, np.array([len(t) for t in tracks], dtype=int)


def _models(models: RouteModels, setting: str, key: str, policy, other: str | None, medoid,
            spec: ForecastSpec) -> ForecastModels:
    """The forecaster's models for one start: the pipeline's policy, the other's where the spec pools both or the
    consensus weighs its track, the predicted cluster's medoid and approach schedule."""
    route = models.route
    policies = {setting: policy}
    if other is not None:
        try:
            policies[other] = models.policy(other, key if other == MULT_POLICIES else route.name)
        except (LakeError, FileNotFoundError) as exc:
            raise PredictionError(f"the forecast spec needs the {other} model ({exc}): ask for a spec with "
                                  "multi_model=False (--no-multi-model) and another estimator") from None
    schedules = {}
    if spec.approach and spec.envelope:
        schedule, _ = models.schedules.get().get(key, (None, ""))  # none: the forecaster notes it
        if schedule is not None:
            schedules[key] = schedule
    medoids = {} if medoid is None else {key: medoid[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)}
    return ForecastModels(cluster={key: policies[MULT_POLICIES]} if MULT_POLICIES in policies else {},
                          one=policies.get(ONE_POLICY), medoids=medoids, approach_speeds=schedules)


def _approach_schedules(wh: Warehouse, route, keys) -> dict[str, tuple[np.ndarray | None, str]]:
    """Cluster key → (the approach speed schedule of its training flights, ``pipeline.predict.approach``; or None
    and why there is none), for each of ``keys``; the route's training trajectories are read once."""
    if not keys:
        return {}
    clusters, split = wh.clusters_if_any(), wh.split_if_any()
    if clusters is None or split is None:
        why = f"the approach re-timing needs {TRAJECTORY_CLUSTERS} and {TRAIN_TEST_SPLIT} in the warehouse"
        return {k: (None, why) for k in keys}
    train = set(split.loc[split["split"] == "train", "flight_id"])
    ids_of = {k: sorted(set(clusters.loc[clusters["cluster_key"] == k, "flight_id"]) & train) for k in keys}
    every = sorted({i for ids in ids_of.values() for i in ids})
    rows = wh.read_months(ENRICHED_TRAJECTORIES, ["flight_id", "step", "lon_deg", "lat_deg", "alt_m"],
                          filters=[("flight_id", "in", every)]) if every else None
    out = {}
    for k, ids in ids_of.items():
        mine = None if rows is None or not ids else rows[rows["flight_id"].isin(ids)]
        schedule = (cluster_speed_schedule(mine, set(ids), route, SCHEDULE_EDGES_M)
                    if mine is not None and len(mine) else None)
        if schedule is None or not np.isfinite(schedule).any():
            out[k] = (None, f"cluster {k}: no training flight has {MIN_STEPS_PER_BAND} steps in any approach band "
                            f"(within {SCHEDULE_EDGES_M[-1] / 1000:g} km of {route.destination.icao})")
        else:
            out[k] = (schedule, "")
    return out
