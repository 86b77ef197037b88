"""Read surveillance files (OpenSky ``state_vectors_data4`` SI layout or ``traffic`` layout) into the
canonical ``surveillance_points`` table (docs/architecture.md), counting every rejected row by reason.

Layouts are detected from the column names of each file:

* OpenSky SI: ``time`` (epoch s or timestamp), ``icao24``, ``lat``, ``lon``, ``baroaltitude`` (m),
  ``geoaltitude`` (m), ``velocity`` (m/s), ``heading`` (°), ``vertrate`` (m/s), ``callsign``, ``onground``.
* traffic: ``timestamp``, ``icao24``, ``latitude``, ``longitude``, ``altitude`` (ft), ``geoaltitude`` (ft),
  ``groundspeed`` (kt), ``track`` (°), ``vertical_rate`` (ft/min), ``callsign``, ``onground``.

Numeric epoch times above 1e11 are taken as milliseconds (traffic's JSON export), otherwise seconds.
When the file carries the time of the last position message (OpenSky ``lastposupdate``, traffic
``last_position``), ``time_s`` is that time: the row's position was measured then, not at the state-vector
time (up to ~1 s earlier at 1 Hz, i.e. up to ~250 m along track), and a stale repeated position then shows up
as a repeated time (reason ``duplicate_time``).
Landing files are only opened for reading.
"""

from __future__ import annotations

import gzip
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from pipeline.ingest.config import IngestConfig
from pipeline.ingest.geo import FPM_TO_MPS, FT_TO_M, KT_TO_MPS

CANONICAL_COLUMNS = (
    "icao24", "callsign", "time_s", "lat_deg", "lon_deg", "alt_baro_m", "alt_geo_m",
    "gs_mps", "track_deg", "vrate_mps", "on_ground",
)


class RadarFileError(ValueError):
    """A radar file that cannot be read as either layout; the message names the file."""


class NoRadarFilesError(FileNotFoundError):
    """A month without any radar file."""


@dataclass(frozen=True)
class Layout:
    name: str
    columns: dict[str, str]
    """Canonical name → source column."""
    required: tuple[str, ...]
    scale: dict[str, float]
    """Canonical numeric column → factor to SI."""


OPENSKY = Layout(
    "opensky",
    {"time_s": "time", "icao24": "icao24", "lat_deg": "lat", "lon_deg": "lon", "alt_baro_m": "baroaltitude",
     "alt_geo_m": "geoaltitude", "gs_mps": "velocity", "track_deg": "heading", "vrate_mps": "vertrate",
     "callsign": "callsign", "on_ground": "onground", "pos_time_s": "lastposupdate"},
    ("time_s", "icao24", "lat_deg", "lon_deg", "alt_baro_m"),
    {},
)
TRAFFIC = Layout(
    "traffic",
    {"time_s": "timestamp", "icao24": "icao24", "lat_deg": "latitude", "lon_deg": "longitude",
     "alt_baro_m": "altitude", "alt_geo_m": "geoaltitude", "gs_mps": "groundspeed", "track_deg": "track",
     "vrate_mps": "vertical_rate", "callsign": "callsign", "on_ground": "onground", "pos_time_s": "last_position"},
    ("time_s", "icao24", "lat_deg", "lon_deg", "alt_baro_m"),
    {"alt_baro_m": FT_TO_M, "alt_geo_m": FT_TO_M, "gs_mps": KT_TO_MPS, "vrate_mps": FPM_TO_MPS},
)
LAYOUTS = (OPENSKY, TRAFFIC)
_NUMERIC = ("lat_deg", "lon_deg", "alt_baro_m", "alt_geo_m", "gs_mps", "track_deg", "vrate_mps")


def _file_columns(path: Path) -> list[str]:
    name = path.name.lower()
    try:
        if name.endswith(".parquet"):
            return list(pq.read_schema(path).names)
        opener = gzip.open if name.endswith(".gz") else open
        with opener(path, "rt", encoding="utf-8", errors="replace") as fh:
            header = fh.readline().strip()
    except (OSError, EOFError, pa.ArrowException) as exc:
        raise RadarFileError(f"{path}: cannot read radar file header: {exc}") from None
    if not header:
        raise RadarFileError(f"{path}: empty radar file (no header line)")
    return [c.strip().strip('"') for c in header.split(",")]


