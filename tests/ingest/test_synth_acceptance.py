"""Acceptance against the synthetic world's truth sidecar (issue 4): the six assets on the tiny world,
flight selection against the truth flight list, horizontal accuracy against the noiseless tracks."""

import dagster as dg
import numpy as np
import pandas as pd
import pytest

from assets import ingest
from assets.landing import landing_inventory
from pipeline.ingest.geo import haversine_m
from pipeline.synth import WorldSpec, generate_world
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
