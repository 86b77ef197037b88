"""METAR from the Iowa Environmental Mesonet's ASOS download service, in the IEM CSV layout the ingest reads.

One request per station and month (``station``, ``valid``, …, ``metar`` columns, UTC times, ``M`` for missing),
landed as ``metar/{STATION}_{YYYY-MM}.csv``. The answer is checked before it lands: the header, every row's
station and time, and at least one report (IEM answers an unknown station with a bare header).
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from pipeline.fetch.http import FetchError, HttpClient, csv_content
from pipeline.fetch.landing import FetchReport, discard, land, partial_path
from pipeline.fetch.plan import MonthPlan
from pipeline.lake import DataLake

IEM_ASOS_URL = "https://mesonet.agron.iastate.edu/cgi-bin/request/asos.py"
REQUIRED_COLUMNS = ("station", "valid", "metar")


def iem_params(station: str, start: datetime, end: datetime) -> dict:
    """The ASOS service's query for one station's routine and special reports in [start, end)."""
    return {
        "station": station, "data": "all", "tz": "Etc/UTC", "format": "onlycomma", "latlon": "no",
        "elev": "no", "missing": "M", "trace": "T", "direct": "no", "report_type": ["3", "4"],
        "year1": start.year, "month1": start.month, "day1": start.day,
        "year2": end.year, "month2": end.month, "day2": end.day,
    }


def check_iem_csv(path: Path, station: str, start: datetime, end: datetime, where: str) -> int:
    """Header, station and time of every row; return the number of reports."""
    lo, hi = f"{start:%Y-%m-%d %H:%M}", f"{end:%Y-%m-%d %H:%M}"
    with open(path, encoding="utf-8", errors="replace", newline="") as fh:
        rows = csv.reader(fh)
        header = next(rows, None)
        if header is None or not all(c in header for c in REQUIRED_COLUMNS):
            raise FetchError(f"{where}: not an IEM ASOS CSV: expected columns {list(REQUIRED_COLUMNS)}, "
                             f"got header {header[:8] if header else header}")
        i_st, i_v = header.index("station"), header.index("valid")
        n = 0
        for ln_no, row in enumerate(rows, start=2):
            if not row:
                continue
            if len(row) != len(header):
                raise FetchError(f"{where}: line {ln_no} has {len(row)} fields, the header {len(header)} "
                                 f"(cut-off answer?)")
            if row[i_st] != station:
                raise FetchError(f"{where}: line {ln_no} is for station {row[i_st]!r}, not {station}")
            if not lo <= row[i_v] < hi:
                raise FetchError(f"{where}: line {ln_no} has valid time {row[i_v]!r} outside [{lo}, {hi})")
            n += 1
    if n == 0:
        raise FetchError(f"{where}: no METAR reports for {station} in [{lo}, {hi}) (is {station} the station's "
                         f"ICAO code?)")
    return n


def fetch_metar_month(lake: DataLake, plan: MonthPlan, base_url: str = IEM_ASOS_URL,
                      client: HttpClient | None = None,
                      on_progress: Callable[[dict], None] | None = None) -> FetchReport:
    """Land ``metar/{STATION}_{YYYY-MM}.csv`` for every route airport."""
    client = client or HttpClient()
    progress = on_progress or (lambda d: None)
    report = FetchReport("metar", plan.month)
    start, end = plan.start, plan.period_end
    for station in plan.stations:
        final = lake.metar_dir / f"{station}_{plan.month}.csv"
        if final.exists():
            report.already_landed.append(str(final.relative_to(lake.landing)))
            continue
        part = partial_path(lake, final)
        discard(part)  # the service builds the CSV per request: a partial answer cannot be resumed
        client.download(base_url, part, params=iem_params(station, start, end), content_ok=csv_content)
        try:
            n = check_iem_csv(part, station, start, end, f"{base_url} station={station} ({plan.month})")
        except FetchError:
            discard(part)
            raise
        land(part, final)
        report.add_landed(lake, final)
        progress({"source": "metar", "landed": final.name, "reports": n})
    report.http = client.stats()
    return report
