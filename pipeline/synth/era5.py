"""The synthetic world's weather as ERA5 delivers it: GRIB1, ECMWF short names, ensemble members, padding.

Per day two files in ``landing/era5/YYYY-MM``, as ERA5's two products arrive: ``era5_pl_YYYYMMDD.grib``
(``t r u v`` on the same 21 pressure levels as the GFS files) and ``era5_sfc_YYYYMMDD.grib`` (``sp`` and the
10 m gust ``10fg``), on the GFS files' 0.5° grid, valid every 3 h (plus the next 00 UTC on a month's or the
window's last day, so each month folder covers its month like the GFS one). Every message is zero-padded
to 120-byte blocks. The control (number 0) is the world's analytic field, the one the GFS files carry;
the other members are it shifted by fixed amounts that cancel in the members' mean, so ``control`` and
``mean`` give the GFS cube (up to GRIB packing) and a single member tells whether members were mixed up.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from pipeline.synth.atmosphere import SynopticWeather
from pipeline.synth.writers import GRID_LATS, GRID_LEVELS_HPA, GRID_LONS, gfs_grids
from pipeline.weather.grib_write import era5_file_name, write_era5_grib1

ERA5_NUMBERS = (0, 1, 2)
"""Ensemble numbers written: the control and two perturbed members."""
MEMBER_SIGN = {0: 0.0, 1: 1.0, 2: -1.0}
MEMBER_SHIFT = {"t": 0.5, "r": 0.5, "u": 0.5, "v": 0.5, "sp": 20.0, "gust": 0.3}
"""Per-member shift (K, %, m/s, Pa, m/s) times ``MEMBER_SIGN``; small enough to keep every value physical."""
STEP_S = 3 * 3600.0


def era5_valid_times(day_s: float, end_s: float) -> list[float]:
    """The day's 3-hourly valid times, plus the next 00 UTC when the next day starts a month or the window."""
    times = [day_s + k * STEP_S for k in range(8)]
    nxt = day_s + 86400.0
    if nxt >= end_s or datetime.fromtimestamp(nxt, tz=UTC).day == 1:
        times.append(nxt)
    return times


def _members(fields: list[dict], name: str) -> np.ndarray:
    """[time, member, ...] for one variable: the control and its shifted members."""
    control = np.stack([f[name] for f in fields])
    return np.stack([control + MEMBER_SIGN[n] * MEMBER_SHIFT[name] for n in ERA5_NUMBERS], axis=1)


def write_era5(w: SynopticWeather, era5_root: Path, start_s: float, end_s: float) -> list[Path]:
    paths = []
    for day_s in np.arange(start_s, end_s, 86400.0):
        day = datetime.fromtimestamp(float(day_s), tz=UTC)
        valid = era5_valid_times(float(day_s), end_s)
        grids = [gfs_grids(w, t) for t in valid]
        iso = {k: _members([g[0] for g in grids], k) for k in ("t", "r", "u", "v")}
        sfc = {k: _members([g[1] for g in grids], k) for k in ("sp", "gust")}
        when = [datetime.fromtimestamp(t, tz=UTC) for t in valid]
        folder = era5_root / f"{day:%Y-%m}"
        kw = dict(valid_times=when, lats_deg=GRID_LATS, lons_deg=GRID_LONS, numbers=ERA5_NUMBERS)
        paths.append(write_era5_grib1(folder / era5_file_name("pl", day), levels_hpa=GRID_LEVELS_HPA, isobaric=iso,
                                      **kw))
        paths.append(write_era5_grib1(folder / era5_file_name("sfc", day), surface=sfc, **kw))
    return paths
