"""Landing-zone inventory per month: file counts, sizes and digests (the graph's entry point)."""


import dagster as dg

from assets.partitions import MONTHS
from pipeline.lake import month_of_partition_key
from pipeline.landing import inventory_month
from resources.lake import DataLakeResource


@dg.asset(
    partitions_def=MONTHS,
    group_name="landing",
    backfill_policy=dg.BackfillPolicy.single_run(),
    code_version="1",
    description="Files a user dropped into DATA_ROOT/landing for the month (radar, GRIB2, METAR), with sizes "
    "and content digests. Read-only: the landing zone is never modified.",
)
def landing_inventory(context: dg.AssetExecutionContext, lake: DataLakeResource) -> dg.MaterializeResult:
    dl = lake.lake()
    per_month = {}
    for key in context.partition_keys:
        month = month_of_partition_key(key)
        inv = inventory_month(dl, month)
        if not inv.complete:
            missing = {"radar", "gfs", "metar"} - set(inv.files["kind"])
            raise FileNotFoundError(
                f"landing month {month} is incomplete under {dl.landing}: no {sorted(missing)} files "
                f"(expected radar/{month}/*.parquet|csv, gfs/{month}/*.grib2, metar/*.csv)"
            )
        out = dl.table_path("landing_inventory", month)
        out.parent.mkdir(parents=True, exist_ok=True)
        inv.files.to_parquet(out, index=False)
        per_month[month] = inv.summary()
        context.log.info(f"{month}: {per_month[month]}")
    last = per_month[max(per_month)]
    return dg.MaterializeResult(
        metadata={
            **{k: dg.MetadataValue.int(v) for k, v in last.items()},
            "months": dg.MetadataValue.json(per_month),
        }
    )
