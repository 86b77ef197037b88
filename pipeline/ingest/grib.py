"""GRIB files → the per-month ``WeatherCube`` (docs/architecture.md), paper §5.1's six weather features.

A month's files come from one weather source (``gfs`` or ``era5``, ``pipeline.ingest.grib_sources``); each
file's framing is checked first (``grib_framing``), then it is decoded by cfgrib (``grib_cfgrib``) or, for
regular lat/lon GFS GRIB2, optionally by the direct eccodes reader (``grib_eccodes``). Ensemble files are
reduced to the configured member choice per file, before anything is stacked in time. Longitudes are
normalised to −180…180 and the grid is cut to the routes' area plus a margin. Regular lat/lon grids (global
0–360° or regional) are used as they are; projected grids with 2-D latitude/longitude (e.g. NAM on a Lambert
grid) are regridded linearly (Delaunay triangulation of the source points) onto a regular lat/lon grid
covering the area. The isobaric and surface groups are stacked by valid time and joined at the times both
have (ERA5 delivers them in separate files).
"""

from __future__ import annotations

import multiprocessing
import tempfile
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.config import BoundingBox
from pipeline.ingest.grib_cfgrib import read_weather_file
from pipeline.ingest.grib_framing import GribFileError, check_grib_framing, grib_message_spans
from pipeline.ingest.grib_sources import WEATHER_SOURCES, GribFields, parse_ensemble, weather_source
from pipeline.weather.cube import WeatherCube

__all__ = ["WEATHER_SOURCES", "CubeBuild", "GribFields", "GribFileError", "build_weather_cube", "check_grib_framing",
           "grib_message_spans", "read_gfs_file", "read_weather_file", "routes_area", "target_grid"]

ISOBARIC_VARS = {"t": "t_k", "r": "r_pct", "u": "u_mps", "v": "v_mps"}
SURFACE_VARS = {"sp": "sp_pa", "gust": "gust_mps"}
"""GFS short names → cube names (the eccodes reader's fields; ``grib_sources`` has every source's)."""
PLAUSIBLE = {"t_k": (150.0, 350.0), "r_pct": (-1.0, 110.0), "u_mps": (-150.0, 150.0), "v_mps": (-150.0, 150.0),
             "sp_pa": (30000.0, 110000.0), "gust_mps": (-0.5, 100.0)}
"""Physical ranges: GRIB has no checksum, so damaged data sections are caught by their values."""


def read_gfs_file(path: Path, index_dir: str | None = None, ensemble: str = "control") -> GribFields:
    """The six GFS fields of one file on its native grid (``index_dir``: where cfgrib may keep its index)."""
    return read_weather_file(path, index_dir, source="gfs", ensemble=ensemble)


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
    """Per file: name, valid times, grid kind, groups read, ensemble members present and the choice applied."""
    counts: Counter
    """``valid_times``, ``duplicate_valid_time``, ``valid_times_without_surface`` / ``_without_isobaric``
    (split sources), ``files_with_members``, ``ensemble_members_max`` and the GRIB libraries' messages
    (``cfgrib_skipped_variable``, ``python_warning_*`` …) summed over the files."""
    source: str = "gfs"
    ensemble: str = "control"
    """The member choice applied to ensemble files (``control``, ``mean`` or ``member:N``)."""
    notes: list[str] = field(default_factory=list)
    """A few of the GRIB libraries' messages, as ``file: message``."""


GRIB_READERS = ("cfgrib", "eccodes")


def _read_one(path: Path, index_dir: str, reader: str, source: str, ensemble: str) -> GribFields:
    if reader == "eccodes" and source == "gfs":
        from pipeline.ingest.grib_eccodes import NotRegularLatLon, read_gfs_file_eccodes

        try:
            return read_gfs_file_eccodes(path, ensemble=ensemble)
        except NotRegularLatLon:
            pass  # projected grids, GRIB1 …: the general cfgrib path
    return read_weather_file(path, index_dir, source=source, ensemble=ensemble)


