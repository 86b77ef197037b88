"""Assets of the ingest stage (paper §5.1 data preparation; docs/architecture.md tables).

Monthly partitions with a single-run backfill policy: each asset loops over ``context.partition_keys``,
writes its own per-month files through ``pipeline.warehouse`` and returns ``MaterializeResult`` (with no
outputs to hand on, Dagster's IO managers would only get in the way). Bodies load inputs, call one ``pipeline.ingest`` function, write, and attach metadata.
"""


from collections import Counter

import dagster as dg
import pandas as pd

from assets.landing import landing_inventory
from assets.metadata import png_md, reasons_table
from assets.partitions import MONTHS
from pipeline.ingest.clean import clean_flights
from pipeline.ingest.enrich import enrich_trajectories
from pipeline.ingest.flights import select_route_flights
from pipeline.ingest.grib import build_weather_cube, routes_area
from pipeline.ingest.metar_reports import read_month_metar
from pipeline.ingest.plots import trajectories_map_png
from pipeline.ingest.quality import check_enriched, check_trajectories
from pipeline.ingest.radar import read_radar_files
from pipeline.ingest.resample import resample_flights
from pipeline.ingest.route_status import routes_without_kept_flights
from pipeline.inputs import InputSet, grib_absent, metar_absent, month_sources, write_month_inputs
from pipeline.lake import month_of_partition_key
from pipeline.landing import (
    describe_months,
    months_with_radar,
    require_radar_months,
)
from pipeline.warehouse import (
    ENRICHED_FLIGHTS,
    ENRICHED_TRAJECTORIES,
    METAR_OBSERVATIONS,
    SURVEILLANCE_POINTS,
    TRAJECTORIES,
    Warehouse,
)
from resources.lake import DataLakeResource, SettingsResource

GROUP = "ingest"
SINGLE_RUN = dg.BackfillPolicy.single_run()
TRAJECTORY_GATE = "canonical_schema_and_exact_dt"
ENRICHED_GATE = "no_missing_weather_features"




def _months(context: dg.AssetExecutionContext, lake) -> list[str]:
    """The run's months that have radar files; the others are gaps in the archive (``landing_inventory``
    lists them), skipped by every ingest asset. None with radar files is an error naming the folders."""
    months, _ = require_radar_months(lake, [month_of_partition_key(k) for k in context.partition_keys])
    return months


def _gaps(context: dg.AssetExecutionContext, lake) -> dict:
    """Metadata naming the run's months without radar files (none: nothing)."""
    _, absent = months_with_radar(lake, [month_of_partition_key(k) for k in context.partition_keys])
    return {"months_without_radar": dg.MetadataValue.text(describe_months(absent))} if absent else {}






@dg.asset(
    partitions_def=MONTHS, group_name=GROUP, backfill_policy=SINGLE_RUN, code_version="1", deps=[landing_inventory],
    description="The month's radar files (OpenSky state vectors or traffic layout; Parquet/CSV) in one canonical "
    "schema with SI units, validated, exact duplicates dropped; every rejected row counted by reason.",
)
def surveillance_points(context: dg.AssetExecutionContext, lake: DataLakeResource,
                        settings: SettingsResource) -> dg.MaterializeResult:
    dl, cfg = lake.lake(), settings.ingest_config()
    wh = Warehouse(dl)
    rows_in, rows_out, reasons, files = 0, 0, Counter(), []
    for month in _months(context, dl):
        read = read_radar_files(dl.radar_files(month), cfg, where=str(dl.radar_dir(month)))
        wh.write_month(SURVEILLANCE_POINTS, month, read.points)
        rows_in, rows_out = rows_in + read.rows_in, rows_out + len(read.points)
        reasons.update(read.rejections)
        files += [{"month": month, **f} for f in read.files]
        context.log.info(f"{month}: {read.rows_in} rows in, {len(read.points)} kept, rejected {dict(read.rejections)}")
    return dg.MaterializeResult(metadata={
        "rows_in": rows_in, "rows_out": rows_out, "rejections": reasons_table(reasons, "rows"),
        "files": dg.MetadataValue.json(files), **_gaps(context, dl)})


