"""Writers for the landing formats (OpenSky/traffic parquet, GFS GRIB2) and the truth sidecar.

Every file is written deterministically: explicit Arrow schemas without pandas metadata, rows in a stable
order, GRIB with fixed simple packing, so the same seed gives byte-identical files.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.synth.atmosphere import SynopticWeather
from pipeline.weather.grib_write import gfs_archive_name, write_gfs_grib2

OPENSKY_SCHEMA = pa.schema([
    ("time", pa.int64()), ("icao24", pa.string()), ("lat", pa.float64()), ("lon", pa.float64()),
    ("velocity", pa.float64()), ("heading", pa.float64()), ("vertrate", pa.float64()), ("callsign", pa.string()),
    ("onground", pa.bool_()), ("alert", pa.bool_()), ("spi", pa.bool_()), ("squawk", pa.string()),
    ("baroaltitude", pa.float64()), ("geoaltitude", pa.float64()), ("lastposupdate", pa.float64()),
    ("lastcontact", pa.float64()), ("hour", pa.int64()),
])
TRAFFIC_SCHEMA = pa.schema([
    ("timestamp", pa.timestamp("ms", tz="UTC")), ("icao24", pa.string()), ("latitude", pa.float64()),
    ("longitude", pa.float64()), ("groundspeed", pa.float64()), ("track", pa.float64()),
    ("vertical_rate", pa.float64()), ("callsign", pa.string()), ("onground", pa.bool_()), ("alert", pa.bool_()),
    ("spi", pa.bool_()), ("squawk", pa.string()), ("altitude", pa.float64()), ("geoaltitude", pa.float64()),
    ("last_position", pa.timestamp("ms", tz="UTC")), ("hour", pa.timestamp("s", tz="UTC")),
])
GRID_LATS = np.arange(45.0, 34.99, -0.5)
GRID_LONS = np.arange(-10.0, 5.01, 0.5)
GRID_LEVELS_HPA = np.array([1000, 975, 950, 925, 900, 850, 800, 750, 700, 650, 600, 550, 500, 450, 400, 350, 300,
                            250, 200, 150, 100], dtype=float)
FT, KT = 0.3048, 0.514444


def write_parquet(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="zstd", write_statistics=True)


def opensky_table(cols: dict[str, np.ndarray], rows: np.ndarray) -> pa.Table:
    arrays = []
    for f in OPENSKY_SCHEMA:
        v = cols[f.name][rows]
        arrays.append(pa.array(v.tolist() if v.dtype == object else v, type=f.type, from_pandas=True))
    return pa.Table.from_arrays(arrays, schema=OPENSKY_SCHEMA)


def traffic_table(cols: dict[str, np.ndarray], rows: np.ndarray) -> pa.Table:
    """The ``traffic`` library layout: renamed columns in ft, kt, ft/min (rounded), tz-aware timestamps."""
    c = {k: v[rows] for k, v in cols.items()}
    cs = [None if x is None else str(x).strip() for x in c["callsign"]]
    data = {
        "timestamp": (c["time"] * 1000).astype("datetime64[ms]"), "icao24": c["icao24"].tolist(),
        "latitude": c["lat"], "longitude": c["lon"], "groundspeed": np.round(c["velocity"] / KT),
        "track": c["heading"], "vertical_rate": np.round(c["vertrate"] / FT * 60.0),
        "callsign": cs, "onground": c["onground"], "alert": c["alert"], "spi": c["spi"], "squawk": c["squawk"].tolist(),
        "altitude": np.round(c["baroaltitude"] / FT), "geoaltitude": np.round(c["geoaltitude"] / FT),
        "last_position": np.round(c["lastposupdate"] * 1000).astype("int64").astype("datetime64[ms]"),
        "hour": c["hour"].astype("datetime64[s]"),
    }
    arrays = [pa.array(data[f.name], type=f.type, from_pandas=True) for f in TRAFFIC_SCHEMA]
    return pa.Table.from_arrays(arrays, schema=TRAFFIC_SCHEMA)


def write_radar_days(cols: dict[str, np.ndarray], radar_dir: Callable[[str], Path], start_s: float, end_s: float,
                     traffic_layout_day: int | None) -> list[Path]:
    """One OpenSky-layout file per day of the period (``traffic_layout_day`` in the ``traffic`` layout), rows
    ordered by time then aircraft; rows of days outside the period are not delivered (an archive cut)."""
    order = np.lexsort((cols["icao24"].astype(str), cols["time"]))
    cols = {k: v[order] for k, v in cols.items()}
    day = cols["time"] // 86400
    paths = []
    for d in np.unique(day):
        rows = np.flatnonzero(day == d)
        date = pd.Timestamp(int(d) * 86400, unit="s", tz="UTC")
        month = f"{date:%Y-%m}"
        if not start_s <= d * 86400 < end_s:
            continue  # a flight spilling past the period end: not delivered, like any archive cut
        if traffic_layout_day is not None and date.day == traffic_layout_day:
            p = radar_dir(month) / f"traffic_{date:%Y-%m-%d}.parquet"
            write_parquet(traffic_table(cols, rows), p)
        else:
            p = radar_dir(month) / f"states_{date:%Y-%m-%d}.parquet"
            write_parquet(opensky_table(cols, rows), p)
        paths.append(p)
    return paths


def gfs_grids(w: SynopticWeather, valid_s: float) -> tuple[dict, dict]:
    lev, lat, lon = np.meshgrid(GRID_LEVELS_HPA, GRID_LATS, GRID_LONS, indexing="ij")
    iso = w.isobaric(lon, lat, lev, np.full(lev.shape, valid_s))
    la2, lo2 = np.meshgrid(GRID_LATS, GRID_LONS, indexing="ij")
    sf = w.surface(lo2, la2, np.full(la2.shape, valid_s))
    return ({"t": iso["t_k"], "r": iso["r_pct"], "u": iso["u_mps"], "v": iso["v_mps"]},
            {"sp": sf["sp_pa"], "gust": sf["gust_mps"]})


def gfs_cycles(start_s: float, end_s: float) -> list[tuple[float, int]]:
    """(reference time, step h): cycles 00/06/12/18 with f000 and f003, and f006 for the last cycle of each
    month (and of the window), so that every month folder covers its month up to the next 00Z."""
    out = []
    refs = np.arange(start_s, end_s, 6 * 3600.0)
    for r in refs:
        out += [(float(r), 0), (float(r), 3)]
        nxt = r + 6 * 3600.0
        if nxt >= end_s or datetime.fromtimestamp(nxt, tz=UTC).day == 1 and nxt % 86400.0 == 0:
            out.append((float(r), 6))
    return out


def write_gfs(w: SynopticWeather, gfs_root: Path, start_s: float, end_s: float) -> list[Path]:
    paths = []
    for ref_s, step in gfs_cycles(start_s, end_s):
        ref = datetime.fromtimestamp(ref_s, tz=UTC)
        iso, sfc = gfs_grids(w, ref_s + step * 3600.0)
        p = gfs_root / f"{ref:%Y-%m}" / gfs_archive_name(ref, step)
        write_gfs_grib2(p, reference_time=ref, step_h=step, lats_deg=GRID_LATS, lons_deg=GRID_LONS,
                        levels_hpa=GRID_LEVELS_HPA, isobaric=iso, surface=sfc)
        paths.append(p)
    return paths
