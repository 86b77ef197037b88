"""The ingest with default settings on every vendored real surveillance sample, scored against the sample's
labels (tests/data/README.md, ``tests/data/<sample>_labels.csv``).

Per sample, the chain the assets run: ``read_radar_files`` → ``select_route_flights`` with one ``origin: any``
route into each of the sample's airports (written as routes.yaml and read by ``pipeline.config.load_routes``)
→ ``clean_flights`` and the 5 s ``resample_flights`` of the trajectories asset. Printed: segments by status,
the labelled complete landings per airport and runway direction and how many were kept, labelled non-landings
that were kept (false keeps), the largest step speed and vertical rate over the kept 5 s trajectories, rows
and points removed by reason, and every labelled complete landing that was not kept (the segment's status,
its last point and the sampling interval near its end).

    .venv/bin/python bench/real_sample.py                  # every sample
    .venv/bin/python bench/real_sample.py egll_rt zurich   # some of them (paris, egll_rt, egll_fr24, zurich)
    .venv/bin/python bench/real_sample.py --tracks         # the end measures the labels were made from
    .venv/bin/python bench/real_sample.py quickstart.json.gz   # an unlabelled file (any layout, or traffic JSON
                                                               # such as the traffic wheel's collections/quickstart)
                                                               # with the Paris sample's routes

An unlabelled file is read as it is (a JSON one with pandas, handed to the reader's traffic layout in memory)
and scored by route and final course only.

``--tracks`` works on the file's rows alone (no ingest): per track (an aircraft's rows split at gaps over
30 min; per source flight in the trrrj samples) its last airborne point L near an airport (before the last
airborne → on-ground step within 8 km of the reference point; without an on-ground flag, before the last step
down to 15 m above the field; else the lowest point within 8 km), L's distance and height above the field,
the airborne points in the 180 s up to L, the course from the last point 450 m or more above the field to L
and the runway direction it rounds to, and the track's highest point in the 15 min up to L. The rule
``complete`` is: L at most 300 m above the field and 8 km from the reference point, at least 3 points in
those 180 s, a course within 10° of a runway of the airport, and the track at least 600 m above the field in
those 15 min. Each label was set by looking at these measures and at the track itself; where it differs from
the rule, its note says why.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.airports import airport  # noqa: E402
from pipeline.config import load_routes  # noqa: E402
from pipeline.ingest.clean import clean_flights  # noqa: E402
from pipeline.ingest.config import IngestConfig  # noqa: E402
from pipeline.ingest.flights import select_route_flights  # noqa: E402
from pipeline.ingest.geo import FT_TO_M, haversine_m  # noqa: E402
from pipeline.ingest.radar import TRAFFIC, read_radar_files, to_canonical  # noqa: E402
from pipeline.ingest.resample import resample_flights  # noqa: E402

DATA = ROOT / "tests" / "data"
NON_LANDING_KINDS = ("departure", "ground", "landing_elsewhere", "overflight")
"""Label kinds that no kept flight may cover. ``landing`` is a complete landing; ``landing_partial`` landed at
the airport but its track does not show the final down to the runway (neither counted nor a false keep)."""

RUNWAYS = {
    "EGLL": (9, 27), "LSZH": (10, 14, 16, 28, 32, 34), "LFPG": (8, 9, 26, 27), "LFPO": (2, 6, 7, 20, 24, 25),
    "LFPB": (3, 7, 9, 21, 25, 27),
}
"""Runway designators (AIP) of the samples' airports, for the alignment test of ``--tracks`` only."""


@dataclass(frozen=True)
class Sample:
    key: str
    file: str
    airports: tuple[str, ...]
    """Destinations of the sample's ``origin: any`` routes."""
    bbox: tuple[float, float, float, float]
    """lon_min, lon_max, lat_min, lat_max of those routes."""
    neighbours: tuple[str, ...] = ()
    """Other airports the tracks are measured against by ``--tracks``."""

    @property
    def path(self) -> Path:
        return DATA / self.file

    @property
    def labels_path(self) -> Path:
        return DATA / f"{Path(self.file).stem}_labels.csv"