@dg.asset(
    partitions_def=MONTHS, group_name=GROUP, backfill_policy=SINGLE_RUN, code_version="3", deps=[surveillance_points],
    description="Points split into flights (gaps, callsign changes, on-ground runs, time on the ground without a "
    "flag); points no aircraft could have flown through (position jumps, timestamp jitter, time-shifted stretches, "
    "interleaved records, altitude spikes) repaired away and counted by reason; not-a-flight segments "
    "(parked or stationary transponders, taxi, post-landing taxi) rejected by reason; a landing judged from the "
    "flight's own final descent at any sampling interval (height above the field, descent, distance, a straight "
    "final; or a roll-out, or the aircraft next seen on the ground there), so landings in every runway direction "
    "are kept; flights that come near the destination without landing listed as "
    "near_destination; incomplete and inconsistent flights dropped with their reason (paper §5.1). Writes the "
    "per-flight summary (YYYY-MM.parquet) and the kept flights' points (YYYY-MM.points.parquet).",
)
def flights(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource) -> dg.MaterializeResult:
    dl, cfg = lake.lake(), settings.ingest_config()
    wh = Warehouse(dl)
    routes = lake.routes()
    n_in, n_kept, reasons, per_route, near, trimmed = 0, 0, Counter(), Counter(), [], Counter()
    repaired = Counter()
    none_kept: dict[str, dict[str, str]] = {}
    for month in _months(context, dl):
        sel = select_route_flights(wh.read_month(SURVEILLANCE_POINTS, month), routes, cfg)
        wh.write_flights(month, sel.summary, sel.points)
        for route, why in routes_without_kept_flights(routes, month, sel.summary).items():
            none_kept.setdefault(route, {})[month] = why
            context.log.warning(why)
        kept = sel.summary[sel.summary["status"] == "kept"]
        n_in, n_kept = n_in + len(sel.summary), n_kept + len(kept)
        reasons.update(sel.rejections)
        per_route.update(kept["route"].tolist())
        near.append(sel.with_status("near_destination"))
        trimmed.update(sel.trimmed_points)
        repaired.update(sel.repaired_points)
    near_df = pd.concat(near, ignore_index=True)
    listing = near_df[[c for c in ("flight_id", "callsign", "last_dist_to_arp_m", "last_height_above_field_m",
                                   "final_course_deg") if c in near_df.columns]].head(200)
    return dg.MaterializeResult(metadata={
        "flights_in": n_in, "flights_kept": n_kept, "rejections": reasons_table(reasons, "flights"),
        "kept_per_route": dg.MetadataValue.json({r.name: int(per_route[r.name]) for r in routes}),
        "routes_without_kept_flights": dg.MetadataValue.json(none_kept), **_gaps(context, dl),
        "points_not_part_of_a_flight": reasons_table(trimmed, "points"),
        "points_repaired": reasons_table(repaired, "points"),
        "near_destination": dg.MetadataValue.md(listing.to_markdown(index=False) if len(listing) else "none")})


@dg.asset(
    partitions_def=MONTHS, group_name=GROUP, backfill_policy=SINGLE_RUN, code_version="2", deps=[flights],
    check_specs=[dg.AssetCheckSpec(TRAJECTORY_GATE, asset="trajectories", blocking=True,
                                   description="Canonical columns/dtypes and time_s = t0 + step·Δt exactly.")],
    description="Kept flights cleaned (altitude spikes, stale positions, position spikes) and resampled onto an "
    "exact Δt grid assuming constant velocity between points (paper §5.1). alt_m is barometric altitude.",
)
def trajectories(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource):
    dl, cfg = lake.lake(), settings.ingest_config()
    wh = Warehouse(dl)
    routes = lake.routes()
    dt_by_route = {r.name: r.dt_s for r in routes}
    pts_in, rows_out, reasons, gate, last, empty = 0, 0, Counter(), {}, None, []
    for month in _months(context, dl):
        pts = wh.flight_points(month)
        if pts.empty:
            empty.append(month)
            context.log.warning(f"{month}: no kept flight (the flights metadata says why per route); its "
                                f"trajectories table is empty")
        cleaned, r = clean_flights(pts, cfg)
        traj = resample_flights(cleaned, dt_by_route)
        wh.write_month(TRAJECTORIES, month, traj)
        pts_in, rows_out = pts_in + len(pts), rows_out + len(traj)
        reasons.update(r)
        gate[month] = check_trajectories(traj, dt_by_route, cfg.dt_tolerance_s)
        last = (month, traj)
    png = trajectories_map_png(last[1], routes, f"trajectories {last[0]}")
    yield dg.MaterializeResult(metadata={
        "points_in": pts_in, "rows_out": rows_out, "flights": int(sum(g[1].get("flights", 0) for g in gate.values())),
        "points_removed": reasons_table(reasons, "points"),
        "months_without_kept_flights": dg.MetadataValue.json(empty),
        "map": png_md(png, f"trajectories {last[0]}"), **_gaps(context, dl)})
    yield dg.AssetCheckResult(check_name=TRAJECTORY_GATE, passed=all(g[0] for g in gate.values()),
                              metadata={"months": dg.MetadataValue.json({m: g[1] for m, g in gate.items()})})


