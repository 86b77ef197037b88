"""Command line: ``python -m pipeline.synth --start 2016-04 --months 1 --flights 528 --seed 7 --out DATA_ROOT``."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from pipeline.synth.spec import FEEDS, WorldSpec
from pipeline.synth.world import generate_world


def main(argv: list[str] | None = None) -> int:
    d = WorldSpec()
    ap = argparse.ArgumentParser(
        prog="python -m pipeline.synth",
        description="Generate the synthetic LEBL→LEMD data world into DATA_ROOT: landing/radar (OpenSky parquet, one "
                    "day in the traffic layout), landing/metar (IEM CSV), landing/gfs (GFS GRIB2), truth/ and a default "
                    "routes.yaml if none exists. Defaults reproduce the paper's month (April 2016, 528 flights).",
    )
    ap.add_argument("--out", type=Path, default=Path("data"), help="DATA_ROOT to write into (default: ./data)")
    ap.add_argument("--start", default=d.start, help=f"first month YYYY-MM (default {d.start})")
    ap.add_argument("--months", type=int, default=d.months, help=f"number of months (default {d.months})")
    ap.add_argument("--flights", type=int, default=d.flights,
                    help=f"LEBL→LEMD flights per month, or in the --days window (default {d.flights})")
    ap.add_argument("--seed", type=int, default=d.seed, help=f"master seed; same seed = identical files (default {d.seed})")
    ap.add_argument("--days", type=int, default=None, help="only the first N days of --start (default: whole months)")
    ap.add_argument("--other-per-day", type=float, default=d.other_per_day,
                    help=f"other traffic per day in the feed (default {d.other_per_day})")
    ap.add_argument("--adsb-fraction", type=float, default=d.adsb_fraction,
                    help=f"share of flights delivered ADS-B-like at 1 Hz, rest radar-like 4-12 s (default {d.adsb_fraction})")
    ap.add_argument("--traffic-layout-day", type=int, default=d.traffic_layout_day,
                    help=f"day of month whose radar file uses the traffic layout (ft, kt, ft/min); 0 = none "
                         f"(default {d.traffic_layout_day})")
    ap.add_argument("--arrivals-from-any-origin", action="store_true",
                    help="--flights arrivals into LEMD from several origins through Madrid's arrival streams (NE/RBO, "
                         "E/CJN, W/NVS) instead of LEBL→LEMD shuttles, and an any-origin routes.yaml")
    ap.add_argument("--runways", choices=("lemd", "long"), default=d.runways,
                    help="LEMD landing geometry: lemd = the real glide-slope antennas; long = 18L/18R touchdown 2.4 km "
                         f"further north, so South-flow landings end 5.4-6 km from the reference point (default {d.runways})")
    ap.add_argument("--parked-per-day", type=float, default=d.parked_per_day,
                    help=f"parked transponders per airport and day reporting airborne (default {d.parked_per_day})")
    ap.add_argument("--taxi-after-landing", type=float, default=d.taxi_after_landing,
                    help=f"share of landings followed by a taxi reported airborne (default {d.taxi_after_landing})")
    ap.add_argument("--feed", choices=FEEDS, default=d.feed,
                    help="how the same flights are delivered: default (OpenSky state vectors, 1 Hz ADS-B and 4-12 s "
                         "radar), tracking_export (a flight-tracking website's export, traffic layout, 20-60 s, "
                         "jittered timestamps), adsb_noisy (1 Hz ADS-B with position jumps and time-shifted stretches) "
                         f"or merged (two receivers merged: duplicates, out of order, split files) (default {d.feed})")
    ap.add_argument("--tiny", action="store_true",
                    help="the tiny test world (3 days, 40 LEBL→LEMD flights); only --seed, --out, --feed and "
                         "--weather-format apply")
    ap.add_argument("--force", action="store_true", help="write even if DATA_ROOT/landing already has files")
    ap.add_argument("--weather-format", choices=("gfs", "era5"), default=d.weather_format,
                    help="weather files: gfs (NCEP GRIB2 in landing/gfs) or era5 (ERA5-style GRIB1 with ensemble "
                         f"members and padding in landing/era5) (default {d.weather_format})")
    a = ap.parse_args(argv)
    if a.tiny:
        spec = replace(WorldSpec.tiny(seed=a.seed, feed=a.feed), weather_format=a.weather_format)
    else:
        spec = WorldSpec(start=a.start, months=a.months, flights=a.flights, seed=a.seed, days=a.days,
                         other_per_day=a.other_per_day, adsb_fraction=a.adsb_fraction,
                         traffic_layout_day=a.traffic_layout_day or None, weather_format=a.weather_format,
                         origin="any" if a.arrivals_from_any_origin else "LEBL", runways=a.runways,
                         parked_per_day=a.parked_per_day, taxi_after_landing=a.taxi_after_landing, feed=a.feed)
    landing = a.out / "landing"
    if landing.is_dir() and any(p.is_file() for p in landing.rglob("*")) and not a.force:
        print(f"{landing} already holds files; landing data is never overwritten (use --force, or another --out)",
              file=sys.stderr)
        return 2
    summary = generate_world(a.out, spec, on_progress=lambda p: print(f"[synth] {p['stage']}: {p['seconds']:.2f} s",
                                                                      flush=True))
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
