"""Benchmark of the ingest chain on the paper-scale synthetic month (April 2016: 528 LEBL→LEMD flights plus
the other traffic).

Prints: raw points/s for read + split + clean + resample, weather look-ups/s for enrichment, the wall time of
the six ingest assets run through Dagster (per asset and total) and the process's peak memory, each with a
ratio against a baseline computed in the same process:

* reading: a plain ``pyarrow.parquet.read_table`` of the same files (no validation);
* resampling: a naive per-flight pandas loop (``set_index(time).reindex(grid).interpolate("index")``);
* enrichment: ``xarray.Dataset.interp`` on the same cube (vectorised, linear in time/level/lat/lon).

Usage: ``python bench/ingest_chain.py [--root DIR]`` (the world is generated into DIR if it has no landing
zone; default: a temporary directory).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq


def _naive_resample(points: pd.DataFrame, dt_s: float) -> pd.DataFrame:
    out = []
    for fid, g in points.groupby("flight_id", sort=False):
        g = g.set_index("time_s")[["lon_deg", "lat_deg", "alt_m"]]
        grid = np.arange(np.ceil(g.index[0] / dt_s) * dt_s, g.index[-1] + 1e-9, dt_s)
        r = g.reindex(g.index.union(grid)).interpolate("index").loc[grid]
        out.append(r.assign(flight_id=fid))
    return pd.concat(out)


def _cpu_s() -> float:
    """CPU seconds of this process and its (GRIB decoding) children: comparable across loaded machines."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _stage_times(result) -> dict[str, float]:
    return {e.step_key: e.event_specific_data.duration_ms / 1000.0 for e in result.all_events
            if e.event_type_value == "STEP_SUCCESS"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=None, help="lake root (generated if it has no landing zone)")
    args = ap.parse_args()
    root = args.root or Path(tempfile.mkdtemp(prefix="ingest-bench-"))

    import dagster as dg

    from assets import ingest
    from assets.landing import landing_inventory
    from pipeline.config import load_routes
    from pipeline.ingest.clean import clean_flights
    from pipeline.ingest.config import IngestConfig
    from pipeline.ingest.enrich import enrich_trajectories
    from pipeline.ingest.flights import segment_flights, select_route_flights
    from pipeline.ingest.radar import read_radar_files
    from pipeline.ingest.repair import repair_segments
    from pipeline.ingest.resample import resample_flights
    from pipeline.lake import DataLake
    from pipeline.weather.cube import WeatherCube
    from resources.lake import DataLakeResource, SettingsResource

    dl = DataLake(root)
    month = "2016-04"
    if not dl.radar_files(month):
        # In a child process, so that the peak memory below is the ingest chain's alone.
        t = time.perf_counter()
        code = ("import sys; from pathlib import Path; from pipeline.synth import WorldSpec, generate_world; "
                "generate_world(Path(sys.argv[1]), WorldSpec())")
        subprocess.run([sys.executable, "-c", code, str(root)], check=True)
        print(f"generated the paper-scale world in {time.perf_counter() - t:.1f} s under {root}")
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # ---- the six assets through Dagster ----------------------------------------------------------------
    assets = [landing_inventory, ingest.surveillance_points, ingest.flights, ingest.trajectories,
              ingest.metar_observations, ingest.gfs_fields, ingest.enriched_trajectories]
    runs = {}
    for reader in ("cfgrib", "eccodes"):
        cpu0 = _cpu_s()
        t = time.perf_counter()
        result = dg.materialize(assets, partition_key=f"{month}-01", resources={
            "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="paper")},
            run_config={"ops": {"gfs_fields": {"config": {"grib_reader": reader}}}})
        assert result.success
        runs[reader] = (time.perf_counter() - t, _cpu_s() - cpu0, _stage_times(result))
    rss_assets = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # ---- read + split + clean + resample vs baselines ----------------------------------------------------
    cfg, routes = IngestConfig(), load_routes(dl.routes_path)
    files = dl.radar_files(month)
    t = time.perf_counter()
    raw_rows = sum(pq.read_table(f).num_rows for f in files)
    t_plain_read = time.perf_counter() - t
    t = time.perf_counter()
    read = read_radar_files(files, cfg)
    t_read = time.perf_counter() - t
    t = time.perf_counter()
    sel = select_route_flights(read.points, routes, cfg)
    t_split = time.perf_counter() - t
    # Its two first parts alone: segmentation, then the point repair on every segment.
    t = time.perf_counter()
    seg = segment_flights(read.points, cfg)
    t_segment = time.perf_counter() - t
    t = time.perf_counter()
    rep = repair_segments(seg["segment"].to_numpy(), *(seg[c].to_numpy(dtype=np.float64) for c in (
        "time_s", "lon_deg", "lat_deg", "alt_baro_m", "gs_mps", "track_deg")), cfg)
    t_repair = time.perf_counter() - t
    t = time.perf_counter()
    cleaned, _ = clean_flights(sel.points, cfg)
    t_clean = time.perf_counter() - t
    t = time.perf_counter()
    traj = resample_flights(cleaned, {r.name: r.dt_s for r in routes})
    t_resample = time.perf_counter() - t
    t = time.perf_counter()
    naive = _naive_resample(cleaned, 5.0)
    t_naive = time.perf_counter() - t
    chain = t_read + t_split + t_clean + t_resample

    # ---- enrichment vs xarray.interp -------------------------------------------------------------------------
    cube = WeatherCube.load(dl.table_path("gfs_fields", month, "nc"))
    obs = pd.read_parquet(dl.table_path("metar_observations", month))
    t = time.perf_counter()
    enriched, _ = enrich_trajectories(traj, cube, obs, routes, month)
    t_enrich = time.perf_counter() - t
    import xarray as xr

    from pipeline.weather.isa import pressure_hpa_from_alt_m

    ds = cube.to_xarray()
    p = np.clip(pressure_hpa_from_alt_m(traj["alt_m"].to_numpy()), cube.level_hpa[0], cube.level_hpa[-1])
    pts = {"time": xr.DataArray(pd.to_datetime(traj["time_s"].to_numpy(), unit="s").to_numpy(), dims="p"),
           "level_hpa": xr.DataArray(p, dims="p"), "lat_deg": xr.DataArray(traj["lat_deg"].to_numpy(), dims="p"),
           "lon_deg": xr.DataArray(traj["lon_deg"].to_numpy(), dims="p")}
    t = time.perf_counter()
    base = ds[["t_k", "r_pct", "u_mps", "v_mps"]].interp(**pts)
    sfc = ds[["sp_pa", "gust_mps"]].interp(**{k: v for k, v in pts.items() if k != "level_hpa"})
    t_xr = time.perf_counter() - t
    max_diff = float(np.nanmax(np.abs(base["t_k"].values - enriched["t_k"].to_numpy())))
    rss_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    del sfc

    n = len(traj)
    print(f"\nlake: {root}")
    print(f"raw radar rows: {raw_rows:,}   kept flights: {traj['flight_id'].nunique()}   trajectory points: {n:,}")
    print("\n== read + split + clean + resample ==")
    print(f"read+validate   {t_read:7.2f} s   plain pyarrow read {t_plain_read:6.2f} s   ratio {t_read / t_plain_read:6.1f}x")
    print(f"split+routes    {t_split:7.2f} s   of which segmentation {t_segment:.2f} s, point repair {t_repair:.2f} s "
          f"({t_repair / t_split:.0%}; {len(seg):,} airborne points, {int(rep.drop.sum()):,} dropped: "
          f"{dict(rep.counts())})")
    print(f"clean+smooth    {t_clean:7.2f} s")
    print(f"resample        {t_resample:7.3f} s   naive per-flight pandas {t_naive:6.2f} s   speed-up {t_naive / t_resample:6.1f}x"
          f"   (same grid: {len(naive) == n})")
    print(f"chain           {chain:7.2f} s   = {raw_rows / chain:,.0f} raw points/s")
    print("\n== enrichment ==")
    print(f"enrich          {t_enrich:7.2f} s   = {n / t_enrich:,.0f} look-ups/s (6 features each + METAR)")
    print(f"xarray.interp   {t_xr:7.2f} s   = {n / t_xr:,.0f} look-ups/s   speed-up {t_xr / t_enrich:5.1f}x"
          f"   max |Δt_k| = {max_diff:.2e} K")
    print("\n== six assets through dagster.materialize (one month), gfs_fields with cfgrib | eccodes reader ==")
    (tot_a, cpu_a, st_a), (tot_b, cpu_b, st_b) = runs["cfgrib"], runs["eccodes"]
    for k in sorted(st_a, key=lambda k: -st_a[k]):
        print(f"  {k:24s} {st_a[k]:7.2f} s | {st_b.get(k, float('nan')):7.2f} s")
    print(f"  {'total wall time':24s} {tot_a:7.2f} s | {tot_b:7.2f} s   (target ≤ 60 s; eccodes/cfgrib "
          f"{tot_b / tot_a:.2f})")
    print(f"  {'total CPU time':24s} {cpu_a:7.2f} s | {cpu_b:7.2f} s   (self + GRIB worker processes; load average "
          f"now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(f"\npeak RSS: before {rss_before:,.0f} MiB, after the assets {rss_assets:,.0f} MiB, overall {rss_peak:,.0f} MiB"
          f" (target ≤ 2048 MiB)")


if __name__ == "__main__":
    main()
