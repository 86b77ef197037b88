"""Weather sources (which GRIB fields make the cube's six features) and the choice among ensemble members.

Both sources give the same ``WeatherCube`` (paper §5.1's six features): temperature, relative humidity and
the wind components on pressure levels, surface pressure and the surface wind gust.

* ``gfs`` — NCEP GFS: eccodes short names ``t r u v`` on ``isobaricInhPa`` and ``sp gust`` on ``surface``
  (instantaneous), every file holding all six (as NCEI's archive files do).
* ``era5`` — ECMWF ERA5 (GRIB1 or GRIB2): ``t r u v`` on ``isobaricInhPa``; ``sp`` and the 10 m gust,
  ``10fg`` (gust since the previous post-processing) or ``i10fg`` (instantaneous). ERA5's pressure-level and
  single-level products are separate downloads, so a file may hold either group complete (or both); the
  month's files are joined by valid time.

Ensemble files carry an ensemble ``number`` per message (0 = the unperturbed control). Members are never
mixed into the time axis: ``control`` takes number 0, ``member:N`` takes number N and ``mean`` averages all
members present. A deterministic file has one field per time (number 0, or no number at all) and satisfies
``control`` and ``mean``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from pipeline.ingest.grib_framing import GribFileError


@dataclass(frozen=True)
class WeatherSource:
    """The GRIB fields of one weather source."""

    name: str
    isobaric: dict[str, str]
    """eccodes short name → cube name, on ``isobaricInhPa``."""
    surface: dict[str, tuple[str, ...]]
    """cube name → accepted eccodes short names, first present wins."""
    split_groups: bool
    """A file may hold only the isobaric or only the surface group (the month's files are joined)."""

    def surface_label(self, cube_name: str) -> str:
        return "|".join(self.surface[cube_name])


_ISOBARIC = {"t": "t_k", "r": "r_pct", "u": "u_mps", "v": "v_mps"}
WEATHER_SOURCES = {
    "gfs": WeatherSource("gfs", _ISOBARIC, {"sp_pa": ("sp",), "gust_mps": ("gust",)}, split_groups=False),
    "era5": WeatherSource("era5", _ISOBARIC, {"sp_pa": ("sp",), "gust_mps": ("10fg", "i10fg")}, split_groups=True),
}


def weather_source(name: str) -> WeatherSource:
    if name not in WEATHER_SOURCES:
        raise ValueError(f"unknown weather source {name!r}; choose one of {sorted(WEATHER_SOURCES)}")
    return WEATHER_SOURCES[name]


def parse_ensemble(choice: str) -> tuple[str, int | None]:
    """``control`` → ("control", 0), ``mean`` → ("mean", None), ``member:N`` → ("member", N)."""
    if choice == "control":
        return "control", 0
    if choice == "mean":
        return "mean", None
    if choice.startswith("member:") and choice[7:].isdigit():
        return "member", int(choice[7:])
    raise ValueError(f"ensemble must be 'control', 'mean' or 'member:N' (N = ensemble number), got {choice!r}")


def select_ensemble(arr: np.ndarray, numbers, choice: str, what: str) -> np.ndarray:
    """``arr`` without its leading member axis (one entry per ensemble number in ``numbers``), as chosen."""
    kind, number = parse_ensemble(choice)
    numbers = [int(n) for n in np.atleast_1d(numbers)]
    if arr.shape[0] != len(numbers):
        raise ValueError(f"{what}: {arr.shape[0]} members on the axis but {len(numbers)} ensemble numbers")
    if kind == "mean":
        return arr.mean(axis=0, dtype=np.float64).astype(arr.dtype, copy=False)
    if len(numbers) == 1 and kind == "control" and numbers[0] != 0:
        raise GribFileError(f"{what}: holds only ensemble member {numbers[0]}, no control (number 0); choose "
                            f"ensemble 'member:{numbers[0]}' or 'mean'")
    if number not in numbers:
        raise GribFileError(f"{what}: no ensemble number {number} (ensemble {choice!r}); the file has {numbers}")
    return arr[numbers.index(number)]


@dataclass
class GribFields:
    """One file's fields on its native grid, for each valid time in the file (one ensemble choice applied)."""

    time_s: np.ndarray
    """Valid times of the isobaric fields, epoch seconds (empty when the file has no isobaric group)."""
    level_hpa: np.ndarray
    lat: np.ndarray
    """1-D (regular) or 2-D (projected) latitudes."""
    lon: np.ndarray
    isobaric: dict[str, np.ndarray]
    """cube name → [time, level, *grid]."""
    surface: dict[str, np.ndarray]
    """cube name → [surface time, *grid]."""
    surface_time_s: np.ndarray | None = None
    """Valid times of the surface fields when they differ from ``time_s`` (None: the same)."""
    members: tuple[int, ...] = (0,)
    """Ensemble numbers the file holds (``(0,)`` for a deterministic file)."""
    notes: Counter = field(default_factory=Counter)
    """Counted messages of the GRIB libraries while reading (e.g. ``cfgrib_skipped_variable``)."""
    note_samples: list[str] = field(default_factory=list)
    """The first few distinct such messages, without tracebacks."""

    @property
    def surface_times(self) -> np.ndarray:
        return self.time_s if self.surface_time_s is None else self.surface_time_s
