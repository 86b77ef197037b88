"""METAR archives (IEM ASOS CSV, Ogimet CSV) → ``metar_observations`` (docs/architecture.md), and the
paper's five destination features (§5.1: wind direction, wind speed kt, altimeter inHg, visibility miles,
gust kt) at a flight's arrival.

Every report is parsed with python-metar, month and year taken from the archive's ``valid`` time (the
report itself only carries day/hour/minute), strict first and lenient as fallback. Reports that cannot be
parsed at all (no time group) are counted and listed, never guessed. Rounding follows IEM (2 decimals
for visibility and altimeter), so CAVOK/9999 → 6.21 mi and Q1015 → 29.97 inHg.
"""

from __future__ import annotations

import gzip
import re
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from metar import Metar

from pipeline.ingest.radar import datetime_to_epoch_s

OBSERVATION_COLUMNS = ("station", "valid_time_s", "report_type", "wind_dir_deg", "wind_is_vrb", "wind_speed_kt",
                       "gust_kt", "altimeter_inhg", "visibility_mi", "temp_c", "dewpt_c", "ceiling_ft", "raw",
                       "parse_mode")
OGIMET_HEADER = ("ESTACION", "ANO", "MES", "DIA", "HORA", "MINUTO", "PARTE")
_VRB_RE = re.compile(r"(^|\s)VRB\d{2,3}(G\d{2,3})?(KT|MPS|KMH)(\s|$)")
_MISSING_VIS_RE = re.compile(r"(^|\s)////(\s|$)")
CEILING_LIMIT_FT = 12000.0


class MetarFileError(ValueError):
    """A METAR archive whose layout is not recognised; the message names the file."""


@dataclass
class MetarRows:
    """Raw reports of one or many archives: station, valid_time_s, raw, source (``file:line``)."""

    rows: pd.DataFrame
    bad_rows: list[dict] = field(default_factory=list)


def _open_text(path: Path):
    return gzip.open(path, "rt", encoding="utf-8", errors="replace") if path.name.lower().endswith(".gz") else \
        open(path, encoding="utf-8", errors="replace")


def read_metar_archive(path: Path) -> MetarRows:
    """Read one IEM (``station,valid,…,metar,…``) or Ogimet (``ESTACION,ANO,…,PARTE``, header optional) file."""
    path = Path(path)
    with _open_text(path) as fh:
        lines = fh.read().splitlines()
    header_i = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")), None)
    if header_i is None:
        return MetarRows(pd.DataFrame(columns=["station", "valid_time_s", "raw", "source"]))
    header = [c.strip().strip('"') for c in lines[header_i].split(",")]
    stations, valids, raws, sources, bad = [], [], [], [], []
    if "station" in header and "valid" in header and "metar" in header:
        i_st, i_v, i_m = header.index("station"), header.index("valid"), header.index("metar")
        n_before_last = len(header) - 1 - i_m  # IEM replaces commas inside `metar`, but be tolerant
        for ln_no, ln in enumerate(lines[header_i + 1:], start=header_i + 2):
            if not ln.strip() or ln.startswith("#"):
                continue
            parts = ln.split(",")
            if len(parts) < len(header):
                bad.append({"source": f"{path.name}:{ln_no}", "raw": ln[:120], "reason": "too_few_fields"})
                continue
            metar_txt = ",".join(parts[i_m:len(parts) - n_before_last]) if n_before_last else ",".join(parts[i_m:])
            stations.append(parts[i_st].strip())
            valids.append(parts[i_v].strip())
            raws.append(metar_txt)
            sources.append(f"{path.name}:{ln_no}")
    elif [h.upper() for h in header[:7]] == list(OGIMET_HEADER) or _looks_like_ogimet(header):
        start = header_i + 1 if header[0].upper() == "ESTACION" else header_i
        for ln_no, ln in enumerate(lines[start:], start=start + 1):
            if not ln.strip() or ln.startswith("#"):
                continue
            parts = ln.split(",", 6)
            if len(parts) < 7:
                bad.append({"source": f"{path.name}:{ln_no}", "raw": ln[:120], "reason": "too_few_fields"})
                continue
            stations.append(parts[0].strip())
            valids.append("{}-{}-{} {}:{}".format(*(p.strip() for p in parts[1:6])))
            raws.append(parts[6])
            sources.append(f"{path.name}:{ln_no}")
    else:
        raise MetarFileError(
            f"{path}: not a recognised METAR archive; expected an IEM header with station, valid and metar "
            f"columns, or Ogimet {','.join(OGIMET_HEADER)}; got header {header[:8]}"
        )
    valid = pd.to_datetime(pd.Series(valids, dtype=object), utc=True, errors="coerce", format="mixed")
    ok = valid.notna().to_numpy()
    for j in np.flatnonzero(~ok):
        bad.append({"source": sources[j], "raw": raws[j][:120], "reason": f"bad_valid_time {valids[j]!r}"})
    rows = pd.DataFrame({
        "station": np.asarray(stations, dtype=object)[ok],
        "valid_time_s": datetime_to_epoch_s(valid[ok]) if ok.any() else np.zeros(0),
        "raw": np.asarray(raws, dtype=object)[ok],
        "source": np.asarray(sources, dtype=object)[ok],
    })
    return MetarRows(rows, bad)


