"""Every constant of the forecast's post-processing stack, frozen and serialisable.

The forecast (``pipeline.forecast.forecaster``) turns a policy's stochastic runs into what a user gets: runs
sampled with less noise than the paper's e^0.9 (and less again near the destination), smoothed and re-flown
within an airliner's envelope above the ground, re-timed on the approach to the predicted cluster's speed
schedule, spread about their median in time and altitude, pooled over both pipelines, and a single track (the
consensus of the medoid and the mean-action tracks, re-timed towards the runs' median arrival). ``ForecastSpec``
holds every number of that stack. The defaults are the prior: the values chosen on the synthetic paper month
(docs/decisions.md has the sweeps); the ``forecast_calibration`` stage fits them per route on the route's own
calibration flights and writes the result, which the evaluation scores and ``pipeline.predict`` loads.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from pipeline.predict.approach import BAND_WIDTH_M, SCHEDULE_EDGES_M
from pipeline.predict.envelope import KinematicEnvelope
from pipeline.predict.settings import MEDOID, MULT_POLICIES_MEAN, ONE_POLICY_MEAN

CONSENSUS_MEMBERS = frozenset({MEDOID, MULT_POLICIES_MEAN, ONE_POLICY_MEAN})
"""Tracks the consensus may combine: the predicted cluster's medoid (the reference) and the mean-action tracks."""
APPROACH_BAND_M = BAND_WIDTH_M
"""Width of the bands of distance to go the approach speeds are compared in (``pipeline.predict.approach``)."""
APPROACH_MAX_RADIUS_M = SCHEDULE_EDGES_M[-1]
"""Outer edge of the widest approach re-timing a spec may ask for (the schedules are stored out to it)."""
PRIOR = "prior"
"""``ForecastSpec.source`` of the defaults (chosen on the synthetic paper month, not on the route)."""
CALIBRATED = "calibrated"
"""``ForecastSpec.source`` of a spec fitted on the route's calibration flights."""


class ForecastSpecError(ValueError):
    """A forecast spec that cannot be used; the message names the field."""


