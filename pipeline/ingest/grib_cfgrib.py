"""One GRIB file → ``GribFields`` through cfgrib, for any weather source (``pipeline.ingest.grib_sources``).

Files are opened with cfgrib, one dataset per level type or field (``filter_by_keys``). No index file is ever
written next to the read-only landing data: ``indexpath=""`` by default, or an index in a private temporary
directory (``index_dir``) so that later opens reuse the first scan of the file.

cfgrib reports what it skips through Python logging (with a traceback, e.g. ``skipping variable ...
DatasetBuildError`` on NAM files whose extra surface fields have other time steps) and through warnings.
While a file is read these are counted into ``GribFields.notes`` instead of being printed; what the cube
needs is checked explicitly, so a skipped field that matters still fails with its name.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pipeline.ingest.grib_framing import GribFileError, check_grib_framing
from pipeline.ingest.grib_sources import GribFields, select_ensemble, weather_source
from pipeline.weather.grib_write import ERA5_PARAM_IDS

GRID_DIMS = ("latitude", "longitude", "y", "x", "values")
_MAX_NOTE_SAMPLES = 5

# Index keys cfgrib reads for every message but this reader never uses (attributes only): skipping them saves
# about a quarter of the decoding time; the arrays are identical.
_UNUSED_INDEX_KEYS = ["cfName", "cfVarName", "name", "units", "gridDefinitionDescription", "centreDescription",
                      "md5GridSection", "missingValue", "totalNumber", "NV", "subCentre", "dataType", "stepUnits"]


class _CountingHandler(logging.Handler):
    def __init__(self, notes: Counter, samples: list[str]):
        super().__init__(logging.DEBUG)
        self.notes, self.samples = notes, samples

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno < logging.WARNING:
            return
        text = record.getMessage()
        if text.startswith("skipping variable"):
            kind = "cfgrib_skipped_variable"
        elif text.startswith("skipping corrupted"):
            kind = "cfgrib_skipped_corrupt_message"
        else:
            kind = f"cfgrib_{record.levelname.lower()}"
        self.notes[kind] += 1
        if record.exc_info and record.exc_info[1] is not None:
            text += f" ({type(record.exc_info[1]).__name__}: {str(record.exc_info[1]).splitlines()[0]})"
        if text not in self.samples and len(self.samples) < _MAX_NOTE_SAMPLES:
            self.samples.append(text)


@contextmanager
def cfgrib_messages_counted(notes: Counter, samples: list[str]):
    """Count cfgrib's log records (WARNING and above) and Python warnings instead of printing them."""
    logger = logging.getLogger("cfgrib")
    handler, propagate = _CountingHandler(notes, samples), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
        for w in caught:
            notes[f"python_warning_{w.category.__name__}"] += 1
            text = str(w.message).splitlines()[0] if str(w.message) else w.category.__name__
            if text not in samples and len(samples) < _MAX_NOTE_SAMPLES:
                samples.append(text)
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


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


def _time_major(da, spatial: tuple[str, ...], ensemble: str, what: str):
    """[valid time, *spatial] float32 array for the chosen ensemble member(s), its epoch seconds, the ensemble
    numbers present and the number of empty time/step slots dropped.

    cfgrib's ``number`` dimension is resolved first, so members never enter the time axis; its ``time``/``step``
    dimensions are stacked into one valid-time axis. cfgrib fills that time × step hypercube with NaN where no
    message exists (ERA5's gust is a forecast maximum from 06 and 18 UTC runs, so a month's first or last
    run may lack some steps): slots that are NaN for every member and grid point are such holes and are
    dropped (and counted), not taken for missing data."""
    numbers = np.atleast_1d(da["number"].values).astype(int) if "number" in da.coords else np.array([0])
    if "number" not in da.dims:
        da = da.expand_dims("number")
    extra = [d for d in da.dims if d not in spatial and d != "number"]
    if extra:
        da = da.stack(_vt=extra)
    else:
        da = da.expand_dims("_vt")
    da = da.transpose("number", "_vt", *spatial)
    vt = np.atleast_1d(da["valid_time"].values).astype("datetime64[ns]").astype("int64") / 1e9
    raw = np.asarray(da.values, dtype=np.float32)
    holes = 0
    if len(extra) > 1:
        filled = ~np.isnan(raw).reshape(raw.shape[0], raw.shape[1], -1).all(axis=(0, 2))
        holes = int((~filled).sum())
        raw, vt = raw[:, filled], vt[filled]
    arr = select_ensemble(raw, numbers, ensemble, what)
    return arr, vt, tuple(int(n) for n in numbers), holes


def _grid_of(ds, da, path: Path):
    grid_dims = tuple(d for d in da.dims if d in GRID_DIMS)
    if "values" in grid_dims:
        raise GribFileError(f"{path}: unstructured/reduced grids are not supported (dims {da.dims}); request a "
                            f"regular lat/lon grid")
    return grid_dims, np.asarray(ds["latitude"].values, np.float64), np.asarray(ds["longitude"].values, np.float64)


