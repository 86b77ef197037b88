"""Clusters nested in landing direction on the vendored real samples (tests/data, labelled by runway): every
cluster holds one labelled runway direction and one labelled direction is never split over two landing
directions, with the ``ci`` preset (k_max 4) and the defaults, through ``cluster_trajectories`` and through the
assets' path (``update_route_clusters``)."""

from collections import Counter

import numpy as np
import pandas as pd
import pytest
from real_samples import SAMPLES, ingest_sample, sample_labels

from pipeline.cluster.clustering import cluster_trajectories
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.incremental import route_dtw_inputs, update_route_clusters

PRESETS = ("ci", "paper")


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    """Per sample: the 5 s trajectories of the default ingest and each flight's labelled runway direction (the
    designator's two digits: 27L and 27R are one direction; None unless the label is a complete landing)."""
    tmp = tmp_path_factory.mktemp("landing-real")
    out = {}
    for key in SAMPLES:
        _, sel, traj, _ = ingest_sample(key, tmp)
        lab = sample_labels(key)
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
