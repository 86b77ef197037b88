"""The radar files of a non-default feed.

* ``tracking_export``: one ``export_YYYY-MM-DD.parquet`` per day in the layout of a flight-tracking export as
  the ``traffic`` library holds it (``timestamp`` ms UTC, ``icao24``, ``callsign``, ``latitude``, ``longitude``,
  ``altitude`` ft, ``groundspeed`` kt, ``track`` °, ``vertical_rate`` ft/min, ``onground``, ``squawk``; no
  ``last_position`` or ``geoaltitude``, as in the public sample of the project's notes), rows by time;
* ``adsb_noisy``: the default's files (OpenSky layout, one day in the ``traffic`` layout);
* ``merged``: one file per 6 h of arrival, ``states_YYYY-MM-DD_HH.parquet`` (``traffic_…`` on the traffic-layout
  day), rows in arrival order.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.synth.feeds import Delivery
from pipeline.synth.feeds.merged import file_part_s
from pipeline.synth.spec import WorldSpec
from pipeline.synth.writers import FT, KT, opensky_table, traffic_table, write_parquet, write_radar_days

EXPORT_SCHEMA = pa.schema([
    ("timestamp", pa.timestamp("ms", tz="UTC")), ("icao24", pa.string()), ("callsign", pa.string()),
    ("latitude", pa.float64()), ("longitude", pa.float64()), ("altitude", pa.float64()), ("groundspeed", pa.float64()),
    ("track", pa.float64()), ("vertical_rate", pa.float64()), ("onground", pa.bool_()), ("squawk", pa.string()),
])


def export_table(cols: dict[str, np.ndarray], rows: np.ndarray) -> pa.Table:
    """Rows in the tracking-export layout: ft, kt, ft/min and whole degrees rounded, positions to 1e-5°."""
    c = {k: v[rows] for k, v in cols.items()}
    data = {
        "timestamp": (c["time"] * 1000).astype("datetime64[ms]"), "icao24": c["icao24"].tolist(),
        "callsign": [None if x is None else str(x).strip() for x in c["callsign"]],
        "latitude": np.round(c["lat"], 5), "longitude": np.round(c["lon"], 5),
        "altitude": np.round(c["baroaltitude"] / FT), "groundspeed": np.round(c["velocity"] / KT),
        "track": np.round(c["heading"]), "vertical_rate": np.round(c["vertrate"] / FT * 60.0),
        "onground": c["onground"], "squawk": c["squawk"].tolist(),
    }
    return pa.Table.from_arrays([pa.array(data[f.name], type=f.type, from_pandas=True) for f in EXPORT_SCHEMA],
                                schema=EXPORT_SCHEMA)


def _in_period(t: np.ndarray, spec: WorldSpec) -> np.ndarray:
    day0 = (t // 86400) * 86400
    return (day0 >= spec.start_s) & (day0 < spec.end_s)


def write_feed_files(feed: Delivery, radar_dir: Callable[[str], Path], spec: WorldSpec) -> list[Path]:
    cols = feed.cols
    if spec.feed == "adsb_noisy":
        return write_radar_days(cols, radar_dir, spec.start_s, spec.end_s, spec.traffic_layout_day)
    paths = []
    if spec.feed == "tracking_export":
        order = np.lexsort((cols["icao24"].astype(str), cols["time"]))
        order = order[_in_period(cols["time"][order], spec)]
        day = cols["time"][order] // 86400
        for d in np.unique(day):
            date = pd.Timestamp(int(d) * 86400, unit="s", tz="UTC")
            p = radar_dir(f"{date:%Y-%m}") / f"export_{date:%Y-%m-%d}.parquet"
            write_parquet(export_table(cols, order[day == d]), p)
            paths.append(p)
        return paths
    # merged: rows in arrival order, one file per 6 h of arrival
    order = np.argsort(feed.arrival_s, kind="stable")
    order = order[_in_period(cols["time"][order], spec)]
    part = file_part_s(cols["time"][order], feed.arrival_s[order], spec.end_s)
    for k in np.unique(part):
        start = pd.Timestamp(int(k), unit="s", tz="UTC")
        rows = order[part == k]
        if spec.traffic_layout_day is not None and start.day == spec.traffic_layout_day:
            p = radar_dir(f"{start:%Y-%m}") / f"traffic_{start:%Y-%m-%d_%H}.parquet"
            write_parquet(traffic_table(cols, rows), p)
        else:
            p = radar_dir(f"{start:%Y-%m}") / f"states_{start:%Y-%m-%d_%H}.parquet"
            write_parquet(opensky_table(cols, rows), p)
        paths.append(p)
    return paths
