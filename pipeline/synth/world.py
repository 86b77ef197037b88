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
from pipeline.synth.atmosphere import SynopticWeather
from pipeline.synth.era5 import write_era5
from pipeline.synth.kinematics import build_geometry, fly
from pipeline.synth.metar_synth import configuration_states, make_reports, write_iem_csv
from pipeline.synth.plans import lebl_lemd_departures, lebl_lemd_plan, other_plan
from pipeline.synth.spec import WorldSpec, rng_for
from pipeline.synth.surveillance import observe
from pipeline.synth.traffic import build_traffic
from pipeline.synth.writers import opensky_table, traffic_table, write_gfs, write_parquet

TRUTH_DT_S = 5.0
NOMINAL_BLOCK_S = 57 * 60.0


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
        complete = m.kind == "lebl_lemd" and st["truncated"] == "" and st["n_rows"] > 0
        rows.append(dict(
            flight_id=m.flight_id, kind=m.kind, is_complete=complete, icao24=m.icao24, callsign=m.callsign,
            aircraft_type=m.aircraft_type, origin=m.origin, destination=m.destination, config=m.config,
            lebl_config=m.lebl_config, runway=("32R" if m.config == "North" else "18L") if m.destination == "LEMD" else "",
            first_time_s=float(t[0]), departure_time_s=t_dep, arrival_time_s=t_arr, airborne_s=t_arr - t_dep,
            cruise_ft=float(g.plan.cruise_ft), max_alt_ft=float(np.max(g.alt_ft)), holding=m.holding,
            shortcut=m.shortcut, exits_box=exits, path_km=float(s[-1]), **{k: v for k, v in st.items() if k != "flight_id"},
        ))
    return pd.DataFrame(rows)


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
    metas, prev_cs = build_traffic(rng_for(spec.seed, "traffic"), dep, spec, rep_lemd, st_lemd, rep_lebl, st_lebl)
    rng_plan = rng_for(spec.seed, "plans")
    plans = [lebl_lemd_plan(rng_plan, m) if m.kind == "lebl_lemd" else other_plan(rng_plan, m) for m in metas]
    geoms = [build_geometry(p) for p in plans]
    truth = fly(geoms, weather)
    lap("flights")
    cols, stats = observe(rng_for(spec.seed, "surveillance"), truth, metas, prev_cs, spec.adsb_fraction)
    lap("surveillance")
    # ---- landing: radar -------------------------------------------------------------------------------
    order = np.lexsort((cols["icao24"].astype(str), cols["time"]))
    cols = {k: v[order] for k, v in cols.items()}
    day = cols["time"] // 86400
    radar_files = []
    for d in np.unique(day):
        rows = np.flatnonzero(day == d)
        date = pd.Timestamp(int(d) * 86400, unit="s", tz="UTC")
        month = f"{date:%Y-%m}"
        if not start_s <= d * 86400 < end_s:
            continue  # a flight spilling past the period end: not delivered, like any archive cut
        if spec.traffic_layout_day is not None and date.day == spec.traffic_layout_day:
            p = lake.radar_dir(month) / f"traffic_{date:%Y-%m-%d}.parquet"
            write_parquet(traffic_table(cols, rows), p)
        else:
            p = lake.radar_dir(month) / f"states_{date:%Y-%m-%d}.parquet"
            write_parquet(opensky_table(cols, rows), p)
        radar_files.append(p)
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
    flights = _flight_truth_rows(truth, geoms, metas, stats)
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
        lake.routes_path.write_text(default_routes_yaml())
    lap("truth")
    core = flights[flights["kind"] == "lebl_lemd"]
    summary = dict(
        spec=dict(start=spec.start, months=spec.months, flights=spec.flights, seed=spec.seed, days=spec.days),
        n_flights_total=int(len(flights)), n_lebl_lemd=int(len(core)), n_complete=int(core["is_complete"].sum()),
        north_share=float((core["config"] == "North").mean()), radar_rows=int(cols["time"].size),
        radar_files=len(radar_files), gfs_files=len(gfs_files), metar_rows=metar_rows,
        weather_format=spec.weather_format, weather_files=len(weather_files),
        airborne_min_median=float(core["airborne_s"].median() / 60.0), timings_s=timings,
        seconds=round(time.perf_counter() - t_begin, 3),
    )
    (lake.truth / "world.json").write_text(json.dumps({k: v for k, v in summary.items() if k not in ("timings_s", "seconds")},
                                                      indent=2, sort_keys=True) + "\n")
    return summary
