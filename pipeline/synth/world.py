"""``generate_world``: the synthetic LEBL→LEMD data world (landing formats + truth sidecar)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.config import PAPER_BBOX, default_routes_yaml
from pipeline.lake import DataLake
from pipeline.synth.arrivals import ANY_ORIGIN_BBOX, arrival_plan, build_arrivals
from pipeline.synth.atmosphere import SynopticWeather
from pipeline.synth.era5 import write_era5
from pipeline.synth.feeds import deliver_feed
from pipeline.synth.feeds.files import write_feed_files
from pipeline.synth.ground import append_blocks, parked_transponders, post_landing_taxi
from pipeline.synth.kinematics import build_geometry, fly
from pipeline.synth.metar_synth import configuration_states, make_reports, write_iem_csv
from pipeline.synth.plans import lebl_lemd_departures, lebl_lemd_plan, other_plan
from pipeline.synth.spec import WorldSpec, rng_for
from pipeline.synth.surveillance import observe
from pipeline.synth.traffic import OTHER_KINDS, build_traffic, other_traffic
from pipeline.synth.writers import write_gfs, write_parquet, write_radar_days

TRUTH_DT_S = 5.0
NOMINAL_BLOCK_S = 57 * 60.0
CORE_KINDS = ("lebl_lemd", "lemd_arrival")
"""The flights a world is about: the LEBL→LEMD shuttles, or the any-origin LEMD arrivals."""
_GROUND_DEFAULTS = dict(is_complete=False, aircraft_type="", config="", lebl_config="", runway="", stream="",
                        departure_time_s=np.nan, arrival_time_s=np.nan, airborne_s=np.nan, cruise_ft=np.nan,
                        max_alt_ft=np.nan, holding=False, shortcut=False, exits_box=False, path_km=np.nan,
                        sensor="", truncated="", n_stale=0, n_spikes=0, gap_s=0.0, flicker_rows=0,
                        callsign_changed=False, n_duplicates=0)


def any_origin_routes_yaml() -> str:
    """The route of an any-origin world: every arrival into LEMD crossing a box around Madrid's streams."""
    b = ANY_ORIGIN_BBOX
    return (
        "# Every arrival into Madrid that crosses the box (synthetic any-origin world).\n"
        "routes:\n"
        "  - name: ANY-LEMD\n"
        "    origin: any\n"
        "    destination: LEMD\n"
        f"    bbox: {{lon_min: {b['lon_min']}, lon_max: {b['lon_max']}, lat_min: {b['lat_min']}, lat_max: {b['lat_max']}}}\n"
        "    arrival_radius_km: 5.0\n"
        "    dt_s: 5.0\n"
        "    origin_radius_km: 30.0\n"
    )


def _flight_truth_rows(truth, geoms, metas, stats) -> pd.DataFrame:
    rows = []
    b = PAPER_BBOX
    for i, (g, m, st) in enumerate(zip(geoms, metas, stats, strict=False)):
        sl = slice(truth.offsets[i], truth.offsets[i + 1])
        t, s = truth.time_s[sl], g.s_km
        lon, lat = truth.lon_deg[sl], truth.lat_deg[sl]
        t_dep = float(np.interp(g.s_liftoff_km, s, t)) if g.plan.takeoff_elev_ft is not None else np.nan
        t_arr = float(np.interp(g.s_touchdown_km, s, t)) if g.plan.landing_elev_ft is not None else np.nan
        airborne = ~truth.on_ground[sl]
        in_box = (lon >= b["lon_min"]) & (lon <= b["lon_max"]) & (lat >= b["lat_min"]) & (lat <= b["lat_max"])
        seen = np.flatnonzero(in_box & airborne)
        exits = bool(seen.size and not in_box[seen[0] : seen[-1] + 1].all())
        # A complete flight is one the ingest must keep: a whole LEBL→LEMD shuttle, or (any origin) every
        # arrival whose landing is delivered, wherever it was first seen.
        complete = st["n_rows"] > 0 and (
            (m.kind == "lebl_lemd" and st["truncated"] == "") or (m.kind == "lemd_arrival" and st["truncated"] != "end"))
        rows.append(dict(
            flight_id=m.flight_id, kind=m.kind, is_complete=complete, icao24=m.icao24, callsign=m.callsign,
            aircraft_type=m.aircraft_type, origin=m.origin, destination=m.destination, config=m.config,
            lebl_config=m.lebl_config, runway=m.runway, stream=m.extra.get("stream", ""),
            first_time_s=float(t[0]), last_time_s=float(t[-1]), departure_time_s=t_dep, arrival_time_s=t_arr,
            airborne_s=t_arr - t_dep,
            cruise_ft=float(g.plan.cruise_ft), max_alt_ft=float(np.max(g.alt_ft)), holding=m.holding,
            shortcut=m.shortcut, exits_box=exits, path_km=float(s[-1]),
            **{k: v for k, v in st.items() if k != "flight_id" and not k.startswith("_")},
        ))
    return pd.DataFrame(rows)