SAMPLES = (
    Sample("paris", "traffic_quickstart_paris_excerpt.parquet", ("LFPG", "LFPO"), (0.8, 4.1, 47.7, 50.0), ("LFPB",)),
    Sample("egll_rt", "trrrj_egll_rt_2017-08-02.parquet", ("EGLL",), (-1.8, 0.9, 50.7, 52.3)),
    Sample("egll_fr24", "trrrj_egll_fr24_2017-08-02.parquet", ("EGLL",), (-1.8, 0.9, 50.7, 52.3)),
    Sample("zurich", "traffic_noisy_zurich.parquet", ("LSZH",), (7.8, 9.4, 46.9, 48.3)),
)


def routes_yaml(sample: Sample) -> str:
    lon_min, lon_max, lat_min, lat_max = sample.bbox
    return "routes:\n" + "".join(
        f"  - name: ANY-{icao}\n    origin: any\n    destination: {icao}\n"
        f"    bbox: {{lon_min: {lon_min}, lon_max: {lon_max}, lat_min: {lat_min}, lat_max: {lat_max}}}\n"
        "    arrival_radius_km: 5.0\n    dt_s: 5.0\n    origin_radius_km: 30.0\n" for icao in sample.airports)


def sample_routes(sample: Sample):
    with tempfile.TemporaryDirectory(prefix="real-sample-") as tmp:
        path = Path(tmp) / "routes.yaml"
        path.write_text(routes_yaml(sample))
        return load_routes(path)


LABEL_COLUMNS = ("icao24", "first_time", "last_time", "source_id", "callsign", "airport", "kind",
                 "complete_landing", "runway", "note")


def load_labels(sample: Sample) -> pd.DataFrame:
    if not sample.labels_path.is_file():  # a sample being labelled
        lab = pd.DataFrame({c: pd.Series(dtype=object) for c in LABEL_COLUMNS})
        return lab.assign(first_time_s=pd.Series(dtype=float), last_time_s=pd.Series(dtype=float))
    lab = pd.read_csv(sample.labels_path, dtype={"icao24": str, "runway": str, "source_id": str},
                      keep_default_na=False)
    lab["complete_landing"] = lab["complete_landing"].astype(str).str.lower().eq("true")
    for c in ("first_time", "last_time"):
        lab[c + "_s"] = pd.to_datetime(lab[c], utc=True).astype("int64") / 1e9
    return lab


@dataclass
class Chain:
    read: object
    sel: object
    cleaned: pd.DataFrame
    removed: Counter
    traj: pd.DataFrame
    routes: list
    seconds: float


def run_chain(sample: Sample, cfg: IngestConfig | None = None) -> Chain:
    """The ingest chain of the assets on one sample file."""
    cfg = cfg or IngestConfig()
    routes = sample_routes(sample)
    t0 = time.perf_counter()
    read = read_radar_files([sample.path], cfg)
    sel = select_route_flights(read.points, routes, cfg)
    cleaned, removed = clean_flights(sel.points, cfg)
    traj = resample_flights(cleaned, {r.name: r.dt_s for r in routes})
    return Chain(read, sel, cleaned, removed, traj, routes, time.perf_counter() - t0)


def _overlaps(summary: pd.DataFrame, row) -> pd.DataFrame:
    s = summary
    return s[(s["icao24"] == row.icao24) & (s["t_first_s"] <= row.last_time_s) & (s["t_last_s"] >= row.first_time_s)]


def score(labels: pd.DataFrame, summary: pd.DataFrame, routes) -> pd.DataFrame:
    """Per label: ``kept`` (a kept segment of the aircraft overlapping the track, on the route into the label's
    airport) and ``kept_any`` (any kept segment overlapping it)."""
    route_to = {r.name: r.destination.icao for r in routes}
    kept_seg = summary[summary["status"] == "kept"]
    out = labels.copy()
    kept, kept_any = [], []
    for row in labels.itertuples():
        k = _overlaps(kept_seg, row)
        kept.append(bool((k["route"].map(route_to) == row.airport).any()))
        kept_any.append(len(k) > 0)
    out["kept"], out["kept_any"] = kept, kept_any
    return out


