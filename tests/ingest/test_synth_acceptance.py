"""Acceptance against the synthetic world's truth sidecar: the six assets on the tiny world, flight selection
against the truth flight list, horizontal accuracy against the noiseless tracks; and landing detection with
default settings on an any-origin world whose South-flow landings end beyond 5 km, with parked transponders and
post-landing taxi segments."""

import dagster as dg
import numpy as np
import pandas as pd
import pytest

from assets import ingest
from assets.landing import landing_inventory
from pipeline.cluster.clustering import cluster_route
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.distances import compute_route_distances
from pipeline.config import load_routes
from pipeline.ingest.clean import clean_flights
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import NOT_A_FLIGHT, select_route_flights
from pipeline.ingest.geo import haversine_m
from pipeline.ingest.radar import read_radar_files
from pipeline.ingest.resample import resample_flights
from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.score import selection_scores
from resources.lake import DataLakeResource, SettingsResource

ASSETS = [landing_inventory, ingest.surveillance_points, ingest.flights, ingest.trajectories,
          ingest.metar_observations, ingest.gfs_fields, ingest.enriched_trajectories]
RADAR_SIGMA_M = 55.0  # per-axis position noise the world injects into radar-like plots (ADS-B: 6 m)
ADSB_SIGMA_M = 6.0


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("world")
    generate_world(root, WorldSpec.tiny(seed=3))
    result = dg.materialize(ASSETS, partition_key="2016-04-01", resources={
        "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")})
    assert result.success
    return root


def _match_truth(summary: pd.DataFrame, truth: pd.DataFrame) -> pd.Series:
    """Truth flight id of each segmented flight: same aircraft, overlapping in time."""
    merged = summary.reset_index().merge(truth[["flight_id", "icao24", "first_time_s", "arrival_time_s"]],
                                         on="icao24", suffixes=("", "_truth"))
    overlap = (merged["t_first_s"] <= merged["arrival_time_s"] + 600) & (merged["t_last_s"] >= merged["first_time_s"] - 600)
    merged = merged[overlap].drop_duplicates("index")
    return merged.set_index("index")["flight_id_truth"].reindex(summary.index)


def test_complete_lebl_lemd_flights_are_kept_and_every_other_flight_is_filtered(world):
    truth = pd.read_parquet(world / "truth" / "flights.parquet")
    summary = pd.read_parquet(world / "warehouse" / "flights" / "2016-04.parquet")
    summary["truth_id"] = _match_truth(summary, truth)
    complete = set(truth.loc[(truth["kind"] == "lebl_lemd") & truth["is_complete"], "flight_id"])
    kept = summary[summary["status"] == "kept"]
    assert len(complete) >= 30
    assert len(complete & set(kept["truth_id"])) >= 0.99 * len(complete)
    assert set(kept["truth_id"]) <= complete, "a flight that is not a complete LEBL→LEMD flight was kept"
    assert kept["truth_id"].is_unique


def test_median_horizontal_error_after_cleaning_and_resampling_is_below_the_noise(world):
    truth = pd.read_parquet(world / "truth" / "flights.parquet").set_index("flight_id")
    tracks = pd.read_parquet(world / "truth" / "trajectories" / "2016-04.parquet")
    summary = pd.read_parquet(world / "warehouse" / "flights" / "2016-04.parquet")
    summary["truth_id"] = _match_truth(summary, truth.reset_index())
    to_truth = dict(zip(summary["flight_id"], summary["truth_id"], strict=True))
    traj = pd.read_parquet(world / "warehouse" / "trajectories" / "2016-04.parquet")
    errors = {"adsb": [], "radar": []}
    by_truth = dict(tuple(tracks.groupby("flight_id")))
    for fid, g in traj.groupby("flight_id"):
        tid = to_truth[fid]
        tr = by_truth[tid]
        lon = np.interp(g["time_s"], tr["time_s"], tr["lon_deg"])
        lat = np.interp(g["time_s"], tr["time_s"], tr["lat_deg"])
        errors[truth.loc[tid, "sensor"]].append(haversine_m(g["lon_deg"], g["lat_deg"], lon, lat))
    for sensor, sigma in (("radar", RADAR_SIGMA_M), ("adsb", ADSB_SIGMA_M)):
        if errors[sensor]:
            assert np.median(np.concatenate(errors[sensor])) < sigma, sensor
    assert np.median(np.concatenate(errors["radar"] + errors["adsb"])) < RADAR_SIGMA_M


def test_enriched_tables_cover_every_trajectory_point(world):
    traj = pd.read_parquet(world / "warehouse" / "trajectories" / "2016-04.parquet")
    enriched = pd.read_parquet(world / "warehouse" / "enriched_trajectories" / "2016-04.parquet")
    flights = pd.read_parquet(world / "warehouse" / "enriched_flights" / "2016-04.parquet")
    assert len(enriched) == len(traj) and len(flights) == traj["flight_id"].nunique()
    assert np.isfinite(enriched.drop(columns=["flight_id", "route"]).to_numpy(dtype=float)).all()
    # The destination report is at or before arrival, at most 3 h old.
    age = flights["arrival_time_s"] - flights["metar_report_time_s"]
    assert (age >= 0).all() and (age <= 3 * 3600).all()