def detect_layout(path: Path, columns: list[str]) -> Layout:
    """The layout whose required columns are all present; otherwise a RadarFileError naming what is missing."""
    present = set(columns)
    best, best_missing = None, None
    for layout in LAYOUTS:
        missing = [layout.columns[c] for c in layout.required if layout.columns[c] not in present]
        if not missing:
            return layout
        if best_missing is None or len(missing) < len(best_missing):
            best, best_missing = layout, missing
    raise RadarFileError(
        f"{path}: not a recognised radar layout; closest is {best.name!r}, which is missing column(s) "
        f"{best_missing}; file has columns {sorted(present)}"
    )


def _read_table(path: Path, layout: Layout, columns: list[str]) -> pd.DataFrame:
    wanted = [src for src in layout.columns.values() if src in columns]
    try:
        if path.name.lower().endswith(".parquet"):
            return pq.read_table(path, columns=wanted).to_pandas()
        types = {c: pa.string() for c in ("icao24", "callsign") if c in wanted}
        try:
            table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
                include_columns=wanted, column_types=types, strings_can_be_null=True))
            return table.to_pandas()
        except pa.ArrowInvalid:
            # Values that do not parse (text in a numeric column): read as text, coerce and count below.
            return pd.read_csv(path, usecols=wanted, dtype=str, keep_default_na=True)
    except (OSError, EOFError, pa.ArrowException, ValueError, pd.errors.ParserError) as exc:
        raise RadarFileError(f"{path}: cannot read radar file: {exc}") from None


def datetime_to_epoch_s(ts: pd.Series) -> np.ndarray:
    """Float epoch seconds of a datetime series (naive values are UTC), NaN where missing; any resolution."""
    ts = ts.dt.tz_localize("UTC") if getattr(ts.dt, "tz", None) is None else ts.dt.tz_convert("UTC")
    ns = ts.astype("datetime64[ns, UTC]").astype("int64").to_numpy()
    return np.where(ts.isna().to_numpy(), np.nan, ns / 1e9)


