"""A direct eccodes reader for regular lat/lon GRIB2 files (the GFS case), about 6× faster than cfgrib.

cfgrib reads some twenty string/concept keys per message (``shortName``, ``paramId`` …), which costs more
than decoding the data. This reader identifies the six fields by their integer GRIB2 codes (discipline,
category, number, as NCEP assigns them) and level type (100 isobaric, 1 surface), computes valid times and
the grid from integer/float keys and returns exactly what ``pipeline.ingest.grib.read_gfs_file`` returns
(a test checks both readers agree). Files it cannot handle (projected grids, GRIB1, non-instant fields
only) are left to cfgrib by raising ``NotRegularLatLon``.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from pipeline.ingest.grib import ISOBARIC_VARS, SURFACE_VARS, GribFields, GribFileError, check_grib_framing
from pipeline.ingest.grib_sources import select_ensemble

CODES = {(0, 0, 0): "t", (0, 1, 1): "r", (0, 2, 2): "u", (0, 2, 3): "v", (0, 3, 0): "sp", (0, 2, 22): "gust"}
_UNIT_S = {0: 60, 1: 3600, 2: 86400, 10: 3 * 3600, 11: 6 * 3600, 12: 12 * 3600, 13: 1}
_INSTANT_PDT = (0, 1)  # analysis/forecast at a point in time (1: ensemble member)


class NotRegularLatLon(Exception):
    """The file needs the general cfgrib path."""


def _valid_time_s(ec, h) -> float:
    date, hhmm = ec.codes_get_long(h, "dataDate"), ec.codes_get_long(h, "dataTime")
    unit = ec.codes_get_long(h, "indicatorOfUnitOfTimeRange")
    if unit not in _UNIT_S:
        raise NotRegularLatLon(f"time unit {unit}")
    ref = np.datetime64(f"{date // 10000:04d}-{date // 100 % 100:02d}-{date % 100:02d}T{hhmm // 100:02d}:{hhmm % 100:02d}")
    return float(ref.astype("datetime64[s]").astype(np.int64)) + ec.codes_get_long(h, "forecastTime") * _UNIT_S[unit]


def _grid(ec, h) -> tuple[np.ndarray, np.ndarray]:
    if ec.codes_get_string(h, "gridType") != "regular_ll" or ec.codes_get_long(h, "jPointsAreConsecutive"):
        raise NotRegularLatLon("grid")
    ni, nj = ec.codes_get_long(h, "Ni"), ec.codes_get_long(h, "Nj")
    lat1 = ec.codes_get_double(h, "latitudeOfFirstGridPointInDegrees")
    lon1 = ec.codes_get_double(h, "longitudeOfFirstGridPointInDegrees")
    dj = ec.codes_get_double(h, "jDirectionIncrementInDegrees") * (1 if ec.codes_get_long(h, "jScansPositively") else -1)
    di = ec.codes_get_double(h, "iDirectionIncrementInDegrees") * (-1 if ec.codes_get_long(h, "iScansNegatively") else 1)
    return lat1 + dj * np.arange(nj), lon1 + di * np.arange(ni)


def read_gfs_file_eccodes(path: Path, ensemble: str = "control") -> GribFields:
    """The six fields of a regular lat/lon GRIB2 file (``NotRegularLatLon`` if it is not one), for the chosen
    ensemble member(s): messages are keyed by (valid time, level, ensemble number), so members never overwrite
    each other or enter the time axis."""
    import eccodes as ec

    path = Path(path)
    check_grib_framing(path)
    fields: dict[str, dict[tuple[float, float, int], np.ndarray]] = defaultdict(dict)
    grid = None
    with open(path, "rb") as fh:
        while True:
            h = ec.codes_grib_new_from_file(fh)
            if h is None:
                break
            try:
                if ec.codes_get_long(h, "edition") != 2:
                    raise NotRegularLatLon("GRIB1")
                name = CODES.get(tuple(ec.codes_get_long(h, k) for k in
                                       ("discipline", "parameterCategory", "parameterNumber")))
                surface = ec.codes_get_long(h, "typeOfFirstFixedSurface")
                if name is None or ec.codes_get_long(h, "productDefinitionTemplateNumber") not in _INSTANT_PDT:
                    continue
                if (name in ISOBARIC_VARS) != (surface == 100) or (name in SURFACE_VARS and surface != 1):
                    continue
                g = _grid(ec, h)
                if grid is None:
                    grid = g
                elif not (np.array_equal(grid[0], g[0]) and np.array_equal(grid[1], g[1])):
                    raise GribFileError(f"{path}: messages on different grids")
                level_hpa = 0.0
                if surface == 100:
                    scale = ec.codes_get_long(h, "scaleFactorOfFirstFixedSurface")
                    level_hpa = ec.codes_get_long(h, "scaledValueOfFirstFixedSurface") / 10.0**scale / 100.0
                values = ec.codes_get_values(h).astype(np.float32).reshape(grid[0].size, grid[1].size)
                if ec.codes_get_long(h, "bitmapPresent"):
                    values[values == ec.codes_get_double(h, "missingValue")] = np.nan
                number = ec.codes_get_long(h, "perturbationNumber") if ec.codes_get_long(
                    h, "productDefinitionTemplateNumber") == 1 else 0
                fields[name][(_valid_time_s(ec, h), level_hpa, number)] = values
            finally:
                ec.codes_release(h)
    missing = [n for n in (*ISOBARIC_VARS, *SURFACE_VARS) if n not in fields]
    if missing:
        raise GribFileError(f"{path}: missing field(s) {missing}; present: {sorted(fields)}")
    times = np.array(sorted({t for t, _, _ in fields["t"]}))
    levels = np.array(sorted({lev for _, lev, _ in fields["t"]}, reverse=True))
    numbers = sorted({n for _, _, n in fields["t"]})
    iso, surf = {}, {}
    for short, name in ISOBARIC_VARS.items():
        try:
            stack = np.stack([np.stack([np.stack([fields[short][(t, lev, n)] for lev in levels]) for t in times])
                              for n in numbers])
        except KeyError as exc:
            raise GribFileError(f"{path}: field {short!r} lacks (valid time, level, member) {exc.args[0]}") from None
        iso[name] = select_ensemble(stack, numbers, ensemble, f"{path}: field {short!r}")
    for short, name in SURFACE_VARS.items():
        try:
            stack = np.stack([np.stack([fields[short][(t, 0.0, n)] for t in times]) for n in numbers])
        except KeyError as exc:
            raise GribFileError(f"{path}: field {short!r} lacks (valid time, level, member) {exc.args[0]}") from None
        surf[name] = select_ensemble(stack, numbers, ensemble, f"{path}: field {short!r}")
    return GribFields(times, levels, grid[0], grid[1], iso, surf, members=tuple(numbers))