def _read_all(paths: list[Path], workers: int, reader: str, source: str, ensemble: str):
    """Decode the files (eccodes decoding dominates), in ``workers`` forked processes when more than one.
    cfgrib keeps its index in a private temporary directory, never next to the data."""
    if reader not in GRIB_READERS:
        raise ValueError(f"unknown GRIB reader {reader!r}; choose one of {GRIB_READERS}")
    n = len(paths)
    with tempfile.TemporaryDirectory(prefix="cfgrib-index-") as index_dir:
        if workers <= 1 or n < 2 or "fork" not in multiprocessing.get_all_start_methods():
            yield from (_read_one(p, index_dir, reader, source, ensemble) for p in paths)
            return
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork")) as pool:
            yield from pool.map(_read_one, paths, [index_dir] * n, [reader] * n, [source] * n, [ensemble] * n,
                                chunksize=8)


def _stack_by_time(slabs: list[tuple[np.ndarray, dict]], names) -> tuple[np.ndarray, dict, int]:
    """Concatenate (times, fields) slabs, sort by valid time and keep the first of duplicate times."""
    t = np.concatenate([s[0] for s in slabs])
    order = np.argsort(t, kind="stable")
    _, first = np.unique(t[order], return_index=True)
    keep = order[first]
    return t[keep], {k: np.concatenate([s[1][k] for s in slabs])[keep] for k in names}, int(t.size - keep.size)


def _check_plausible(path: Path, fields: dict) -> None:
    for name, arr in fields.items():
        lo, hi = PLAUSIBLE[name]
        bad = np.isfinite(arr) & ((arr < lo) | (arr > hi))
        if bad.any():
            raise GribFileError(f"{path}: {int(bad.sum())} values of {name} outside the physical range "
                                f"[{lo}, {hi}] (e.g. {float(arr[bad][0]):.6g}); damaged file or wrong units?")


def build_weather_cube(paths: list[Path], area: BoundingBox, step_deg: float = 0.25, where: str = "",
                       margin_deg: float = 1.0, workers: int = 1, reader: str = "cfgrib", source: str = "gfs",
                       ensemble: str = "control") -> CubeBuild:
    """Read every GRIB file of ``source`` (``gfs`` or ``era5``), cut/regrid to ``area`` padded by ``margin_deg``
    (as far as the grid reaches; the unpadded area must be covered) and stack by valid time into one
    ``WeatherCube``. ``ensemble`` chooses among the members of ensemble files (``control``, ``mean``,
    ``member:N``); the eccodes ``reader`` applies to GFS GRIB2 only (other files go through cfgrib)."""
    src = weather_source(source)
    parse_ensemble(ensemble)
    if not paths:
        raise GribFileError(f"no GRIB files (*.grib2, *.grb2, *.grib, *.grb, *.grib1) in {where or 'the given list'}")
    counts: Counter = Counter()
    files, iso_slabs, surf_slabs, grid, levels, cache, notes = [], [], [], None, None, {}, []
    paths = sorted(Path(p) for p in paths)
    for path, f in zip(paths, _read_all(paths, workers, reader, source, ensemble), strict=True):
        if f.lat.ndim == 1:
            lat, lon, iso, surf = _cut_regular(f, area, margin_deg, path)
        else:
            lat, lon, iso, surf = _regrid_projected(f, area, margin_deg, step_deg, path, cache)
        lat_order, lev_order = np.argsort(lat), np.argsort(f.level_hpa)
        lat, lev = lat[lat_order], f.level_hpa[lev_order]
        iso = {k: v[:, lev_order][:, :, lat_order] for k, v in iso.items()}
        surf = {k: v[:, lat_order] for k, v in surf.items()}
        if grid is None:
            grid = (lat, lon)
        elif not (grid[0].shape == lat.shape and grid[1].shape == lon.shape and np.allclose(grid[0], lat)
                  and np.allclose(grid[1], lon)):
            raise GribFileError(f"{path}: grid differs from the month's first file ({files[0]['file']})")
        if iso and levels is None:
            levels = lev
        elif iso and not np.array_equal(levels, lev):
            common = np.intersect1d(levels, lev)
            raise GribFileError(f"{path}: pressure levels {lev.tolist()} differ from the month's first file "
                                f"({levels.tolist()}; common: {common.tolist()})")
        _check_plausible(path, {**iso, **surf})
        groups = "+".join(g for g, d in (("isobaric", iso), ("surface", surf)) if d)
        files.append({"file": path.name, "times": len(f.time_s if iso else f.surface_times),
                      "grid": "regular" if f.lat.ndim == 1 else "projected", "groups": groups,
                      "members": len(f.members), "ensemble": ensemble if len(f.members) > 1 else "deterministic"})
        counts.update(f.notes)
        counts["files_with_members"] += int(len(f.members) > 1)
        counts["ensemble_members_max"] = max(counts["ensemble_members_max"], len(f.members))
        notes += [f"{path.name}: {n}" for n in f.note_samples]
        if iso:
            iso_slabs.append((f.time_s, iso))
        if surf:
            surf_slabs.append((f.surface_times, surf))
    return _join_groups(iso_slabs, surf_slabs, levels, grid, files, counts, where, src, ensemble, notes)


