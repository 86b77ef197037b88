"""One generated day on a map: LEBL→LEMD tracks coloured by arrival configuration, other traffic in grey.

``python -m pipeline.synth.figure --data-root DATA --day 2016-04-05 --out docs/img/synth_day.png``
(reads ``DATA/truth``; the pipeline itself never does).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.config import PAPER_BBOX
from pipeline.synth.geo import POINTS

COLOURS = {"North": "tab:blue", "South": "tab:orange"}


def plot_day(data_root: Path, day: str, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = Path(data_root) / "truth"
    flights = pd.read_parquet(truth / "flights.parquet")
    d0 = pd.Timestamp(day, tz="UTC").timestamp()
    sel = flights[(flights["first_time_s"] >= d0) & (flights["first_time_s"] < d0 + 86400.0)
                  & ~flights["kind"].isin(["parked", "taxi"])]  # not flights: no track to draw
    if sel.empty:
        raise ValueError(f"{truth / 'flights.parquet'}: no flight starts on {day}")
    month = pd.Timestamp(day).strftime("%Y-%m")
    traj = pd.read_parquet(truth / "trajectories" / f"{month}.parquet")
    traj = traj[traj["flight_id"].isin(sel["flight_id"])]
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(14, 5.6), dpi=110, gridspec_kw={"width_ratios": [2.1, 1]})
    kind = dict(zip(sel["flight_id"], sel["kind"], strict=True))
    cfg = dict(zip(sel["flight_id"], sel["config"], strict=True))
    for fid, g in traj.groupby("flight_id", sort=True):
        for a in (ax, zoom):
            if kind[fid] in ("lebl_lemd", "lemd_arrival"):
                a.plot(g["lon_deg"], g["lat_deg"], color=COLOURS[cfg[fid]], lw=0.9, alpha=0.8, zorder=3)
            else:
                a.plot(g["lon_deg"], g["lat_deg"], color="0.65", lw=0.6, alpha=0.7, zorder=2)
    b = PAPER_BBOX
    ax.plot([b["lon_min"], b["lon_max"], b["lon_max"], b["lon_min"], b["lon_min"]],
            [b["lat_min"], b["lat_min"], b["lat_max"], b["lat_max"], b["lat_min"]], "r--", lw=1.0, label="paper box")
    for a in (ax, zoom):
        for name, (lat, lon) in (("LEMD", POINTS["LEMD_32R"]), ("LEBL", (41.2971, 2.0785))):
            a.plot(lon, lat, "k^", ms=9, zorder=5)
            a.annotate(name, (lon, lat), xytext=(6, 6), textcoords="offset points", fontsize=10, weight="bold")
        for fix in ("RBO", "PDT", "CJN", "NVS"):
            lat, lon = POINTS[fix]
            a.plot(lon, lat, "kx", ms=5, zorder=5)
            a.annotate(fix, (lon, lat), xytext=(4, -10), textcoords="offset points", fontsize=7)
    is_core = sel["kind"].isin(["lebl_lemd", "lemd_arrival"])
    core = sel[is_core]
    name = "LEBL→LEMD" if (core["kind"] == "lebl_lemd").all() else "LEMD arrivals"
    for c, col in COLOURS.items():
        ax.plot([], [], color=col, label=f"{name} {c} ({int((core['config'] == c).sum())})")
    ax.plot([], [], color="0.65", label=f"other traffic ({int((~is_core).sum())})")
    ax.set_xlim(-5.3, 4.3)
    ax.set_ylim(39.1, 42.5)
    ax.set_aspect(1.0 / np.cos(np.radians(40.8)))
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    ax.set_title(f"Synthetic world, {day}: noiseless tracks by LEMD arrival configuration")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    zoom.set_xlim(-3.75, -2.85)
    zoom.set_ylim(40.05, 41.0)
    zoom.set_aspect(1.0 / np.cos(np.radians(40.5)))
    zoom.set_title("Madrid terminal area (32R U-pattern / 18L straight-in)", fontsize=9)
    zoom.grid(alpha=0.3)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, metadata={"Software": None})
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.synth.figure", description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", type=Path, required=True, help="DATA_ROOT written by python -m pipeline.synth")
    ap.add_argument("--day", required=True, help="UTC day YYYY-MM-DD")
    ap.add_argument("--out", type=Path, default=Path("docs/img/synth_day.png"), help="PNG path")
    a = ap.parse_args(argv)
    print(plot_day(a.data_root, a.day, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
