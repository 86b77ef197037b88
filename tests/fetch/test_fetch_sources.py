"""What each source asks for and how its answer is checked: the plan from routes.yaml, IEM METAR, the
OpenSky query on a DB-API connection, the ERA5 requests and their landing; the CLI's help."""

from __future__ import annotations

import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import MONTH, landed
from fetch_clients import FakeCds, FakeTrino
from fetch_services import WorldEra5

from pipeline.config import load_routes
from pipeline.fetch import (
    CdsRetriever,
    FetchError,
    OpenSkyTrino,
    fetch_era5_month,
    fetch_metar_month,
    fetch_radar_month,
    plan_month,
)
from pipeline.fetch.__main__ import main
from pipeline.fetch.era5 import PRESSURE_DATASET, SINGLE_DATASET, era5_requests
from pipeline.fetch.opensky import state_vectors_sql


def _plan(lake, days=3):
    return plan_month(load_routes(lake.routes_path), MONTH, first_days=days)


# ---- plan ----------------------------------------------------------------------------------------
def test_plan_comes_from_the_routes(empty_lake):
    plan = plan_month(load_routes(empty_lake.routes_path), MONTH)
    assert plan.stations == ("LEBL", "LEMD")
    b = plan.radar_box  # the paper box padded by 0.5°
    assert (round(b.lon_min, 4), round(b.lon_max, 4), round(b.lat_min, 4), round(b.lat_max, 4)) == (
        -4.2038, 3.4504, 39.4864, 41.9)
    w = plan.weather_box  # padded by 1.5° and rounded outwards to the 0.25° grid
    assert (w.lon_min, w.lon_max, w.lat_min, w.lat_max) == (-5.25, 4.5, 38.25, 43.0)
    files = plan.gfs_files()
    assert len(files) == 30 * 4 * 2 + 1
    assert (files[0].reference_time.isoformat(), files[0].step_h) == ("2016-04-01T00:00:00+00:00", 0)
    assert (files[-1].reference_time.isoformat(), files[-1].step_h) == ("2016-04-30T18:00:00+00:00", 6)
    assert len(plan.days()) == 30 and plan.period_end.isoformat() == "2016-05-01T00:00:00+00:00"


# ---- METAR ---------------------------------------------------------------------------------------
def test_metar_lands_one_iem_csv_per_airport(services, client, empty_lake, world):
    report = fetch_metar_month(empty_lake, _plan(empty_lake), services.url + "/iem/asos.py", client)
    assert sorted(report.landed) == ["metar/LEBL_2016-04.csv", "metar/LEMD_2016-04.csv"]
    q = services.log[0]["query"]
    assert (q["station"], q["year1"], q["month1"], q["day1"], q["day2"], q["report_type"]) == (
        ["LEBL"], ["2016"], ["4"], ["1"], ["4"], ["3", "4"])
    for st in ("LEBL", "LEMD"):
        assert (empty_lake.metar_dir / f"{st}_{MONTH}.csv").read_text() == (world.metar_dir / f"{st}_{MONTH}.csv").read_text()


def test_metar_cut_off_answer_is_fetched_again_whole(services, client, empty_lake, world):
    services.script["/iem/asos.py"] = ["truncate"]
    fetch_metar_month(empty_lake, _plan(empty_lake), services.url + "/iem/asos.py", client)
    assert (empty_lake.metar_dir / f"LEBL_{MONTH}.csv").read_text() == (world.metar_dir / f"LEBL_{MONTH}.csv").read_text()


@pytest.mark.parametrize("answer, message", [
    (b"<!DOCTYPE html><html>rate limited</html>", "not an IEM ASOS CSV"),
    (b"station,valid,metar\nLEMD,2016-04-01 00:00,LEMD 010000Z 00000KT CAVOK 10/05 Q1020\n", "is for station 'LEMD', not LEBL"),
    (b"station,valid,metar\nLEBL,2016-05-02 00:00,LEBL 020000Z 00000KT CAVOK 10/05 Q1020\n", "outside"),
    (b"station,valid,metar\n", "no METAR reports for LEBL"),
    (b"station,valid,metar\nLEBL,2016-04-01 00:00\n", "line 2 has 2 fields, the header 3"),
])
def test_metar_bad_answers_are_refused(services, client, empty_lake, answer, message, monkeypatch):
    monkeypatch.setattr(services, "_iem", lambda q: answer)
    with pytest.raises(FetchError, match=message):
        fetch_metar_month(empty_lake, _plan(empty_lake), services.url + "/iem/asos.py", client)
    assert landed(empty_lake) == []


def test_metar_server_errors_name_the_station(services, client, empty_lake, waits):
    services.script["/iem/asos.py"] = ["500", "429:30", "500"]
    with pytest.raises(FetchError, match=r"asos\.py\?station=LEBL.*gave up after 3 attempts; last: HTTP 500"):
        fetch_metar_month(empty_lake, _plan(empty_lake), services.url + "/iem/asos.py", client)
    assert waits == [2.0, 30.0] and landed(empty_lake) == []


