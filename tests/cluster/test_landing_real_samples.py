"""Clusters nested in landing direction on the vendored real samples (tests/data, labelled by runway): every
cluster holds one labelled runway direction and one labelled direction is never split over two landing
directions, with the ``ci`` preset (k_max 4) and the defaults, through ``cluster_trajectories`` and through the
assets' path (``update_route_clusters``)."""

from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.cluster.clustering import cluster_trajectories
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.incremental import route_dtw_inputs, update_route_clusters
from pipeline.config import load_routes
from pipeline.ingest.clean import clean_flights
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import select_route_flights
from pipeline.ingest.radar import read_radar_files
from pipeline.ingest.resample import resample_flights

DATA = Path(__file__).resolve().parents[1] / "data"
SAMPLES = {  # file, destinations of the "origin: any" routes, their box (as tests/ingest/test_real_samples.py)
    "paris": ("traffic_quickstart_paris_excerpt.parquet", ("LFPG", "LFPO"), (0.8, 4.1, 47.7, 50.0)),
    "egll_rt": ("trrrj_egll_rt_2017-08-02.parquet", ("EGLL",), (-1.8, 0.9, 50.7, 52.3)),
    "egll_fr24": ("trrrj_egll_fr24_2017-08-02.parquet", ("EGLL",), (-1.8, 0.9, 50.7, 52.3)),
    "zurich": ("traffic_noisy_zurich.parquet", ("LSZH",), (7.8, 9.4, 46.9, 48.3)),
}
PRESETS = ("ci", "paper")


def _labels(key: str) -> pd.DataFrame:
    lab = pd.read_csv(DATA / f"{Path(SAMPLES[key][0]).stem}_labels.csv", dtype={"icao24": str, "runway": str},
                      keep_default_na=False)
    lab["complete_landing"] = lab["complete_landing"].astype(str).str.lower().eq("true")
    for c in ("first_time", "last_time"):
        lab[c + "_s"] = pd.to_datetime(lab[c], utc=True).astype("int64") / 1e9
    return lab


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    """Per sample: the 5 s trajectories of the default ingest and each flight's labelled runway direction (the
    designator's two digits: 27L and 27R are one direction; None unless the label is a complete landing)."""
    tmp = tmp_path_factory.mktemp("landing-real")
    out = {}
    for key, (name, airports, (lon_min, lon_max, lat_min, lat_max)) in SAMPLES.items():
        path = tmp / f"{key}-routes.yaml"
        path.write_text("routes:\n" + "".join(
            f"  - name: ANY-{icao}\n    origin: any\n    destination: {icao}\n"
            f"    bbox: {{lon_min: {lon_min}, lon_max: {lon_max}, lat_min: {lat_min}, lat_max: {lat_max}}}\n"
            "    arrival_radius_km: 5.0\n    dt_s: 5.0\n    origin_radius_km: 30.0\n" for icao in airports))
        routes, cfg = load_routes(path), IngestConfig()
        sel = select_route_flights(read_radar_files([DATA / name], cfg).points, routes, cfg)
        traj = resample_flights(clean_flights(sel.points, cfg)[0], {r.name: r.dt_s for r in routes})
        lab = _labels(key)
        kept = sel.summary[sel.summary["status"] == "kept"].set_index("flight_id")
        runway = {}
        for fid in traj["flight_id"].unique():
            seg = kept.loc[fid]
            m = lab[(lab["icao24"] == seg["icao24"]) & (lab["first_time_s"] <= seg["t_last_s"])
                    & (lab["last_time_s"] >= seg["t_first_s"])]
            assert len(m) == 1, fid
            runway[fid] = m["runway"].iloc[0][:2] if m["complete_landing"].iloc[0] else None
        out[key] = (traj, runway)
    return out


def _check(route: str, table: pd.DataFrame, direction_of_key: dict[str, int], runway: dict) -> list[str]:
    problems = []
    t = table.assign(runway=table["flight_id"].map(runway)).dropna(subset=["runway"])
    for key, g in t.groupby("cluster_key"):
        if g["runway"].nunique() > 1:
            problems.append(f"{route} {key}: runways {dict(Counter(g['runway']))}")
    t = t.assign(direction=t["cluster_key"].map(direction_of_key))
    for rwy, g in t.groupby("runway"):
        if g["direction"].nunique() > 1:
            problems.append(f"{route} runway {rwy}: split over landing directions {sorted(g['direction'].unique())}")
    return problems