@dataclass(frozen=True)
class ForecastSpec:
    """The forecast's constants, each with its unit; the defaults are the prior (module doc)."""

    sampling_log_std: float | None = 0.7
    """Log std (normalised action units) the runs are sampled with away from the destination: e^0.7 ≈ 2.0 expert
    standard deviations per step, below the paper's e^0.9 that the policies are trained with (None = each policy's
    own log std, the paper's sampling; ``near_log_std`` then does not apply)."""
    near_log_std: float | None = -0.2
    """Log std of the runs' steps within ``near_radius_m`` of the destination (None = ``sampling_log_std`` there
    too): the approaches are flown alike, so less noise there holds the corridor near nominal at every M."""
    near_radius_m: float = 60_000.0
    """Radius about the destination (m) where ``near_log_std`` applies."""
    noise_correlation: float = 0.0
    """Step-to-step correlation ρ of the sampling noise (AR(1); 0 = independent draws, the paper's)."""
    smooth_points: int = 5
    """Centred moving average (points, odd; 1 = none) each run is smoothed with before the envelope."""
    envelope: bool = True
    """Re-fly the runs and the single track within ``limits`` (``pipeline.predict.envelope``)."""
    limits: KinematicEnvelope = field(default_factory=KinematicEnvelope)
    """Ground speed, vertical rate and turn rate an airliner respects (the evaluation's plausibility limits)."""
    ground_floor: bool = True
    """Keep every run and track point above the ground floor (``pipeline.forecast.ground``): the aerodromes'
    field (pressure) altitude near them, sea level elsewhere; in the rollout and in the envelope."""
    floor_radius_m: float = 30_000.0
    """Radius about each aerodrome (m) within which its field elevation is the floor."""
    approach: bool = True
    """Re-time the runs on the approach to the predicted cluster's speed schedule (needs ``envelope``)."""
    approach_radius_m: float = 20_000.0
    """Outer edge (m) of the approach re-timing, a multiple of ``APPROACH_BAND_M`` up to ``APPROACH_MAX_RADIUS_M``:
    the policies fly the last ~20 km faster than the flights they learnt from."""
    time_spread: float = 1.5
    """Factor on each run's deviation from its start's runs' median number of steps (1 = as flown)."""
    alt_spread: float = 1.3
    """Factor on each run's altitude deviation from its start's runs' median altitude (1 = as flown)."""
    multi_model: bool = True
    """Pool both pipelines' runs (MultPolicies' and OnePolicy's) into the ensemble the corridor and the ETA
    interval come from (``MultiModel-Forecast``)."""
    consensus_weights: tuple[tuple[str, float], ...] = ((MEDOID, 0.5), (MULT_POLICIES_MEAN, 0.35),
                                                         (ONE_POLICY_MEAN, 0.15))
    """(track, weight) of the consensus: the medoid is the reference the others are aligned onto by DTW."""
    consensus_eta_half_s: float | None = 1800.0
    """Remaining flight time (s) at which the consensus's arrival weighs the runs' median arrival and the
    medoid's equally (None = the medoid's timing)."""
    source: str = PRIOR
    """``prior`` (the defaults) or ``calibrated`` (fitted on a route's calibration flights)."""
    fitted_on: str = "the synthetic paper month (LEBL→LEMD, April 2016 world): docs/decisions.md"
    """What the values were chosen on, in words."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str):
            raise ForecastSpecError(f"ForecastSpec.{name}: {why}, got {getattr(self, name)!r}")

        if not isinstance(self.limits, KinematicEnvelope):
            object.__setattr__(self, "limits", KinematicEnvelope(**dict(self.limits)))
        if self.near_radius_m <= 0:
            bad("near_radius_m", "must be > 0")
        if not 0.0 <= self.noise_correlation < 1.0:
            bad("noise_correlation", "must be in [0, 1)")
        if int(self.smooth_points) != self.smooth_points or self.smooth_points < 1 or self.smooth_points % 2 == 0:
            bad("smooth_points", "must be an odd integer ≥ 1")
        if self.floor_radius_m <= 0:
            bad("floor_radius_m", "must be > 0")
        n_bands = self.approach_radius_m / APPROACH_BAND_M
        if not (1 <= n_bands <= APPROACH_MAX_RADIUS_M / APPROACH_BAND_M and n_bands == int(n_bands)):
            bad("approach_radius_m", f"must be a multiple of {APPROACH_BAND_M:g} m up to {APPROACH_MAX_RADIUS_M:g} m")
        if self.approach and not self.envelope:
            bad("approach", "needs envelope=True (the schedule is compared with the smoothed runs' speeds)")
        if not (self.time_spread > 0 and self.alt_spread > 0):
            bad("time_spread", f"and alt_spread must be > 0 (alt_spread={self.alt_spread})")
        if (self.time_spread, self.alt_spread) != (1.0, 1.0) and not self.envelope:
            bad("time_spread", "and alt_spread other than 1 need envelope=True (the spread runs are flown again)")
        if self.consensus_eta_half_s is not None and not self.consensus_eta_half_s > 0:
            bad("consensus_eta_half_s", "must be > 0 or None")
        weights = tuple((str(k), float(w)) for k, w in self.consensus_weights)
        names = [k for k, _ in weights]
        if (set(names) - CONSENSUS_MEMBERS or MEDOID not in names or len(set(names)) != len(names)
                or any(w < 0 for _, w in weights) or abs(sum(w for _, w in weights) - 1.0) > 1e-9):
            bad("consensus_weights", f"needs distinct tracks from {sorted(CONSENSUS_MEMBERS)}, the medoid among "
                                     "them, weights ≥ 0 summing to 1")
        if self.source not in (PRIOR, CALIBRATED):
            bad("source", f"must be {PRIOR!r} or {CALIBRATED!r}")
        object.__setattr__(self, "consensus_weights", weights)
        object.__setattr__(self, "smooth_points", int(self.smooth_points))

    @property
    def approach_edges_m(self) -> tuple[float, ...]:
        """Band edges (m) of the approach re-timing: every ``APPROACH_BAND_M`` out to ``approach_radius_m``."""
        n = int(round(self.approach_radius_m / APPROACH_BAND_M))
        return tuple(APPROACH_BAND_M * k for k in range(n + 1))

    @property
    def spread(self) -> bool:
        return (self.time_spread, self.alt_spread) != (1.0, 1.0)

    def weight_of(self, track: str) -> float:
        return dict(self.consensus_weights).get(track, 0.0)

    def replace(self, **changes) -> ForecastSpec:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["consensus_weights"] = [list(kv) for kv in self.consensus_weights]
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, values: dict, where: str = "forecast spec") -> ForecastSpec:
        """The spec written by ``to_dict``; an unknown or missing field is an error naming ``where``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ForecastSpecError(f"{where}: unknown fields {unknown}; known: {sorted(names)}")
        kw = dict(values)
        if "consensus_weights" in kw:
            kw["consensus_weights"] = tuple((str(k), float(w)) for k, w in kw["consensus_weights"])
        if isinstance(kw.get("limits"), dict):
            kw["limits"] = KinematicEnvelope(**kw["limits"])
        try:
            return cls(**kw)
        except (TypeError, ForecastSpecError) as exc:
            raise ForecastSpecError(f"{where}: {exc}") from None

    @classmethod
    def from_json(cls, text: str, where: str = "forecast spec") -> ForecastSpec:
        try:
            values = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ForecastSpecError(f"{where}: not JSON ({exc})") from None
        if not isinstance(values, dict):
            raise ForecastSpecError(f"{where}: expected a JSON object, got {type(values).__name__}")
        return cls.from_dict(values, where)


PRIOR_SPEC = ForecastSpec()
"""The defaults: the prior of the calibration and the fallback of a route too small to calibrate."""

STAGES: dict[str, dict] = {
    "lower noise": {"sampling_log_std": None, "near_log_std": None},
    "near-destination noise": {"near_log_std": None},
    "smoothing": {"smooth_points": 1},
    "envelope": {"envelope": False, "approach": False, "time_spread": 1.0, "alt_spread": 1.0},
    "approach re-timing": {"approach": False},
    "spread": {"time_spread": 1.0, "alt_spread": 1.0},
    "multi-model pooling": {"multi_model": False},
    "consensus re-timing": {"consensus_eta_half_s": None},
}
"""Each stage of the stack and the changes that switch it off (the ablation); ``sampling_log_std`` None = the
policy's own log std (the paper's); the envelope takes the stages that need it with it. The ground floor is not
a stage: no forecast goes below the ground."""