def test_metar_html_error_page_is_refused(services, client, empty_lake):
    services.script["/iem/asos.py"] = ["html"]
    with pytest.raises(FetchError, match="Content-Type 'text/html'"):
        fetch_metar_month(empty_lake, _plan(empty_lake), services.url + "/iem/asos.py", client)
    assert landed(empty_lake) == []


# ---- OpenSky -------------------------------------------------------------------------------------
def test_state_vectors_sql_reads_only_the_day_partitions(empty_lake):
    box = _plan(empty_lake).radar_box
    sql = state_vectors_sql(1459468800, 1459555200, box)
    assert sql.startswith('SELECT "time", "icao24", "lat", "lon", "velocity"') and "FROM state_vectors_data4" in sql
    assert '"hour" >= 1459468800 AND "hour" < 1459555200' in sql
    assert f'"lat" >= {box.lat_min!r} AND "lat" <= {box.lat_max!r}' in sql


def test_radar_lands_one_parquet_per_day_with_the_rows_in_the_box(opensky, empty_lake):
    plan = _plan(empty_lake)
    closed = opensky.closed
    report = fetch_radar_month(empty_lake, plan, opensky.connect)
    assert report.landed == [f"radar/{MONTH}/states_2016-04-0{d}.parquet" for d in (1, 2, 3)]
    assert opensky.closed == closed + 3  # one connection per day, each closed
    b, f = plan.radar_box, opensky.frame
    inside = f[(f.lat >= b.lat_min) & (f.lat <= b.lat_max) & (f.lon >= b.lon_min) & (f.lon <= b.lon_max)]
    got = pd.concat([pd.read_parquet(p) for p in empty_lake.radar_files(MONTH)], ignore_index=True)
    assert len(got) == len(inside) and 0 < len(inside) < len(f)
    key = ["time", "icao24"]
    pd.testing.assert_frame_equal(got.sort_values(key, ignore_index=True)[list(f.columns)],
                                  inside.sort_values(key, ignore_index=True), check_dtype=False)
    assert pq.read_schema(empty_lake.radar_files(MONTH)[0]).names == list(f.columns)


def test_radar_rows_outside_the_query_are_refused(opensky, empty_lake):
    def sloppy():  # a server that ignores the WHERE clause
        conn = opensky.connect()
        cursor = conn.cursor

        def cur():
            c = cursor()
            run = c.execute
            c.execute = lambda sql: run(sql.split(" WHERE ")[0])
            return c

        conn.cursor = cur
        return conn

    with pytest.raises(FetchError, match="lies outside the requested window"):
        fetch_radar_month(empty_lake, _plan(empty_lake), sloppy)
    assert landed(empty_lake) == []


def test_radar_through_the_trino_client_after_the_opensky_login(opensky, empty_lake, tmp_path):
    """The real client path: a token from the identity server, then ``trino.dbapi`` speaking Trino's protocol
    (statement, paged results) to a local server that runs the statement on the world's state vectors."""
    password = "pa55-" + "word"
    fake = FakeTrino(opensky, "team", password, page_rows=3000)
    try:
        db = OpenSkyTrino("team", password, host="127.0.0.1", port=fake.port, token_url=fake.url + "/token",
                          http_scheme="http")
        plan = _plan(empty_lake, days=2)
        report = fetch_radar_month(empty_lake, plan, db.connect)
        with pytest.raises(FetchError, match="OpenSky login for user 'team' .* failed: HTTP 401") as bad:
            OpenSkyTrino("team", "wrong", host="127.0.0.1", port=fake.port, token_url=fake.url + "/token",
                         http_scheme="http").connect()
    finally:
        fake.close()
    assert "wrong" not in str(bad.value)
    assert report.landed == [f"radar/{MONTH}/states_2016-04-0{d}.parquet" for d in (1, 2)]
    assert fake.token_requests[0] == {"client_id": "trino-client", "grant_type": "password", "username": "team",
                                      "password": password}
    assert len(fake.token_requests) == 2 + 1  # a fresh login per day fetched, then the wrong password
    first = fake.statements[0]
    assert (first["catalog"], first["schema"], first["user"], first["authorization"]) == (
        "minio", "osky", "team", f"Bearer {FakeTrino.TOKEN}")
    day0 = int(plan.days()[0].timestamp())
    assert first["sql"] == state_vectors_sql(day0, day0 + 86400, plan.radar_box)
    assert len(fake.pages["q1"]) > 1  # the answer came in several pages
    # the same rows as through the plain DB-API connection
    direct = type(empty_lake)(tmp_path / "direct")
    fetch_radar_month(direct, plan, opensky.connect)
    for name in report.landed:
        pd.testing.assert_frame_equal(pd.read_parquet(empty_lake.landing / name), pd.read_parquet(direct.landing / name))
    with pytest.raises(FetchError, match="refusing to send OpenSky credentials to trino.example.org over http"):
        OpenSkyTrino("team", password, host="trino.example.org", http_scheme="http").connect()


