"""Landing-zone inventory per month: file counts, sizes and digests per source (the graph's entry point)."""


import dagster as dg

from assets.partitions import MONTHS
from pipeline.lake import month_of_partition_key
from pipeline.landing import describe_months, inventory_month, require_radar_months
from pipeline.warehouse import LANDING_INVENTORY, Warehouse
from resources.lake import DataLakeResource, SettingsResource


@dg.asset(
    partitions_def=MONTHS,
    group_name="landing",
    backfill_policy=dg.BackfillPolicy.single_run(),
    code_version="2",
    description="Files a user dropped into DATA_ROOT/landing for the month (radar, weather GRIB, METAR), with "
    "sizes and content digests, and which source is present. A month without radar files is a gap in the "
    "archive: skipped and listed (months_absent), no stage reads it; a run none of whose months has radar "
    "files fails. Weather GRIB and METAR are optional: a month without them is enriched without those features "
    "(sources_present says which a month has). Read-only: the landing zone "
    "is never modified.",
)
def landing_inventory(context: dg.AssetExecutionContext, lake: DataLakeResource,
                      settings: SettingsResource) -> dg.MaterializeResult:
    dl, source = lake.lake(), settings.ingest_config().weather_source
    wh = Warehouse(dl)
    per_month, present = {}, {}
    months, absent = require_radar_months(dl, [month_of_partition_key(k) for k in context.partition_keys])
    if absent:
        context.log.info(f"months without radar files under {dl.landing / 'radar'}, skipped (gaps in the archive): "
                         f"{describe_months(absent)}")
    for month in months:
        inv = inventory_month(dl, month, source)
        if inv.missing():
            context.log.warning(f"{month}: {inv.describe_missing(dl)}; the month is enriched without those "
                                f"features and the model stages leave them out")
        wh.write_month(LANDING_INVENTORY, month, inv.files)
        per_month[month], present[month] = inv.summary(), inv.present()
        context.log.info(f"{month}: {per_month[month]}")
    last = per_month[max(per_month)]
    return dg.MaterializeResult(
        metadata={
            **{k: dg.MetadataValue.int(v) for k, v in last.items()},
            "months": dg.MetadataValue.json(per_month),
            "sources_present": dg.MetadataValue.json(present),
            "weather_source": dg.MetadataValue.text(source),
            "months_ingested": dg.MetadataValue.json(months),
            "months_absent": dg.MetadataValue.json(absent),
            "months_absent_summary": dg.MetadataValue.text(
                f"no radar files, skipped: {describe_months(absent)}" if absent else "none"),
        }
    )