@dg.asset(
    partitions_def=MONTHS, group_name=GROUP, backfill_policy=SINGLE_RUN, code_version="2", deps=[landing_inventory],
    description="Every METAR of every station whose archive time falls in the month (IEM or Ogimet CSV), parsed "
    "with python-metar (strict, then lenient) using month/year from the archive; unparseable reports listed. "
    "Optional: a month without METAR archives, or whose archives hold no report valid in it, writes no table and "
    "is listed (months_without_metar); the later stages then leave the METAR features out.",
)
def metar_observations(context: dg.AssetExecutionContext, lake: DataLakeResource) -> dg.MaterializeResult:
    dl = lake.lake()
    wh = Warehouse(dl)
    rows_in, counts, bad, stations, absent = 0, Counter(), [], Counter(), {}
    for month in _months(context, dl):
        why = metar_absent(dl, month)
        parsed = None
        if why is None:
            parsed = read_month_metar(dl.metar_files(), month)
            if parsed.observations.empty:
                why = (f"the METAR archives under {dl.metar_dir} have no report valid in {month} "
                       f"({parsed.rows_in} rows read)")
        if why is not None:
            absent[month] = why
            _drop_stale(wh.path(METAR_OBSERVATIONS, month))
            context.log.warning(f"{month}: no METAR ({why}); the month is enriched without METAR features")
            if parsed is not None:
                rows_in += parsed.rows_in
            continue
        wh.write_month(METAR_OBSERVATIONS, month, parsed.observations)
        rows_in += parsed.rows_in
        counts.update(parsed.counts)
        bad += parsed.unparseable
        stations.update(parsed.observations["station"].tolist())
    return dg.MaterializeResult(metadata={
        "reports_in": rows_in, "reports_out": int(counts["strict"] + counts["lenient"]),
        "parse_modes": reasons_table(counts, "reports"), "reports_per_station": dg.MetadataValue.json(dict(stations)),
        "months_without_metar": dg.MetadataValue.json(absent),
        "unparseable": dg.MetadataValue.json(bad[:200]), **_gaps(context, dl)})


class GfsFieldsConfig(dg.Config):
    """Run configuration of ``gfs_fields``."""

    grib_reader: str = ""
    """``cfgrib`` or ``eccodes`` (fast direct decoding of regular lat/lon GRIB2); empty: the preset's choice."""


@dg.asset(
    partitions_def=MONTHS, group_name=GROUP, backfill_policy=SINGLE_RUN, code_version="3", deps=[landing_inventory],
    description="The month's weather GRIB files — GFS GRIB2 (the paper's NOAA source) or ERA5 GRIB1/GRIB2, the "
    "ingest setting weather_source — cut to the routes' area and stacked into a WeatherCube: t, r, u, v on "
    "pressure levels and sp, gust on the surface (paper §5.1); ensemble files by the 'ensemble' setting. "
    "Optional: a month without GRIB files writes no cube and is listed (months_without_grib); the later stages "
    "then leave the NOAA features out.",
)
def gfs_fields(context: dg.AssetExecutionContext, config: GfsFieldsConfig, lake: DataLakeResource,
               settings: SettingsResource) -> dg.MaterializeResult:
    dl, cfg = lake.lake(), settings.ingest_config()
    wh, src = Warehouse(dl), cfg.weather_source
    reader = config.grib_reader or cfg.grib_reader
    area = routes_area([r.bbox for r in lake.routes()])
    summary = {}
    absent = {}
    for month in _months(context, dl):
        why = grib_absent(dl, month, src)
        if why is not None:
            absent[month] = why
            _drop_stale(wh.weather_cube_path(month))
            context.log.warning(f"{month}: no GRIB ({why}); the month is enriched without NOAA features")
            continue
        built = build_weather_cube(dl.weather_files(month, src), area, cfg.regrid_step_deg,
                                   where=str(dl.weather_dir(month, src)), margin_deg=cfg.grid_margin_deg,
                                   workers=cfg.grib_workers, reader=reader, source=src, ensemble=cfg.ensemble)
        wh.write_weather_cube(month, built.cube)
        c = built.cube
        summary[month] = {"files": len(built.files), "reader": reader, "source": built.source,
                          "ensemble": built.ensemble, "grib_notes": built.notes[:5], **dict(built.counts),
                          "shape_t_level_lat_lon": [c.time_s.size, c.level_hpa.size, c.lat_deg.size, c.lon_deg.size]}
    return dg.MaterializeResult(metadata={
        "months": dg.MetadataValue.json(summary), "area": dg.MetadataValue.json(area.__dict__),
        "months_without_grib": dg.MetadataValue.json(absent), **_gaps(context, dl)})






