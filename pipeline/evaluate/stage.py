"""The evaluation stage end to end on a data lake: inputs → prediction runs → metrics → report."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from pipeline.config import RouteConfig
from pipeline.evaluate import plots
from pipeline.evaluate.classifier_table import classifier_accuracy
from pipeline.evaluate.config import (
    CONSENSUS,
    FORECAST_SETTINGS,
    MEDIAN_OF,
    MULT_POLICIES,
    MULTI_MODEL_FORECAST,
    EvaluationConfig,
)
from pipeline.evaluate.ensemble import ensemble_scores
from pipeline.evaluate.inputs import (
    LakeInputs,
    analogue_libraries,
    approach_schedules,
    load_policy_bank,
    load_test_sets,
    medoid_tracks,
)
from pipeline.evaluate.plausibility import (
    actual_plausibility,
    flight_floors_m,
    plausibility_counts,
    with_plausibility,
)
from pipeline.evaluate.report import EvaluationReport, build_report
from pipeline.evaluate.runs import run_evaluation
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet
from pipeline.forecast.spec import PRIOR_SPEC, ForecastSpec
from pipeline.lake import DataLake
from pipeline.predict.approach import MIN_STEPS_PER_BAND, missing_bands
from pipeline.warehouse import Warehouse


def route_specs(lake: DataLake, routes: list[RouteConfig]) -> dict[str, ForecastSpec]:
    """Route name → its calibrated forecast spec (``forecast_calibration``); routes without one are left out (the
    evaluation then uses ``EvaluationConfig.forecast``, the prior)."""
    wh = Warehouse(lake)
    out = {}
    for r in routes:
        spec = wh.forecast_spec_if_any(r.name)
        if spec is not None:
            out[r.name] = spec
    return out


def lake_weather(lake: DataLake, months, bank, device: str = "cpu"):
    """(the months' weather for the rollouts, or None without GRIB; the lake's inputs, ``pipeline.inputs``).

    The weather blocks are those present in every month read; each policy of ``bank`` must take no block the
    lake lacks (a policy trained with GRIB on a lake that has lost it is an error naming it: retrain it)."""
    from pipeline.gail.policy_io import PolicyInputError, check_policy_inputs
    from pipeline.gail.weather_torch import TorchWeather
    from pipeline.inputs import common_inputs

    wh = Warehouse(lake)
    inputs = common_inputs(wh, months)
    for name in ("cluster", "cluster_bc", "one", "one_bc"):
        for key, policy in getattr(bank, name).items():
            try:
                check_policy_inputs(policy, weather=inputs.inputs.noaa, metar=inputs.inputs.metar,
                                    where=f"the {name} policy {key}")
            except PolicyInputError as exc:
                raise EvaluationInputError(f"{exc} (the lake's months {', '.join(inputs.months)} have "
                                           f"{inputs.inputs.describe()}; retrain the policy)") from None
    weather = TorchWeather(wh.weather_cube(months), device) if inputs.inputs.noaa else None
    return weather, inputs


def evaluate_lake(lake: DataLake, routes: list[RouteConfig], config: EvaluationConfig, device: str = "cpu",
                  on_progress: Callable[[dict], None] | None = None, specs: dict[str, ForecastSpec] | None = None,
                  split_name: str = "test"):
    """Run every setting on every test flight; returns (predictions, metrics, skipped, inputs, ensemble):
    ``metrics`` one row per run with its plausibility counts, ``ensemble`` one row per start with the
    probabilistic scores of its runs (``add_forecast_scores``). ``specs``: route → forecast spec (None = each
    route's calibrated spec from the warehouse, ``route_specs``); ``split_name``: which held-out flights.
    Without GRIB the rollouts look up no weather (``lake_weather``)."""
    inputs = load_test_sets(lake, routes, config.max_test_flights, split_name=split_name)
    keys = sorted(inputs.clusters["cluster_key"].unique())
    bank = load_policy_bank(lake, routes, keys, medoid_tracks(inputs.trajectories, inputs.clusters), device,
                            analogues=analogue_libraries(inputs, config), approach_speeds=approach_schedules(inputs))
    weather, _ = lake_weather(lake, inputs.months, bank, device)
    specs = route_specs(lake, routes) if specs is None else specs
    preds, metrics, skipped = run_evaluation(inputs.tests, bank, weather, config, device, on_progress, specs)
    metrics, ensemble = add_forecast_scores(preds, metrics, inputs.tests, config)
    return preds, metrics, skipped, inputs, ensemble


def add_forecast_scores(predictions: pd.DataFrame, metrics: pd.DataFrame, tests: list[RouteTestSet],
                        config: EvaluationConfig) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(metrics with each run's plausibility counts, the per-start probabilistic scores) from the runs."""
    routes = {t.route.name: t.route for t in tests}
    counts = plausibility_counts(predictions, routes, config, flight_floors_m(tests))
    return with_plausibility(metrics, counts), ensemble_scores(predictions, tests, config)


def sample_maps(predictions: pd.DataFrame, inputs: LakeInputs, n_flights: int, m: float = 0.0) -> dict[str, bytes]:
    """Predicted (all runs) vs actual for the first ``n_flights`` test flights, MultPolicies at M=m."""
    setting = MULT_POLICIES if MULT_POLICIES in set(predictions["setting"]) else str(predictions["setting"].iloc[0])
    out = {}
    for test in inputs.tests:
        for fid in sorted(test.flights["flight_id"])[:n_flights]:
            runs = predictions[(predictions["setting"] == setting) & (predictions["flight_id"] == fid)
                               & np.isclose(predictions["M"], m)]
            if runs.empty:
                continue
            actual = test.trajectories[test.trajectories["flight_id"] == fid].sort_values("step")
            actual = actual[actual["time_s"] >= runs["time_s"].min() - 1e-6]
            row = test.flights.set_index("flight_id").loc[fid]
            title = (f"{fid} ({test.route.name}), {setting}, M={m:g}: true {row['true_cluster']}, "
                     f"predicted {row['predicted_cluster']}, {runs['run'].nunique()} runs")
            out[f"sample_{fid}_M{m:g}.png"] = plots.sample_map_png(actual, runs, title)
    return out


def _rolls_forecast_runs(config: EvaluationConfig, spec: ForecastSpec) -> bool:
    """Whether ``config.settings`` roll out the forecast's runs (themselves, pooled, their median tracks, or to
    time the consensus)."""
    wanted = set(config.settings)
    return bool(wanted & FORECAST_SETTINGS or MULTI_MODEL_FORECAST in wanted
                or any(MEDIAN_OF[s] in FORECAST_SETTINGS for s in wanted & set(MEDIAN_OF))
                or (CONSENSUS in wanted and spec.consensus_eta_half_s is not None))


def approach_notes(schedules: dict[str, np.ndarray], tests: list[RouteTestSet],
                   specs: dict[str, ForecastSpec] | None = None, default: ForecastSpec = PRIOR_SPEC) -> list[str]:
    """One note per predicted cluster of the test flights whose approach speed schedule lacks a band of its
    route's spec: its forecast runs keep their own timing there (``pipeline.predict.approach``), with the number of
    test flights concerned."""
    notes = []
    for test in tests:
        spec = (specs or {}).get(test.route.name, default)
        if not (spec.approach and spec.envelope):
            continue
        edges = spec.approach_edges_m
        counts = test.flights["predicted_cluster"].astype(str).value_counts()
        for key in sorted(counts.index):
            if key not in schedules:
                continue
            gaps = missing_bands(np.asarray(schedules[key], dtype=float)[:len(edges) - 1], edges)
            if gaps:
                notes.append(f"Approach re-timing: cluster {key} ({test.route.name}) has fewer than "
                             f"{MIN_STEPS_PER_BAND} training steps within {', '.join(gaps)} of the destination; the "
                             f"forecast runs of its {counts[key]} test flights keep their own timing there.")
    return notes


def consensus_timing_notes(metrics: pd.DataFrame, config: EvaluationConfig,
                           specs: dict[str, ForecastSpec] | None = None) -> list[str]:
    """A note counting the starts where the consensus kept the medoid's timing because none of the
    ``MultiModel-Forecast`` runs reached the destination (``pipeline.forecast.forecaster``)."""
    timed = {r for r in metrics["route"].astype(str).unique()
             if (specs or {}).get(r, config.forecast).consensus_eta_half_s is not None}
    if CONSENSUS not in config.settings or not timed:
        return []
    runs = metrics[(metrics["setting"].astype(str) == MULTI_MODEL_FORECAST) & metrics["route"].astype(str).isin(timed)]
    if runs.empty:
        return []
    arrived = runs.groupby(["route", "flight_id", "M"], observed=True)["reached"].any()
    n = int((~arrived).sum())
    if not n:
        return []
    return [f"Consensus timing: at {n} of {len(arrived)} starts no {MULTI_MODEL_FORECAST} run reached the "
            "destination, so the consensus kept the medoid's timing there."]


def spec_notes(tests: list[RouteTestSet], specs: dict[str, ForecastSpec] | None, config: EvaluationConfig) -> list[str]:
    """Per route, which forecast spec its forecast settings were scored with."""
    out = []
    for test in tests:
        spec = (specs or {}).get(test.route.name)
        if spec is None:
            out.append(f"Forecast spec ({test.route.name}): no calibration in the warehouse, so the forecast settings "
                       f"use the spec of the evaluation's configuration ({config.forecast.source}, chosen on "
                       f"{config.forecast.fitted_on}).")
        else:
            out.append(f"Forecast spec ({test.route.name}): {spec.source}, on {spec.fitted_on}.")
    return out


def report_for_lake(predictions: pd.DataFrame, metrics: pd.DataFrame, skipped: dict[str, str], inputs: LakeInputs,
                    config: EvaluationConfig, ensemble: pd.DataFrame | None = None,
                    specs: dict[str, ForecastSpec] | None = None,
                    calibration: dict[str, dict] | None = None, lake_inputs=None) -> EvaluationReport:
    """The report with the cluster map, sample maps and notes on skipped settings, the forecast specs and the
    classifier, and the routes' forecast calibration records (``calibration``); ``lake_inputs``
    (``pipeline.inputs.common_inputs`` of the months read) gives the line near the top saying which inputs were
    absent, and a note per absent one."""
    train_ids = set(inputs.clusters["flight_id"])
    cmap = plots.cluster_map_png(inputs.trajectories[inputs.trajectories["flight_id"].isin(train_ids)],
                                 inputs.clusters, inputs.tests[0].route.bbox)
    notes = [f"Setting {s} not run: {why}." for s, why in skipped.items()]
    if lake_inputs is not None:
        notes += [f"Inputs: {n}." for n in lake_inputs.notes()]
        if not lake_inputs.inputs.metar:
            notes.append("Ground floor: without METAR there is no destination QNH, so the destination's floor is its "
                         "field elevation (not its field pressure altitude), in the forecast and in the plausibility "
                         "counts.")
    notes += [f"Route {r} not evaluated: {why}." for r, why in inputs.skipped_routes.items()]
    if _rolls_forecast_runs(config, config.forecast):
        notes += approach_notes(approach_schedules(inputs), inputs.tests, specs, config.forecast)
    notes += consensus_timing_notes(metrics, config, specs)
    notes += spec_notes(inputs.tests, specs, config)
    if inputs.cluster_names:
        notes.append("Clusters: " + "; ".join(f"{k} = {v}" for k, v in sorted(inputs.cluster_names.items())) + ".")
    for test in inputs.tests:
        acc = float((test.flights["predicted_cluster"] == test.flights["true_cluster"]).mean())
        notes.append(f"{test.route.name}: classifier picked the true cluster for {100 * acc:.0f} % of the "
                     f"{len(test.flights)} test flights (paper: 97.6 % mean accuracy).")
    return build_report(metrics, sample_maps=sample_maps(predictions, inputs, config.n_sample_maps),
                        cluster_map=cmap, notes=notes, ensemble=ensemble,
                        plausibility_reference=actual_plausibility(inputs.tests, config),
                        calibration=calibration, classifier=classifier_accuracy(inputs.tests, config.start_fractions),
                        inputs=None if lake_inputs is None else f"inputs: {lake_inputs.inputs.describe()}")