def _with_ground_rows(flights: pd.DataFrame, ground_rows: list[dict]) -> pd.DataFrame:
    """Truth rows of the parked/taxi segments appended, with the flight columns they lack filled neutrally."""
    flights = flights.assign(ground_alt_mode="", taxi_mode="")
    if not ground_rows:
        return flights
    extra = pd.DataFrame([{**_GROUND_DEFAULTS, "ground_alt_mode": "", "taxi_mode": "", **r} for r in ground_rows])
    extra = extra.astype({c: flights[c].dtype for c in extra.columns if c in flights.columns})
    return pd.concat([flights, extra[list(flights.columns)]], ignore_index=True)


def _truth_trajectories(truth, metas) -> pd.DataFrame:
    parts = []
    for i, m in enumerate(metas):
        sl = slice(truth.offsets[i], truth.offsets[i + 1])
        t = truth.time_s[sl]
        tt = np.arange(t[0], t[-1], TRUTH_DT_S)
        f = lambda a, tt=tt, t=t, sl=sl: np.interp(tt, t, a[sl])  # noqa: E731
        trk = np.radians(truth.track_deg[sl])
        parts.append(pd.DataFrame(dict(
            flight_id=m.flight_id, time_s=tt, lon_deg=f(truth.lon_deg), lat_deg=f(truth.lat_deg),
            alt_geo_m=f(truth.alt_geo_m), alt_baro_m=f(truth.alt_baro_m), tas_mps=f(truth.tas_mps),
            gs_mps=f(truth.gs_mps),
            track_deg=np.degrees(np.arctan2(np.interp(tt, t, np.sin(trk)), np.interp(tt, t, np.cos(trk)))) % 360.0,
            u_mps=f(truth.u_mps), v_mps=f(truth.v_mps), on_ground=f(truth.on_ground.astype(float)) > 0.5,
        )))
    return pd.concat(parts, ignore_index=True)


def _write_df(df: pd.DataFrame, path: Path) -> None:
    write_parquet(pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata(None), path)