@dg.asset(
    partitions_def=MONTHS, group_name=GROUP, backfill_policy=SINGLE_RUN, code_version="2",
    deps=[trajectories, metar_observations, gfs_fields],
    check_specs=[dg.AssetCheckSpec(ENRICHED_GATE, asset="enriched_trajectories", blocking=True,
                                   description="No missing NOAA or METAR feature of a source the month has "
                                   "(threshold in IngestConfig); an absent source's columns are absent.")],
    description="Every Δt point with the six NOAA/GFS features at its position, pressure level and time, and the "
    "five destination METAR features at arrival (paper §5.1). Also writes enriched_flights (one row per flight). "
    "A month without GRIB (no gfs_fields cube) or without METAR (no metar_observations table) gets no columns for "
    "that source, never stand-in values; its record YYYY-MM.inputs.json says which source was absent and why.",
)
def enriched_trajectories(context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource):
    dl, cfg = lake.lake(), settings.ingest_config()
    wh = Warehouse(dl)
    routes = lake.routes()
    rows, n_flights, gate, empty, vrb, records = 0, 0, {}, [], 0, {}
    for month in _months(context, dl):
        traj = wh.read_month(TRAJECTORIES, month)
        if traj.empty:
            empty.append(month)
            context.log.warning(f"{month}: no kept flight, so nothing to enrich; its enriched tables are empty")
        record = month_sources(dl, wh, month, cfg.weather_source)
        if record.why_absent:
            context.log.warning(f"{month}: enriched with inputs {record.inputs.describe()} ("
                                + "; ".join(f"{k}: {v}" for k, v in record.why_absent.items()) + ")")
        cube = wh.weather_cube([month], with_next_month=True) if record.inputs.noaa else None
        obs = wh.metar_observations(month) if record.inputs.metar else None
        enriched, per_flight = enrich_trajectories(traj, cube, obs, routes, month, cfg.metar_max_age_s)
        wh.write_month(ENRICHED_TRAJECTORIES, month, enriched)
        wh.write_month(ENRICHED_FLIGHTS, month, per_flight)
        write_month_inputs(wh, record)
        records[month] = record.to_dict()
        rows, n_flights = rows + len(enriched), n_flights + len(per_flight)
        if "metar_wind_is_vrb" in per_flight:
            vrb += int(per_flight["metar_wind_is_vrb"].sum())
        gate[month] = check_enriched(enriched, cfg.max_missing_weather_fraction, record.inputs)
    common = InputSet()
    for r in records.values():
        common = common & InputSet(r["noaa"], r["metar"])
    yield dg.MaterializeResult(metadata={
        "rows": rows, "flights": n_flights, "weather_lookups": rows if common.noaa else 0,
        "vrb_flights": vrb, "inputs": dg.MetadataValue.text(common.describe()),
        "inputs_per_month": dg.MetadataValue.json(records),
        "months_without_grib": dg.MetadataValue.json([m for m, r in records.items() if not r["noaa"]]),
        "months_without_metar": dg.MetadataValue.json([m for m, r in records.items() if not r["metar"]]),
        "months_without_kept_flights": dg.MetadataValue.json(empty), **_gaps(context, dl)})
    yield dg.AssetCheckResult(check_name=ENRICHED_GATE, passed=all(g[0] for g in gate.values()),
                              metadata={"months": dg.MetadataValue.json({m: g[1] for m, g in gate.items()})})


def _drop_stale(path) -> None:
    """Remove a month's output left by an earlier run when the month's source is now absent, so that no later
    stage reads weather the landing zone no longer holds."""
    if path.is_file():
        path.unlink()

