"""Configuration of the evaluation stage (paper §5.1 protocol): one frozen dataclass and its presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from pipeline.predict.envelope import KinematicEnvelope
from pipeline.predict.settings import (
    CONSENSUS,
    CONSENSUS_ETA_HALF_S,
    CONSENSUS_WEIGHTS,
    FORECAST_ALT_SPREAD,
    FORECAST_APPROACH,
    FORECAST_ENVELOPE,
    FORECAST_FLOOR,
    FORECAST_LOG_STD,
    FORECAST_NEAR_LOG_STD,
    FORECAST_NEAR_RADIUS_M,
    FORECAST_NOISE_CORRELATION,
    FORECAST_SMOOTH_POINTS,
    FORECAST_TIME_SPREAD,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_MEDIAN,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
    ONE_POLICY_FORECAST,
    ONE_POLICY_FORECAST_MEDIAN,
    ONE_POLICY_MEAN,
    ONE_POLICY_MEDIAN,
)
from pipeline.presets import from_registry

MULT_POLICIES_BC = "MultPolicies-BC"
"""Baseline: the cluster policies' behavioural-cloning warm start (no GAIL), cluster picked by the classifier."""
ONE_POLICY_BC = "OnePolicy-BC"
"""Baseline: OnePolicy's behavioural-cloning warm start."""
MULT_POLICIES_TRUE_CLUSTER = "MultPolicies-TrueCluster"
"""Baseline: MultPolicies with the flight's true cluster (removes the classification error)."""
ANALOGUE = "Analogue"
"""Baseline: the nearest-neighbour analogue — the route's training flight whose state at some point is closest
to the start state (``pipeline.evaluate.baselines``), continued from that point, translated to start exactly
at the start state and re-timed from the start (deterministic: one run)."""
CONSTANT_VELOCITY = "ConstantVelocity"
"""Baseline: great-circle dead reckoning of the start velocity with a constant vertical rate, kept above the
destination's field elevation, until arrival, the point cap or the region's edge (deterministic: one run)."""

MEDIAN_OF: dict[str, str] = {MULT_POLICIES_MEDIAN: MULT_POLICIES, ONE_POLICY_MEDIAN: ONE_POLICY,
                             MULT_POLICIES_FORECAST_MEDIAN: MULT_POLICIES_FORECAST,
                             ONE_POLICY_FORECAST_MEDIAN: ONE_POLICY_FORECAST}
"""Median-track setting → the stochastic setting whose runs it summarises."""

ALL_SETTINGS: tuple[str, ...] = (
    MULT_POLICIES, ONE_POLICY, MULT_POLICIES_BC, ONE_POLICY_BC, MULT_POLICIES_TRUE_CLUSTER, MEDOID,
    MULT_POLICIES_MEAN, ONE_POLICY_MEAN, MULT_POLICIES_MEDIAN, ONE_POLICY_MEDIAN, ANALOGUE, CONSTANT_VELOCITY,
    MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST, MULT_POLICIES_FORECAST_MEDIAN, ONE_POLICY_FORECAST_MEDIAN,
    CONSENSUS, MULTI_MODEL_FORECAST,
)
FORECAST_SETTINGS = frozenset({MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST})
"""Policy settings whose runs are sampled with ``EvaluationConfig.forecast_log_std`` instead of the policy's own
log std: the forecast ``pipeline.predict`` hands out (their runs pooled: ``MultiModel-Forecast``)."""
MODEL_FREE_SETTINGS = frozenset({MEDOID, ANALOGUE, CONSTANT_VELOCITY})
"""Settings whose prediction is placed or extrapolated from data, not rolled out by a policy."""
CONSENSUS_MEMBERS = frozenset({MEDOID, MULT_POLICIES_MEAN, ONE_POLICY_MEAN})
"""Settings whose tracks the consensus may combine (``EvaluationConfig.consensus_weights``)."""
DETERMINISTIC_SETTINGS = frozenset({*MODEL_FREE_SETTINGS, MULT_POLICIES_MEAN, ONE_POLICY_MEAN, *MEDIAN_OF, CONSENSUS})
"""Settings with one prediction per start: the model-free baselines, the mean-action rollouts, the median
tracks and the consensus."""
STOCHASTIC_SETTINGS = frozenset(ALL_SETTINGS) - DETERMINISTIC_SETTINGS


