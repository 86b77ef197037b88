"""Local stand-ins for the four services, serving files the synthetic world wrote, on 127.0.0.1 only.

* ``FakeServices``: one threaded HTTP server with NOAA's GFS bucket layout (``/gfs/…`` GRIB2 with HTTP
  ``Range`` and a ``.idx`` inventory per file) and IEM's ASOS service (``/iem/asos.py?station=…``), plus
  scripted failures per path (HTTP 500/429, a cut-off body, an HTML error page).
* ``sqlite_opensky``: an in-memory SQLite database holding the world's state vectors as
  ``state_vectors_data4``; the fetcher's own SQL runs on it through the DB-API.
* ``WorldEra5``: a CDS retriever answering from the world's GRIB messages.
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


_TRINO_TYPES = {"int64": "bigint", "double": "double", "string": "varchar", "bool": "boolean"}


class FakeTrino:
    """OpenSky's identity server (``POST /token``, password grant) and Trino's client protocol (``POST
    /v1/statement``, then ``nextUri`` pages of ``page_rows`` rows) on 127.0.0.1, running the statement on the
    SQLite twin. It keeps the statements and the headers it was sent."""

    TOKEN = "test-access-token"

    def __init__(self, db: SqliteOpenSky, username: str, password: str, page_rows: int = 4000):
        from pipeline.fetch.opensky import STATE_VECTOR_SCHEMA

        self.types = {f.name: _TRINO_TYPES[str(f.type)] for f in STATE_VECTOR_SCHEMA}
        self.db, self.username, self.password, self.page_rows = db, username, password, page_rows
        self.statements: list[dict] = []
        self.token_requests: list[dict] = []
        self.pages: dict[str, list[list]] = {}
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                fake._post(self)

            def do_GET(self):
                fake._get(self)

            def do_DELETE(self):
                self.send_response(204)
                self.end_headers()

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.url = f"http://127.0.0.1:{self.port}"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    @staticmethod
    def _json(h, status, doc):
        import json

        body = json.dumps(doc).encode()
        h.send_response(status)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(body)))
        h.end_headers()
        h.wfile.write(body)

    def _page(self, qid: str, n: int) -> dict:
        pages = self.pages[qid]
        doc = {"id": qid, "infoUri": f"{self.url}/ui/{qid}", "columns": self.columns[qid], "data": pages[n],
               "stats": {"state": "FINISHED" if n + 1 == len(pages) else "RUNNING", "progressPercentage": 100.0}}
        if n + 1 < len(pages):
            doc["nextUri"] = f"{self.url}/v1/statement/executing/{qid}/{n + 1}"
        return doc

    def _post(self, h) -> None:
        body = h.rfile.read(int(h.headers.get("Content-Length", 0))).decode()
        if h.path == "/token":
            form = {k: v[0] for k, v in parse_qs(body).items()}
            self.token_requests.append(form)
            if (form.get("grant_type"), form.get("client_id"), form.get("username"), form.get("password")) != (
                    "password", "trino-client", self.username, self.password):
                return self._json(h, 401, {"error": "invalid_grant"})
            return self._json(h, 200, {"access_token": self.TOKEN, "token_type": "Bearer"})
        self.statements.append({"sql": body, "authorization": h.headers.get("Authorization"),
                                "catalog": h.headers.get("X-Trino-Catalog"), "schema": h.headers.get("X-Trino-Schema"),
                                "user": h.headers.get("X-Trino-User")})
        if h.headers.get("Authorization") != f"Bearer {self.TOKEN}":
            return self._json(h, 401, {"error": "unauthorized"})
        cur = self.db.db.cursor()
        cur.execute(body)
        names = [d[0] for d in cur.description]
        rows = [[bool(v) if v is not None and self.types[c] == "boolean" else v for c, v in zip(names, r, strict=True)]
                for r in cur.fetchall()]
        qid = f"q{len(self.statements)}"
        self.columns = getattr(self, "columns", {})
        self.columns[qid] = [{"name": c, "type": self.types[c], "typeSignature": self._signature(self.types[c])}
                             for c in names]
        self.pages[qid] = [rows[i:i + self.page_rows] for i in range(0, max(len(rows), 1), self.page_rows)] or [[]]
        return self._json(h, 200, self._page(qid, 0))

    @staticmethod
    def _signature(trino_type: str) -> dict:
        """As Trino sends them: an unbounded varchar carries its maximum length as an argument."""
        args = [{"kind": "LONG", "value": 2147483647}] if trino_type == "varchar" else []
        return {"rawType": trino_type, "arguments": args}

    def _get(self, h) -> None:
        _, _, _, _, qid, n = h.path.split("/")
        return self._json(h, 200, self._page(qid, int(n)))


class FakeCds:
    """The Climate Data Store's retrieve API as the ``cdsapi`` client speaks it (catalogue messages, process,
    execution, job status, results, asset download) on 127.0.0.1; the answers come from ``WorldEra5``.
    ``short_download``: the asset is served shorter than its announced ``file:size``."""

    def __init__(self, world_era5: WorldEra5, key: str, tmp: Path, short_download: bool = False):
        self.era5, self.key, self.tmp, self.short = world_era5, key, tmp, short_download
        self.submitted: list[dict] = []
        self.tokens: set[str | None] = set()
        self.assets: dict[str, bytes] = {}
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_GET(self):
                fake._get(self)

            def do_HEAD(self):
                fake._get(self, head=True)

            def do_POST(self):
                fake._post(self)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.api = self.url + "/api"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def _json(self, h, status, doc):
        import json

        body = json.dumps(doc).encode()
        h.send_response(status)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(body)))
        h.end_headers()
        h.wfile.write(body)

    def _jobs(self, job: str) -> str:
        return f"{self.api}/retrieve/v1/jobs/{job}"

    def _post(self, h) -> None:
        import json

        self.tokens.add(h.headers.get("PRIVATE-TOKEN"))
        if h.headers.get("PRIVATE-TOKEN") != self.key:
            return self._json(h, 401, {"title": "Authentication failed"})
        dataset = urlparse(h.path).path.split("/")[-2]
        inputs = json.loads(h.rfile.read(int(h.headers["Content-Length"])))["inputs"]
        self.submitted.append({"dataset": dataset, "inputs": inputs})
        job = f"job{len(self.submitted)}"
        target = self.tmp / f"{job}.grib"
        self.era5.retrieve(dataset, inputs, target)
        self.assets[job] = target.read_bytes()
        return self._json(h, 201, {"jobID": job, "status": "accepted", "processID": dataset,
                                   "links": [{"rel": "monitor", "href": self._jobs(job)}]})

    def _get(self, h, head: bool = False) -> None:
        path = urlparse(h.path).path
        parts = path.strip("/").split("/")
        if path == "/api/catalogue/v1/messages":
            return self._json(h, 200, {"messages": []})
        if path.startswith("/api/retrieve/v1/processes/"):
            return self._json(h, 200, {"id": parts[-1]})
        if path.startswith("/api/retrieve/v1/jobs/") and parts[-1] == "results":
            job = parts[-2]
            return self._json(h, 200, {"asset": {"value": {"href": f"{self.url}/download/{job}.grib", "type":
                                                           "application/x-grib", "file:size": len(self.assets[job])}}})
        if path.startswith("/api/retrieve/v1/jobs/"):
            job = parts[-1]
            return self._json(h, 200, {"jobID": job, "status": "successful", "metadata": {},
                                       "links": [{"rel": "results", "href": self._jobs(job) + "/results"}]})
        if path.startswith("/download/"):
            data = self.assets[parts[-1].removesuffix(".grib")]
            if self.short:
                data = data[: len(data) - 1000]
            h.send_response(200)
            h.send_header("Content-Type", "application/x-grib")
            h.send_header("Content-Length", str(len(data)))
            h.end_headers()
            if not head:
                h.wfile.write(data)
            return
        return self._json(h, 404, {"title": f"no route {path}"})