@pytest.mark.parametrize("preset", PRESETS)
def test_every_cluster_lands_one_labelled_way(samples, preset):
    config = ClusterConfig.from_preset(preset)
    problems, n_labelled = [], 0
    for key, (traj, runway) in samples.items():
        for route in sorted(traj["route"].unique()):
            pts = traj[traj["route"] == route]
            dist, _ = compute_route_distances(pts, route, config)
            table, summary = cluster_trajectories({route: dist}, pts, config)
            s = summary[route]
            direction_of_key = {k: d for d, row in enumerate(s["landing_directions"]) for k in row["cluster_keys"]}
            assert set(direction_of_key) == set(s["sizes"])
            assert sum(row["n_flights"] for row in s["landing_directions"]) == len(table)
            assert len(table) + s["landing_skipped"]["n_flights"] + s["landing_rare"]["n_flights"] == \
                pts["flight_id"].nunique()
            problems += [f"{key} {p}" for p in _check(route, table, direction_of_key, runway)]
            n_labelled += int(table["flight_id"].map(runway).notna().sum())
    assert not problems, "\n".join(problems)
    assert n_labelled >= 70  # 6 + 3 Paris, 34 + 26 London, 3 Zurich complete landings are clustered


@pytest.mark.parametrize("preset", PRESETS)
def test_the_assets_path_keeps_every_cluster_to_one_labelled_way(samples, preset):
    config = ClusterConfig.from_preset(preset)
    problems = []
    for key, (traj, runway) in samples.items():
        for route in sorted(traj["route"].unique()):
            pts = traj[traj["route"] == route]
            dist, _ = compute_route_distances(pts, route, config)
            inputs = route_dtw_inputs([pts], {route: dist}, config)[route]
            result = update_route_clusters(inputs, dist, lambda ids, p=pts: p[p["flight_id"].isin(ids)], config)
            model = result.model
            direction_of_key = dict(zip(model.keys, model.cluster_direction, strict=True))
            problems += [f"{key} {p}" for p in _check(route, result.table, direction_of_key, runway)]
    assert not problems, "\n".join(problems)


def test_paris_lands_both_ways_at_cdg_and_zurich_short_fragments_are_counted_not_clustered(samples):
    config = ClusterConfig.from_preset("ci")
    traj, runway = samples["paris"]
    pts = traj[traj["route"] == "ANY-LFPG"]
    dist, _ = compute_route_distances(pts, "ANY-LFPG", config)
    table, summary = cluster_trajectories({"ANY-LFPG": dist}, pts, config)
    rows = summary["ANY-LFPG"]["landing_directions"]
    assert [r["name"] for r in rows] == ["final 085°", "final 265°"] and [r["n_flights"] for r in rows] == [3, 3]
    key_runway = table.assign(r=table["flight_id"].map(runway)).groupby("cluster_key")["r"].first()
    assert [key_runway[k] for r in rows for k in r["cluster_keys"]] == ["09", "27"]
    assert all(r["one_cluster_too_small"] for r in rows)  # 3 flights each, fewer than 2 × 3 (ci)

    traj, _ = samples["zurich"]
    dist, _ = compute_route_distances(traj, "ANY-LSZH", config)
    table, summary = cluster_trajectories({"ANY-LSZH": dist}, traj, config)
    skipped = summary["ANY-LSZH"]["landing_skipped"]
    durations = traj.groupby("flight_id")["time_s"].agg(lambda t: t.max() - t.min())
    short = sorted(durations.index[durations < config.landing_window_s])
    assert len(short) == 3 and skipped["n_flights"] == 3 and skipped["flight_ids"] == short
    assert not set(short) & set(table["flight_id"]) and len(table) == 3
    assert np.all(summary["ANY-LSZH"]["k"] == 1)
