"""The any-origin world (arrival streams, long-runway layout) and the rows that are not flights (parked
transponders, post-landing taxi) against their truth rows."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.airports import airport
from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.geo import haversine_m

LEMD = airport("LEMD")


@pytest.fixture(scope="module")
def any_world(tmp_path_factory):
    root = tmp_path_factory.mktemp("any_world")
    summary = generate_world(root, WorldSpec.any_origin(seed=0, days=4, flights=60))
    files = sorted((root / "landing" / "radar" / "2016-04").glob("states_*.parquet"))
    radar = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    return root, summary, pd.read_parquet(root / "truth" / "flights.parquet"), radar


def test_arrivals_come_from_several_origins_through_the_three_streams(any_world):
    root, summary, truth, _ = any_world
    arr = truth[truth["kind"] == "lemd_arrival"]
    assert summary["n_core"] == 60 and summary["n_lebl_lemd"] == 0
    assert set(arr["stream"]) == {"NE", "E", "W"} and arr["origin"].nunique() >= 6
    assert set(arr["config"]) == {"North", "South"}
    runway = {("E", "North"): "32R", ("E", "South"): "18L", ("NE", "North"): "32R", ("NE", "South"): "18L",
              ("W", "North"): "32L", ("W", "South"): "18R"}
    assert (arr["runway"] == [runway[(s, c)] for s, c in zip(arr["stream"], arr["config"], strict=True)]).all()
    assert arr["is_complete"].all()
    route = yaml.safe_load((root / "routes.yaml").read_text())["routes"][0]
    assert (route["origin"], route["destination"]) == ("any", "LEMD")


def test_long_layout_puts_south_flow_touchdowns_beyond_5_km_of_the_reference_point(any_world):
    root, _, truth, _ = any_world
    traj = pd.read_parquet(root / "truth" / "trajectories" / "2016-04.parquet")
    arr = truth[truth["kind"] == "lemd_arrival"].set_index("flight_id")
    last_air = traj[~traj["on_ground"]].groupby("flight_id").tail(1).set_index("flight_id").loc[arr.index]
    km = haversine_m(last_air["lon_deg"], last_air["lat_deg"], LEMD.lon_deg, LEMD.lat_deg) / 1000.0
    south = (arr["config"] == "South").to_numpy()
    assert (km[south] > 5.0).all() and (km[south] < 6.6).all()
    assert (km[~south] > 2.5).all() and (km[~south] < 4.0).all()


def test_parked_transponders_stand_still_flagged_airborne_with_garbage_altitudes(any_world):
    _, summary, truth, radar = any_world
    parked = truth[truth["kind"] == "parked"]
    assert summary["n_parked"] == len(parked) >= 10 and set(parked["origin"]) == {"LEMD", "LEBL"}
    rows = radar[radar["icao24"].isin(parked["icao24"])]
    on_states_days = pd.to_datetime(parked["first_time_s"], unit="s").dt.day != 2  # day 2: traffic layout file
    assert len(rows) == parked.loc[on_states_days, "n_rows"].sum()
    assert not rows["onground"].any()
    spread = rows.groupby("icao24").agg(lat=("lat", np.ptp), lon=("lon", np.ptp))
    assert (spread["lat"] < 0.001).all() and (spread["lon"] < 0.001).all()  # within ~100 m
    mode = parked[on_states_days].set_index("icao24")["ground_alt_mode"]
    assert set(mode) == {"missing", "negative", "stuck", "field"}
    alt = rows.groupby("icao24")["baroaltitude"]
    assert alt.apply(lambda a: a.isna().all())[mode[mode == "missing"].index].all()
    assert (alt.max()[mode[mode == "stuck"].index] >= 10000.0).all()
    assert (alt.max()[mode[mode == "negative"].index] < 0.0).all()


def test_taxi_segments_follow_a_landing_of_the_same_aircraft(any_world):
    _, summary, truth, radar = any_world
    taxi = truth[truth["kind"] == "taxi"]
    assert summary["n_taxi"] == len(taxi) >= 5 and set(taxi["taxi_mode"]) == {"contiguous", "after_silence"}
    flights = truth[truth["kind"].isin(["lemd_arrival", "lemd_lebl"])]
    for _, tx in taxi.iterrows():
        landed = flights[(flights["icao24"] == tx["icao24"]) & (flights["last_time_s"] <= tx["first_time_s"])]
        gap = tx["first_time_s"] - landed["last_time_s"].max()
        assert 0 < gap <= 125.0, tx["flight_id"]
        if pd.Timestamp(tx["first_time_s"], unit="s").day == 2:
            continue  # the traffic-layout day is not in ``radar``
        rows = radar[(radar["icao24"] == tx["icao24"]) & radar["time"].between(tx["first_time_s"], tx["last_time_s"])]
        assert len(rows) and not rows["onground"].any() and (rows["velocity"] <= 14.0).all()
        if tx["taxi_mode"] == "contiguous":  # the roll-out itself was reported airborne
            f = landed.loc[landed["last_time_s"].idxmax()]
            after = radar[(radar["icao24"] == tx["icao24"]) & radar["time"].between(f["arrival_time_s"] + 1,
                                                                                   f["last_time_s"])]
            assert not after["onground"].any()


def test_new_spec_fields_are_validated():
    with pytest.raises(ValueError, match="origin"):
        WorldSpec(origin="LEPA")
    with pytest.raises(ValueError, match="runways"):
        WorldSpec(runways="short")
    with pytest.raises(ValueError, match="parked_per_day"):
        WorldSpec(taxi_after_landing=1.5)
    assert WorldSpec().origin == "LEBL" and WorldSpec().runways == "lemd"
