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

FORECAST_LOG_STD = 0.7
"""Log std (normalised action units) the forecast samples its runs with away from the destination: e^0.7 ≈ 2.0
expert standard deviations per step, below the paper's e^0.9 ≈ 2.5 that the policies are trained with. Since the
runs are smoothed and flown within the envelope and the forecast's track is the consensus, the runs are there for
the corridor and the probabilistic scores, and σ is chosen by them, together with ``FORECAST_NEAR_LOG_STD`` near
the destination, for the pooled ensemble of both pipelines (``MultiModel-Forecast``), whose two policies' spread
adds to the sampling noise's (docs/decisions.md has the sweeps: one σ everywhere cannot hold the 80 % corridor
near 80 % at every M)."""
FORECAST_NEAR_LOG_STD: float | None = -0.2
"""Log std of the forecast's steps within ``FORECAST_NEAR_RADIUS_M`` of the destination (None = ``FORECAST_LOG_STD``
there too). The 80 % corridor's coverage depends on the distance to the destination, not on how far ahead the
step is: with one σ it held ~90 % of actual points within 60 km of Madrid and ~70 % beyond 100 km, the same at
every start fraction M. So the runs are sampled with less noise near the destination, where the approaches are
flown alike, and more far from it (docs/decisions.md has the sweep)."""
FORECAST_NEAR_RADIUS_M = 60_000.0
"""Radius about the destination within which ``FORECAST_NEAR_LOG_STD`` applies."""
FORECAST_NOISE_CORRELATION = 0.0
"""Step-to-step correlation ρ of the forecast's sampling noise (``pipeline.gail.rollout``; 0 = independent draws,
the paper's)."""
FORECAST_FLOOR = False
"""Whether the forecast's runs are kept above the destination's field pressure altitude (under the forecast QNH)
within 30 km of it: the terrain at the aerodrome, which the paper's environment does not model."""
MULT_POLICIES_FORECAST = "MultPolicies-Forecast"
"""MultPolicies' runs sampled with ``FORECAST_LOG_STD``: what ``pipeline.predict`` draws its corridor from."""
ONE_POLICY_FORECAST = "OnePolicy-Forecast"
"""OnePolicy's runs sampled with ``FORECAST_LOG_STD``."""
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
FORECAST_MULTI_MODEL = True
"""Whether ``pipeline.predict`` draws the forecast's corridor, altitude band and ETA interval from both pipelines'
runs pooled (``MultiModel-Forecast``: n runs of the chosen pipeline's policy and n of the other's) rather than
from the chosen pipeline's runs alone."""
FORECAST_ENVELOPE = True
"""Whether the forecast's runs and its consensus track are re-flown within an airliner's kinematic envelope
(``pipeline.predict.envelope``: ground speed, vertical rate, turn rate, and the field's pressure altitude near
the destination), the limits the evaluation's plausibility checks use."""
FORECAST_SMOOTH_POINTS = 5
"""Points of the centred moving average each forecast run is smoothed with before it is re-flown within the
envelope (1 = none); docs/decisions.md has the measurements it was chosen by."""
FORECAST_APPROACH = True
"""Whether the forecast's runs are re-timed on the approach to the predicted cluster's speed schedule
(``pipeline.predict.approach``; after the envelope, and flown within it again): the policies fly the last 20 km
faster than the flights they learnt from, so their runs arrive early (docs/decisions.md has the measurements)."""
FORECAST_TIME_SPREAD = 1.5
"""Factor on each forecast run's deviation from the runs' median number of steps (``pipeline.predict.spread``;
1 = as flown); docs/decisions.md has the measurements it was chosen by."""
FORECAST_ALT_SPREAD = 1.3
"""Factor on each forecast run's altitude deviation from the runs' median altitude at each step
(``pipeline.predict.spread``; 1 = as flown); docs/decisions.md has the measurements it was chosen by."""
CONSENSUS = "Consensus"
"""The medoid of the predicted cluster with MultPolicies' and OnePolicy's mean-action tracks aligned onto it by DTW
and averaged (``pipeline.predict.consensus``), re-timed towards the forecast runs' median arrival
(``CONSENSUS_ETA_HALF_S``) and re-flown within the envelope (one prediction)."""
CONSENSUS_WEIGHTS: tuple[tuple[str, float], ...] = ((MEDOID, 0.5), (MULT_POLICIES_MEAN, 0.35), (ONE_POLICY_MEAN, 0.15))
"""Setting → weight in the consensus; the medoid is the reference the others are aligned onto. Chosen on three
training seeds of the paper month (docs/decisions.md: the grid, and a cross-fitted check of the choice)."""
CONSENSUS_ETA_HALF_S: float | None = 1800.0
"""Remaining flight time (s) at which the consensus's arrival weighs the forecast runs' median arrival and the
medoid's equally (``pipeline.predict.consensus.timed_consensus``; None = the medoid's timing). Chosen on three
training seeds of the paper month (docs/decisions.md)."""
