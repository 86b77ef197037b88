"""The services the fetch assets download from, and their accounts, chosen once in ``assets/definitions.py``.

Credentials come from the environment through ``dg.EnvVar`` (Dagster resolves them when a run starts and
never shows their values); a resource whose credentials are not configured raises a clear error only when a
fetch that needs them runs, so the public sources (IEM, NOAA) still work without any account.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import dagster as dg

from pipeline.fetch.era5 import CDS_URL, CdsRetriever, Retriever
from pipeline.fetch.gfs import GFS_SOURCES, GfsSource, gfs_source_for_month
from pipeline.fetch.http import FetchError, HttpClient, RetryPolicy
from pipeline.fetch.metar import IEM_ASOS_URL
from pipeline.fetch.opensky import TRINO_HOST, DBAPIConnection, OpenSkyTrino


class FetchResource(dg.ConfigurableResource):
    """The public services (IEM ASOS, NOAA GFS), how politely to ask them, and how much of a month to fetch."""

    iem_url: str = IEM_ASOS_URL
    gfs_source: str = "auto"
    """``aws`` (NOAA's cloud bucket, 0.25°, 2021 on), ``ncei`` (NCEI's 0.5° historical archive) or ``auto`` (by
    month: ncei before 2021-03, aws from then on)."""
    gfs_url: str | None = None
    """Replaces the GFS archive's base URL (a mirror); None = the archive's own."""
    min_interval_s: float = 1.0
    """Rate limit: seconds between two requests to one service."""
    max_attempts: int = 6
    backoff_s: float = 2.0
    first_days: int | None = None
    """Only the month's first N days (a trial); None = the whole month."""

    def client(self, on_event: Callable[[dict], None] | None = None) -> HttpClient:
        return HttpClient(RetryPolicy(max_attempts=self.max_attempts, backoff_s=self.backoff_s,
                                      min_interval_s=self.min_interval_s), on_event=on_event)

    def gfs(self, month: str) -> GfsSource:
        if self.gfs_source == "auto":
            source = gfs_source_for_month(month)
        elif self.gfs_source in GFS_SOURCES:
            source = GFS_SOURCES[self.gfs_source]
        else:
            raise ValueError(f"unknown gfs_source {self.gfs_source!r}; choose auto or one of {sorted(GFS_SOURCES)}")
        return dataclasses.replace(source, base_url=self.gfs_url) if self.gfs_url else source


class OpenSkyResource(dg.ConfigurableResource):
    """The OpenSky Network's historical database (Trino): ``OPENSKY_USERNAME`` / ``OPENSKY_PASSWORD``."""

    username: str | None = None
    password: str | None = None
    host: str = TRINO_HOST

    def connector(self) -> Callable[[], DBAPIConnection]:
        if not self.username or not self.password:
            raise FetchError("OpenSky credentials are not configured: set OPENSKY_USERNAME and OPENSKY_PASSWORD "
                             "(an account with access to the historical database) and restart Dagster")
        return OpenSkyTrino(self.username, self.password, host=self.host).connect


class CdsResource(dg.ConfigurableResource):
    """The Copernicus Climate Data Store: ``CDSAPI_KEY`` (and ``CDSAPI_URL``, default the CDS API)."""

    key: str | None = None
    url: str = CDS_URL

    def retriever(self) -> Retriever:
        if not self.key:
            raise FetchError("the CDS API key is not configured: set CDSAPI_KEY (your key on the Climate Data "
                             "Store's profile page) and restart Dagster")
        return CdsRetriever(key=self.key, url=self.url)
