"""Fetching real months into the landing zone: OpenSky history, IEM METAR, NOAA GFS and ERA5.

Each fetcher computes its requests from the configured routes (``plan.plan_month``), downloads into
``DATA_ROOT/.fetch-partial/``, verifies, and links the file into ``landing/`` in exactly the layout the ingest
reads. A landed file is never rewritten; a failed download leaves nothing in ``landing/``.
"""

from pipeline.fetch.era5 import CdsRetriever, fetch_era5_month
from pipeline.fetch.gfs import GFS_SOURCES, GfsSource, IndexMismatchError, fetch_gfs_month
from pipeline.fetch.http import ContentTypeError, FetchError, HttpClient, HttpStatusError, RetryPolicy
from pipeline.fetch.landing import FetchReport
from pipeline.fetch.metar import IEM_ASOS_URL, fetch_metar_month
from pipeline.fetch.opensky import OpenSkyTrino, fetch_radar_month
from pipeline.fetch.plan import MonthPlan, plan_month

SOURCES = ("radar", "metar", "gfs", "era5")

__all__ = ["GFS_SOURCES", "IEM_ASOS_URL", "SOURCES", "CdsRetriever", "ContentTypeError", "FetchError",
           "FetchReport", "GfsSource", "HttpClient", "HttpStatusError", "IndexMismatchError", "MonthPlan",
           "OpenSkyTrino", "RetryPolicy", "fetch_era5_month", "fetch_gfs_month", "fetch_metar_month",
           "fetch_radar_month", "plan_month"]
