"""The two prediction pipelines of the paper (§5.1), by the names the evaluation and the report use."""

from __future__ import annotations

MULT_POLICIES = "MultPolicies"
"""The pipeline: the classifier picks the cluster, that cluster's GAIL policy predicts (paper §5.1 (a))."""
ONE_POLICY = "OnePolicy"
"""One GAIL policy for all flights, with the five METAR features as extra inputs (paper §5.1 (b))."""

PIPELINES: tuple[str, ...] = (MULT_POLICIES, ONE_POLICY)

MEDOID = "Medoid"
"""Baseline: the predicted cluster's medoid trajectory after its point nearest the start state (not shifted:
its first point follows the medoid, not the start state), re-timed from the start time (deterministic: one
run)."""
MULT_POLICIES_MEAN = "MultPolicies-MeanAction"
"""MultPolicies rolled out with the mean action (no sampling; one run). The paper samples every step from its
Gaussian; this separates what the policy learned from the sampling noise."""
ONE_POLICY_MEAN = "OnePolicy-MeanAction"
"""OnePolicy rolled out with the mean action (one run)."""
MULT_POLICIES_MEDIAN = "MultPolicies-MedianTrack"
"""The per-step median of MultPolicies' n_runs stochastic runs (arrived runs held at their last point, cut at the
median run length), scored as one prediction."""
ONE_POLICY_MEDIAN = "OnePolicy-MedianTrack"
"""The per-step median track of OnePolicy's runs (one prediction)."""

MULT_POLICIES_FORECAST = "MultPolicies-Forecast"
"""MultPolicies' runs made by the forecast (``pipeline.forecast``: the spec's sampling noise and post-processing)."""
ONE_POLICY_FORECAST = "OnePolicy-Forecast"
"""OnePolicy's runs made by the forecast."""
MULT_POLICIES_FORECAST_MEDIAN = "MultPolicies-Forecast-MedianTrack"
"""The per-step median track of ``MultPolicies-Forecast``'s runs (one prediction)."""
ONE_POLICY_FORECAST_MEDIAN = "OnePolicy-Forecast-MedianTrack"
"""The per-step median track of ``OnePolicy-Forecast``'s runs (one prediction)."""
MULTI_MODEL_FORECAST = "MultiModel-Forecast"
"""``MultPolicies-Forecast``'s and ``OnePolicy-Forecast``'s runs of a start pooled into one ensemble (twice the runs):
a multi-model ensemble of the two pipelines, what ``pipeline.predict`` draws its corridor from. The two policies
err differently (one was trained on the predicted cluster's flights, the other on all of them with the METAR
inputs), so their pooled runs cover what either misses; docs/decisions.md has the measurements."""
MULTI_MODEL_MEMBERS: tuple[str, ...] = (MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST)
"""The settings whose runs ``MultiModel-Forecast`` pools, in run order."""
CONSENSUS = "Consensus"
"""The medoid of the predicted cluster with MultPolicies' and OnePolicy's mean-action tracks aligned onto it by DTW
and averaged (``pipeline.predict.consensus``), re-timed towards the forecast runs' median arrival
(``ForecastSpec.consensus_eta_half_s``) and re-flown within the envelope (one prediction)."""