def generate_world(out_root: Path, spec: WorldSpec, on_progress: Callable[[dict], None] | None = None) -> dict:
    """Write ``landing/`` (radar parquet, IEM METAR CSV, GFS GRIB2), ``truth/`` and ``routes.yaml`` (if absent).

    Returns a summary dict (counts, North share, timings). Deterministic by ``spec.seed``.
    """
    t_begin = time.perf_counter()
    timings: dict[str, float] = {}
    lake = DataLake(Path(out_root))
    lake.root.mkdir(parents=True, exist_ok=True)
    progress = on_progress or (lambda d: None)
    start_s, end_s = spec.start_s, spec.end_s

    def lap(name):
        timings[name] = round(time.perf_counter() - t_begin - sum(timings.values()), 3)
        progress({"stage": name, "seconds": timings[name]})

    # ---- schedule and weather ------------------------------------------------------------------------
    dep = lebl_lemd_departures(rng_for(spec.seed, "schedule"), start_s, spec.n_days, spec.total_flights)
    weather = SynopticWeather(rng_for(spec.seed, "weather"), start_s, end_s, dep + NOMINAL_BLOCK_S)
    rep_lemd = make_reports(rng_for(spec.seed, "metar-LEMD"), weather, "LEMD", start_s, end_s)
    rep_lebl = make_reports(rng_for(spec.seed, "metar-LEBL"), weather, "LEBL", start_s, end_s)
    st_lemd = configuration_states(rep_lemd, (322.0, 0.0))  # North: land 32, take off 36
    st_lebl = configuration_states(rep_lebl, (245.5,))  # West: land 25R, take off 25L
    lap("weather_metar")
    # ---- traffic ----------------------------------------------------------------------------------
    if spec.origin == "any":
        metas, prev_cs = build_arrivals(rng_for(spec.seed, "arrivals"), dep, rep_lemd, st_lemd, rep_lebl, st_lebl)
        other, other_cs = other_traffic(rng_for(spec.seed, "traffic"), spec, rep_lemd, st_lemd, rep_lebl, st_lebl,
                                        kinds=tuple(k for k in OTHER_KINDS if k[0] != "other_lemd"))
        metas, prev_cs = metas + other, {**prev_cs, **other_cs}
    else:
        metas, prev_cs = build_traffic(rng_for(spec.seed, "traffic"), dep, spec, rep_lemd, st_lemd, rep_lebl, st_lebl)
    rng_plan = rng_for(spec.seed, "plans")
    plans = [lebl_lemd_plan(rng_plan, m, spec.runways) if m.kind == "lebl_lemd"
             else arrival_plan(rng_plan, m, spec.runways) if m.kind == "lemd_arrival"
             else other_plan(rng_plan, m, spec.runways) for m in metas]
    geoms = [build_geometry(p) for p in plans]
    truth = fly(geoms, weather)
    lap("flights")
    cols, stats = observe(rng_for(spec.seed, "surveillance"), truth, metas, prev_cs, spec.adsb_fraction)
    # ---- rows that are not flights: taxi after landings, parked transponders ----------------------------
    t_land = np.array([np.interp(g.s_touchdown_km, g.s_km, truth.time_s[truth.offsets[i]:truth.offsets[i + 1]])
                       if g.plan.landing_elev_ft is not None else np.nan for i, g in enumerate(geoms)])
    taxi_blocks, ground_rows = post_landing_taxi(rng_for(spec.seed, "taxi"), truth, metas, t_land, stats, cols,
                                                 spec.taxi_after_landing, end_s)
    parked_blocks, parked_rows = parked_transponders(rng_for(spec.seed, "parked"), ("LEMD", "LEBL"), start_s,
                                                     spec.n_days, spec.parked_per_day)
    if spec.feed == "default":
        cols = append_blocks(cols, taxi_blocks + parked_blocks)
        ground_rows += parked_rows
        lap("surveillance")
        radar_files = write_radar_days(cols, lake.radar_dir, start_s, end_s, spec.traffic_layout_day)
    else:  # the same flights re-delivered as another feed (its own random stream)
        feed = deliver_feed(spec, truth, metas, prev_cs, t_land, append_blocks(cols, taxi_blocks + parked_blocks),
                            stats, (taxi_blocks, ground_rows), (parked_blocks, parked_rows))
        cols, stats, ground_rows = feed.cols, feed.stats, feed.ground_rows
        lap("surveillance")
        radar_files = write_feed_files(feed, lake.radar_dir, spec)
    lap("radar_files")
    # ---- landing: METAR (one IEM file per station and month) -----------------------------------------------
    metar_rows = 0
    for month in spec.month_keys:
        m0 = pd.Timestamp(f"{month}-01", tz="UTC")
        a, b = max(start_s, m0.timestamp()), min(end_s, (m0 + pd.DateOffset(months=1)).timestamp())
        for rep in (rep_lemd, rep_lebl):
            metar_rows += write_iem_csv(rep, lake.metar_dir / f"{rep.station}_{month}.csv", a, b)
    lap("metar_files")
    if spec.weather_format == "era5":
        weather_files, gfs_files = write_era5(weather, lake.landing / "era5", start_s, end_s), []
    else:
        gfs_files = weather_files = write_gfs(weather, lake.landing / "gfs", start_s, end_s)
    lap(f"{spec.weather_format}_files")
    # ---- truth -------------------------------------------------------------------------------------------
    flights = _with_ground_rows(_flight_truth_rows(truth, geoms, metas, stats), ground_rows)
    flights["month"] = pd.to_datetime(flights["first_time_s"], unit="s", utc=True).dt.strftime("%Y-%m")
    _write_df(flights, lake.truth / "flights.parquet")
    traj = _truth_trajectories(truth, metas)
    traj_month = traj["flight_id"].map(dict(zip(flights["flight_id"], flights["month"], strict=False)))
    for month in sorted(traj_month.unique()):
        _write_df(traj[traj_month == month].reset_index(drop=True), lake.truth / "trajectories" / f"{month}.parquet")
    metar_truth = pd.concat([pd.DataFrame(dict(station=r.station, valid_time_s=r.time_s, is_speci=r.is_speci,
                                                defect=r.defect.astype(str), config_state=s.astype(np.int8), raw=r.text))
                             for r, s in ((rep_lemd, st_lemd), (rep_lebl, st_lebl))], ignore_index=True)
    _write_df(metar_truth, lake.truth / "metar_reports.parquet")
    if not lake.routes_path.exists():
        lake.routes_path.write_text(any_origin_routes_yaml() if spec.origin == "any" else default_routes_yaml())
    lap("truth")
    core = flights[flights["kind"].isin(CORE_KINDS)]
    summary = dict(
        spec=dict(start=spec.start, months=spec.months, flights=spec.flights, seed=spec.seed, days=spec.days,
                  origin=spec.origin, runways=spec.runways, parked_per_day=spec.parked_per_day,
                  taxi_after_landing=spec.taxi_after_landing,
                  **({} if spec.feed == "default" else {"feed": spec.feed})),  # the default's world.json as it was
        n_flights_total=int(flights["kind"].isin(CORE_KINDS + tuple(k for k, _ in OTHER_KINDS)).sum()),
        n_lebl_lemd=int((flights["kind"] == "lebl_lemd").sum()), n_core=int(len(core)),
        n_complete=int(core["is_complete"].sum()), n_parked=int((flights["kind"] == "parked").sum()),
        n_taxi=int((flights["kind"] == "taxi").sum()),
        north_share=float((core["config"] == "North").mean()), radar_rows=int(cols["time"].size),
        radar_files=len(radar_files), gfs_files=len(gfs_files), metar_rows=metar_rows,
        weather_format=spec.weather_format, weather_files=len(weather_files),
        airborne_min_median=float(core["airborne_s"].median() / 60.0), timings_s=timings,
        seconds=round(time.perf_counter() - t_begin, 3),
    )
    (lake.truth / "world.json").write_text(json.dumps({k: v for k, v in summary.items() if k not in ("timings_s", "seconds")},
                                                      indent=2, sort_keys=True) + "\n")
    return summary