def _looks_like_ogimet(fields: list[str]) -> bool:
    return len(fields) >= 7 and len(fields[0]) == 4 and fields[1].isdigit() and len(fields[1]) == 4


def _clean_report(raw: str) -> str:
    text = " ".join(str(raw).split()).rstrip("=").strip()
    return text


def parse_report(raw: str, valid_time_s: float) -> tuple[dict | None, str]:
    """Features of one report, and ``strict``/``lenient`` (or the failure reason when the dict is None)."""
    text = _clean_report(raw)
    if not text or text.upper().endswith(" NIL") or text.upper() == "NIL":
        return None, "empty_or_nil"
    v = pd.Timestamp(valid_time_s, unit="s", tz="UTC")
    mode = "strict"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            m = Metar.Metar(text, month=v.month, year=v.year, strict=True)
        except Metar.ParserError:
            mode = "lenient"
            try:
                m = Metar.Metar(text, month=v.month, year=v.year, strict=False)
            except Metar.ParserError as exc:
                return None, f"parser_error: {str(exc)[:80]}"
    if m.time is None or m.station_id is None:
        return None, "no_time_group"
    is_vrb = bool(_VRB_RE.search(text)) and m.wind_speed is not None
    vis = np.nan if (m.vis is None or _MISSING_VIS_RE.search(text)) else round(m.vis.value("SM"), 2)
    layers = [h.value("FT") for cover, h, _ in m.sky if cover in ("BKN", "OVC", "VV") and h is not None]
    ceiling = min(layers) if layers else np.nan
    return {
        "station": m.station_id,
        "report_type": m.type or "METAR",
        "wind_dir_deg": m.wind_dir.value() if (m.wind_dir is not None and not is_vrb) else np.nan,
        "wind_is_vrb": is_vrb,
        "wind_speed_kt": m.wind_speed.value("KT") if m.wind_speed is not None else np.nan,
        "gust_kt": m.wind_gust.value("KT") if m.wind_gust is not None else np.nan,
        "altimeter_inhg": round(m.press.value("IN"), 2) if m.press is not None else np.nan,
        "visibility_mi": vis,
        "temp_c": m.temp.value("C") if m.temp is not None else np.nan,
        "dewpt_c": m.dewpt.value("C") if m.dewpt is not None else np.nan,
        "ceiling_ft": ceiling if ceiling < CEILING_LIMIT_FT else np.nan,
    }, mode


@dataclass
class MetarParse:
    observations: pd.DataFrame
    rows_in: int
    counts: Counter
    unparseable: list[dict]


def parse_metar_rows(rows: pd.DataFrame) -> MetarParse:
    """Parse every row (station, valid_time_s, raw, source) into ``metar_observations``."""
    records, bad, counts = [], [], Counter()
    for st, vt, raw, src in zip(rows["station"], rows["valid_time_s"], rows["raw"], rows["source"], strict=True):
        feats, mode = parse_report(raw, vt)
        if feats is None:
            counts["unparseable"] += 1
            bad.append({"source": src, "raw": str(raw)[:120], "reason": mode})
            continue
        counts[mode] += 1
        feats["station"] = feats["station"] or st
        records.append({**feats, "valid_time_s": float(vt), "raw": _clean_report(raw), "parse_mode": mode})
    obs = pd.DataFrame.from_records(records, columns=list(OBSERVATION_COLUMNS))
    obs = obs.astype({"wind_is_vrb": bool, "valid_time_s": np.float64})
    for c in ("wind_dir_deg", "wind_speed_kt", "gust_kt", "altimeter_inhg", "visibility_mi", "temp_c", "dewpt_c",
              "ceiling_ft"):
        obs[c] = obs[c].astype(np.float64)
    obs = obs.sort_values(["station", "valid_time_s"], kind="stable", ignore_index=True)
    return MetarParse(obs, len(rows), counts, bad)


def read_month_metar(paths: list[Path], month: str) -> MetarParse:
    """All reports of all archives whose ``valid`` time falls in ``month`` (``YYYY-MM``)."""
    frames, bad_rows = [], []
    for p in paths:
        r = read_metar_archive(Path(p))
        frames.append(r.rows)
        bad_rows += r.bad_rows
    rows = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["station", "valid_time_s", "raw", "source"])
    start = pd.Timestamp(f"{month}-01", tz="UTC")
    lo, hi = start.value / 1e9, (start + pd.offsets.MonthBegin(1)).value / 1e9
    rows = rows[(rows["valid_time_s"] >= lo) & (rows["valid_time_s"] < hi)]
    rows = rows.drop_duplicates(subset=["station", "valid_time_s", "raw"], ignore_index=True)
    result = parse_metar_rows(rows)
    if bad_rows:
        result.counts["bad_row"] += len(bad_rows)
        result.unparseable = bad_rows + result.unparseable
    return result
