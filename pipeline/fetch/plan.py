"""What to ask each service for, computed from the configured routes and one month.

The boxes are the routes' boxes padded (the training/prediction region plus context for the ingest's cut),
the METAR stations are the routes' airports, the GFS cycles are 00/06/12/18 UTC with the forecast steps that
tile the month, and the pressure levels and variables are the ones the weather cube is built from (paper §5.1:
temperature, humidity and wind on isobaric levels; surface pressure and gust).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from pipeline.config import REGION_MARGIN_DEG, BoundingBox, RouteConfig

_MONTH_RE = re.compile(r"^\d{4}-(0[1-9]|1[0-2])$")

RADAR_MARGIN_DEG = REGION_MARGIN_DEG + 0.25
"""Surveillance box: the training/prediction region (route box + ``REGION_MARGIN_DEG``) plus 0.25°, so a track
is complete where it crosses that region's edge and the resampling has points on both sides."""

WEATHER_MARGIN_DEG = 1.5
"""Weather area: the ingest cuts its cube to the routes' area plus 1° (``build_weather_cube``); another 0.5° keeps
grid points outside that cut on every side."""

PRESSURE_LEVELS_HPA = (1000, 975, 950, 925, 900, 850, 800, 750, 700, 650, 600, 550, 500, 450, 400, 350, 300, 250,
                       200, 150, 100)
"""Isobaric levels from the surface to above the cruise levels (FL450 ≈ 148 hPa); present in GFS and ERA5 alike."""

GFS_CYCLES_H = (0, 6, 12, 18)
GFS_STEPS_H = (0, 3)
"""Analysis and 3 h forecast of each 6-hourly cycle: a 3-hourly series. The month's last cycle also gets the 6 h
step, so the month is covered up to the next month's 00 UTC."""


@dataclass(frozen=True)
class GfsFile:
    """One GFS file to fetch: cycle (reference time) and forecast step."""

    reference_time: datetime
    step_h: int


@dataclass(frozen=True)
class MonthPlan:
    """Everything the four fetchers ask for in one month."""

    month: str
    """``YYYY-MM``."""
    radar_box: BoundingBox
    weather_box: BoundingBox
    stations: tuple[str, ...]
    """ICAO codes of the routes' origins and destinations (METAR)."""
    levels_hpa: tuple[int, ...] = PRESSURE_LEVELS_HPA
    first_days: int | None = None
    """Only the month's first N days (a trial fetch, e.g. to check the accounts); None = the whole month."""

    @property
    def start(self) -> datetime:
        return datetime.strptime(self.month, "%Y-%m").replace(tzinfo=UTC)

    @property
    def end(self) -> datetime:
        s = self.start
        return s.replace(year=s.year + (s.month == 12), month=s.month % 12 + 1)

    @property
    def period_end(self) -> datetime:
        """End (exclusive) of the fetched period: the month's end, or the end of its first ``first_days`` days."""
        return self.end if self.first_days is None else self.start + timedelta(days=self.first_days)

    def days(self) -> list[datetime]:
        """Midnights (UTC) of the fetched days."""
        n = (self.period_end - self.start).days
        return [self.start + timedelta(days=i) for i in range(n)]

    def gfs_files(self) -> list[GfsFile]:
        out = []
        cycles = [d + timedelta(hours=h) for d in self.days() for h in GFS_CYCLES_H]
        for ref in cycles:
            out += [GfsFile(ref, s) for s in GFS_STEPS_H]
        out.append(GfsFile(cycles[-1], 6))
        return out


def _union(boxes: list[BoundingBox]) -> BoundingBox:
    return BoundingBox(min(b.lon_min for b in boxes), max(b.lon_max for b in boxes),
                       min(b.lat_min for b in boxes), max(b.lat_max for b in boxes))


def _outward(box: BoundingBox, step_deg: float) -> BoundingBox:
    """Round the box outwards to a multiple of ``step_deg`` (a grid's points, so nothing is cut off)."""
    return BoundingBox(math.floor(box.lon_min / step_deg) * step_deg, math.ceil(box.lon_max / step_deg) * step_deg,
                       math.floor(box.lat_min / step_deg) * step_deg, math.ceil(box.lat_max / step_deg) * step_deg)


def plan_month(routes: list[RouteConfig], month: str, first_days: int | None = None) -> MonthPlan:
    """The month's requests for the configured routes (``first_days``: only the month's first N days)."""
    if not _MONTH_RE.match(month):
        raise ValueError(f"not a month (YYYY-MM): {month!r}")
    if first_days is not None and not 1 <= first_days <= 28:
        raise ValueError(f"first_days must be in 1..28 (or None for the whole month), got {first_days}")
    if not routes:
        raise ValueError("no routes configured: nothing to fetch")
    area = _union([r.bbox for r in routes])
    stations: list[str] = []
    for r in routes:
        for ap in (r.origin, r.destination):
            if ap is not None and ap.icao not in stations:
                stations.append(ap.icao)
    return MonthPlan(month=month, radar_box=area.padded(RADAR_MARGIN_DEG),
                     weather_box=_outward(area.padded(WEATHER_MARGIN_DEG), 0.25), stations=tuple(stations),
                     first_days=first_days)
