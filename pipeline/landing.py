"""Inventory of the landing zone: what a user dropped in, per month and per source (read-only)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pipeline.lake import DataLake

SOURCES = ("radar", "weather", "metar")
"""What a month needs: surveillance tracks, a weather source (GFS or ERA5 GRIB) and METAR archives. Radar
alone is enough for the weather-free stages (cleaning, resampling, clustering)."""


@dataclass(frozen=True)
class MonthInventory:
    month: str
    files: pd.DataFrame
    """One row per file: kind (radar|gfs|era5|metar), name, size_bytes, sha256_16 (first 16 hex digits)."""
    weather_source: str = "gfs"

    def present(self) -> dict[str, bool]:
        """Per source (``SOURCES``): is at least one file there."""
        kinds = set(self.files["kind"]) if len(self.files) else set()
        return {"radar": "radar" in kinds, "weather": self.weather_source in kinds, "metar": "metar" in kinds}

    def missing(self) -> list[str]:
        return [s for s, ok in self.present().items() if not ok]

    @property
    def complete(self) -> bool:
        return not self.missing()

    def describe_missing(self, lake: DataLake, sources: tuple[str, ...] = SOURCES) -> str:
        """Which of ``sources`` is missing, and where it was looked for."""
        where = {"radar": f"{lake.radar_dir(self.month)}/*.parquet|*.csv|*.csv.gz",
                 "weather": f"{lake.weather_dir(self.month, self.weather_source)}/*.grib2|*.grb2|*.grib|*.grb "
                            f"(weather source {self.weather_source!r})",
                 "metar": f"{lake.metar_dir}/*.csv"}
        return "; ".join(f"no {s} files ({where[s]})" for s in self.missing() if s in sources)

    def summary(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for kind in ("radar", self.weather_source, "metar"):
            sel = self.files[self.files["kind"] == kind]
            out[f"{kind}_files"] = int(len(sel))
            out[f"{kind}_bytes"] = int(sel["size_bytes"].sum()) if len(sel) else 0
        return out


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def inventory_month(lake: DataLake, month: str, weather_source: str = "gfs", digests: bool = True) -> MonthInventory:
    """List the month's radar and weather files and all METAR archives, with sizes and content digests.

    The digests let a rerun prove that landing files were not modified (``digests=False``: a presence check).
    """
    rows = []
    for kind, paths in (("radar", lake.radar_files(month)),
                        (weather_source, lake.weather_files(month, weather_source)),
                        ("metar", lake.metar_files())):
        for p in paths:
            rows.append({"kind": kind, "name": str(p.relative_to(lake.landing)), "size_bytes": p.stat().st_size,
                         "sha256_16": _digest(p) if digests else ""})
    files = pd.DataFrame(rows, columns=["kind", "name", "size_bytes", "sha256_16"])
    return MonthInventory(month=month, files=files, weather_source=weather_source)


class MissingSourceError(FileNotFoundError):
    """A stage needs a landing source the month does not have; the message names the source, month and folder."""


def require_sources(lake: DataLake, month: str, sources: tuple[str, ...], weather_source: str = "gfs") -> None:
    """Raise :class:`MissingSourceError` unless the month has every one of ``sources`` (``SOURCES`` names)."""
    inv = inventory_month(lake, month, weather_source, digests=False)
    if any(not inv.present()[s] for s in sources):
        raise MissingSourceError(f"landing month {month}: {inv.describe_missing(lake, sources)}")


def month_span(first: str, last: str) -> list[str]:
    """Every calendar month from ``first`` to ``last`` (``YYYY-MM``), both included."""
    return [p.strftime("%Y-%m") for p in pd.period_range(pd.Period(first, "M"), pd.Period(last, "M"), freq="M")]


def describe_months(months: list[str]) -> str:
    """Months as runs of consecutive months: ``2020-01…2021-12 (24 months), 2022-03``."""
    if not months:
        return "none"
    periods = sorted(pd.Period(m, "M") for m in set(months))
    runs, start, prev = [], periods[0], periods[0]
    for p in periods[1:] + [None]:
        if p is not None and p == prev + 1:
            prev = p
            continue
        n = (prev - start).n + 1
        runs.append(start.strftime("%Y-%m") if n == 1 else f"{start.strftime('%Y-%m')}…{prev.strftime('%Y-%m')} ({n} months)")
        if p is not None:
            start = prev = p
    return ", ".join(runs)


def months_with_radar(lake: DataLake, months: list[str]) -> tuple[list[str], list[str]]:
    """(months that have radar files, months that have none) among ``months``, each in the given order.

    A month without radar files is a gap in the archive, not an error: the ingest skips it and says so."""
    present = [m for m in months if lake.radar_files(m)]
    return present, [m for m in months if m not in set(present)]


def require_radar_months(lake: DataLake, months: list[str]) -> tuple[list[str], list[str]]:
    """:func:`months_with_radar`, or :class:`MissingSourceError` when none of ``months`` has radar files
    (naming the folders looked in)."""
    present, absent = months_with_radar(lake, months)
    if not present:
        shown = "; ".join(f"landing month {m} under {lake.landing}: no radar files "
                          f"({lake.radar_dir(m)}/*.parquet|*.csv|*.csv.gz)" for m in absent[:3])
        more = f"; … and {len(absent) - 3} more ({describe_months(absent)})" if len(absent) > 3 else ""
        head = "" if len(absent) == 1 else f"none of the {len(absent)} months of the run has radar files: "
        raise MissingSourceError(f"{head}{shown}{more}")
    return present, absent
