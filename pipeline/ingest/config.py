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
    """Implied speeds above this (≈680 kt) are not flown by airliners: the repair's absolute speed limit."""

    # ---- point repair (pipeline.ingest.repair: the kinematics of an aircraft, at any sampling interval) ----
    repair_speed_ratio: float = 1.15
    """A leg may imply at most this times the reference speed (reported ground speed, or the running median of
    the leg speeds) plus ``repair_speed_margin_mps``: timestamp jitter that makes a 230 m/s cruise look like
    290 m/s or more is caught, an aircraft's own accelerations (≤ 3 m/s² at take-off) are not."""
    repair_speed_margin_mps: float = 15.0
    """Added to the relative speed limit (slow legs, turns, a reported speed that lags)."""
    repair_min_speed_ratio: float = 0.5
    """A leg must imply at least this times the lower reference speed, less ``repair_speed_margin_mps``: a
    stretch whose positions run ahead of its times (a shift to later) joins the rest of the track too slowly.
    A chord through a half turn within one leg keeps 2/π ≈ 0.64 of the speed flown."""
    repair_position_tolerance_m: float = 200.0
    """Distance any leg may exceed its speed limit by: position noise of both ends (radar plots σ ≈ 50–100 m)."""
    max_turn_rate_deg_s: float = 5.0
    """Fastest turn an aircraft flies (standard rate is 3 °/s; slow aircraft at 25–30° of bank reach 5 °/s):
    a leg's direction may differ from the course at its ends by half the turn it allows over its Δt."""
    repair_course_tolerance_deg: float = 30.0
    """Added to the course limit (course noise of short legs, crab angle against a reported heading)."""
    max_vertical_rate_mps: float = 40.0
    """Largest vertical rate a leg may imply (≈ 7,900 ft/min; airliners stay below 6,000 ft/min)."""
    repair_altitude_tolerance_m: float = 30.0
    """Altitude change any leg may exceed its vertical limit by: the 25 ft (ADS-B) or 100 ft (Mode C) encoding
    of both ends and pressure-altitude noise; an altitude error of a few hundred feet is not within it."""
    repair_reference_window_points: int = 7
    """Centred running-median window over the leg speeds that gives a point its reference speed (odd)."""
    max_repaired_fraction: float = 0.6
    """A segment whose repair drops more than this fraction of its points, or one run of points spanning more
    than ``max_gap_s``, is not the track of one flying aircraft (reason ``inconsistent_speed``): no chain of
    consistent points holds even 40 % of it, or it holds two incompatible tracks. Otherwise what remains is a
    flight: two receivers' or two records' interleaved copies of one arrival keep one consistent chain (half
    the points), a time-shifted stretch of a few minutes goes and the rest stays."""

    # ---- not-a-flight segments (parked, taxiing, post-landing transponders) ----
    stationary_radius_m: float = 300.0
    """A segment whose points (90th percentile) stay within this distance of their median position and whose
    speed is at most ``taxi_max_gs_mps`` is a transponder standing still (reason ``stationary``, or
    ``implausible_altitude_on_ground`` when it reports an altitude no aircraft on that ground has)."""
    taxi_max_gs_mps: float = 20.0
    """Ground speeds at or below this (≈39 kt) are taxi speeds: no airliner flies that slowly. A moving segment
    this slow is ``taxi``; slow points at the head or tail of a flight are split off as their own segment
    (transponders that report "airborne" while taxiing)."""
    ground_dwell_s: float = 120.0
    """A run of points at least this long, slower than ``ground_dwell_max_gs_mps`` and at one level, is time on
    the ground and becomes a segment of its own, even where the feed has no on-ground flag (a landing and the
    next take-off are then two segments). A roll-out from that speed to taxi speed takes 30–40 s."""
    ground_dwell_max_gs_mps: float = 50.0
    """Below this (≈ 97 kt) no airliner flies level for minutes."""
    airport_vicinity_m: float = 6000.0
    """A standing segment within this distance of a configured airport's reference point is judged against
    that airport's field elevation."""
    ground_alt_tolerance_m: float = 300.0
    """Pressure altitude on the ground may differ this much from the field elevation (≈ 8.4 m per hPa:
    ±36 hPa from standard). A standing transponder outside it (missing, stuck at cruise, far off) is
    ``implausible_altitude_on_ground``; a landing's last points may lie this far below the field."""
    post_landing_window_s: float = 1800.0
    """A slow or standing segment that starts within this time after the same aircraft's landing at a
    configured airport is ``post_landing_taxi``."""

    # ---- landing detection (a flight ends with a landing when its own final descent says so) ----
    landing_max_distance_m: float = 10000.0
    """The last airborne point lies within this distance of the airport's reference point. Generous on
    purpose: thresholds of 3–4 km runways lie 5–6 km from the reference point at large airports."""
    ground_roll_alt_m: float = 15.0
    """A kept landing's trailing points within this of its final altitude are at ground level; among them, the
    roll-out (``ground_roll_speed_ratio``) is not part of the flight."""
    ground_roll_speed_ratio: float = 0.85
    """Ground-level points after the first one slower than this fraction of the approach speed (the median
    ground speed 60–5 s before the ground-level run) are a roll-out reported airborne; a flare keeps its speed."""
    neighbour_landing_radius_m: float = 3000.0
    """A final descent that ends within this distance of another aerodrome of the database, and nearer to it
    than to the configured airport's reference point, is a landing at that neighbour (business jets landing at
    Le Bourget end 0.3–1.2 km from its reference point and 9.2–10.4 km from Paris-CDG's); farther out it stays
    a landing at the configured airport (a Paris-CDG runway 09 landing ends 5.5 km from Le Bourget's point)."""
    landing_max_height_m: float = 450.0
    """Height of the last airborne points (median of the last three altitudes) above the field elevation at
    most this (≈1500 ft): room for pressure-altitude offsets (+250 m on a 980 hPa day) and for feeds that lose
    the aircraft a few hundred feet above the runway."""
    landing_min_descent_m: float = 150.0
    """The flight descended at least this much between ``descent_window_s`` before its last point and the
    last point (a 3° glide descends ≈ 400–900 m over that span)."""
    descent_window_s: tuple[float, float] = (240.0, 120.0)
    """(from, to) seconds before the last point over which the reference altitude (median) is taken; for a
    feed sampled every Δt seconds at least (4Δt, 2Δt), so that the window holds points; where it falls in a gap
    of the feed, the last altitude before it (at most twice its start before the last point)."""
    final_altitude_span_s: float = 15.0
    """The final altitude is the median of the last three altitudes that lie within this many seconds of the last
    one (1 Hz ADS-B: three; 4–5 s radar: three; a 60 s export: the last altitude alone, not one 2 minutes up)."""
    final_window_s: float = 60.0
    """A landing's last this many seconds (≈ 4 km on final) are a straight final: the best-fitting straight
    lines through the points of the window's two halves differ by at most ``final_max_turn_deg``. For a feed
    sampled every Δt seconds the window is at least 3.5Δt, so that each half holds two points."""
    final_max_span_s: float = 400.0
    """Where a half of the final window holds fewer than two points (irregular 30–200 s rows), the straight
    final is the course change between the last two legs, if their three points lie within this many seconds."""
    final_max_turn_deg: float = 15.0
    """Largest course change over the final window (≈ 3° of noise for 55 m radar plots every 4–5 s; a base
    turn or a curved approach inside the last minute gives far more)."""
    touchdown_level_s: float = 20.0
    """A track that goes on at its final level (within ``ground_roll_alt_m``) for at least this long after its
    descent (a roll-out and taxi reported airborne, as merged feeds without an on-ground flag deliver) is
    judged where that level run starts: the final-descent tests and the distance to the reference point are
    taken at the touchdown, not minutes later at the end of the taxi."""
    landing_ground_evidence_s: float = 900.0
    """A segment whose last airborne point is low and close to an aerodrome landed there also when the same
    aircraft is next seen on the ground or at taxi speed within this many seconds and within
    ``landing_max_distance_m`` of it: a coarse feed's last airborne point may be a minute before touchdown,
    too few points for the straight-final test."""
    near_destination_m: float = 25000.0
    """A flight that is not a landing but ends within this distance of a route's destination is
    ``near_destination`` (a go-around, a track lost on approach, a late turn), never other traffic."""

    # ---- cleaning ----
    spike_alt_m: float = 300.0
    """A point whose altitude departs this much (≈1000 ft) from the running median is a spike."""
    spike_window_points: int = 7
    """Centred running-median window for altitude spikes (odd)."""
    smooth_window_points: int = 7
    """Centred local-quadratic smoothing window for positions/altitude before resampling (odd; 0 or 1 off).
    A local quadratic fit reproduces constant-velocity and constant-acceleration motion exactly."""
    window_max_half_span_s: float = 45.0
    """The spike median and the smoother use only neighbours within this many seconds of the point (a 7-point
    window spans 6 s of 1 Hz ADS-B and 36 s of 12 s en-route radar; of a 60 s export it would span 6 minutes
    and cut every turn)."""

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