@dataclass(frozen=True)
class EvaluationConfig:
    """Prediction runs and accuracy measures of paper §5.1–5.2."""

    start_fractions: tuple[float, ...] = (0.0, 0.2, 0.5, 0.7)
    """M: the start state is the actual state M × flight duration after t0 (paper: 0, 0.2, 0.5, 0.7)."""
    n_runs: int = 20
    """Stochastic rollouts per test flight, M and setting (paper: 20 independent experiments)."""
    max_test_flights: int | None = None
    """Cap on test flights per route (None = every test flight; the paper had 50)."""
    settings: tuple[str, ...] = ALL_SETTINGS
    """Settings to run; MultPolicies and OnePolicy are the paper's, the rest are baselines."""
    max_steps: int | None = None
    """Rollout step cap (None = the policy's own ``max_points`` − 1, paper: 1000-point trajectories)."""
    course: str = "predicted"
    """Course for ATE/CTE: 'predicted' (the paper: parallel to the predicted trajectory) or 'actual'."""
    dtw_window_steps: int | None = None
    """Sakoe–Chiba band of the DTW matching (None = unconstrained, as in the paper)."""
    rollout_batch_starts: int = 1000
    """Start states per batched rollout call (× n_runs trajectories in flight at once)."""
    rollout_compact_below: float = 0.75
    """Finished runs leave the rollout batch once fewer than this fraction of its rows are running (0 = never;
    ``pipeline.gail.rollout``). The runs are the same either way."""
    torch_threads: int | None = 1
    """Torch CPU threads while rolling out (None = leave as is). Small batched MLP steps run ~6× faster on one
    thread than on two contended ones (bench/evaluation.py); restored afterwards."""
    scoring_workers: int = 2
    """Worker processes that score a setting's runs (DTW matching, geodesy; each takes a chunk of the runs)
    while the next setting rolls out (0 = score in this process, one setting after the other). Results are the
    same either way; ``bench/evaluation.py --scoring-workers`` measures the gain."""
    analogue_horizontal_scale_m: float = 9260.0
    """Horizontal distance that counts as one unit in the analogue search (5 NM, the radar separation)."""
    analogue_vertical_scale_m: float = 304.8
    """Altitude difference that counts as one unit in the analogue search (1000 ft, the vertical separation)."""
    analogue_elapsed_scale_s: float | None = None
    """Elapsed-time difference that counts as one unit in the analogue search (None = position and altitude
    only: the same place at another time of the flight is as good an analogue)."""
    coverage_levels: tuple[float, ...] = (0.5, 0.8, 0.9)
    """Nominal levels of the central intervals whose coverage is measured (0.8 = the 10–90 % corridor)."""
    floor_radius_m: float = 30_000.0
    """Within this distance of the destination a predicted point below its field elevation counts as
    underground (the terrain floor of the plausibility check; farther out no floor is checked)."""
    floor_margin_m: float = 50.0
    """Points less than this below the floor are not counted: the aerodrome elevation is the highest point of
    the landing area, runway ends lie up to tens of metres lower, and the QNH is the forecast METAR's
    (1 hPa ≈ 8 m)."""
    max_ground_speed_mps: float = 320.0
    """Ground speed above which a predicted step counts as implausible (≈ 620 kt: beyond a subsonic airliner
    with a strong tail wind)."""
    max_vertical_rate_mps: float = 25.0
    """|Climb or descent rate| above which a predicted step counts as implausible (≈ 5,000 ft/min)."""
    max_turn_rate_deg_s: float = 6.0
    """|Turn rate| above which a predicted point counts as implausible (twice the standard-rate 3 °/s turn)."""
    min_turn_step_m: float = 50.0
    """Steps shorter than this carry no reliable course and are left out of the turn-rate check."""
    n_sample_maps: int = 4
    """Test flights drawn in the report's predicted-vs-actual maps."""
    forecast_log_std: float = FORECAST_LOG_STD
    """Log std the ``…-Forecast`` settings sample their runs with (normalised action units; the paper's
    settings keep the policy's own, e^0.9)."""
    forecast_noise_correlation: float = FORECAST_NOISE_CORRELATION
    """Step-to-step correlation of the ``…-Forecast`` settings' sampling noise (``pipeline.gail.rollout``)."""
    forecast_floor: bool = FORECAST_FLOOR
    """Keep the ``…-Forecast`` settings' runs above the field's pressure altitude under the start's forecast QNH
    within ``floor_radius_m`` of the destination."""
    forecast_envelope: bool = FORECAST_ENVELOPE
    """Re-fly the ``…-Forecast`` settings' runs and the consensus track within the airliner envelope the
    plausibility checks use (``envelope()``; ``pipeline.predict.envelope``), the floor near the destination
    included."""
    forecast_near_log_std: float | None = FORECAST_NEAR_LOG_STD
    """Log std of the ``…-Forecast`` runs' steps within ``forecast_near_radius_m`` of the destination (None = the
    same ``forecast_log_std`` everywhere)."""
    forecast_near_radius_m: float = FORECAST_NEAR_RADIUS_M
    """Radius about the destination where ``forecast_near_log_std`` applies."""
    forecast_smooth_points: int = FORECAST_SMOOTH_POINTS
    """Centred moving average (points, odd) each ``…-Forecast`` run is smoothed with before the envelope."""
    forecast_approach: bool = FORECAST_APPROACH
    """Re-time the ``…-Forecast`` settings' runs on the approach to the predicted cluster's speed schedule
    (``pipeline.predict.approach``); needs ``forecast_envelope`` (the schedule is compared with the smoothed runs'
    speeds, and the result is flown within the envelope again)."""
    forecast_time_spread: float = FORECAST_TIME_SPREAD
    """Factor on each ``…-Forecast`` run's deviation from its start's runs' median number of steps
    (``pipeline.predict.spread.timing_spread``; 1 = none); needs ``forecast_envelope`` unless 1."""
    forecast_alt_spread: float = FORECAST_ALT_SPREAD
    """Factor on each ``…-Forecast`` run's altitude deviation from its start's runs' median altitude
    (``pipeline.predict.spread.altitude_spread``; 1 = none); needs ``forecast_envelope`` unless 1."""
    consensus_weights: tuple[tuple[str, float], ...] = CONSENSUS_WEIGHTS
    """(setting, weight) of the ``Consensus`` setting's members; the medoid is the reference and must be one."""
    consensus_eta_half_s: float | None = CONSENSUS_ETA_HALF_S
    """Re-time the ``Consensus`` track towards the ``MultiModel-Forecast`` runs' median arrival, the runs weighing
    as much as the medoid's timing at this remaining flight time (s; ``pipeline.predict.consensus.timed_consensus``);
    None = the medoid's timing."""
    seed: int = 0
    """Seed of the rollout generators (each setting × route derives its own stream from it)."""

    def __post_init__(self) -> None:
        if not self.start_fractions or any(not 0.0 <= m < 1.0 for m in self.start_fractions):
            raise ValueError(f"EvaluationConfig.start_fractions must be in [0, 1), got {self.start_fractions}")
        if self.n_runs < 1:
            raise ValueError(f"EvaluationConfig.n_runs must be ≥ 1, got {self.n_runs}")
        unknown = set(self.settings) - set(ALL_SETTINGS)
        if unknown or not self.settings:
            raise ValueError(f"EvaluationConfig.settings: unknown {sorted(unknown)}; choose from {ALL_SETTINGS}")
        if not 0.0 <= self.rollout_compact_below <= 1.0:
            raise ValueError(f"EvaluationConfig.rollout_compact_below must be in [0, 1], got {self.rollout_compact_below}")
        if self.scoring_workers < 0:
            raise ValueError(f"EvaluationConfig.scoring_workers must be ≥ 0, got {self.scoring_workers}")
        if self.course not in ("predicted", "actual"):
            raise ValueError(f"EvaluationConfig.course must be 'predicted' or 'actual', got {self.course!r}")
        if not self.coverage_levels or any(not 0.0 < q < 1.0 for q in self.coverage_levels):
            raise ValueError(f"EvaluationConfig.coverage_levels must be in (0, 1), got {self.coverage_levels}")
        if min(self.analogue_horizontal_scale_m, self.analogue_vertical_scale_m,
               self.analogue_elapsed_scale_s or 1.0) <= 0:
            raise ValueError("EvaluationConfig.analogue_*_scale must be positive")
        if self.forecast_smooth_points < 1 or self.forecast_smooth_points % 2 == 0:
            raise ValueError(f"EvaluationConfig.forecast_smooth_points must be odd and ≥ 1, got {self.forecast_smooth_points}")
        if self.forecast_approach and not self.forecast_envelope:
            raise ValueError("EvaluationConfig.forecast_approach needs forecast_envelope: the approach schedule is "
                             "compared with the smoothed runs' speeds")
        if not (self.forecast_time_spread > 0 and self.forecast_alt_spread > 0):
            raise ValueError("EvaluationConfig.forecast_time_spread and forecast_alt_spread must be > 0, got "
                             f"{self.forecast_time_spread} and {self.forecast_alt_spread}")
        if (self.forecast_time_spread, self.forecast_alt_spread) != (1.0, 1.0) and not self.forecast_envelope:
            raise ValueError("EvaluationConfig.forecast_time_spread / forecast_alt_spread need forecast_envelope: the "
                             "spread runs are flown within the envelope again")
        if self.consensus_eta_half_s is not None and not self.consensus_eta_half_s > 0:
            raise ValueError(f"EvaluationConfig.consensus_eta_half_s must be > 0 or None, got {self.consensus_eta_half_s}")
        weights = tuple((str(k), float(w)) for k, w in self.consensus_weights)
        names = [k for k, _ in weights]
        if (set(names) - CONSENSUS_MEMBERS or MEDOID not in names or len(set(names)) != len(names)
                or any(w < 0 for _, w in weights) or abs(sum(w for _, w in weights) - 1.0) > 1e-9):
            raise ValueError(f"EvaluationConfig.consensus_weights: distinct settings from {sorted(CONSENSUS_MEMBERS)}, "
                             f"the medoid among them, weights ≥ 0 summing to 1; got {self.consensus_weights}")
        object.__setattr__(self, "consensus_weights", weights)
        object.__setattr__(self, "coverage_levels", tuple(float(q) for q in self.coverage_levels))
        object.__setattr__(self, "start_fractions", tuple(float(m) for m in self.start_fractions))
        object.__setattr__(self, "settings", tuple(self.settings))

    def envelope(self) -> KinematicEnvelope:
        """The kinematic envelope of the plausibility checks, which the forecast's tracks are flown within."""
        return KinematicEnvelope(self.max_ground_speed_mps, self.max_vertical_rate_mps, self.max_turn_rate_deg_s,
                                 self.min_turn_step_m)

    @classmethod
    def from_preset(cls, name: str, **overrides) -> EvaluationConfig:
        """``paper`` (every test flight, 20 runs), ``quick`` (50 flights, 10 runs) or ``ci`` (tiny)."""
        return from_registry(PRESETS, name, **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PRESETS: dict[str, EvaluationConfig] = {
    "paper": EvaluationConfig(),
    "quick": EvaluationConfig(n_runs=10, max_test_flights=50),
    "ci": EvaluationConfig(n_runs=3, max_test_flights=6, n_sample_maps=2),
}