# ---- ERA5 ----------------------------------------------------------------------------------------
def test_era5_requests(empty_lake):
    plan = _plan(empty_lake)
    pl, sl = era5_requests(plan, plan.days()[1])
    assert (pl.dataset, sl.dataset) == (PRESSURE_DATASET, SINGLE_DATASET)
    assert pl.request["variable"] == ["temperature", "relative_humidity", "u_component_of_wind", "v_component_of_wind"]
    assert sl.request["variable"] == ["surface_pressure", "instantaneous_10m_wind_gust"]
    assert pl.request["pressure_level"][0] == "1000" and pl.request["pressure_level"][-1] == "100"
    assert pl.request["area"] == [43.0, -5.25, 38.25, 4.5]  # north, west, south, east
    assert (pl.request["year"], pl.request["month"], pl.request["day"]) == (["2016"], ["04"], ["02"])
    assert len(pl.request["time"]) == 24 and pl.request["data_format"] == "grib"
    assert (pl.file_name, pl.expected_messages, sl.expected_messages) == ("era5_pl_2016-04-02.grib", 4 * 21 * 24, 2 * 24)


def test_era5_lands_verified_grib(world, empty_lake):
    retriever = WorldEra5(world.gfs_files(MONTH))
    report = fetch_era5_month(empty_lake, _plan(empty_lake, days=1), retriever)
    assert report.landed == ["era5/2016-04/era5_pl_2016-04-01.grib", "era5/2016-04/era5_sl_2016-04-01.grib"]
    again = fetch_era5_month(empty_lake, _plan(empty_lake, days=1), retriever)
    assert again.landed == [] and len(again.already_landed) == 2 and len(retriever.requests) == 2


@pytest.mark.parametrize("damage, message", [("truncate", "not valid GRIB"),
                                             ("missing-level", "1992 GRIB messages, expected 2016")])
def test_era5_damaged_answer_lands_nothing(world, empty_lake, damage, message):
    with pytest.raises(FetchError, match=message):
        fetch_era5_month(empty_lake, _plan(empty_lake, days=1), WorldEra5(world.gfs_files(MONTH), damage))
    assert landed(empty_lake) == []


def test_era5_through_the_cdsapi_client(world, empty_lake, tmp_path):
    """The real client path: ``cdsapi`` submits, polls and downloads from a local server speaking the data
    store's retrieve API; the answer is verified and landed."""
    key = "k3y-" + "0000"
    fake = FakeCds(WorldEra5(world.gfs_files(MONTH)), key, tmp_path)
    try:
        report = fetch_era5_month(empty_lake, _plan(empty_lake, days=1), CdsRetriever(key=key, url=fake.api))
        with pytest.raises(FetchError, match="CDS reanalysis-era5-pressure-levels 2016-04-01: the data store's client failed: .*401") as bad:
            fetch_era5_month(type(empty_lake)(tmp_path / "other"), _plan(empty_lake, days=1),
                             CdsRetriever(key="wrong", url=fake.api))
    finally:
        fake.close()
    assert report.landed == ["era5/2016-04/era5_pl_2016-04-01.grib", "era5/2016-04/era5_sl_2016-04-01.grib"]
    plan = _plan(empty_lake, days=1)
    assert fake.submitted == [{"dataset": r.dataset, "inputs": r.request} for r in era5_requests(plan, plan.days()[0])]
    assert (empty_lake.landing / report.landed[0]).read_bytes() == fake.assets["job1"]
    assert fake.tokens == {key, "wrong"} and "wrong" not in str(bad.value)


def test_era5_download_shorter_than_announced_lands_nothing(world, empty_lake, tmp_path):
    fake = FakeCds(WorldEra5(world.gfs_files(MONTH)), "k", tmp_path, short_download=True)
    try:
        with pytest.raises(FetchError, match=r"client failed: DownloadError: .*downloaded \d+ byte\(s\) out of \d+"):
            fetch_era5_month(empty_lake, _plan(empty_lake, days=1), CdsRetriever(key="k", url=fake.api))
    finally:
        fake.close()
    assert landed(empty_lake) == []


# ---- CLI -----------------------------------------------------------------------------------------
def test_help_documents_every_source_and_what_it_needs(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for word in ("radar", "metar", "gfs", "era5", "OPENSKY_USERNAME", "OPENSKY_PASSWORD", "CDSAPI_KEY",
                 "no account", "--month", "--data-root", "--days"):
        assert word in out


def test_cli_fetches_metar_and_says_what_is_missing(services, empty_lake, capsys, monkeypatch):
    assert main(["metar", "--month", MONTH, "--data-root", str(empty_lake.root), "--days", "3",
                 "--iem-url", services.url + "/iem/asos.py", "--min-interval-s", "0"]) == 0
    assert '"landed": 2' in capsys.readouterr().out
    monkeypatch.delenv("CDSAPI_KEY", raising=False)
    assert main(["era5", "--month", MONTH, "--data-root", str(empty_lake.root)]) == 1
    assert "set CDSAPI_KEY in the environment" in capsys.readouterr().err
