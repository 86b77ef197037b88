"""What world to generate: the period, the traffic volume and the seed (``WorldSpec``)."""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

import numpy as np
import pandas as pd

FEEDS = ("default", "tracking_export", "adsb_noisy", "merged")
"""Feed profiles: the same truth and flight plans delivered as different real feeds (``pipeline.synth.feeds``)."""


@dataclass(frozen=True)
class WorldSpec:
    """One synthetic world. The defaults reproduce the paper's month (§5.1: April 2016, 528 LEBL→LEMD flights)."""

    start: str = "2016-04"
    """First month, ``YYYY-MM``."""
    months: int = 1
    """Number of consecutive months."""
    flights: int = 528
    """LEBL→LEMD flights (``origin="any"``: LEMD arrivals) per month (or in the whole window when ``days`` is set)."""
    seed: int = 7
    """Master seed; every random stream is derived from it, so the same seed gives byte-identical files."""
    days: int | None = None
    """Only the first ``days`` days of ``start`` (a small world for tests); ``None`` = whole months."""
    other_per_day: float = 16.0
    """Other traffic in the same feed per day: other destinations/origins, overflights, LEMD→LEBL."""
    adsb_fraction: float = 0.3
    """Share of flights delivered ADS-B-like at 1 Hz; the rest are radar-like (4–12 s)."""
    traffic_layout_day: int | None = 2
    """Day of month (1-based) whose radar file is written in the ``traffic`` layout (ft, kt, ft/min); None = none."""
    weather_format: str = "gfs"
    """``gfs``: NCEP GRIB2 in ``landing/gfs``; ``era5``: ERA5-style GRIB1 with ensemble members and inter-message
    padding in ``landing/era5`` (the same analytic weather)."""
    origin: str = "LEBL"
    """``LEBL``: the paper's LEBL→LEMD shuttles; ``any``: ``flights`` arrivals into LEMD from several origins
    through Madrid's arrival streams (NE over RBO, E over CJN, W over NVS), and an any-origin route."""
    runways: str = "lemd"
    """LEMD landing geometry: ``lemd`` (the real glide-slope antennas, 3.0–3.6 km from the reference point) or
    ``long`` (the 18L/18R touchdown points 2.4 km further north: South-flow landings end 5.4–6 km out)."""
    parked_per_day: float = 3.0
    """Parked transponders per airport (LEMD, LEBL) and day, reporting airborne with garbage altitudes."""
    taxi_after_landing: float = 0.25
    """Share of landings followed by the same aircraft's taxi reported airborne."""
    feed: str = "default"
    """How the same flights are delivered (``FEEDS``): ``default`` (OpenSky state vectors, 30 % 1 Hz ADS-B and
    the rest 4–12 s radar), ``tracking_export`` (a flight-tracking website's export in the ``traffic`` layout,
    20–60 s, jittered timestamps), ``adsb_noisy`` (every flight 1 Hz ADS-B with position jumps, time-shifted
    stretches and more altitude spikes) or ``merged`` (two receivers' copies merged, out of order, split across
    files). Every profile other than ``default`` draws from its own random stream, so the default is unchanged."""

    def __post_init__(self) -> None:
        if not re.fullmatch(r"\d{4}-(0[1-9]|1[0-2])", str(self.start)):
            raise ValueError(f"WorldSpec.start must be YYYY-MM, got {self.start!r}")
        if self.months < 1:
            raise ValueError("WorldSpec.months must be >= 1")
        if self.flights < 1:
            raise ValueError("WorldSpec.flights must be >= 1")
        if self.weather_format not in ("gfs", "era5"):
            raise ValueError(f"WorldSpec.weather_format must be 'gfs' or 'era5', got {self.weather_format!r}")
        if self.origin not in ("LEBL", "any"):
            raise ValueError(f"WorldSpec.origin must be 'LEBL' or 'any', got {self.origin!r}")
        if self.runways not in ("lemd", "long"):
            raise ValueError(f"WorldSpec.runways must be 'lemd' or 'long', got {self.runways!r}")
        if self.parked_per_day < 0 or not 0 <= self.taxi_after_landing <= 1:
            raise ValueError("WorldSpec.parked_per_day must be >= 0 and taxi_after_landing in [0, 1]")
        if self.feed not in FEEDS:
            raise ValueError(f"WorldSpec.feed must be one of {FEEDS}, got {self.feed!r}")
        if self.days is not None and not 1 <= self.days <= 28 * self.months:
            raise ValueError(f"WorldSpec.days must be in 1..{28 * self.months}, got {self.days}")

    @classmethod
    def tiny(cls, seed: int = 0, feed: str = "default") -> WorldSpec:
        """Three days, 40 LEBL→LEMD flights plus other traffic: generates in a few seconds (tests, ``--tiny``)."""
        return cls(start="2016-04", months=1, flights=40, seed=seed, days=3, other_per_day=10.0, feed=feed)

    @classmethod
    def any_origin(cls, seed: int = 0, days: int = 4, flights: int = 100, runways: str = "long") -> WorldSpec:
        """A few days of LEMD arrivals from any origin, the long-runway layout (the landing-detection tests)."""
        return cls(start="2016-04", months=1, flights=flights, seed=seed, days=days, other_per_day=10.0,
                   origin="any", runways=runways)

    # ---- derived period ------------------------------------------------------------------------
    @property
    def start_s(self) -> float:
        return float(pd.Timestamp(f"{self.start}-01", tz="UTC").timestamp())

    @property
    def end_s(self) -> float:
        start = pd.Timestamp(f"{self.start}-01", tz="UTC")
        end = start + pd.Timedelta(days=self.days) if self.days is not None else start + pd.DateOffset(months=self.months)
        return float(end.timestamp())

    @property
    def n_days(self) -> int:
        return int(round((self.end_s - self.start_s) / 86400.0))

    @property
    def month_keys(self) -> list[str]:
        p0 = pd.Period(self.start, freq="M")
        n = 1 if self.days is not None else self.months
        return [str(p0 + i) for i in range(n)]

    @property
    def total_flights(self) -> int:
        return self.flights if self.days is not None else self.flights * self.months


def rng_for(seed: int, stream: str) -> np.random.Generator:
    """An independent, reproducible random stream per named purpose (adding a stream never shifts another)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(stream.encode())]))
