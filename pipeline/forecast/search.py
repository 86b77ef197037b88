"""What the forecast's calibration searches (``pipeline.forecast.calibrate``): candidates of each constant, and when
a route is too small to calibrate. One per preset, in ``pipeline.evaluate.config.EvaluationConfig.calibration``."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CalibrationConfig:
    """The search: candidates of each constant, and when a route is too small to calibrate."""

    min_flights: int = 5
    """Fewer calibration flights than this: the route keeps the prior spec (the record says so)."""
    level: float = 0.8
    """Nominal level of the intervals whose coverage the spread factors are chosen by (the 10–90 % corridor)."""
    log_std_offsets: tuple[float, ...] = (-0.3, 0.0, 0.3)
    """Candidates of ``sampling_log_std``: the prior's plus these (normalised action units)."""
    near_log_std_offsets: tuple[float, ...] = (-0.3, 0.0, 0.3)
    """Candidates of ``near_log_std``: the prior's plus these."""
    approach_radii_m: tuple[float, ...] = (0.0, 10_000.0, 20_000.0, 30_000.0, 40_000.0)
    """Candidates of ``approach_radius_m`` (0 = no approach re-timing)."""
    time_spreads: tuple[float, ...] = (1.0, 1.25, 1.5, 2.0, 2.5)
    alt_spreads: tuple[float, ...] = (1.0, 1.15, 1.3, 1.6, 2.0)
    medoid_weights: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0)
    """Candidates of the medoid's weight in the consensus."""
    mult_shares: tuple[float, ...] = (0.0, 0.5, 0.7, 1.0)
    """Candidates of MultPolicies' mean-action track's share of the rest of the weight (OnePolicy's gets the rest)."""
    eta_half_s: tuple[float | None, ...] = (None, 900.0, 1800.0, 3600.0)
    """Candidates of ``consensus_eta_half_s`` (None = the medoid's timing)."""

    def __post_init__(self) -> None:
        if self.min_flights < 1:
            raise ValueError(f"CalibrationConfig.min_flights must be ≥ 1, got {self.min_flights}")
        if not 0 < self.level < 1:
            raise ValueError(f"CalibrationConfig.level must be in (0, 1), got {self.level}")


CI_SEARCH = CalibrationConfig(min_flights=3, log_std_offsets=(0.0, 0.3), near_log_std_offsets=(0.0, -0.3),
                              approach_radii_m=(0.0, 20_000.0), time_spreads=(1.0, 1.5), alt_spreads=(1.0, 1.3),
                              medoid_weights=(0.5, 1.0), mult_shares=(0.7,), eta_half_s=(None, 1800.0))
"""The ``ci`` preset's search: two candidates per constant, so a tiny world calibrates in seconds."""
