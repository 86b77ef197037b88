"""Prediction runs of paper §5.1: every test flight × M × setting, ``n_runs`` rollouts each, scored.

The parts: ``starts`` (test flights, start states, actual futures), ``rolling`` (how each setting makes its
tracks), ``scoring`` (the per-run measures, in worker processes behind the rollouts). This module runs them
in order for every route and setting.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import pandas as pd
import torch

from pipeline.evaluate.config import (
    MEDIAN_OF,
    MULT_POLICIES,
    MULT_POLICIES_TRUE_CLUSTER,
    PRIOR_OF,
    EvaluationConfig,
)
from pipeline.evaluate.rolling import (
    FORECAST_FAMILY,
    PolicyBank,
    Rolled,
    available_settings,
    forecast_for,
    median_of,
    roll_setting,
    rolled_from_forecast,
    share_true_cluster_runs,
)
from pipeline.evaluate.scoring import PREDICTION_COLUMNS, ScoringQueue, SettingResult, score_setting
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet, Starts, build_starts
from pipeline.forecast.spec import ForecastSpec

__all__ = [
    "PREDICTION_COLUMNS", "EvaluationInputError", "PolicyBank", "RouteTestSet", "SettingResult", "Starts",
    "build_starts", "roll_setting", "run_evaluation", "run_setting",
]


def run_setting(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
                device: str = "cpu") -> SettingResult:
    """Roll out (or place) one setting for every start and score every run, in this process."""
    return score_setting(roll_setting(setting, test, starts, bank, weather, config, device), test, starts, config)


def route_settings(test: RouteTestSet, starts: Starts, settings: list[str], bank: PolicyBank, weather,
                   config: EvaluationConfig, device: str = "cpu", spec: ForecastSpec | None = None):
    """Yield every setting's ``Rolled`` of one route in ``settings`` order, each base's runs rolled out once:
    the forecast's settings (``FORECAST_FAMILY``) are read off one forecast of the route under ``spec`` (None =
    ``config.forecast``), made with everything they need when the first of them comes; a median-track setting of the
    paper's summarises its base's runs (rolled out here if the base was not asked for);
    ``MultPolicies-TrueCluster`` reuses ``MultPolicies``' runs when that setting came before it; the prior-spec
    settings (``PRIOR_OF``) come from a second forecast under ``config.forecast``, on the same random streams."""
    done: dict[str, Rolled] = {}  # runs kept for a median track or the true-cluster reuse
    kept = set(MEDIAN_OF.values()) | {MULT_POLICIES}
    spec = spec or config.forecast
    same = spec == config.forecast  # no calibrated spec: the prior-spec settings are the forecast's own tracks
    like_prior = [PRIOR_OF[p] for p in settings if p in PRIOR_OF]
    forecast = prior = None
    yielded: set[str] = set()
    for s in settings:
        yielded.add(s)
        if s in FORECAST_FAMILY or (s in PRIOR_OF and same):
            if forecast is None:
                forecast = forecast_for([*settings, *(like_prior if same else [])], test, starts, bank, weather,
                                        config, spec, device)
            if s in FORECAST_FAMILY:
                yield rolled_from_forecast(s, forecast, test, starts)
            else:
                yield dataclasses.replace(rolled_from_forecast(PRIOR_OF[s], forecast, test, starts), setting=s)
        elif s in PRIOR_OF:
            if prior is None:
                prior = forecast_for(like_prior, test, starts, bank, weather, config, config.forecast, device)
            yield dataclasses.replace(rolled_from_forecast(PRIOR_OF[s], prior, test, starts), setting=s)
        elif s in MEDIAN_OF:
            base = MEDIAN_OF[s]
            if base not in done:
                done[base] = roll_setting(base, test, starts, bank, weather, config, device)
            yield median_of(s, done[base], test, starts, config)
        elif s == MULT_POLICIES_TRUE_CLUSTER and MULT_POLICIES in yielded:
            yield share_true_cluster_runs(test, starts, bank, weather, config, done[MULT_POLICIES], device)
        else:
            rolled = done[s] if s in done else roll_setting(s, test, starts, bank, weather, config, device)
            if s in kept:
                done[s] = rolled
            yield rolled


def run_evaluation(tests: list[RouteTestSet], bank: PolicyBank, weather, config: EvaluationConfig,
                   device: str = "cpu", on_progress: Callable[[dict], None] | None = None,
                   specs: Mapping[str, ForecastSpec] | None = None):
    """Every route × setting; returns (predictions, metrics, skipped settings with reasons). ``specs``: route name
    → the forecast spec its forecast settings are made with (a route not in it: ``config.forecast``)."""
    settings, skipped = available_settings(bank, config.settings)
    threads_before = torch.get_num_threads()
    if config.torch_threads is not None and device == "cpu":
        torch.set_num_threads(config.torch_threads)
    results: list[SettingResult] = []
    try:
        with ScoringQueue(config, bases=frozenset({MULT_POLICIES})) as queue:
            for test in tests:
                starts = build_starts(test, config.start_fractions)
                spec = (specs or {}).get(test.route.name, config.forecast)
                for rolled in route_settings(test, starts, settings, bank, weather, config, device, spec):
                    results += _reported(queue.submit(test, starts, rolled), on_progress)
            results += _reported(queue.drain(), on_progress)
    finally:
        torch.set_num_threads(threads_before)
    if not results:
        raise EvaluationInputError(f"nothing to evaluate: settings {config.settings} skipped: {skipped}")
    predictions = pd.concat([r.predictions for r in results], ignore_index=True)
    for c in ("setting", "route", "flight_id"):
        predictions[c] = predictions[c].astype("category")
    return predictions, pd.concat([r.metrics for r in results], ignore_index=True), skipped


def _reported(done: list[SettingResult], on_progress: Callable[[dict], None] | None) -> list[SettingResult]:
    for res in done:
        if on_progress:
            route = str(res.metrics["route"].iloc[0]) if len(res.metrics) else ""
            on_progress({"route": route, "setting": res.setting, "runs": len(res.metrics),
                         "rmse_3d_m": float(res.metrics["rmse_3d_m"].mean())})
    return done
