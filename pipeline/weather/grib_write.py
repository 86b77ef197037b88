"""Write GFS-style GRIB2 and ERA5-style GRIB1 files with eccodes, using the real NCEP and ECMWF parameter codes.

GFS (GRIB2 discipline/category/number): TMP 0/0/0, RH 0/1/1, UGRD 0/2/2, VGRD 0/2/3 on ``isobaricInhPa``;
PRES 0/3/0 (eccodes ``sp``) and GUST 0/2/22 on ``surface``; centre ``kwbc``, generating process 96 (GFS).
ERA5 (GRIB1, ECMWF table 128/228 parameter ids): t 130, r 157, u 131, v 132 on pressure levels, sp 134 and the
10 m gust 10fg 49 (or i10fg 228029) at the surface; centre ``ecmf``, MARS class ``ea``.
Used by the synthetic world and by tests that need an analytic field in a real GRIB file.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ISOBARIC_CODES = {"t": (0, 0, 0), "r": (0, 1, 1), "u": (0, 2, 2), "v": (0, 2, 3)}
SURFACE_CODES = {"sp": (0, 3, 0), "gust": (0, 2, 22)}


def gfs_archive_name(reference_time: datetime, step_h: int) -> str:
    """NCEI 0.5° GFS forecast-archive file name, e.g. ``gfs_4_20160401_0600_003.grb2``."""
    return f"gfs_4_{reference_time:%Y%m%d_%H%M}_{int(step_h):03d}.grb2"


def _set_grid(ec, h, lats_deg: np.ndarray, lons_deg: np.ndarray) -> None:
    d_lat = float(abs(lats_deg[1] - lats_deg[0])) if lats_deg.size > 1 else 0.5
    d_lon = float(abs(lons_deg[1] - lons_deg[0])) if lons_deg.size > 1 else 0.5
    for key, value in (
        ("Ni", int(lons_deg.size)),
        ("Nj", int(lats_deg.size)),
        ("latitudeOfFirstGridPointInDegrees", float(lats_deg[0])),
        ("longitudeOfFirstGridPointInDegrees", float(lons_deg[0] % 360.0)),
        ("latitudeOfLastGridPointInDegrees", float(lats_deg[-1])),
        ("longitudeOfLastGridPointInDegrees", float(lons_deg[-1] % 360.0)),
        ("iDirectionIncrementInDegrees", d_lon),
        ("jDirectionIncrementInDegrees", d_lat),
        ("jScansPositively", 0),
    ):
        ec.codes_set(h, key, value)


def write_gfs_grib2(
    path: str | Path,
    *,
    reference_time: datetime,
    step_h: int,
    lats_deg,
    lons_deg,
    levels_hpa,
    isobaric: dict[str, np.ndarray],
    surface: dict[str, np.ndarray],
    bits_per_value: int = 16,
) -> Path:
    """Write one GRIB2 file (one message per variable and level).

    ``lats_deg`` must run north to south (GFS scanning), ``lons_deg`` west to east with a regular step
    (either −180…180 or 0…360 values; written as 0…360). ``isobaric[name]`` is [level, lat, lon] and
    ``surface[name]`` is [lat, lon] for the eccodes short names ``t r u v`` and ``sp gust``.
    """
    import eccodes as ec

    lats = np.asarray(lats_deg, dtype=np.float64)
    lons = np.asarray(lons_deg, dtype=np.float64)
    levels = np.asarray(levels_hpa, dtype=np.float64)
    if lats.size > 1 and not np.all(np.diff(lats) < 0):
        raise ValueError("lats_deg must run north to south")
    if lons.size > 1 and not np.all(np.diff(lons) > 0):
        raise ValueError("lons_deg must run west to east")
    if reference_time.tzinfo is not None:
        reference_time = reference_time.astimezone(UTC).replace(tzinfo=None)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    # One template per level type with the grid, centre, times and packing set once; every message is a
    # clone of it (building each message from the eccodes sample dominated the synthetic world's run time).
    templates = {}
    for sample, level_type in (("regular_ll_sfc_grib2", "surface"), ("regular_ll_pl_grib2", "isobaricInhPa")):
        h = ec.codes_grib_new_from_samples(sample)
        _set_grid(ec, h, lats, lons)
        for key, value in (
            ("centre", "kwbc"),
            ("generatingProcessIdentifier", 96),
            ("dataDate", int(reference_time.strftime("%Y%m%d"))),
            ("dataTime", int(reference_time.strftime("%H%M"))),
            ("significanceOfReferenceTime", 1),
            ("typeOfGeneratingProcess", 2),
            ("indicatorOfUnitOfTimeRange", 1),
            ("forecastTime", int(step_h)),
            ("typeOfLevel", level_type),
            ("packingType", "grid_simple"),
            ("bitsPerValue", int(bits_per_value)),
        ):
            ec.codes_set(h, key, value)
        templates[level_type] = h

    def message(fout, codes, level_type, level, values2d):
        if values2d.shape != (lats.size, lons.size):
            raise ValueError(f"field shape {values2d.shape} != (lat {lats.size}, lon {lons.size})")
        h = ec.codes_clone(templates[level_type])
        try:
            disc, cat, num = codes
            ec.codes_set(h, "discipline", disc)
            ec.codes_set(h, "parameterCategory", cat)
            ec.codes_set(h, "parameterNumber", num)
            if level is not None:
                ec.codes_set(h, "level", int(level))
            ec.codes_set_values(h, np.asarray(values2d, dtype=np.float64).ravel())  # north row first
            ec.codes_write(h, fout)
        finally:
            ec.codes_release(h)

    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "wb") as fout:
            for name in ("sp", "gust"):
                if name in surface:
                    message(fout, SURFACE_CODES[name], "surface", None, np.asarray(surface[name]))
            for name in ("t", "r", "u", "v"):
                if name not in isobaric:
                    continue
                field3d = np.asarray(isobaric[name])
                if field3d.shape[0] != levels.size:
                    raise ValueError(f"isobaric {name!r} has {field3d.shape[0]} levels, expected {levels.size}")
                for k, lev in enumerate(levels):
                    message(fout, ISOBARIC_CODES[name], "isobaricInhPa", lev, field3d[k])
    finally:
        for h in templates.values():
            ec.codes_release(h)
    tmp.replace(path)
    return path


ERA5_PARAM_IDS = {"t": 130, "r": 157, "u": 131, "v": 132, "sp": 134, "10fg": 49, "i10fg": 228029}
"""ECMWF parameter ids of the ERA5 fields (eccodes short name → paramId)."""
ECMWF_BLOCK_BYTES = 120
"""ECMWF pads every GRIB1 message with zero bytes to a multiple of this (seen in real ERA5 files)."""


def era5_file_name(kind: str, day: datetime) -> str:
    """``era5_pl_20160401.grib`` (pressure levels) or ``era5_sfc_20160401.grib`` (single levels)."""
    return f"era5_{kind}_{day:%Y%m%d}.grib"


def write_era5_grib1(
    path: str | Path,
    *,
    valid_times: list[datetime],
    lats_deg,
    lons_deg,
    levels_hpa=None,
    isobaric: dict[str, np.ndarray] | None = None,
    surface: dict[str, np.ndarray] | None = None,
    numbers=(0,),
    gust_short_name: str = "10fg",
    bits_per_value: int = 16,
) -> Path:
    """Write an ERA5-style GRIB1 analysis file: centre ``ecmf``, ECMWF parameter ids, MARS labelling with the
    ensemble ``number`` of each message, every message padded with zeros to 120-byte blocks as ECMWF does.

    ``isobaric[name]`` is [time, member, level, lat, lon] for ``t r u v``; ``surface[name]`` is
    [time, member, lat, lon] for ``sp`` and ``gust`` (written as ``gust_short_name``: ``10fg`` or ``i10fg``).
    ``numbers`` are the members' ensemble numbers (0 = control); messages are ordered as in ERA5 files:
    time, then level, then variable, then member. Latitudes north to south, longitudes west to east.
    """
    import eccodes as ec

    lats, lons = np.asarray(lats_deg, dtype=np.float64), np.asarray(lons_deg, dtype=np.float64)
    if lats.size > 1 and not np.all(np.diff(lats) < 0):
        raise ValueError("lats_deg must run north to south")
    if lons.size > 1 and not np.all(np.diff(lons) > 0):
        raise ValueError("lons_deg must run west to east")
    if gust_short_name not in ("10fg", "i10fg"):
        raise ValueError(f"gust_short_name must be '10fg' or 'i10fg', got {gust_short_name!r}")
    isobaric, surface, numbers = isobaric or {}, surface or {}, [int(n) for n in numbers]
    levels = np.asarray(levels_hpa if levels_hpa is not None else [], dtype=np.float64)
    ensemble = len(numbers) > 1 or numbers != [0]
    for group, arrays, ndim in (("isobaric", isobaric, 5), ("surface", surface, 4)):
        for name, arr in arrays.items():
            want = (len(valid_times), len(numbers), *((levels.size,) if ndim == 5 else ()), lats.size, lons.size)
            if np.shape(arr) != want:
                raise ValueError(f"{group} {name!r} has shape {np.shape(arr)}, expected {want}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    templates = {}
    for sample, level_type in (("regular_ll_sfc_grib1", "surface"), ("regular_ll_pl_grib1", "isobaricInhPa")):
        h = ec.codes_grib_new_from_samples(sample)
        _set_grid(ec, h, lats, lons)
        for key, value in (("centre", "ecmf"), ("typeOfLevel", level_type), ("marsClass", "ea"), ("marsType", "an"),
                           ("marsStream", "enda" if ensemble else "oper"), ("stepRange", "0"),
                           ("numberOfForecastsInEnsemble", len(numbers) if ensemble else 0),
                           ("packingType", "grid_simple"), ("bitsPerValue", int(bits_per_value))):
            ec.codes_set(h, key, value)
        templates[level_type] = h

    def message(fout, template, param_id, level, number, when, values2d):
        h = ec.codes_clone(template)
        try:
            ec.codes_set(h, "paramId", param_id)
            ec.codes_set(h, "dataDate", int(when.strftime("%Y%m%d")))
            ec.codes_set(h, "dataTime", int(when.strftime("%H%M")))
            ec.codes_set(h, "number", number)
            if level is not None:
                ec.codes_set(h, "level", int(level))
            ec.codes_set_values(h, np.asarray(values2d, dtype=np.float64).ravel())  # north row first
            msg = ec.codes_get_message(h)
        finally:
            ec.codes_release(h)
        fout.write(msg + b"\0" * (-len(msg) % ECMWF_BLOCK_BYTES))

    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "wb") as fout:
            for ti, when in enumerate(valid_times):
                if when.tzinfo is not None:
                    when = when.astimezone(UTC).replace(tzinfo=None)
                for k, lev in enumerate(levels if isobaric else []):
                    for name in ("t", "r", "u", "v"):
                        for m, number in enumerate(numbers):
                            if name in isobaric:
                                message(fout, templates["isobaricInhPa"], ERA5_PARAM_IDS[name], lev, number, when,
                                        isobaric[name][ti, m, k])
                for name, short in (("sp", "sp"), ("gust", gust_short_name)):
                    for m, number in enumerate(numbers):
                        if name in surface:
                            message(fout, templates["surface"], ERA5_PARAM_IDS[short], None, number, when,
                                    surface[name][ti, m])
    finally:
        for h in templates.values():
            ec.codes_release(h)
    tmp.replace(path)
    return path
