"""Fetch assets: one month of each outside source into the landing zone (group ``fetch``).

They are started by ``monthly_fetch_schedule`` (or by hand) and are deliberately *not* dependencies of
``landing_inventory``: a lake whose files are dropped by hand never materialises them, and the landed month
reaches the ingest the same way hand-dropped files do, through ``new_month_sensor``.
"""

import dagster as dg

from assets.partitions import MONTHS
from pipeline.fetch import (
    FetchReport,
    fetch_era5_month,
    fetch_gfs_month,
    fetch_metar_month,
    fetch_radar_month,
    plan_month,
)
from pipeline.lake import month_of_partition_key
from resources.fetch import CdsResource, FetchResource, OpenSkyResource
from resources.lake import DataLakeResource

_COMMON = dict(partitions_def=MONTHS, group_name="fetch", code_version="1")
FETCH_ASSET_KEYS = frozenset(dg.AssetKey(n) for n in ("fetched_radar", "fetched_metar", "fetched_gfs", "fetched_era5"))


def _plan(context: dg.AssetExecutionContext, lake: DataLakeResource, fetch: FetchResource):
    return plan_month(lake.routes(), month_of_partition_key(context.partition_key), first_days=fetch.first_days)


def _result(context: dg.AssetExecutionContext, report: FetchReport) -> dg.MaterializeResult:
    for line in report.empty:
        context.log.warning(f"{report.source} {report.month}: no data for {line}")
    summary = report.summary()
    context.log.info(f"{report.source} {report.month}: {summary}")
    return dg.MaterializeResult(metadata={
        **{k: v for k, v in summary.items() if isinstance(v, int | float)},
        "landed_files": dg.MetadataValue.json(report.landed),
        "no_data": dg.MetadataValue.json(report.empty),
    })


@dg.asset(**_COMMON, description="OpenSky Network state vectors (Trino, state_vectors_data4) inside the routes' "
          "padded box, one Parquet file per day in landing/radar/YYYY-MM/. Needs an OpenSky account.")
def fetched_radar(context: dg.AssetExecutionContext, lake: DataLakeResource, fetch: FetchResource,
                  opensky: OpenSkyResource) -> dg.MaterializeResult:
    report = fetch_radar_month(lake.lake(), _plan(context, lake, fetch), opensky.connector(),
                               on_progress=lambda d: context.log.debug(str(d)))
    return _result(context, report)


@dg.asset(**_COMMON, description="METAR of the routes' airports from the IEM ASOS service, one CSV per station "
          "and month in landing/metar/. No account needed.")
def fetched_metar(context: dg.AssetExecutionContext, lake: DataLakeResource,
                  fetch: FetchResource) -> dg.MaterializeResult:
    client = fetch.client(on_event=lambda d: context.log.warning(str(d)))
    report = fetch_metar_month(lake.lake(), _plan(context, lake, fetch), fetch.iem_url, client,
                               on_progress=lambda d: context.log.debug(str(d)))
    return _result(context, report)


@dg.asset(**_COMMON, description="NOAA GFS GRIB2: t, r, u, v on the isobaric levels and surface sp, gust, cut out "
          "of every 00/06/12/18 UTC cycle (steps 0 and 3 h) by byte ranges through the .idx inventory, in "
          "landing/gfs/YYYY-MM/. No account needed.")
def fetched_gfs(context: dg.AssetExecutionContext, lake: DataLakeResource, fetch: FetchResource) -> dg.MaterializeResult:
    client = fetch.client(on_event=lambda d: context.log.warning(str(d)))
    plan = _plan(context, lake, fetch)
    report = fetch_gfs_month(lake.lake(), plan, fetch.gfs(plan.month), client,
                             on_progress=lambda d: context.log.debug(str(d)))
    return _result(context, report)


@dg.asset(**_COMMON, description="ERA5 from the Copernicus Climate Data Store (pressure and single levels, hourly, "
          "the weather area), two GRIB files per day in landing/era5/YYYY-MM/. Needs a CDS account and key.")
def fetched_era5(context: dg.AssetExecutionContext, lake: DataLakeResource, fetch: FetchResource,
                 cds: CdsResource) -> dg.MaterializeResult:
    report = fetch_era5_month(lake.lake(), _plan(context, lake, fetch), cds.retriever(),
                              on_progress=lambda d: context.log.debug(str(d)))
    return _result(context, report)
