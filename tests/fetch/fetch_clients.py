"""Local servers speaking the two database clients' own protocols, on 127.0.0.1 only: OpenSky's identity
server and Trino's HTTP protocol (``FakeTrino``, for ``trino.dbapi``) and the Climate Data Store's retrieve API
(``FakeCds``, for ``cdsapi``). Their data come from the synthetic world through ``fetch_services``."""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from fetch_services import SqliteOpenSky, WorldEra5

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