def _join_groups(iso_slabs, surf_slabs, levels, grid, files, counts, where, src, ensemble, notes) -> CubeBuild:
    """The month's cube at the valid times that both field groups have (counted where one lacks a time)."""
    label = where or "GRIB files"
    for slabs, group in ((iso_slabs, f"isobaric fields {list(src.isobaric)}"),
                         (surf_slabs, f"surface fields {[src.surface_label(c) for c in src.surface]}")):
        if not slabs:
            raise GribFileError(f"{label}: no file has the {group} ({src.name} source)")
    t_iso, iso, dup_iso = _stack_by_time(iso_slabs, list(src.isobaric.values()))
    t_surf, surf, dup_surf = _stack_by_time(surf_slabs, list(src.surface))
    t = np.intersect1d(t_iso, t_surf)
    if t.size == 0:
        raise GribFileError(f"{label}: the isobaric and the surface fields share no valid time (isobaric "
                            f"{t_iso.size} times from {t_iso.min():.0f} s, surface {t_surf.size} from {t_surf.min():.0f} s)")
    in_iso, in_surf = np.isin(t_iso, t), np.isin(t_surf, t)
    counts["duplicate_valid_time"] = max(dup_iso, dup_surf)
    counts["valid_times"] = int(t.size)
    if src.split_groups:
        counts["valid_times_without_surface"] = int((~in_iso).sum())
        counts["valid_times_without_isobaric"] = int((~in_surf).sum())
    iso = {k: v[in_iso] for k, v in iso.items()}
    surf = {k: v[in_surf] for k, v in surf.items()}
    for name, arr in {**iso, **surf}.items():
        if not np.isfinite(arr).all():
            raise GribFileError(f"{label}: field {name} has {int((~np.isfinite(arr)).sum())} missing "
                                f"values inside the routes' area")
    cube = WeatherCube(time_s=t, level_hpa=levels, lat_deg=grid[0], lon_deg=grid[1], isobaric=iso, surface=surf)
    return CubeBuild(cube, files, counts, source=src.name, ensemble=ensemble, notes=notes[:20])


def routes_area(bboxes: list[BoundingBox]) -> BoundingBox:
    """Union of the routes' bounding boxes."""
    return BoundingBox(min(b.lon_min for b in bboxes), max(b.lon_max for b in bboxes),
                       min(b.lat_min for b in bboxes), max(b.lat_max for b in bboxes))
