"""Local stand-ins for the services, serving files the synthetic world wrote, on 127.0.0.1 only.

* ``FakeServices``: one threaded HTTP server with NOAA's GFS bucket layout (``/gfs/…`` GRIB2 with HTTP
  ``Range`` and a ``.idx`` inventory per file) and IEM's ASOS service (``/iem/asos.py?station=…``), plus
  scripted failures per path (HTTP 500/429, a cut-off body, an HTML error page).
* ``sqlite_opensky``: an in-memory SQLite database holding the world's state vectors as
  ``state_vectors_data4``; the fetcher's own SQL runs on it through the DB-API.
* ``WorldEra5``: a CDS retriever answering from the world's GRIB messages.

``fetch_clients`` has the servers for the Trino and CDS clients' own protocols.
"""

from __future__ import annotations

import socket
import sqlite3
import threading
from collections import defaultdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import eccodes as ec
import numpy as np
import pandas as pd

from pipeline.weather.grib_write import write_gfs_grib2

NOAA_NAMES = {"t": "TMP", "r": "RH", "u": "UGRD", "v": "VGRD", "sp": "PRES", "gust": "GUST"}


def grib_messages(data: bytes) -> list[bytes]:
    out, pos = [], 0
    while pos < len(data):
        n = int.from_bytes(data[pos + 8:pos + 16], "big")
        out.append(data[pos:pos + n])
        pos += n
    return out


def noaa_idx(data: bytes) -> str:
    """The NOAA inventory of a GRIB2 file (``N:offset:d=YYYYMMDDHH:VAR:LEVEL:FCST:``), read with eccodes."""
    lines, pos = [], 0
    for i, msg in enumerate(grib_messages(data), start=1):
        h = ec.codes_new_from_message(msg)
        try:
            name = NOAA_NAMES[ec.codes_get(h, "shortName")]
            kind = ec.codes_get(h, "typeOfLevel")
            level = "surface" if kind == "surface" else f"{ec.codes_get(h, 'level')} mb"
            d = f"{ec.codes_get(h, 'dataDate')}{ec.codes_get(h, 'dataTime') // 100:02d}"
            step = ec.codes_get(h, "forecastTime")
        finally:
            ec.codes_release(h)
        fcst = "anl" if step == 0 else f"{step} hour fcst"
        lines.append(f"{i}:{pos}:d={d}:{name}:{level}:{fcst}:")
        pos += len(msg)
    return "\n".join(lines) + "\n"


def with_unwanted_levels(world_file: Path, tmp: Path) -> bytes:
    """The world's GRIB2 file with 70 and 50 hPa messages in front: fields the pipeline does not use, so a
    fetch that takes only what it needs must skip them (and every offset behind them moves)."""
    h = ec.codes_grib_new_from_file(open(world_file, "rb"))
    try:
        date, time_, step = (ec.codes_get(h, k) for k in ("dataDate", "dataTime", "forecastTime"))
        ni, nj = ec.codes_get(h, "Ni"), ec.codes_get(h, "Nj")
        lat0, lon0 = ec.codes_get(h, "latitudeOfFirstGridPointInDegrees"), ec.codes_get(h, "longitudeOfFirstGridPointInDegrees")
        dlat, dlon = ec.codes_get(h, "jDirectionIncrementInDegrees"), ec.codes_get(h, "iDirectionIncrementInDegrees")
    finally:
        ec.codes_release(h)
    ref = pd.Timestamp(f"{date}{time_:04d}", tz="UTC").to_pydatetime()
    lats = lat0 - dlat * np.arange(nj)
    lons = ((lon0 + 180.0) % 360.0 - 180.0) + dlon * np.arange(ni)
    extra = tmp / f"extra_{world_file.name}"
    iso = {k: np.full((2, nj, ni), v) for k, v in (("t", 210.0), ("r", 5.0), ("u", 10.0), ("v", -3.0))}
    write_gfs_grib2(extra, reference_time=ref, step_h=step, lats_deg=lats, lons_deg=lons, levels_hpa=[70, 50],
                    isobaric=iso, surface={})
    return extra.read_bytes() + world_file.read_bytes()


