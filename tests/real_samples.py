"""The vendored real surveillance samples (tests/data/README.md) as the tests read them: which file, which
``origin: any`` routes and box, the labels made by inspection, and the default ingest chain on each."""

from pathlib import Path

import pandas as pd

from pipeline.config import load_routes
from pipeline.ingest.clean import clean_flights
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import select_route_flights
from pipeline.ingest.radar import read_radar_files
from pipeline.ingest.resample import resample_flights

DATA = Path(__file__).resolve().parent / "data"
SAMPLES = {  # file, destinations of the "origin: any" routes, their box (lon_min, lon_max, lat_min, lat_max)
    "paris": ("traffic_quickstart_paris_excerpt.parquet", ("LFPG", "LFPO"), (0.8, 4.1, 47.7, 50.0)),
    "egll_rt": ("trrrj_egll_rt_2017-08-02.parquet", ("EGLL",), (-1.8, 0.9, 50.7, 52.3)),
    "egll_fr24": ("trrrj_egll_fr24_2017-08-02.parquet", ("EGLL",), (-1.8, 0.9, 50.7, 52.3)),
    "zurich": ("traffic_noisy_zurich.parquet", ("LSZH",), (7.8, 9.4, 46.9, 48.3)),
}


def sample_path(key: str) -> Path:
    return DATA / SAMPLES[key][0]


def sample_labels(key: str) -> pd.DataFrame:
    """``<sample>_labels.csv`` with ``complete_landing`` as bool and ``first_time_s``/``last_time_s`` (epoch s)."""
    lab = pd.read_csv(DATA / f"{sample_path(key).stem}_labels.csv", dtype={"icao24": str, "runway": str},
                      keep_default_na=False)
    lab["complete_landing"] = lab["complete_landing"].astype(str).str.lower().eq("true")
    for c in ("first_time", "last_time"):
        lab[c + "_s"] = pd.to_datetime(lab[c], utc=True).astype("int64") / 1e9
    return lab


def sample_routes(key: str, tmp: Path):
    """The sample's ``origin: any`` routes (one per destination), written to ``tmp`` and loaded."""
    lon_min, lon_max, lat_min, lat_max = SAMPLES[key][2]
    path = tmp / f"{key}-routes.yaml"
    path.write_text("routes:\n" + "".join(
        f"  - name: ANY-{icao}\n    origin: any\n    destination: {icao}\n"
        f"    bbox: {{lon_min: {lon_min}, lon_max: {lon_max}, lat_min: {lat_min}, lat_max: {lat_max}}}\n"
        "    arrival_radius_km: 5.0\n    dt_s: 5.0\n    origin_radius_km: 30.0\n" for icao in SAMPLES[key][1]))
    return load_routes(path)


def ingest_sample(key: str, tmp: Path):
    """(read, selection, 5 s trajectories, routes) of the default ingest chain on one sample."""
    cfg = IngestConfig()
    routes = sample_routes(key, tmp)
    read = read_radar_files([sample_path(key)], cfg)
    sel = select_route_flights(read.points, routes, cfg)
    cleaned, _ = clean_flights(sel.points, cfg)
    return read, sel, resample_flights(cleaned, {r.name: r.dt_s for r in routes}), routes
