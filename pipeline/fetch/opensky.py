"""OpenSky Network history: ``state_vectors_data4`` through the Trino database, one Parquet file per day.

The query reads only the hour partitions of the day (``hour`` is the epoch second of the partition's hour) and
the rows inside the routes' padded box; the rows keep the table's own columns and SI units, which is the
OpenSky layout the radar reader detects (``pipeline.ingest.radar``). The database is reached through any
DB-API connection (``connect`` argument): the real one is ``trino.dbapi`` with a token from OpenSky's
identity server (``OpenSkyTrino``); tests pass another.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import timedelta
from typing import Any, Protocol

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.config import BoundingBox
from pipeline.fetch.http import FetchError
from pipeline.fetch.landing import FetchReport, discard, land, partial_path
from pipeline.fetch.plan import MonthPlan
from pipeline.lake import DataLake

TRINO_HOST = "trino.opensky-network.org"
TOKEN_URL = "https://auth.opensky-network.org/auth/realms/opensky-network/protocol/openid-connect/token"
TABLE = "state_vectors_data4"

STATE_VECTOR_SCHEMA = pa.schema([
    ("time", pa.int64()), ("icao24", pa.string()), ("lat", pa.float64()), ("lon", pa.float64()),
    ("velocity", pa.float64()), ("heading", pa.float64()), ("vertrate", pa.float64()), ("callsign", pa.string()),
    ("onground", pa.bool_()), ("alert", pa.bool_()), ("spi", pa.bool_()), ("squawk", pa.string()),
    ("baroaltitude", pa.float64()), ("geoaltitude", pa.float64()), ("lastposupdate", pa.float64()),
    ("lastcontact", pa.float64()), ("hour", pa.int64()),
])
"""The columns fetched, with the table's types (seconds since the epoch, metres, m/s, degrees)."""


class DBAPIConnection(Protocol):
    def cursor(self) -> Any: ...

    def close(self) -> None: ...


