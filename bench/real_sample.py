"""Flight selection on a real ADS-B sample with default settings: landings kept per airport and runway direction,
not-a-flight segments and points by reason.

    python bench/real_sample.py                          # the vendored 13-aircraft Paris excerpt (tests/data)
    python bench/real_sample.py quickstart.json.gz       # the whole 3-hour sample of the `traffic` wheel
                                                         # (traffic/data/samples/collections/quickstart.json.gz)

Routes: every arrival (``origin: any``) into Paris-CDG and Paris-Orly, in a box around Paris. JSON samples are
read with pandas and handed to the ingest in memory; the file is not modified.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.airports import airport  # noqa: E402
from pipeline.config import BoundingBox, RouteConfig  # noqa: E402
from pipeline.ingest.config import IngestConfig  # noqa: E402
from pipeline.ingest.flights import select_route_flights  # noqa: E402
from pipeline.ingest.radar import LAYOUTS, read_radar_files, to_canonical  # noqa: E402

EXCERPT = ROOT / "tests" / "data" / "traffic_quickstart_paris_excerpt.parquet"
BOX = BoundingBox(0.8, 4.1, 47.7, 50.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sample", nargs="?", default=str(EXCERPT), help="Parquet/CSV (any layout) or traffic JSON(.gz)")
    a = ap.parse_args(argv)
    path, cfg = Path(a.sample), IngestConfig()
    t0 = time.perf_counter()
    if ".json" in path.name:
        raw = pd.read_json(path)
        layout = next(lay for lay in LAYOUTS if lay.name == "traffic")
        points, rejected = to_canonical(raw, layout, path, cfg)
        rows = len(raw)
    else:
        read = read_radar_files([path], cfg)
        points, rejected, rows = read.points, read.rejections, read.rows_in
    routes = [RouteConfig("ANY-LFPG", None, airport("LFPG"), BOX), RouteConfig("ANY-LFPO", None, airport("LFPO"), BOX)]
    sel = select_route_flights(points, routes, cfg)
    s = sel.summary
    kept = s[s["status"] == "kept"].assign(direction_deg=lambda d: (d["final_course_deg"] / 10).round() * 10 % 360)
    print(f"{path.name}: {rows} rows, rejected rows {dict(rejected)}, {len(s)} segments, "
          f"{time.perf_counter() - t0:.1f} s")
    print("\nlandings kept by route and final course (10° bins), last point's distance to the reference point:")
    table = kept.groupby(["route", "direction_deg"])["last_dist_to_arp_m"].agg(["count", "min", "max"])
    print((table.assign(min=lambda d: (d["min"] / 1000).round(2), max=lambda d: (d["max"] / 1000).round(2))
           .rename(columns={"min": "min_km", "max": "max_km"})).to_string())
    print("\nsegments by status:", s["status"].value_counts().to_dict())
    print("points not part of a flight:", dict(sel.trimmed_points))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
