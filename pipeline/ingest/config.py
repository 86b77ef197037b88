"""Frozen configuration of the ingest stage (paper §5.1 data preparation), with named presets."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.presets import from_registry


@dataclass(frozen=True)
class IngestConfig:
    """Thresholds for reading, splitting, cleaning, resampling and enriching surveillance data."""

    # ---- validation of raw points ----
    alt_min_m: float = -600.0
    """Lowest plausible barometric altitude (negative on high-QNH days near sea level)."""
    alt_max_m: float = 16000.0
    """Highest plausible barometric altitude (airliners stay below FL450 ≈ 13.7 km)."""
    gs_max_mps: float = 450.0
    """Highest plausible reported ground speed."""

    # ---- flight splitting (paper §5.1 "cleaning") ----
    max_gap_s: float = 600.0
    """A time gap longer than this within one aircraft starts a new flight."""
    callsign_split_gap_s: float = 120.0
    """A callsign change splits a flight only across a time gap at least this long: an aircraft tracked
    continuously in the air cannot start a new flight, and transponders often keep the previous flight's
    callsign for the first minutes after take-off. The flight takes its last callsign."""
    min_ground_s: float = 30.0
    """An on-ground run at least this long separates two flights (shorter runs are onground flicker)."""
    min_points: int = 10
    """Flights with fewer airborne points are dropped (reason ``too_few_points``)."""
    max_speed_mps: float = 350.0
    """Implied speeds above this (≈680 kt) are not flown by airliners."""
    inconsistent_jump_m: float = 5000.0
    """A flight is inconsistent if it covers more than this at an implied speed above ``max_speed_mps``
    (smaller jumps are stale-position artefacts, removed by cleaning)."""

    # ---- cleaning ----
    spike_alt_m: float = 300.0
    """A point whose altitude departs this much (≈1000 ft) from the running median is a spike."""
    spike_window_points: int = 7
    """Centred running-median window for altitude spikes (odd)."""
    smooth_window_points: int = 7
    """Centred local-quadratic smoothing window for positions/altitude before resampling (odd; 0 or 1 off).
    A local quadratic fit reproduces constant-velocity and constant-acceleration motion exactly."""

    # ---- weather ----
    grid_margin_deg: float = 1.0
    """Margin around the union of the routes' bounding boxes kept in the GFS cube."""
    regrid_step_deg: float = 0.25
    """Step of the regular lat/lon grid onto which projected (e.g. Lambert) grids are regridded."""
    grib_workers: int = 2
    """Processes decoding GRIB files in parallel (eccodes decoding dominates the GFS asset's time)."""
    grib_reader: str = "cfgrib"
    """``cfgrib`` (filter_by_keys per level type) or ``eccodes``: direct decoding of regular lat/lon GRIB2 by
    integer codes, ~6× faster, identical arrays (tested), other grids still through cfgrib."""
    weather_source: str = "gfs"
    """``gfs`` (NCEP GRIB2 in ``landing/gfs/YYYY-MM``) or ``era5`` (ECMWF GRIB1/GRIB2 in ``landing/era5/YYYY-MM``:
    t, r, u, v on pressure levels, sp and the 10 m gust ``10fg``/``i10fg``); both give the same six features."""
    ensemble: str = "control"
    """Member of ensemble GRIB files used: ``control`` (number 0), ``mean`` (average of all members) or
    ``member:N``; deterministic files satisfy ``control`` and ``mean``."""
    metar_max_age_s: float = 3 * 3600.0
    """The destination report used for a flight is at most this old at arrival."""

    # ---- quality gates ----
    dt_tolerance_s: float = 1e-6
    """Allowed deviation of trajectory time stamps from t0 + step·Δt in the blocking check."""
    max_missing_weather_fraction: float = 0.0
    """Largest allowed fraction of non-finite weather features in enriched trajectories."""

    def __post_init__(self) -> None:
        from pipeline.ingest.grib_sources import parse_ensemble, weather_source

        weather_source(self.weather_source)
        parse_ensemble(self.ensemble)

    @classmethod
    def from_preset(cls, name: str, **overrides) -> IngestConfig:
        """``paper``, ``quick`` and ``ci`` (``pipeline.presets``): ingest has no expensive knobs, so all agree."""
        return from_registry(PRESETS, name, **overrides)


PRESETS: dict[str, IngestConfig] = {"paper": IngestConfig(), "quick": IngestConfig(), "ci": IngestConfig()}
