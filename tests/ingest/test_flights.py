"""Flight splitting and route selection (paper §5.1 cleaning of incomplete/inconsistent flights)."""

import numpy as np
import pandas as pd
from ingest_builders import T_APRIL, lebl_lemd_track, linear_track

from pipeline.airports import airport
from pipeline.config import BoundingBox, RouteConfig
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import segment_flights, select_route_flights
from pipeline.ingest.radar import OPENSKY, to_canonical

LEBL, LEMD = airport("LEBL"), airport("LEMD")
ROUTE = RouteConfig("LEBL-LEMD", LEBL, LEMD)
CFG = IngestConfig()


def canonical(df: pd.DataFrame) -> pd.DataFrame:
    pts, reasons = to_canonical(df, OPENSKY, None, CFG)
    assert not reasons
    return pts


def test_gaps_callsign_changes_and_ground_runs_split_flights():
    a = lebl_lemd_track(icao24="aaaaaa", callsign="IBE1")
    b = lebl_lemd_track(icao24="aaaaaa", callsign="IBE2", t_start_s=a["time"].iloc[-1] + 300)  # callsign change
    c = lebl_lemd_track(icao24="aaaaaa", callsign="IBE2", t_start_s=b["time"].iloc[-1] + 3600)  # long gap
    # A 2-minute taxi before flight d, and onground flicker (two isolated points) inside it.
    taxi = linear_track("aaaaaa", "IBE2", c["time"].iloc[-1] + 300, LEBL.lon_deg, LEBL.lat_deg, LEBL.lon_deg + 0.01,
                        LEBL.lat_deg, 120).assign(onground=True)
    d = lebl_lemd_track(icao24="aaaaaa", callsign="IBE2", t_start_s=taxi["time"].iloc[-1] + 4)
    d.loc[[50, 51], "onground"] = True
    pts = canonical(pd.concat([a, b, c, taxi, d], ignore_index=True))
    seg = segment_flights(pts, CFG)
    assert seg["segment"].nunique() == 4
    assert not seg["on_ground"].any()
    assert len(seg) == len(a) + len(b) + len(c) + len(d) - 2


def test_empty_callsigns_and_airborne_callsign_updates_do_not_split_a_flight():
    a = lebl_lemd_track(icao24="bbbbbb", callsign="VLG7")
    a.loc[10:20, "callsign"] = None
    a.loc[:60, "callsign"] = "VLG6    "  # the previous flight's callsign kept for 4 minutes after take-off
    seg = segment_flights(canonical(a), CFG)
    assert seg["segment"].nunique() == 1 and set(seg["callsign"]) == {"VLG7"}


def test_route_selection_keeps_complete_lebl_lemd_flights_only():
    keep = lebl_lemd_track(icao24="000001")
    reverse = linear_track("000002", "R", T_APRIL, LEMD.lon_deg, LEMD.lat_deg, LEBL.lon_deg, LEBL.lat_deg, 3000)
    # Starts mid-air 150 km from LEBL, ends at LEMD: incomplete at the start (or another origin).
    late = linear_track("000003", "L", T_APRIL, 0.5, 41.0, LEMD.lon_deg, LEMD.lat_deg, 2000)
    # Leaves LEBL, track lost before LEMD.
    lost = lebl_lemd_track(icao24="000004").iloc[:400]
    # Covers 40 km in 4 s once: not an airliner (inconsistent).
    jumpy = lebl_lemd_track(icao24="000005")
    jumpy.loc[300:, ["lat"]] += 0.36
    short = lebl_lemd_track(icao24="000006").iloc[:5]
    pts = canonical(pd.concat([keep, reverse, late, lost, jumpy, short], ignore_index=True))
    sel = select_route_flights(pts, [ROUTE], CFG)
    status = dict(zip(sel.summary["icao24"], sel.summary["status"], strict=True))
    assert status == {"000001": "kept", "000002": "other_traffic", "000003": "not_from_route_origin",
                      "000004": "incomplete_arrival", "000005": "inconsistent_speed", "000006": "too_few_points"}
    assert sel.rejections == {"other_traffic": 1, "not_from_route_origin": 1, "incomplete_arrival": 1,
                              "inconsistent_speed": 1, "too_few_points": 1}
    kept = sel.summary[sel.summary["status"] == "kept"].iloc[0]
    assert (kept["departure_icao"], kept["arrival_icao"], kept["route"]) == ("LEBL", "LEMD", "LEBL-LEMD")
    assert set(sel.points["flight_id"]) == {kept["flight_id"]}
    assert len(sel.points) == len(keep)
    assert kept["flight_id"] == "000001-IBE1234-20160401T010000"


def test_any_origin_route_keeps_arrivals_that_cross_the_box_from_their_first_point_inside():
    any_route = RouteConfig("ANY-LEMD", None, LEMD, bbox=BoundingBox(-3.7038, 2.9504, 39.9864, 41.4))
    from_north = linear_track("00000a", "N", T_APRIL, -3.0, 43.0, LEMD.lon_deg, LEMD.lat_deg, 2400)
    outside = linear_track("00000b", "W", T_APRIL, -6.0, 40.5, LEMD.lon_deg - 0.02, LEMD.lat_deg, 2400)
    outside = outside[outside["lon"] < -3.71]  # never inside the box
    outside = pd.concat([outside, outside.iloc[[-1]].assign(time=outside["time"].iloc[-1] + 4, lon=LEMD.lon_deg - 0.03,
                                                            lat=LEMD.lat_deg)])
    pts = canonical(pd.concat([from_north, outside], ignore_index=True))
    sel = select_route_flights(pts, [ROUTE, any_route], CFG)
    status = dict(zip(sel.summary["icao24"], sel.summary["status"], strict=True))
    assert status["00000a"] == "kept"
    assert sel.summary.set_index("icao24").loc["00000a", "route"] == "ANY-LEMD"
    kept_pts = sel.points
    assert kept_pts["lat_deg"].max() <= 41.4  # starts at the first point inside the box
    assert np.isclose(kept_pts["lat_deg"].iloc[-1], LEMD.lat_deg)


def test_no_airborne_points_gives_empty_tables_with_the_columns():
    ground = lebl_lemd_track(icao24="00000c").assign(onground=True)
    sel = select_route_flights(canonical(ground), [ROUTE], CFG)
    assert sel.points.empty and sel.summary.empty
    assert "status" in sel.summary and "route" in sel.summary and "alt_m" in sel.points
