"""Prediction runs of paper §5.1: every test flight × M × setting, ``n_runs`` rollouts each, scored.

The parts: ``starts`` (test flights, start states, actual futures), ``rolling`` (how each setting makes its
tracks), ``scoring`` (the per-run measures, in worker processes behind the rollouts). This module runs them
in order for every route and setting.
"""

from __future__ import annotations

from collections.abc import Callable

import pandas as pd
import torch

from pipeline.evaluate.config import (
    CONSENSUS,
    MEDIAN_OF,
    MULT_POLICIES,
    MULT_POLICIES_TRUE_CLUSTER,
    MULTI_MODEL_FORECAST,
    EvaluationConfig,
)
from pipeline.evaluate.rolling import (
    PolicyBank,
    Rolled,
    available_settings,
    consensus_of,
    median_of,
    pooled_of,
    roll_setting,
    share_true_cluster_runs,
)
from pipeline.evaluate.scoring import PREDICTION_COLUMNS, ScoringQueue, SettingResult, score_setting
from pipeline.evaluate.starts import EvaluationInputError, RouteTestSet, Starts, build_starts
from pipeline.predict.settings import MULTI_MODEL_MEMBERS

__all__ = [
    "PREDICTION_COLUMNS", "EvaluationInputError", "PolicyBank", "RouteTestSet", "SettingResult", "Starts",
    "build_starts", "roll_setting", "run_evaluation", "run_setting",
]


def run_setting(setting: str, test: RouteTestSet, starts: Starts, bank: PolicyBank, weather, config: EvaluationConfig,
                device: str = "cpu") -> SettingResult:
    """Roll out (or place) one setting for every start and score every run, in this process."""
    return score_setting(roll_setting(setting, test, starts, bank, weather, config, device), test, starts, config)


def route_settings(test: RouteTestSet, starts: Starts, settings: list[str], bank: PolicyBank, weather,
                   config: EvaluationConfig, device: str = "cpu"):
    """Yield every setting's ``Rolled`` of one route in ``settings`` order, each base's runs rolled out once:
    a median-track setting summarises its base's runs (rolled out here if the base was not asked for),
    ``MultPolicies-TrueCluster`` reuses ``MultPolicies``' runs when that setting came before it, and the
    consensus and the multi-model ensemble combine their members' tracks (rolled out here if they were not asked
    for), and the consensus is re-timed by the multi-model ensemble's runs when ``config.consensus_eta_half_s``. A
    setting rolled out earlier for another is not rolled out again (the rollouts are seeded per setting)."""
    done: dict[str, Rolled] = {}  # runs kept for a median track, the true-cluster reuse or a combination
    members = [m for m, _ in config.consensus_weights]
    kept = set(MEDIAN_OF.values()) | {MULT_POLICIES}
    kept |= set(members) if CONSENSUS in settings else set()
    timed = CONSENSUS in settings and config.consensus_eta_half_s is not None
    kept |= set(MULTI_MODEL_MEMBERS) if MULTI_MODEL_FORECAST in settings or timed else set()
    yielded: set[str] = set()
    for s in settings:
        yielded.add(s)
        if s in MEDIAN_OF:
            base = MEDIAN_OF[s]
            if base not in done:
                done[base] = roll_setting(base, test, starts, bank, weather, config, device)
            yield median_of(s, done[base], test, starts, config)
        elif s == MULT_POLICIES_TRUE_CLUSTER and MULT_POLICIES in yielded:
            yield share_true_cluster_runs(test, starts, bank, weather, config, done[MULT_POLICIES], device)
        elif s == CONSENSUS:
            for m in [*members, *(MULTI_MODEL_MEMBERS if timed else ())]:
                if m not in done:
                    done[m] = roll_setting(m, test, starts, bank, weather, config, device)
            timing = pooled_of({m: done[m] for m in MULTI_MODEL_MEMBERS}) if timed else None
            yield consensus_of({m: done[m] for m in members}, test, starts, config, timing)
        elif s == MULTI_MODEL_FORECAST:
            for m in MULTI_MODEL_MEMBERS:
                if m not in done:
                    done[m] = roll_setting(m, test, starts, bank, weather, config, device)
            yield pooled_of({m: done[m] for m in MULTI_MODEL_MEMBERS})
        else:
            rolled = done[s] if s in done else roll_setting(s, test, starts, bank, weather, config, device)
            if s in kept:
                done[s] = rolled
            yield rolled


def run_evaluation(tests: list[RouteTestSet], bank: PolicyBank, weather, config: EvaluationConfig,
                   device: str = "cpu", on_progress: Callable[[dict], None] | None = None):
    """Every route × setting; returns (predictions, metrics, skipped settings with reasons)."""
    settings, skipped = available_settings(bank, config.settings)
    threads_before = torch.get_num_threads()
    if config.torch_threads is not None and device == "cpu":
        torch.set_num_threads(config.torch_threads)
    results: list[SettingResult] = []
    try:
        with ScoringQueue(config, bases=frozenset({MULT_POLICIES})) as queue:
            for test in tests:
                starts = build_starts(test, config.start_fractions)
                for rolled in route_settings(test, starts, settings, bank, weather, config, device):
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