def state_vectors_sql(start_s: int, end_s: int, box: BoundingBox, table: str = TABLE) -> str:
    """The query for [start_s, end_s) inside ``box``: hour partitions first, so only those are scanned.

    Only numbers are put into the text (formatted here from ints and floats), so it needs no parameters.
    """
    h0, h1 = (int(start_s) // 3600) * 3600, -(-int(end_s) // 3600) * 3600
    cols = ", ".join(f'"{c}"' for c in STATE_VECTOR_SCHEMA.names)
    return (f'SELECT {cols} FROM {table} '
            f'WHERE "hour" >= {h0} AND "hour" < {h1} AND "time" >= {int(start_s)} AND "time" < {int(end_s)} '
            f'AND "lat" >= {float(box.lat_min)!r} AND "lat" <= {float(box.lat_max)!r} '
            f'AND "lon" >= {float(box.lon_min)!r} AND "lon" <= {float(box.lon_max)!r} '
            f'ORDER BY "time", "icao24"')


def _query_rows(conn: DBAPIConnection, sql: str, batch: int = 100_000) -> tuple[list[str], list[tuple]]:
    cur = conn.cursor()
    try:
        cur.execute(sql)
        names = [d[0] for d in cur.description]
        rows: list[tuple] = []
        while chunk := cur.fetchmany(batch):
            rows += chunk
    finally:
        cur.close()
    return names, rows


def rows_to_table(names: list[str], rows: list[tuple], where: str) -> pa.Table:
    missing = [c for c in STATE_VECTOR_SCHEMA.names if c not in names]
    if missing:
        raise FetchError(f"{where}: the answer lacks columns {missing}")
    arrays = []
    for f in STATE_VECTOR_SCHEMA:
        i = names.index(f.name)
        values = [r[i] for r in rows]
        if f.type == pa.bool_():
            values = [None if v is None else bool(v) for v in values]
        arrays.append(pa.array(values, type=f.type))
    return pa.Table.from_arrays(arrays, schema=STATE_VECTOR_SCHEMA)


def check_rows(table: pa.Table, start_s: int, end_s: int, box: BoundingBox, where: str) -> None:
    """Every row is inside the requested window and box (a wrong query must not land as a month's traffic)."""
    t = table.column("time").to_pylist()
    lat, lon = table.column("lat").to_pylist(), table.column("lon").to_pylist()
    for i, (ti, la, lo) in enumerate(zip(t, lat, lon, strict=True)):
        if ti is None or not start_s <= ti < end_s or la is None or lo is None or not (
                box.lat_min <= la <= box.lat_max and box.lon_min <= lo <= box.lon_max):
            raise FetchError(f"{where}: row {i} (time {ti}, lat {la}, lon {lo}) lies outside the requested "
                             f"window [{start_s}, {end_s}) and box {box}")


def fetch_radar_month(lake: DataLake, plan: MonthPlan, connect: Callable[[], DBAPIConnection],
                      table: str = TABLE, on_progress: Callable[[dict], None] | None = None) -> FetchReport:
    """Land ``radar/YYYY-MM/states_YYYY-MM-DD.parquet`` for every day of the month (a day without any row in
    the box lands nothing and is listed in ``report.empty``)."""
    progress = on_progress or (lambda d: None)
    report = FetchReport("radar", plan.month)
    for day in plan.days():
        final = lake.radar_dir(plan.month) / f"states_{day:%Y-%m-%d}.parquet"
        if final.exists():
            report.already_landed.append(str(final.relative_to(lake.landing)))
            continue
        t0, t1 = int(day.timestamp()), int((day + timedelta(days=1)).timestamp())
        where = f"OpenSky {table} {day:%Y-%m-%d}"
        conn = connect()  # one connection per day: a login token outlives one day's query, not a month's
        try:
            names, rows = _query_rows(conn, state_vectors_sql(t0, t1, plan.radar_box, table))
        finally:
            conn.close()
        tab = rows_to_table(names, rows, where)
        check_rows(tab, t0, t1, plan.radar_box, where)
        if tab.num_rows == 0:
            report.empty.append(f"{day:%Y-%m-%d} (no state vectors in the box)")
            continue
        part = partial_path(lake, final)
        part.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(tab, part, compression="zstd")
        if pq.read_metadata(part).num_rows != tab.num_rows:
            discard(part)
            raise FetchError(f"{where}: the Parquet file written does not hold the {tab.num_rows} rows")
        land(part, final)
        report.add_landed(lake, final)
        progress({"source": "radar", "landed": final.name, "rows": tab.num_rows})
    return report


@dataclass
class OpenSkyTrino:
    """The OpenSky Network's Trino database (an OpenSky account with access to the historical database).

    ``connect()`` asks OpenSky's identity server for a token with the user's name and password and opens a
    ``trino.dbapi`` connection with it (``pip install 'trajimitation[fetch]'``). The password and the token are
    kept in memory only and never appear in a message.
    """

    username: str
    password: str = field(repr=False)
    host: str = TRINO_HOST
    port: int = 443
    token_url: str = TOKEN_URL
    timeout_s: float = 60.0
    http_scheme: str = "https"
    """``http`` only for a server on this machine (tests); a token is never sent over plain HTTP elsewhere."""

    def token(self) -> str:
        import requests

        r = requests.post(self.token_url, timeout=self.timeout_s, data={
            "client_id": "trino-client", "grant_type": "password", "username": self.username,
            "password": self.password})
        if r.status_code != 200:
            raise FetchError(f"OpenSky login for user {self.username!r} at {self.token_url} failed: HTTP "
                             f"{r.status_code} (check OPENSKY_USERNAME / OPENSKY_PASSWORD and that the account "
                             f"has access to the historical database)")
        token = r.json().get("access_token")
        if not token:
            raise FetchError(f"OpenSky login at {self.token_url}: the answer has no access token")
        return token

    def connect(self) -> DBAPIConnection:
        try:
            from trino.auth import JWTAuthentication
            from trino.dbapi import connect
        except ImportError:
            raise FetchError("the OpenSky fetch needs the trino client: pip install 'trajimitation[fetch]'") from None
        local = self.host in ("127.0.0.1", "localhost")
        if self.http_scheme != "https" and not local:
            raise FetchError(f"refusing to send OpenSky credentials to {self.host} over {self.http_scheme}")
        return connect(host=self.host, port=self.port, user=self.username, catalog="minio", schema="osky",
                       http_scheme=self.http_scheme, auth=JWTAuthentication(self.token()),
                       allow_insecure_auth=local and self.http_scheme == "http")

