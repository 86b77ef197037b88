"""The data-lake contract (docs/architecture.md): where users drop files and where the pipeline writes.

The pipeline only reads ``DATA_ROOT/landing`` (the optional ``pipeline.fetch`` commands add files there and
never rewrite one); everything it writes goes under ``DATA_ROOT/warehouse``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

RADAR_SUFFIXES = (".parquet", ".csv", ".csv.gz")
GRIB_SUFFIXES = (".grib2", ".grb2", ".grib", ".grb", ".grib1", ".grb1")
WEATHER_SOURCES = ("gfs", "era5")
"""``gfs``: NOAA GFS analyses/forecasts (GRIB2); ``era5``: ECMWF ERA5 reanalysis (GRIB1 or GRIB2); each in
``landing/<source>/YYYY-MM``."""
_MONTH_RE = re.compile(r"^\d{4}-(0[1-9]|1[0-2])$")


class LakeError(FileNotFoundError):
    """The data lake (or a required part of it) is missing; the message names the path."""


def month_of_partition_key(key: str) -> str:
    """Dagster monthly partition key ``YYYY-MM-DD`` → lake month ``YYYY-MM``."""
    if _MONTH_RE.match(key):
        return key
    if len(key) == 10 and _MONTH_RE.match(key[:7]) and key[7] == "-":
        return key[:7]
    raise ValueError(f"not a monthly partition key: {key!r}")


def partition_key_of_month(month: str) -> str:
    """Lake month ``YYYY-MM`` → Dagster monthly partition key ``YYYY-MM-01``."""
    if not _MONTH_RE.match(month):
        raise ValueError(f"not a month (YYYY-MM): {month!r}")
    return f"{month}-01"


def _has_suffix(p: Path, suffixes: tuple[str, ...]) -> bool:
    name = p.name.lower()
    return p.is_file() and any(name.endswith(s) for s in suffixes)


@dataclass(frozen=True)
class DataLake:
    root: Path
    training_window_months: int = 0
    """Months of warehouse data the model stages (clustering, training, evaluation) read: 0 = every month
    present, N = the last N months present (retraining on a sliding window)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root).expanduser().resolve())
        if int(self.training_window_months) < 0:
            raise ValueError(f"training_window_months must be >= 0 (0 = all months), got {self.training_window_months}")

    # ---- landing (read-only) -------------------------------------------------------------------
    @property
    def landing(self) -> Path:
        return self.root / "landing"

    @property
    def metar_dir(self) -> Path:
        return self.landing / "metar"

    def radar_dir(self, month: str) -> Path:
        return self.landing / "radar" / month

    def gfs_dir(self, month: str) -> Path:
        return self.weather_dir(month, "gfs")

    def weather_dir(self, month: str, source: str = "gfs") -> Path:
        """``landing/<source>/YYYY-MM``: GFS (``gfs``) or ERA5 (``era5``) GRIB files of the month."""
        if source not in WEATHER_SOURCES:
            raise ValueError(f"unknown weather source {source!r}; choose one of {WEATHER_SOURCES}")
        return self.landing / source / month

    def radar_files(self, month: str) -> list[Path]:
        d = self.radar_dir(month)
        return sorted(p for p in d.iterdir() if _has_suffix(p, RADAR_SUFFIXES)) if d.is_dir() else []

    def gfs_files(self, month: str) -> list[Path]:
        return self.weather_files(month, "gfs")

    def weather_files(self, month: str, source: str = "gfs") -> list[Path]:
        d = self.weather_dir(month, source)
        return sorted(p for p in d.iterdir() if _has_suffix(p, GRIB_SUFFIXES)) if d.is_dir() else []

    def metar_files(self) -> list[Path]:
        d = self.metar_dir
        return sorted(p for p in d.iterdir() if _has_suffix(p, (".csv", ".csv.gz", ".txt"))) if d.is_dir() else []

    def landing_months(self) -> list[str]:
        """Months (``YYYY-MM``) that have a radar or weather folder with at least one file."""
        months: set[str] = set()
        for kind in ("radar", *WEATHER_SOURCES):
            base = self.landing / kind
            if base.is_dir():
                months |= {p.name for p in base.iterdir() if p.is_dir() and _MONTH_RE.match(p.name)}
        return sorted(m for m in months
                      if self.radar_files(m) or any(self.weather_files(m, s) for s in WEATHER_SOURCES))

    def missing_sources(self, month: str, weather_source: str = "gfs") -> list[str]:
        """What the month lacks among ``radar``, ``weather`` (the chosen source's GRIB files) and ``metar``."""
        have = {"radar": bool(self.radar_files(month)), "weather": bool(self.weather_files(month, weather_source)),
                "metar": bool(self.metar_files())}
        return [k for k, ok in have.items() if not ok]

    def is_month_complete(self, month: str, weather_source: str = "gfs") -> bool:
        """Radar, weather GRIB and at least one METAR archive are present for the month."""
        return not self.missing_sources(month, weather_source)

    def landing_is_empty(self) -> bool:
        return not self.landing.is_dir() or not any(p.is_file() for p in self.landing.rglob("*"))

    # ---- configuration -------------------------------------------------------------------------
    @property
    def routes_path(self) -> Path:
        return self.root / "routes.yaml"

    # ---- truth sidecar (synthetic world only; the pipeline never reads it) ---------------------
    @property
    def truth(self) -> Path:
        return self.root / "truth"

    # ---- warehouse (everything the pipeline writes) --------------------------------------------
    @property
    def warehouse(self) -> Path:
        return self.root / "warehouse"

    def asset_dir(self, asset: str) -> Path:
        return self.warehouse / asset

    def table_path(self, asset: str, key: str, ext: str = "parquet") -> Path:
        return self.asset_dir(asset) / f"{key}.{ext}"

    def monthly_tables(self, asset: str, ext: str = "parquet") -> list[Path]:
        """The asset's per-month files ``YYYY-MM.<ext>`` inside the training window, oldest first."""
        files = sorted(self.asset_dir(asset).glob(f"????-??.{ext}"))
        files = [f for f in files if _MONTH_RE.match(f.name[:7])]
        n = int(self.training_window_months)
        return files[-n:] if n else files

    def model_dir(self, asset: str, key: str) -> Path:
        return self.warehouse / "models" / asset / key

    def report_dir(self) -> Path:
        return self.warehouse / "reports"

    def ensure_root(self) -> None:
        if not self.root.is_dir():
            raise LakeError(f"DATA_ROOT {self.root} does not exist (create it or set DATA_ROOT)")
