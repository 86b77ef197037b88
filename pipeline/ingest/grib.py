"""GFS GRIB2 files → the per-month ``WeatherCube`` (docs/architecture.md), paper §5.1's six NOAA features.

Files are opened with cfgrib, one dataset per level type (``filter_by_keys``: ``isobaricInhPa`` for
``t r u v``, ``surface``/``instant`` for ``sp gust``). No index file is ever written next to the read-only
landing data: ``indexpath=""`` by default, or an index in a private temporary directory (``index_dir``) so
that the second level type reuses the first scan of the file. Longitudes are normalised to −180…180 and the grid is cut to the
routes' area plus a margin. Regular lat/lon grids (global 0–360° GFS or regional) are used as they are;
projected grids with 2-D latitude/longitude (e.g. NAM on a Lambert grid) are regridded linearly (Delaunay
triangulation of the source points) onto a regular lat/lon grid covering the area.
"""

from __future__ import annotations

import multiprocessing
import os
import tempfile
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import BoundingBox
from pipeline.ingest.grib_framing import GribFileError, check_grib_framing, grib_message_spans
from pipeline.weather.cube import WeatherCube

__all__ = ["GribFileError", "check_grib_framing", "grib_message_spans", "build_weather_cube", "read_gfs_file",
           "routes_area", "target_grid", "CubeBuild", "GribFields"]

ISOBARIC_VARS = {"t": "t_k", "r": "r_pct", "u": "u_mps", "v": "v_mps"}
SURFACE_VARS = {"sp": "sp_pa", "gust": "gust_mps"}
PLAUSIBLE = {"t_k": (150.0, 350.0), "r_pct": (-1.0, 110.0), "u_mps": (-150.0, 150.0), "v_mps": (-150.0, 150.0),
             "sp_pa": (30000.0, 110000.0), "gust_mps": (-0.5, 100.0)}
"""Physical ranges: GRIB has no checksum, so damaged data sections are caught by their values."""


@dataclass
class GribFields:
    """One file's fields on its native grid, for each valid time in the file."""

    time_s: np.ndarray
    level_hpa: np.ndarray
    lat: np.ndarray
    """1-D (regular) or 2-D (projected) latitudes."""
    lon: np.ndarray
    isobaric: dict[str, np.ndarray]
    """cube name → [time, level, *grid]."""
    surface: dict[str, np.ndarray]
    """cube name → [time, *grid]."""


# Index keys cfgrib reads for every message but this reader never uses (attributes only): skipping them saves
# about a quarter of the decoding time; the arrays are identical.
_UNUSED_INDEX_KEYS = ["cfName", "cfVarName", "name", "units", "gridDefinitionDescription", "centreDescription",
                      "md5GridSection", "missingValue", "totalNumber", "NV", "subCentre", "dataType", "stepUnits"]


def _open(path: Path, keys: dict, index_dir: str | None):
    import xarray as xr

    indexpath = ""
    if index_dir:
        safe = path.name.replace("{", "{{").replace("}", "}}")
        indexpath = os.path.join(index_dir, f"{safe}.{{short_hash}}.idx")
    try:
        return xr.open_dataset(path, engine="cfgrib", decode_timedelta=True,
                               backend_kwargs={"filter_by_keys": keys, "indexpath": indexpath,
                                               "ignore_keys": _UNUSED_INDEX_KEYS})
    except Exception as exc:  # cfgrib/eccodes raise many types; name the file and the filter
        raise GribFileError(f"{path}: cfgrib cannot open the {keys} fields: {type(exc).__name__}: {exc}") from None


def _time_major(da, spatial: tuple[str, ...]):
    """Array with one leading 'valid time' axis (stacking cfgrib's time/step dims) and its epoch seconds."""
    extra = [d for d in da.dims if d not in spatial]
    if extra:
        da = da.stack(_vt=extra).transpose("_vt", *spatial)
        vt = da["valid_time"].values
    else:
        vt = np.atleast_1d(da["valid_time"].values)
        da = da.expand_dims("_vt")
    return np.asarray(da.values, dtype=np.float32), vt.astype("datetime64[ns]").astype("int64") / 1e9


