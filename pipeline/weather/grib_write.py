"""Write GFS-style GRIB2 files with eccodes, using the real NCEP parameter codes.

Codes (aviation-facts §3.1): TMP 0/0/0, RH 0/1/1, UGRD 0/2/2, VGRD 0/2/3 on ``isobaricInhPa``;
PRES 0/3/0 (eccodes ``sp``) and GUST 0/2/22 on ``surface``; centre ``kwbc``, generating process 96 (GFS).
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