def unlabelled_keeps(labels: pd.DataFrame, summary: pd.DataFrame) -> pd.DataFrame:
    """Kept segments that overlap no labelled track."""
    kept = summary[summary["status"] == "kept"]
    hit = np.zeros(len(kept), dtype=bool)
    for row in labels.itertuples():
        hit |= ((kept["icao24"] == row.icao24) & (kept["t_first_s"] <= row.last_time_s)
                & (kept["t_last_s"] >= row.first_time_s)).to_numpy()
    return kept[~hit]


def trajectory_extremes(traj: pd.DataFrame) -> tuple[float, float]:
    """Largest step speed (m/s) and vertical rate (m/s) between consecutive rows of one 5 s trajectory."""
    if len(traj) < 2:
        return 0.0, 0.0
    t = traj.sort_values(["flight_id", "time_s"], kind="stable")
    same = (t["flight_id"].to_numpy()[1:] == t["flight_id"].to_numpy()[:-1])
    lon, lat = t["lon_deg"].to_numpy(), t["lat_deg"].to_numpy()
    dt = np.where(same, np.diff(t["time_s"].to_numpy()), 1.0)
    step = haversine_m(lon[:-1], lat[:-1], lon[1:], lat[1:]) / dt
    vrate = np.abs(np.diff(t["alt_m"].to_numpy())) / dt
    return float(np.max(step[same], initial=0.0)), float(np.max(vrate[same], initial=0.0))


def segment_end_sampling(points: pd.DataFrame, seg) -> tuple[float, float]:
    """Median and largest interval (s) between the aircraft's last 10 points up to the segment's end."""
    p = points[(points["icao24"] == seg.icao24) & (points["time_s"] >= seg.t_first_s)
               & (points["time_s"] <= seg.t_last_s)]["time_s"].to_numpy()[-10:]
    if len(p) < 2:
        return float("nan"), float("nan")
    d = np.diff(p)
    return float(np.median(d)), float(d.max())


def missed_landings(sc: pd.DataFrame, chain: Chain) -> pd.DataFrame:
    """Every labelled complete landing not kept, with the segment that covers most of its track."""
    rows = []
    for row in sc[sc["complete_landing"] & ~sc["kept"]].itertuples():
        segs = _overlaps(chain.sel.summary, row)
        if segs.empty:
            rows.append(dict(key=f"{row.icao24} {row.first_time}", callsign=row.callsign, runway=row.runway,
                             status="(no segment)"))
            continue
        seg = segs.sort_values("n_points").iloc[-1]
        dt_med, dt_max = segment_end_sampling(chain.read.points, seg)
        rows.append(dict(
            key=f"{row.icao24} {row.first_time}", callsign=row.callsign, runway=row.runway, status=seg["status"],
            n_points=int(seg["n_points"]), segments=len(segs),
            other_status=",".join(sorted(set(segs["status"]) - {seg["status"]})),
            last_km=round(seg["last_dist_to_arp_m"] / 1000, 2), last_h_m=round(seg["last_height_above_field_m"]),
            descent_m=round(seg["final_descent_m"]) if np.isfinite(seg["final_descent_m"]) else np.nan,
            turn_deg=round(seg["final_turn_deg"], 1) if np.isfinite(seg["final_turn_deg"]) else np.nan,
            end=pd.to_datetime(seg["t_last_s"], unit="s").strftime("%H:%M:%S"),
            label_end=row.last_time[11:19], dt_end_med_s=dt_med, dt_end_max_s=dt_max))
    return pd.DataFrame(rows)


