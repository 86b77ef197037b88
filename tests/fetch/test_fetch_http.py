"""The downloader against the local server: retries with backoff on 500 and 429 (Retry-After honoured), resume
through Range after a cut-off body, refusal of an HTML error page, the rate limit; nothing partial lands."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from conftest import MONTH, landed

from pipeline.config import load_routes
from pipeline.fetch import ContentTypeError, FetchError, HttpClient, RetryPolicy, fetch_gfs_month, plan_month
from pipeline.fetch.http import parse_retry_after
from pipeline.fetch.landing import PARTIAL_DIR

GRIB_PATH = "/gfs/gfs.20160401/00/atmos/gfs.t00z.pgrb2.0p25.f000"


def test_500_then_429_are_retried_with_backoff_and_retry_after(services, client, waits, tmp_path):
    services.script[GRIB_PATH] = ["500", "429:7"]
    part = tmp_path / "x.part"
    n = client.download(services.url + GRIB_PATH, part)
    assert part.read_bytes() == services.files[GRIB_PATH] and n == len(services.files[GRIB_PATH])
    assert waits == [2.0, 7.0]  # exponential backoff after the 500; the server's Retry-After after the 429
    assert client.stats()["requests"] == 3 and client.stats()["retries"] == 2


def test_cut_off_body_is_resumed_with_a_range_request(services, client, tmp_path):
    services.script[GRIB_PATH] = ["truncate"]
    part = tmp_path / "x.part"
    client.download(services.url + GRIB_PATH, part)
    assert part.read_bytes() == services.files[GRIB_PATH]
    half = len(services.files[GRIB_PATH]) // 2
    first, second = [e["range"] for e in services.log]
    resumed_at = int(second.removeprefix("bytes=").rstrip("-"))
    assert first is None and half - 8192 < resumed_at <= half  # only the chunk in flight is fetched again


def test_retries_exhausted_names_the_url_and_the_last_failure(services, client, tmp_path):
    services.script[GRIB_PATH] = ["500", "500", "500"]
    with pytest.raises(FetchError, match=r"gfs\.t00z\.pgrb2\.0p25\.f000: gave up after 3 attempts; last: HTTP 500"):
        client.download(services.url + GRIB_PATH, tmp_path / "x.part")


def test_html_error_page_is_refused(services, client, tmp_path):
    services.script[GRIB_PATH] = ["html"]
    with pytest.raises(ContentTypeError, match="Content-Type 'text/html'"):
        client.download(services.url + GRIB_PATH, tmp_path / "x.part")
    assert client.stats()["requests"] == 1  # not retried: the same page would come back


def test_rate_limit_spaces_requests(services, tmp_path):
    slept: list[float] = []
    c = HttpClient(RetryPolicy(min_interval_s=1.5), sleep=slept.append, clock=lambda: 100.0)
    for _ in range(3):
        c.get_text(services.url + GRIB_PATH + ".idx")
    assert slept == [1.5, 1.5]


def test_retry_after_as_http_date():
    now = datetime(2016, 4, 1, 12, 0, 0, tzinfo=UTC)
    assert parse_retry_after("Fri, 01 Apr 2016 12:00:30 GMT", now) == 30.0
    assert parse_retry_after("120") == 120.0 and parse_retry_after(None) is None


def test_too_long_retry_after_is_an_error(services, tmp_path):
    services.script[GRIB_PATH] = ["429:3600"]
    c = HttpClient(RetryPolicy(min_interval_s=0.0, max_retry_after_s=900.0), sleep=lambda s: None)
    with pytest.raises(FetchError, match="retry after 3600 s"):
        c.download(services.url + GRIB_PATH, tmp_path / "x.part")


@pytest.mark.parametrize("failure", ["truncate", "html", "500"])
def test_failed_gfs_fetch_lands_nothing(services, client, gfs_source, empty_lake, failure):
    """Every try of the first file fails: the fetch stops with a clear error and landing/ stays empty."""
    plan = plan_month(load_routes(empty_lake.routes_path), MONTH, first_days=1)
    services.script[GRIB_PATH] = [failure] * 20
    services.script[GRIB_PATH + ".idx"] = [failure] * 20 if failure == "html" else []
    with pytest.raises(FetchError, match="gfs.t00z.pgrb2.0p25.f000"):
        fetch_gfs_month(empty_lake, plan, gfs_source, client)
    assert landed(empty_lake) == []


def test_interrupted_gfs_file_resumes_at_the_last_whole_message(services, client, gfs_source, empty_lake):
    plan = plan_month(load_routes(empty_lake.routes_path), MONTH, first_days=1)
    services.script[GRIB_PATH] = [""] * 5 + ["truncate"] * 3  # the header and 4 messages, then 3 cut-off tries
    with pytest.raises(FetchError):
        fetch_gfs_month(empty_lake, plan, gfs_source, client)
    part = next((empty_lake.root / PARTIAL_DIR).rglob("*.part"))
    kept = part.stat().st_size
    assert kept > 0 and landed(empty_lake) == []
    services.script.clear()
    services.log.clear()
    report = fetch_gfs_month(empty_lake, plan, gfs_source, client)
    first = empty_lake.gfs_dir(MONTH) / "gfs_4_20160401_0000_000.grb2"
    assert first.is_file() and str(first.relative_to(empty_lake.landing)) in report.landed
    ranges = [e["range"] for e in services.log if e["path"] == GRIB_PATH]
    assert ranges[0] == "bytes=0-15" and len(ranges) == 1 + 86 - 4  # the four whole messages were not fetched again