def _surface_fields(path: Path, src, index_dir: str | None) -> tuple[dict, list]:
    """cube name → (dataset, short name) for each surface field found, and the datasets opened."""
    if src.name == "gfs":
        ds = _open(path, {"typeOfLevel": "surface", "stepType": "instant"}, index_dir)
        found = {cube: (ds, shorts[0]) for cube, shorts in src.surface.items() if shorts[0] in ds.data_vars}
        return found, [ds]
    # ERA5: a surface field's level type (surface, or 10 m above ground in GRIB2) and step type (the gust is a
    # maximum since the previous post-processing) vary with the product, so each is opened by its parameter id
    # (an index key already, so the file's first index is reused rather than rebuilt).
    found, opened = {}, []
    for cube, shorts in src.surface.items():
        for short in shorts:
            ds = _open(path, {"paramId": ERA5_PARAM_IDS[short]}, index_dir)
            opened.append(ds)
            if ds.data_vars:  # one parameter; cfgrib names it by its CF name (10fg → fg10)
                found[cube] = (ds, next(iter(ds.data_vars)))
                break
    return found, opened


def _check_groups(path: Path, src, pl, surf_found: dict, surf_opened: list) -> tuple[bool, bool]:
    iso_missing = [s for s in src.isobaric if s not in pl.data_vars]
    surf_missing = [src.surface_label(c) for c in src.surface if c not in surf_found]
    iso_ok, surf_ok = not iso_missing, not surf_missing
    iso_partial = iso_missing and len(iso_missing) < len(src.isobaric)
    surf_partial = surf_missing and len(surf_missing) < len(src.surface)
    if (iso_ok and surf_ok) or (src.split_groups and (iso_ok or surf_ok) and not iso_partial and not surf_partial):
        return iso_ok, surf_ok
    problems = []
    if iso_missing and (iso_partial or not src.split_groups or not surf_ok):
        problems.append(f"isobaricInhPa field(s) {iso_missing} (present: {sorted(map(str, pl.data_vars))})")
    if surf_missing and (surf_partial or not src.split_groups or not iso_ok):
        present = sorted({str(short) for ds in surf_opened for short in ds.data_vars})
        problems.append(f"surface field(s) {surf_missing} (present: {present})")
    rule = ("all of t, r, u, v on pressure levels or all of the surface fields (or both)" if src.split_groups
            else "t, r, u, v on pressure levels and the surface fields")
    raise GribFileError(f"{path}: missing {' and '.join(problems)}; each {src.name} file must hold {rule}")


def read_weather_file(path: Path, index_dir: str | None = None, source: str = "gfs",
                      ensemble: str = "control") -> GribFields:
    """The source's fields of one file on its native grid, for the chosen ensemble member(s)."""
    path, src = Path(path), weather_source(source)
    check_grib_framing(path)
    notes, samples = Counter(), []
    opened = []
    try:
        with cfgrib_messages_counted(notes, samples):
            pl = _open(path, {"typeOfLevel": "isobaricInhPa"}, index_dir)
            opened.append(pl)
            surf_found, more = _surface_fields(path, src, index_dir)
            opened += more
            has_iso, has_surf = _check_groups(path, src, pl, surf_found, more)
            return _extract(path, src, pl, surf_found, has_iso, has_surf, ensemble, notes, samples)
    finally:
        for ds in opened:
            ds.close()


def _extract(path, src, pl, surf_found, has_iso, has_surf, ensemble, notes, samples) -> GribFields:
    iso, surf, members, grid = {}, {}, (0,), None
    times, levels, surf_times = np.array([]), np.array([]), None
    if has_iso:
        ref = pl["t"]
        grid_dims, lat, lon = _grid_of(pl, ref, path)
        grid = (lat, lon)
        levels = np.atleast_1d(pl["isobaricInhPa"].values).astype(np.float64)
        times = None
        for short, name in src.isobaric.items():
            da = pl[short]
            if "isobaricInhPa" not in da.dims:
                da = da.expand_dims("isobaricInhPa")
            arr, t, numbers, holes = _time_major(da, ("isobaricInhPa", *grid_dims), ensemble, f"{path}: field {short!r}")
            notes["time_step_slots_without_message"] += holes
            if times is not None and not np.array_equal(t, times):
                raise GribFileError(f"{path}: isobaric field {short!r} valid times differ from those of 't'")
            iso[name], times, members = arr, t, numbers
    if has_surf:
        for name, (ds, short) in surf_found.items():
            grid_dims, lat, lon = _grid_of(ds, ds[short], path)
            if grid is None:
                grid = (lat, lon)
            elif not (lat.shape == grid[0].shape and np.allclose(lat, grid[0]) and np.allclose(lon, grid[1])):
                raise GribFileError(f"{path}: surface field {short!r} is on another grid than the isobaric fields")
            arr, t, numbers, holes = _time_major(ds[short], grid_dims, ensemble, f"{path}: field {short!r}")
            notes["time_step_slots_without_message"] += holes
            if surf_times is not None and not np.array_equal(t, surf_times):
                raise GribFileError(f"{path}: surface field {short!r} valid times differ from the other surface field")
            surf[name], surf_times = arr, t
            members = members if has_iso else numbers
        if not src.split_groups and not np.array_equal(surf_times, times):
            raise GribFileError(f"{path}: surface field valid times differ from the isobaric ones")
    return GribFields(times, levels, grid[0], grid[1], iso, surf, surface_time_s=surf_times, members=members,
                      notes=notes, note_samples=samples)