def report(sample: Sample) -> None:
    chain = run_chain(sample)
    labels = load_labels(sample)
    sc = score(labels, chain.sel.summary, chain.routes)
    s = chain.sel.summary
    read = chain.read
    print(f"\n== {sample.key}: {sample.file} ({read.files[0]['layout']} layout), {read.rows_in} rows, "
          f"{len(labels)} labelled tracks, {len(s)} segments, {chain.seconds:.1f} s ==")
    print("rows rejected by the reader:", dict(read.rejections))
    print("segments by status:", s["status"].value_counts().to_dict())
    comp = sc[sc["complete_landing"]]
    if len(comp):
        per = comp.groupby(["airport", "runway"]).agg(complete=("kept", "size"), kept=("kept", "sum"))
        per["kept_share"] = per["kept"] / per["complete"]
        print("complete landings by runway direction:")
        print(per.to_string(float_format=lambda v: f"{v:.2f}"))
    other = sc[~sc["complete_landing"]].groupby("kind").agg(tracks=("kept_any", "size"), kept=("kept_any", "sum"))
    print("other labelled tracks (kept = any kept flight overlaps them):")
    print(other.to_string())
    false = sc[sc["kind"].isin(NON_LANDING_KINDS) & sc["kept_any"]]
    print(f"false keeps (labelled non-landings kept): {len(false)}"
          + ("" if false.empty else " " + ", ".join(f"{r.icao24} {r.first_time} ({r.kind})" for r in false.itertuples())))
    extra = unlabelled_keeps(labels, s)
    if len(extra):
        print(f"kept segments overlapping no label: {len(extra)}")
    step, vrate = trajectory_extremes(chain.traj)
    n_traj = chain.traj["flight_id"].nunique()
    print(f"kept 5 s trajectories: {n_traj}, largest step speed {step:.0f} m/s, largest vertical rate {vrate:.1f} m/s")
    print("points not part of a flight:", {k: v for k, v in dict(chain.sel.trimmed_points or {}).items() if v})
    print("points removed by cleaning:", dict(chain.removed))
    missed = missed_landings(sc, chain)
    if len(missed):
        print("complete landings not kept:")
        print(missed.to_string(index=False))


def report_file(path: Path, like: Sample) -> None:
    """An unlabelled file with the routes of ``like``: kept landings by route and final course (10° bins)."""
    cfg = IngestConfig()
    routes = sample_routes(like)
    t0 = time.perf_counter()
    if ".json" in path.name:
        raw = pd.read_json(path, dtype={"icao24": str})
        points, rejected = to_canonical(raw, TRAFFIC, path, cfg)
        rows = len(raw)
    else:
        read = read_radar_files([path], cfg)
        points, rejected, rows = read.points, read.rejections, read.rows_in
    sel = select_route_flights(points, routes, cfg)
    s = sel.summary
    print(f"\n== {path.name} (routes of {like.key}): {rows} rows, {len(s)} segments, "
          f"{time.perf_counter() - t0:.1f} s ==")
    print("rows rejected by the reader:", dict(rejected))
    print("segments by status:", s["status"].value_counts().to_dict())
    kept = s[s["status"] == "kept"].assign(direction_deg=lambda d: (d["final_course_deg"] / 10).round() * 10 % 360)
    table = kept.groupby(["route", "direction_deg"])["last_dist_to_arp_m"].agg(["count", "min", "max"])
    print("landings kept by route and final course, last point's distance to the reference point (km):")
    print((table.assign(min=lambda d: (d["min"] / 1000).round(2), max=lambda d: (d["max"] / 1000).round(2))
           .rename(columns={"min": "min_km", "max": "max_km"})).to_string())
    print("points not part of a flight:", dict(sel.trimmed_points or {}))


# ---- --tracks: the measures the labels were made from ------------------------------------------------------


def _raw(sample: Sample) -> pd.DataFrame:
    df = pd.read_parquet(sample.path)
    df["t"] = pd.to_datetime(df["timestamp"], utc=True).astype("int64") / 1e9
    if "flight_id" in df:
        df["track"] = df["flight_id"].astype(str)
    else:
        df = df.sort_values(["icao24", "t"], kind="stable")
        new = (df["icao24"] != df["icao24"].shift()) | (df["t"].diff() > 1800.0)
        df["track"] = df["icao24"] + "#" + new.cumsum().astype(str)
    return df


def _course(lon0, lat0, lon1, lat1) -> float:
    dx = (lon1 - lon0) * np.cos(np.radians(lat1)) * 111195.0
    dy = (lat1 - lat0) * 111195.0
    return float(np.degrees(np.arctan2(dx, dy)) % 360.0) if dx or dy else float("nan")


