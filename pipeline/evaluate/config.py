"""Configuration of the evaluation stage (paper §5.1 protocol): one frozen dataclass and its presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from pipeline.forecast.search import CI_SEARCH, CalibrationConfig
from pipeline.forecast.spec import PRIOR_SPEC, ForecastSpec
from pipeline.predict.settings import (
    CONSENSUS,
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

CONSENSUS_PRIOR = "Consensus-Prior"
"""The consensus made with the prior forecast spec (``EvaluationConfig.forecast``) instead of the route's calibrated
one: the hand-chosen constants scored beside the calibrated ones on the same flights and random streams."""
MULTI_MODEL_FORECAST_PRIOR = "MultiModel-Forecast-Prior"
"""``MultiModel-Forecast`` made with the prior forecast spec (the runs' corridor and ETA interval before
calibration)."""
PRIOR_OF: dict[str, str] = {CONSENSUS_PRIOR: CONSENSUS, MULTI_MODEL_FORECAST_PRIOR: MULTI_MODEL_FORECAST}
"""Prior-spec setting → the setting it is made like."""

MEDIAN_OF: dict[str, str] = {MULT_POLICIES_MEDIAN: MULT_POLICIES, ONE_POLICY_MEDIAN: ONE_POLICY,
                             MULT_POLICIES_FORECAST_MEDIAN: MULT_POLICIES_FORECAST,
                             ONE_POLICY_FORECAST_MEDIAN: ONE_POLICY_FORECAST}
"""Median-track setting → the stochastic setting whose runs it summarises."""

ALL_SETTINGS: tuple[str, ...] = (
    MULT_POLICIES, ONE_POLICY, MULT_POLICIES_BC, ONE_POLICY_BC, MULT_POLICIES_TRUE_CLUSTER, MEDOID,
    MULT_POLICIES_MEAN, ONE_POLICY_MEAN, MULT_POLICIES_MEDIAN, ONE_POLICY_MEDIAN, ANALOGUE, CONSTANT_VELOCITY,
    MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST, MULT_POLICIES_FORECAST_MEDIAN, ONE_POLICY_FORECAST_MEDIAN,
    CONSENSUS, MULTI_MODEL_FORECAST, CONSENSUS_PRIOR, MULTI_MODEL_FORECAST_PRIOR,
)
FORECAST_SETTINGS = frozenset({MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST})
"""Policy settings whose runs are the forecast's (``pipeline.forecast``: sampled with the spec's noise instead of
the policy's own log std, post-processed by its stack; pooled: ``MultiModel-Forecast``)."""
MODEL_FREE_SETTINGS = frozenset({MEDOID, ANALOGUE, CONSTANT_VELOCITY})
"""Settings whose prediction is placed or extrapolated from data, not rolled out by a policy."""
DETERMINISTIC_SETTINGS = frozenset({*MODEL_FREE_SETTINGS, MULT_POLICIES_MEAN, ONE_POLICY_MEAN, *MEDIAN_OF, CONSENSUS,
                                    CONSENSUS_PRIOR})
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
    """Radius of the aerodromes' floors in the plausibility check's ground floor (``pipeline.forecast.ground``):
    within it of the destination a predicted point below its field pressure altitude counts as underground,
    within it of the origin one below the origin's field elevation; farther out one below sea level (there is
    no terrain model)."""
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
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    """The forecast calibration's search on the calibration flights (``pipeline.forecast.calibrate``)."""
    forecast: ForecastSpec = PRIOR_SPEC
    """The forecast spec the forecast settings (``pipeline.evaluate.rolling.FORECAST_FAMILY``) are made with where
    the route has no calibrated one (``pipeline.forecast.spec``; the evaluation stage passes each route's
    calibrated spec)."""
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
        if isinstance(self.calibration, dict):
            object.__setattr__(self, "calibration", CalibrationConfig(**self.calibration))
        if isinstance(self.forecast, dict):
            object.__setattr__(self, "forecast", ForecastSpec.from_dict(self.forecast, "EvaluationConfig.forecast"))
        if not isinstance(self.forecast, ForecastSpec):
            raise ValueError(f"EvaluationConfig.forecast must be a ForecastSpec, got {type(self.forecast).__name__}")
        object.__setattr__(self, "coverage_levels", tuple(float(q) for q in self.coverage_levels))
        object.__setattr__(self, "start_fractions", tuple(float(m) for m in self.start_fractions))
        object.__setattr__(self, "settings", tuple(self.settings))

    @classmethod
    def from_preset(cls, name: str, **overrides) -> EvaluationConfig:
        """``paper`` (every test flight, 20 runs), ``quick`` (50 flights, 10 runs) or ``ci`` (tiny)."""
        return from_registry(PRESETS, name, **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PRESETS: dict[str, EvaluationConfig] = {
    "paper": EvaluationConfig(),
    "quick": EvaluationConfig(n_runs=10, max_test_flights=50),
    "ci": EvaluationConfig(n_runs=3, max_test_flights=6, n_sample_maps=2, calibration=CI_SEARCH),
}