class FakeServices:
    """``files``: URL path → bytes. ``script``: URL path → failures to answer with, first in first out:
    ``"500"``, ``"429:<retry-after s>"``, ``"truncate"`` (half the body, then the connection drops),
    ``"html"`` (an error page with status 200), ``"ignore-range"`` (the whole file, status 200)."""

    def __init__(self, iem_dir: Path | None = None):
        self.files: dict[str, bytes] = {}
        self.script: dict[str, list[str]] = defaultdict(list)
        self.log: list[dict] = []
        self.iem_dir = iem_dir
        services = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_GET(self):
                services._answer(self)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def bytes_sent(self, prefix: str) -> int:
        return sum(e["sent"] for e in self.log if e["path"].startswith(prefix))

    # ---- answering -----------------------------------------------------------------------------
    def _answer(self, h: BaseHTTPRequestHandler) -> None:
        u = urlparse(h.path)
        entry = {"path": u.path, "query": parse_qs(u.query), "range": h.headers.get("Range"), "sent": 0}
        self.log.append(entry)
        failure = self.script[u.path].pop(0) if self.script[u.path] else None
        if failure == "500":
            return self._send(h, entry, 500, b"internal error", "text/plain")
        if failure and failure.startswith("429"):
            return self._send(h, entry, 429, b"slow down", "text/plain", {"Retry-After": failure.split(":")[1]})
        if failure == "html":
            return self._send(h, entry, 200, b"<html><body>Service unavailable</body></html>", "text/html")
        if u.path.startswith("/iem/"):
            body = self._iem(entry["query"])
            if body is None:
                return self._send(h, entry, 404, b"unknown station", "text/plain")
            return self._send(h, entry, 200, body, "text/plain", truncate=failure == "truncate")
        data = self.files.get(u.path)
        if data is None:
            return self._send(h, entry, 404, b"NoSuchKey", "application/xml")
        ctype = "text/plain" if u.path.endswith(".idx") else "binary/octet-stream"
        rng = h.headers.get("Range")
        if rng and failure != "ignore-range":
            a, b = rng.removeprefix("bytes=").split("-")
            a, b = int(a), (int(b) if b else len(data) - 1)
            if a >= len(data):
                return self._send(h, entry, 416, b"", "text/plain", {"Content-Range": f"bytes */{len(data)}"})
            b = min(b, len(data) - 1)
            return self._send(h, entry, 206, data[a:b + 1], ctype, {"Content-Range": f"bytes {a}-{b}/{len(data)}"},
                              truncate=failure == "truncate")
        return self._send(h, entry, 200, data, ctype, truncate=failure == "truncate")

    def _iem(self, q: dict) -> bytes | None:
        """The world's IEM CSV for ``station`` between (year1, month1, day1) and (year2, month2, day2)."""
        station = q["station"][0]
        files = sorted(self.iem_dir.glob(f"{station}_*.csv")) if self.iem_dir else []
        if not files or q.get("format") != ["onlycomma"] or q.get("tz") != ["Etc/UTC"]:
            return None
        lo = f"{int(q['year1'][0]):04d}-{int(q['month1'][0]):02d}-{int(q['day1'][0]):02d} 00:00"
        hi = f"{int(q['year2'][0]):04d}-{int(q['month2'][0]):02d}-{int(q['day2'][0]):02d} 00:00"
        lines = [ln for f in files for ln in f.read_text().splitlines()]
        header = lines[0]
        rows = [ln for ln in lines if ln != header and lo <= ln.split(",")[1] < hi]
        return ("\n".join([header, *rows]) + "\n").encode()

    @staticmethod
    def _send(h, entry, status, body, ctype, headers=None, truncate=False):
        h.send_response(status)
        h.send_header("Content-Type", ctype)
        h.send_header("Content-Length", str(len(body)))
        for k, v in (headers or {}).items():
            h.send_header(k, v)
        h.end_headers()
        if truncate:
            h.wfile.write(body[: len(body) // 2])
            h.wfile.flush()
            entry["sent"] = len(body) // 2
            h.close_connection = True
            h.connection.shutdown(socket.SHUT_RDWR)
            return
        h.wfile.write(body)
        entry["sent"] = len(body)


class SqliteOpenSky:
    """A DB-API connection factory over the world's radar files loaded as ``state_vectors_data4``; it keeps the
    SQL it was asked to run."""

    def __init__(self, radar_files: list[Path]):
        self.db = sqlite3.connect(":memory:", check_same_thread=False)
        frames = [pd.read_parquet(p) for p in radar_files]
        df = pd.concat(frames, ignore_index=True)
        df.to_sql("state_vectors_data4", self.db, index=False)
        self.frame = df
        self.queries: list[str] = []
        self.closed = 0

    def connect(self):
        outer = self

        class Conn:
            def cursor(self):
                cur = outer.db.cursor()

                class Cur:
                    description = None

                    def execute(self, sql):
                        outer.queries.append(sql)
                        cur.execute(sql)
                        self.description = cur.description

                    def fetchmany(self, n):
                        return cur.fetchmany(n)

                    def close(self):
                        cur.close()

                return Cur()

            def close(self):
                outer.closed += 1

        return Conn()


class WorldEra5:
    """A CDS retriever answering from the world's GRIB2 messages: for every requested hour, the world's
    isobaric (pressure-level dataset) or surface (single-level dataset) messages of the latest GFS file valid
    at or before that hour. ``damage``: ``"truncate"`` cuts the answer short, ``"missing-level"`` drops one
    level."""

    def __init__(self, gfs_files: list[Path], damage: str | None = None):
        self.by_valid = {}
        for p in gfs_files:
            msgs = grib_messages(p.read_bytes())
            name = p.stem.split("_")  # gfs_4_YYYYMMDD_HHMM_FFF
            ref = pd.Timestamp(f"{name[2]} {name[3]}", tz="UTC") + pd.Timedelta(hours=int(name[4]))
            self.by_valid[ref] = (msgs[:2], msgs[2:])  # the world writes the two surface fields first
        self.damage = damage
        self.requests: list[tuple[str, dict]] = []

    def retrieve(self, dataset: str, request: dict, target: Path) -> None:
        self.requests.append((dataset, request))
        day = pd.Timestamp(f"{request['year'][0]}-{request['month'][0]}-{request['day'][0]}", tz="UTC")
        out = []
        for hhmm in request["time"]:
            t = day + pd.Timedelta(hours=int(hhmm[:2]))
            valid = max(v for v in self.by_valid if v <= t)
            sfc, iso = self.by_valid[valid]
            msgs = iso if dataset.endswith("pressure-levels") else sfc
            if self.damage == "missing-level" and dataset.endswith("pressure-levels"):
                msgs = msgs[1:]
            out += msgs
        data = b"".join(out)
        if self.damage == "truncate":
            data = data[: len(data) // 2 + 100]  # inside a message
        Path(target).write_bytes(data)