def end_measures(g: pd.DataFrame, ap) -> dict:
    """The end measures of one track against one airport (see the module docstring)."""
    g = g.sort_values("t", kind="stable")
    lon, lat, t = (g[c].to_numpy(dtype=np.float64) for c in ("longitude", "latitude", "t"))
    h = g["altitude"].to_numpy(dtype=np.float64) * FT_TO_M - ap.elevation_m
    d = haversine_m(lon, lat, ap.lon_deg, ap.lat_deg)
    flagged = "onground" in g
    og = g["onground"].fillna(False).to_numpy(dtype=bool) if flagged else np.zeros(len(g), dtype=bool)
    ok = np.isfinite(h)
    air = ~og & ok if flagged else ok & (h > 15.0)
    down = og if flagged else ok & (h <= 15.0)
    step = np.flatnonzero(down[1:] & air[:-1] & (d[1:] <= 8000.0))
    if step.size:
        i = int(step[-1])
    else:
        near = np.flatnonzero(air & (d <= 8000.0))
        i = int(near[np.argmin(h[near])]) if near.size else (int(np.flatnonzero(air)[-1]) if air.any() else len(g) - 1)
    w180 = air & (t >= t[i] - 180.0) & (t <= t[i])
    high = np.flatnonzero(air & (h >= 450.0) & (np.arange(len(g)) < i))
    course = _course(lon[high[-1]], lat[high[-1]], lon[i], lat[i]) if high.size else float("nan")
    rwy = int(np.floor(course / 10.0 + 0.5)) % 36 or 36 if np.isfinite(course) else 0
    aligned = bool(np.isfinite(course) and any(abs((course - 10 * r + 180) % 360 - 180) <= 10 for r in RUNWAYS[ap.icao]))
    w900 = air & (t >= t[i] - 900.0) & (t <= t[i])
    hmax = float(np.max(h[w900], initial=-np.inf))
    complete = bool(ok[i] and h[i] <= 300.0 and d[i] <= 8000.0 and w180.sum() >= 3 and aligned and hmax >= 600.0)
    return dict(ap=ap.icao, L=pd.to_datetime(t[i], unit="s").strftime("%H:%M:%S"), L_km=round(d[i] / 1000, 2),
                L_h=round(h[i]) if ok[i] else np.nan, n180=int(w180.sum()),
                course=round(course) if np.isfinite(course) else np.nan, rwy=f"{rwy:02d}" if rwy else "",
                aligned=aligned, hmax15=round(hmax) if np.isfinite(hmax) else np.nan, rule=complete)


def track_table(sample: Sample) -> pd.DataFrame:
    aps = [airport(c) for c in (*sample.airports, *sample.neighbours)]
    labels = load_labels(sample)
    rows = []
    for key, g in _raw(sample).groupby("track", sort=False):
        ms = [end_measures(g, ap) for ap in aps]
        m = min(ms, key=lambda x: x["L_km"])
        t = np.sort(g["t"].to_numpy())
        icao = g["icao24"].iloc[0]
        lab = labels[(labels["icao24"] == icao) & (labels["first_time_s"] <= t[-1] + 1)
                     & (labels["last_time_s"] >= t[0] - 1)]
        cs = g["callsign"].dropna() if "callsign" in g else pd.Series(dtype=object)
        rows.append(dict(track=key[:8] if "flight_id" in g else key, icao24=icao,
                         callsign=cs.iloc[-1] if len(cs) else "", n=len(g),
                         dt=float(np.median(np.diff(t))) if len(t) > 1 else np.nan,
                         first=pd.to_datetime(t[0], unit="s").strftime("%m-%d %H:%M:%S"), **m,
                         label=",".join(f"{k}{'*' if c else ''}" for k, c in zip(lab["kind"], lab["complete_landing"],
                                                                             strict=True))))
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("samples", nargs="*",
                    help=f"sample keys (default: all of {[s.key for s in SAMPLES]}) or paths of unlabelled files")
    ap.add_argument("--tracks", action="store_true", help="print each track's end measures (no ingest)")
    a = ap.parse_args(argv)
    keys = {s.key for s in SAMPLES}
    files = [Path(x) for x in a.samples if x not in keys]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        ap.error(f"neither a sample key nor a file: {missing}")
    pd.set_option("display.width", 250)
    pd.set_option("display.max_rows", 500)
    for f in files:
        report_file(f, SAMPLES[0])
    if files and len(files) == len(a.samples):
        return 0
    chosen = [s for s in SAMPLES if not a.samples or s.key in a.samples]
    for sample in chosen:
        if a.tracks:
            print(f"\n== {sample.key}: {sample.file} (label: kind, * = complete landing) ==")
            print(track_table(sample).to_string(index=False))
        else:
            report(sample)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