def read_gfs_file(path: Path, index_dir: str | None = None) -> GribFields:
    """The six fields of one file on its native grid (``index_dir``: where cfgrib may keep its index)."""
    path = Path(path)
    check_grib_framing(path)
    pl = _open(path, {"typeOfLevel": "isobaricInhPa"}, index_dir)
    sf = _open(path, {"typeOfLevel": "surface", "stepType": "instant"}, index_dir)
    try:
        ref = pl[next(iter(pl.data_vars))] if pl.data_vars else None
        for ds, names, kind in ((pl, ISOBARIC_VARS, "isobaricInhPa"), (sf, SURFACE_VARS, "surface")):
            missing = [n for n in names if n not in ds.data_vars]
            if missing:
                raise GribFileError(f"{path}: missing {kind} field(s) {missing}; present: {sorted(ds.data_vars)}")
        ref = pl["t"]
        grid_dims = tuple(d for d in ref.dims if d in ("latitude", "longitude", "y", "x", "values"))
        if "values" in grid_dims:
            raise GribFileError(f"{path}: unstructured/reduced grids are not supported (dims {ref.dims})")
        lat, lon = pl["latitude"].values, pl["longitude"].values
        levels = np.atleast_1d(pl["isobaricInhPa"].values).astype(np.float64)
        iso, times = {}, None
        for short, name in ISOBARIC_VARS.items():
            da = pl[short]
            if "isobaricInhPa" not in da.dims:
                da = da.expand_dims("isobaricInhPa")
            arr, t = _time_major(da, ("isobaricInhPa", *grid_dims))
            iso[name], times = arr, t if times is None else times
        surf = {}
        for short, name in SURFACE_VARS.items():
            arr, t = _time_major(sf[short], grid_dims)
            if not np.array_equal(t, times):
                raise GribFileError(f"{path}: surface field {short!r} valid times differ from the isobaric ones")
            surf[name] = arr
    finally:
        pl.close()
        sf.close()
    return GribFields(times, levels, np.asarray(lat, np.float64), np.asarray(lon, np.float64), iso, surf)