# ---- landing detection at any aerodrome (default settings) ------------------------------------------------
@pytest.fixture(scope="module")
def any_origin_selection(tmp_path_factory):
    """Four days of LEMD arrivals from any origin over RBO/CJN/NVS, long-runway layout, parked transponders and
    post-landing taxi; the flights selected with the default ingest settings."""
    root = tmp_path_factory.mktemp("any_origin")
    generate_world(root, WorldSpec.any_origin(seed=1))
    read = read_radar_files(sorted((root / "landing" / "radar").rglob("*.parquet")), IngestConfig())
    sel = select_route_flights(read.points, load_routes(root / "routes.yaml"), IngestConfig())
    truth = pd.read_parquet(root / "truth" / "flights.parquet")
    return sel, truth, selection_scores(sel.summary, truth)


def test_any_origin_landings_are_kept_in_every_runway_configuration(any_origin_selection):
    sel, truth, scores = any_origin_selection
    per = scores["per_runway"]
    assert set(per["runway"]) == {"18L", "18R", "32L", "32R"} and (per["complete"] >= 5).all()
    by_config = per.groupby("config")[["complete", "kept"]].sum()
    assert set(by_config.index) == {"North", "South"}
    assert ((by_config["kept"] / by_config["complete"]) >= 0.99).all(), by_config
    assert (per["kept_share"] >= 0.99).all(), per
    # The geometry is the hard one: South-flow landings end beyond the paper's 5 km (a radius test loses them).
    south = per[per["config"] == "South"]
    assert (south["last_km_median"] > 5.0).all() and (per.loc[per["config"] == "North", "last_km_max"] < 5.0).all()
    assert scores["wrongly_kept"].empty, scores["wrongly_kept"][["flight_id", "truth_id", "truth_kind"]]


def test_no_parked_or_taxi_segment_is_kept_and_every_drop_has_a_reason(any_origin_selection):
    sel, truth, scores = any_origin_selection
    summary = sel.summary
    kind = scores["truth_id"].map(truth.set_index("flight_id")["kind"])
    assert (kind == "parked").sum() >= 10 and (kind == "taxi").sum() >= 10
    assert set(summary.loc[kind.isin(["parked", "taxi"]), "status"]) <= set(NOT_A_FLIGHT)
    # Every parked and taxi segment of the truth reached the ingest and was rejected as not a flight.
    ground = set(truth.loc[truth["kind"].isin(["parked", "taxi"]), "flight_id"])
    assert ground == set(scores["truth_id"][kind.isin(["parked", "taxi"])])
    # Every segment is kept or counted under exactly one documented reason.
    assert sum(sel.rejections.values()) + (summary["status"] == "kept").sum() == len(summary)
    assert set(sel.rejections) <= set(NOT_A_FLIGHT) | {"too_few_points", "inconsistent_speed", "outside_bbox",
                                                       "not_from_route_origin", "near_destination",
                                                       "incomplete_arrival", "other_traffic"}
    assert not sel.points["flight_id"].isin(summary.loc[summary["status"] != "kept", "flight_id"]).any()


def test_clusters_of_the_kept_any_origin_flights_are_pure_in_runway_configuration(any_origin_selection):
    sel, truth, scores = any_origin_selection
    cfg = IngestConfig()
    cleaned, _ = clean_flights(sel.points, cfg)
    traj = resample_flights(cleaned, {"ANY-LEMD": 5.0})
    config = ClusterConfig()  # the defaults: K ≤ 8 by silhouette, for 3 streams × 2 configurations
    dist, _ = compute_route_distances(traj, "ANY-LEMD", config)
    result = cluster_route(dist, traj, config)
    to_truth = dict(zip(sel.summary["flight_id"], scores["truth_id"], strict=True))
    flown = truth.set_index("flight_id")["config"]
    configs = np.array([flown[to_truth[f]] for f in result.flight_ids])
    purity = sum(pd.Series(configs[result.labels == c]).value_counts().iloc[0] for c in range(result.k)) / len(configs)
    assert result.k >= 2 and purity >= 0.95, (result.k, purity)


def test_tiny_lebl_lemd_world_keeps_every_complete_flight_and_nothing_else():
    """No regression on the paper's geometry: defaults keep each complete LEBL→LEMD flight of the tiny world
    (with its parked transponders and taxi segments), and every kept flight ends within the paper's 5 km."""
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        generate_world(root, WorldSpec.tiny(seed=0))
        read = read_radar_files(sorted((root / "landing" / "radar").rglob("*.parquet")), IngestConfig())
        sel = select_route_flights(read.points, load_routes(root / "routes.yaml"), IngestConfig())
        truth = pd.read_parquet(root / "truth" / "flights.parquet")
    scores = selection_scores(sel.summary, truth)
    complete = truth[(truth["kind"] == "lebl_lemd") & truth["is_complete"]]
    kept = sel.summary[sel.summary["status"] == "kept"]
    assert len(complete) >= 35 and len(kept) == len(complete)
    assert set(scores["truth_id"][kept.index]) == set(complete["flight_id"])
    assert (kept["last_dist_to_arp_m"] < 5000.0).all() and (kept["arrival_icao"] == "LEMD").all()
    assert (sel.summary["status"].isin(NOT_A_FLIGHT)).sum() >= 20  # parked and taxi segments rejected as such