def _epoch_seconds(s: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """Float epoch seconds and a mask of values that were present but did not parse."""
    if pd.api.types.is_datetime64_any_dtype(s):
        return datetime_to_epoch_s(s), np.zeros(len(s), dtype=bool)
    num = pd.to_numeric(s, errors="coerce")
    if num.notna().sum() < s.notna().sum():  # text timestamps such as "2016-04-01 10:00:00+00:00"
        t = datetime_to_epoch_s(pd.to_datetime(s, utc=True, errors="coerce", format="mixed"))
        return t, s.notna().to_numpy() & np.isnan(t)
    t = num.to_numpy(dtype=np.float64)
    if np.isfinite(t).any() and np.nanmedian(t) > 1e11:  # milliseconds (traffic JSON export)
        t = t / 1000.0
    return t, np.zeros(len(s), dtype=bool)


def _clean_text(s: pd.Series, lower: bool) -> np.ndarray:
    """Stripped (and lower-cased) text, "" where missing; done on the few distinct values, not every row."""
    cat = s.astype("category")
    cats = cat.cat.categories.astype(str).str.strip()
    values = np.asarray(cats.str.lower() if lower else cats, dtype=object)
    codes = cat.cat.codes.to_numpy()
    if values.size == 0:
        return np.full(len(s), "", dtype=object)
    return np.where(codes >= 0, values[np.maximum(codes, 0)], "").astype(object)


def _bool_column(s: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    if pd.api.types.is_bool_dtype(s):
        return s.fillna(False).to_numpy(dtype=bool), np.zeros(len(s), dtype=bool)
    text = s.astype(str).str.strip().str.lower()
    true = text.isin(["true", "1", "t", "yes", "1.0"])
    false = text.isin(["false", "0", "f", "no", "0.0", "nan", "none", "", "<na>"])
    return true.to_numpy(), ~(true | false).to_numpy()


def to_canonical(raw: pd.DataFrame, layout: Layout, path: Path, cfg: IngestConfig) -> tuple[pd.DataFrame, Counter]:
    """Map one file's rows to the canonical schema, validate types and ranges, count rejections."""
    n = len(raw)
    reasons: Counter = Counter()
    out: dict[str, np.ndarray] = {}
    unparseable = np.zeros(n, dtype=bool)
    src = layout.columns

    out["time_s"], bad = _epoch_seconds(raw[src["time_s"]])
    unparseable |= bad
    if src["pos_time_s"] in raw:
        pos_t, _ = _epoch_seconds(raw[src["pos_time_s"]])
        out["time_s"] = np.where(np.isfinite(pos_t), pos_t, out["time_s"])
    for col in ("icao24", "callsign"):
        out[col] = _clean_text(raw[src[col]], lower=col == "icao24") if src[col] in raw else np.full(n, "", dtype=object)
    for col in _NUMERIC:
        if src[col] in raw:
            s = raw[src[col]]
            num = pd.to_numeric(s, errors="coerce")
            unparseable |= (s.notna() & num.isna()).to_numpy()
            out[col] = num.to_numpy(dtype=np.float64) * layout.scale.get(col, 1.0)
        else:
            out[col] = np.full(n, np.nan)
    if src["on_ground"] in raw:
        out["on_ground"], bad = _bool_column(raw[src["on_ground"]])
        unparseable |= bad
    else:
        out["on_ground"] = np.zeros(n, dtype=bool)
    df = pd.DataFrame({c: out[c] for c in CANONICAL_COLUMNS})

    # Each rejected row is counted once, under the first reason that applies (order below).
    checks = [
        ("unparseable_value", unparseable),
        ("missing_time", ~np.isfinite(df["time_s"].to_numpy())),
        ("missing_icao24", (df["icao24"] == "").to_numpy()),
        ("missing_position", ~(np.isfinite(df["lat_deg"]) & np.isfinite(df["lon_deg"])).to_numpy()),
        ("position_out_of_range", ((df["lat_deg"].abs() > 90) | (df["lon_deg"].abs() > 180)).to_numpy()),
        ("altitude_out_of_range", ((df["alt_baro_m"] < cfg.alt_min_m) | (df["alt_baro_m"] > cfg.alt_max_m)).to_numpy()),
        ("speed_out_of_range", ((df["gs_mps"] < 0) | (df["gs_mps"] > cfg.gs_max_mps)).to_numpy()),
    ]
    rejected = np.zeros(n, dtype=bool)
    for reason, mask in checks:
        new = mask & ~rejected
        if new.any():
            reasons[reason] += int(new.sum())
        rejected |= new
    return df.loc[~rejected].reset_index(drop=True), reasons


@dataclass
class RadarRead:
    points: pd.DataFrame
    rows_in: int
    rejections: Counter
    files: list[dict]
    """Per file: name, layout, rows."""


def read_radar_files(paths: list[Path], cfg: IngestConfig | None = None, where: str = "") -> RadarRead:
    """Read, map, validate and de-duplicate a month's radar files into ``surveillance_points``."""
    cfg = cfg or IngestConfig()
    if not paths:
        raise NoRadarFilesError(f"no radar files (*.parquet, *.csv, *.csv.gz) in {where or 'the given list'}")
    frames, reasons, files, rows_in = [], Counter(), [], 0
    for path in paths:
        path = Path(path)
        columns = _file_columns(path)
        layout = detect_layout(path, columns)
        raw = _read_table(path, layout, columns)
        rows_in += len(raw)
        df, r = to_canonical(raw, layout, path, cfg)
        reasons.update(r)
        files.append({"file": path.name, "layout": layout.name, "rows": len(raw)})
        frames.append(df)
    points = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=CANONICAL_COLUMNS)
    points = points.sort_values(["icao24", "time_s"], kind="stable", ignore_index=True)
    # Rows sharing (icao24, time_s) are adjacent now; only those can be duplicates of each other.
    icao, t = points["icao24"].to_numpy(), points["time_s"].to_numpy()
    same_as_prev = np.zeros(len(points), dtype=bool)
    if len(points) > 1:
        same_as_prev[1:] = (icao[1:] == icao[:-1]) & (t[1:] == t[:-1])
    in_group = same_as_prev.copy()
    in_group[:-1] |= same_as_prev[1:]
    exact = np.zeros(len(points), dtype=bool)
    if in_group.any():
        exact[np.flatnonzero(in_group)] = points.loc[in_group].duplicated(keep="first").to_numpy()
    # Two different reports for one aircraft at one instant cannot both be right; keep the first.
    conflicting = same_as_prev & ~exact
    if exact.any():
        reasons["exact_duplicate"] += int(exact.sum())
    if conflicting.any():
        reasons["duplicate_time"] += int(conflicting.sum())
    points = points.loc[~same_as_prev].reset_index(drop=True)
    points["on_ground"] = points["on_ground"].astype(bool)
    return RadarRead(points=points, rows_in=rows_in, rejections=reasons, files=files)