def _bracket(coord: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Indices of ascending ``coord`` covering [lo, hi] including the grid points just outside it."""
    i0 = max(int(np.searchsorted(coord, lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(coord, hi, side="left")), coord.size - 1)
    return np.arange(i0, i1 + 1)


def _cut_regular(f: GribFields, area: BoundingBox, margin_deg: float, path: Path):
    lon = ((f.lon + 180.0) % 360.0) - 180.0
    lon_order = np.argsort(lon, kind="stable")
    lat_order = np.argsort(f.lat, kind="stable")
    lon_s, lat_s = lon[lon_order], f.lat[lat_order]
    cut = area.padded(margin_deg)
    ix = lon_order[_bracket(lon_s, cut.lon_min, cut.lon_max)]
    iy = lat_order[_bracket(lat_s, cut.lat_min, cut.lat_max)]
    lat_c, lon_c = f.lat[iy], lon[ix]
    if lat_c.min() > area.lat_min or lat_c.max() < area.lat_max or lon_c.min() > area.lon_min or lon_c.max() < area.lon_max:
        raise GribFileError(
            f"{path}: grid (lat {f.lat.min()}…{f.lat.max()}, lon {lon.min()}…{lon.max()}) does not cover the "
            f"routes' area {area}")
    iso = {k: v[:, :, iy][:, :, :, ix] for k, v in f.isobaric.items()}
    surf = {k: v[:, iy][:, :, ix] for k, v in f.surface.items()}
    return lat_c, lon_c, iso, surf


def target_grid(area: BoundingBox, step_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Regular lat/lon grid (multiples of ``step_deg``) enclosing ``area``."""
    lat = np.arange(np.floor(area.lat_min / step_deg), np.ceil(area.lat_max / step_deg) + 1) * step_deg
    lon = np.arange(np.floor(area.lon_min / step_deg), np.ceil(area.lon_max / step_deg) + 1) * step_deg
    return lat, lon


def _trim_to_inside(inside: np.ndarray, lat_t: np.ndarray, lon_t: np.ndarray, area: BoundingBox):
    """Shrink the target grid from its edges until every point lies inside the source grid, without cutting
    into ``area``; None if that is impossible."""
    r0, r1, c0, c1 = 0, lat_t.size - 1, 0, lon_t.size - 1
    while r0 <= r1 and c0 <= c1 and not inside[r0:r1 + 1, c0:c1 + 1].all():
        sub = inside[r0:r1 + 1, c0:c1 + 1]
        edges = {"s": (~sub[0]).sum(), "n": (~sub[-1]).sum(), "w": (~sub[:, 0]).sum(), "e": (~sub[:, -1]).sum()}
        can = {"s": lat_t[r0 + 1] <= area.lat_min, "n": lat_t[r1 - 1] >= area.lat_max,
               "w": lon_t[c0 + 1] <= area.lon_min, "e": lon_t[c1 - 1] >= area.lon_max}
        options = [e for e in edges if edges[e] and can[e]]
        if not options:
            return None
        edge = max(options, key=lambda e: edges[e])
        r0, r1, c0, c1 = r0 + (edge == "s"), r1 - (edge == "n"), c0 + (edge == "w"), c1 - (edge == "e")
    return r0, r1, c0, c1


def _regrid_projected(f: GribFields, area: BoundingBox, margin_deg: float, step_deg: float, path: Path, cache: dict):
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import Delaunay

    cut = area.padded(margin_deg)
    lat_t, lon_t = target_grid(cut, step_deg)
    lon = ((f.lon + 180.0) % 360.0) - 180.0
    key = (f.lat.shape, float(f.lat.sum()), float(lon.sum()), step_deg, cut)
    if key not in cache:
        pad = 3 * step_deg
        sel = np.flatnonzero(((lon >= cut.lon_min - pad) & (lon <= cut.lon_max + pad) & (f.lat >= cut.lat_min - pad)
                              & (f.lat <= cut.lat_max + pad)).ravel())
        if sel.size < 3:
            raise GribFileError(f"{path}: projected grid has no points around the routes' area {area}")
        tri = Delaunay(np.column_stack([lon.ravel()[sel], f.lat.ravel()[sel]]))
        gx, gy = np.meshgrid(lon_t, lat_t)
        inside = (tri.find_simplex(np.column_stack([gx.ravel(), gy.ravel()])) >= 0).reshape(gx.shape)
        box = _trim_to_inside(inside, lat_t, lon_t, area)
        if box is None:
            raise GribFileError(f"{path}: projected grid does not cover the routes' area {area} "
                                f"({int((~inside).sum())} of {inside.size} target points outside)")
        r0, r1, c0, c1 = box
        lat_t, lon_t = lat_t[r0:r1 + 1], lon_t[c0:c1 + 1]
        cache[key] = (tri, sel, gx[r0:r1 + 1, c0:c1 + 1], gy[r0:r1 + 1, c0:c1 + 1], lat_t, lon_t)
    tri, sel, gx, gy, lat_t, lon_t = cache[key]

    def regrid(arr: np.ndarray) -> np.ndarray:
        lead = arr.shape[:-2]
        vals = arr.reshape(-1, arr.shape[-2] * arr.shape[-1])[:, sel].T  # [points, fields]
        out = LinearNDInterpolator(tri, vals)(gx, gy)  # [lat, lon, fields]
        return np.moveaxis(out, -1, 0).reshape(*lead, lat_t.size, lon_t.size).astype(np.float32)

    iso = {k: regrid(v) for k, v in f.isobaric.items()}
    surf = {k: regrid(v) for k, v in f.surface.items()}
    return lat_t, lon_t, iso, surf


@dataclass
class CubeBuild:
    cube: WeatherCube
    files: list[dict]
    counts: Counter


GRIB_READERS = ("cfgrib", "eccodes")


def _read_one(path: Path, index_dir: str, reader: str) -> GribFields:
    if reader == "eccodes":
        from pipeline.ingest.grib_eccodes import NotRegularLatLon, read_gfs_file_eccodes

        try:
            return read_gfs_file_eccodes(path)
        except NotRegularLatLon:
            pass  # projected grids, GRIB1 …: the general cfgrib path
    return read_gfs_file(path, index_dir)


def _read_all(paths: list[Path], workers: int, reader: str):
    """Decode the files (eccodes decoding dominates), in ``workers`` forked processes when more than one.
    cfgrib keeps its index in a private temporary directory, never next to the data."""
    if reader not in GRIB_READERS:
        raise ValueError(f"unknown GRIB reader {reader!r}; choose one of {GRIB_READERS}")
    with tempfile.TemporaryDirectory(prefix="cfgrib-index-") as index_dir:
        if workers <= 1 or len(paths) < 2 or "fork" not in multiprocessing.get_all_start_methods():
            yield from (_read_one(p, index_dir, reader) for p in paths)
            return
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork")) as pool:
            yield from pool.map(_read_one, paths, [index_dir] * len(paths), [reader] * len(paths), chunksize=8)


def build_weather_cube(paths: list[Path], area: BoundingBox, step_deg: float = 0.25, where: str = "",
                       margin_deg: float = 1.0, workers: int = 1, reader: str = "cfgrib") -> CubeBuild:
    """Read every GRIB file, cut/regrid to ``area`` padded by ``margin_deg`` (as far as the grid reaches; the
    unpadded area must be covered) and stack by valid time into one ``WeatherCube``."""
    if not paths:
        raise GribFileError(f"no GRIB files (*.grib2, *.grb2) in {where or 'the given list'}")
    counts: Counter = Counter()
    files, slabs, grid, levels, cache = [], [], None, None, {}
    paths = sorted(Path(p) for p in paths)
    for path, f in zip(paths, _read_all(paths, workers, reader), strict=True):
        if f.lat.ndim == 1:
            lat, lon, iso, surf = _cut_regular(f, area, margin_deg, path)
        else:
            lat, lon, iso, surf = _regrid_projected(f, area, margin_deg, step_deg, path, cache)
        lat_order, lev_order = np.argsort(lat), np.argsort(f.level_hpa)
        lat, lev = lat[lat_order], f.level_hpa[lev_order]
        iso = {k: v[:, lev_order][:, :, lat_order] for k, v in iso.items()}
        surf = {k: v[:, lat_order] for k, v in surf.items()}
        if grid is None:
            grid, levels = (lat, lon), lev
        elif not (np.allclose(grid[0], lat) and np.allclose(grid[1], lon)):
            raise GribFileError(f"{path}: grid differs from the month's first file ({files[0]['file']})")
        elif not np.array_equal(levels, lev):
            common = np.intersect1d(levels, lev)
            raise GribFileError(f"{path}: pressure levels {lev.tolist()} differ from the month's first file "
                                f"({levels.tolist()}; common: {common.tolist()})")
        for name, arr in {**iso, **surf}.items():
            lo, hi = PLAUSIBLE[name]
            bad = np.isfinite(arr) & ((arr < lo) | (arr > hi))
            if bad.any():
                raise GribFileError(f"{path}: {int(bad.sum())} values of {name} outside the physical range "
                                    f"[{lo}, {hi}] (e.g. {float(arr[bad][0]):.6g}); damaged file or wrong units?")
        files.append({"file": path.name, "times": len(f.time_s), "grid": "regular" if f.lat.ndim == 1 else "projected"})
        slabs.append((f.time_s, iso, surf))
    t = np.concatenate([s[0] for s in slabs])
    order = np.argsort(t, kind="stable")
    _, first = np.unique(t[order], return_index=True)
    keep = order[first]
    counts["duplicate_valid_time"] = int(t.size - keep.size)
    counts["valid_times"] = int(keep.size)
    iso = {k: np.concatenate([s[1][k] for s in slabs])[keep] for k in ISOBARIC_VARS.values()}
    surf = {k: np.concatenate([s[2][k] for s in slabs])[keep] for k in SURFACE_VARS.values()}
    for name, arr in {**iso, **surf}.items():
        if not np.isfinite(arr).all():
            raise GribFileError(f"{where or 'GRIB files'}: field {name} has {int((~np.isfinite(arr)).sum())} missing "
                                f"values inside the routes' area")
    cube = WeatherCube(time_s=t[keep], level_hpa=levels, lat_deg=grid[0], lon_deg=grid[1], isobaric=iso, surface=surf)
    return CubeBuild(cube, files, counts)


def routes_area(bboxes: list[BoundingBox]) -> BoundingBox:
    """Union of the routes' bounding boxes."""
    return BoundingBox(min(b.lon_min for b in bboxes), max(b.lon_max for b in bboxes),
                       min(b.lat_min for b in bboxes), max(b.lat_max for b in bboxes))
