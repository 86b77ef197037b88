"""Flight splitting and route selection (paper §5.1 cleaning of incomplete/inconsistent flights)."""

import numpy as np
import pandas as pd
import pytest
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
    late = linear_track("000003", "L", T_APRIL, 0.5, 41.0, LEMD.lon_deg, LEMD.lat_deg, 2000,
                        land_elev_m=LEMD.elevation_m)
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
    from_north = linear_track("00000a", "N", T_APRIL, -3.0, 43.0, LEMD.lon_deg, LEMD.lat_deg, 2400,
                              land_elev_m=LEMD.elevation_m)
    outside = linear_track("00000b", "W", T_APRIL, -6.0, 40.5, LEMD.lon_deg - 0.02, LEMD.lat_deg, 2400,
                           land_elev_m=LEMD.elevation_m)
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


# ---- landing detection ------------------------------------------------------------------------------
def _point_at(lon, lat, bearing_deg, dist_m):
    """Point ``dist_m`` from (lon, lat) along ``bearing_deg`` (flat Earth; ample over tens of km)."""
    b = np.radians(bearing_deg)
    return (lon + dist_m * np.sin(b) / (111195.0 * np.cos(np.radians(lat))), lat + dist_m * np.cos(b) / 111195.0)


def arrival(icao24, end_bearing_from_arp_deg, end_dist_m, final_course_deg, *, end_height_m=10.0, period_s=4.0,
            t_start_s=T_APRIL + 7200, turn_last_s=0.0, origin=LEBL):
    """A flight from ``origin`` that ends on a 3° straight final flown on ``final_course_deg`` at a point
    ``end_dist_m`` from LEMD's reference point, ``end_height_m`` above the field (70 m/s on final)."""
    end = _point_at(LEMD.lon_deg, LEMD.lat_deg, end_bearing_from_arp_deg, end_dist_m)
    fix = _point_at(*end, final_course_deg + 180.0, 30000.0)  # 30 km final (about 7 min)
    enroute = linear_track(icao24, "IBE9", t_start_s, origin.lon_deg, origin.lat_deg, *fix, 2400.0, period_s=period_s,
                           alt0_m=origin.elevation_m + 200.0, alt1_m=LEMD.elevation_m + end_height_m + 1570.0,
                           land_elev_m=None)
    n = int(430 // period_s)
    t = enroute["time"].iloc[-1] + period_s * np.arange(1, n + 1)
    f = np.arange(1, n + 1) / n
    lon, lat = fix[0] + f * (end[0] - fix[0]), fix[1] + f * (end[1] - fix[1])
    if turn_last_s:  # the last seconds veer off 45° (not a straight final)
        late = t >= t[-1] - turn_last_s
        k = np.cumsum(late) * 70.0 * period_s
        side = _point_at(0.0, 0.0, final_course_deg + 45.0, 1.0)
        lon = np.where(late, lon[np.argmax(late) - 1] + k * side[0], lon)
        lat = np.where(late, lat[np.argmax(late) - 1] + k * side[1], lat)
    final = pd.DataFrame({"time": t, "icao24": icao24, "lat": lat, "lon": lon, "velocity": 70.0,
                          "heading": final_course_deg, "vertrate": -3.7, "callsign": "IBE9    ", "onground": False,
                          "baroaltitude": LEMD.elevation_m + end_height_m + (1 - f) * 1570.0, "geoaltitude": np.nan})
    return pd.concat([enroute, final], ignore_index=True)


def _select(*tracks, routes=(ROUTE,)):
    sel = select_route_flights(canonical(pd.concat(tracks, ignore_index=True)), list(routes), CFG)
    return sel, sel.summary.set_index("icao24")


def test_landings_are_kept_whichever_runway_direction_even_6_km_from_the_reference_point():
    # South flow ends at a threshold 6 km north of the ARP (radar 5 s and ADS-B 1 s), North flow 3 km SE of it.
    sel, s = _select(arrival("100001", 5.0, 6000.0, 180.0), arrival("100002", 5.0, 5900.0, 180.0, period_s=1.0),
                     arrival("100003", 140.0, 3000.0, 322.0), arrival("100004", 200.0, 9000.0, 20.0),
                     arrival("100005", 140.0, 3000.0, 322.0, end_height_m=-230.0))  # pressure altitude, Q1040
    assert (s["status"] == "kept").all(), s["status"].to_dict()
    assert s.loc["100001", "last_dist_to_arp_m"] == pytest.approx(6000.0, abs=150.0)
    assert s.loc["100003", "final_course_deg"] == pytest.approx(322.0, abs=2.0)
    assert (s["last_height_above_field_m"] < 30.0).all() and (s["final_descent_m"] > 300.0).all()
    assert s.loc["100005", "last_height_above_field_m"] == pytest.approx(-230.0, abs=30.0)
    assert (s["arrival_icao"] == "LEMD").all() and (s["final_turn_deg"] < 3.0).all()
    assert sel.rejections == {}


def test_flights_ending_near_the_destination_without_a_landing_have_their_own_status():
    sel, s = _select(arrival("200001", 5.0, 6000.0, 180.0, end_height_m=1200.0),  # track lost at 4000 ft
                     arrival("200002", 5.0, 14000.0, 180.0),  # low, but too far out
                     arrival("200003", 5.0, 4000.0, 180.0, turn_last_s=40.0),  # no straight final
                     arrival("200004", 5.0, 5000.0, 180.0, origin=airport("LEZG")))  # a landing, other origin
    assert s["status"].to_dict() == {"200001": "near_destination", "200002": "near_destination",
                                     "200003": "near_destination", "200004": "not_from_route_origin"}
    assert sel.rejections == {"near_destination": 3, "not_from_route_origin": 1}
    assert s.loc["200001", "arrival_icao"] == "" and s.loc["200004", "arrival_icao"] == "LEMD"
    listed = sel.with_status("near_destination")
    assert sorted(listed["icao24"]) == ["200001", "200002", "200003"]
    assert listed.loc[listed["icao24"] == "200001", "last_height_above_field_m"].item() == pytest.approx(1200.0, abs=30)  # median of the last three


def _parked(icao24, lon, lat, alt_m, n=40, period_s=15.0, t0=T_APRIL + 600, gs=0.0):
    rng = np.random.default_rng(int(icao24, 16))
    return pd.DataFrame({"time": t0 + period_s * np.arange(n), "icao24": icao24,
                         "lat": lat + rng.normal(0, 5e-5, n), "lon": lon + rng.normal(0, 5e-5, n),
                         "velocity": gs, "heading": 90.0, "vertrate": 0.0, "callsign": "", "onground": False,
                         "baroaltitude": alt_m, "geoaltitude": np.nan})


def test_parked_and_taxiing_transponders_reported_airborne_are_not_flights():
    gate = _point_at(LEMD.lon_deg, LEMD.lat_deg, 300.0, 800.0)
    sel, s = _select(
        _parked("300001", *gate, 10668.0),  # stuck at an old cruise level
        _parked("300002", *gate, np.nan, gs=np.nan),  # no altitude, no speed
        _parked("300003", *gate, -30.0),  # slightly negative at a 610 m field
        _parked("300004", *gate, 10668.0, n=2, period_s=4.0),  # two points only
        _parked("300005", LEBL.lon_deg, LEBL.lat_deg, -30.0),  # -30 m is plausible at a sea-level field
        linear_track("300006", "VLG1", T_APRIL, LEBL.lon_deg, LEBL.lat_deg, LEBL.lon_deg + 0.02, LEBL.lat_deg,
                     300.0, alt0_m=0.0, alt1_m=0.0).assign(velocity=6.0),  # taxiing at 12 kt
    )
    assert s["status"].to_dict() == {
        "300001": "implausible_altitude_on_ground", "300002": "implausible_altitude_on_ground",
        "300003": "implausible_altitude_on_ground", "300004": "implausible_altitude_on_ground",
        "300005": "stationary", "300006": "taxi"}
    assert sel.points.empty and sum(sel.rejections.values()) == 6


def test_a_taxi_after_the_landing_reported_airborne_is_split_off_and_the_landing_kept():
    landing = arrival("400001", 5.0, 6000.0, 180.0)
    t_end = landing["time"].iloc[-1]
    taxi_on = _parked("400001", *_point_at(LEMD.lon_deg, LEMD.lat_deg, 5.0, 5000.0), LEMD.elevation_m, n=60,
                      period_s=4.0, t0=t_end + 4.0, gs=8.0)  # straight after the landing, no ground run
    later = _parked("400001", *_point_at(LEMD.lon_deg, LEMD.lat_deg, 300.0, 800.0), 10668.0, n=30,
                    t0=t_end + 900.0)  # the same aircraft at the gate 15 min later
    sel, _ = _select(landing, taxi_on, later)
    status = sel.summary.sort_values("t_first_s")["status"].tolist()
    assert status == ["kept", "post_landing_taxi", "post_landing_taxi"]
    kept = sel.summary[sel.summary["status"] == "kept"].iloc[0]
    assert kept["t_last_s"] == t_end and len(sel.points) == len(landing)


def test_a_parked_transponder_without_speed_merged_into_the_departure_is_split_off():
    flight = lebl_lemd_track(icao24="500001", callsign="VLG3")
    gate = _parked("500001", LEBL.lon_deg + 0.005, LEBL.lat_deg, 10668.0, n=30, period_s=10.0,
                   t0=flight["time"].iloc[0] - 300.0, gs=np.nan)  # no ground run, no speed, then the take-off
    sel, _ = _select(gate, flight)
    assert sel.summary.sort_values("t_first_s")["status"].tolist() == ["implausible_altitude_on_ground", "kept"]
    assert len(sel.points) == len(flight)


def test_a_roll_out_reported_airborne_is_cut_at_touchdown():
    """A landing whose feed keeps the airborne flag through the roll-out ends where the speed falls below 85 %
    of the approach speed; a landing without roll-out points keeps every point."""
    import pandas as pd

    from pipeline.ingest.flights import ground_roll

    t = np.arange(0.0, 160.0, 1.0)
    approach = t < 100
    alt = np.where(approach, 700.0 - 1.0 * t, 600.0)          # 3.5 m/s-ish descent, then the runway
    gs = np.where(approach, 70.0, np.maximum(70.0 - 2.0 * (t - 100), 10.0))  # braking from touchdown
    alt[110:] = np.nan                                       # surface messages carry no altitude
    flight = pd.DataFrame({"flight_id": "A", "time_s": t, "lon_deg": -3.5 + 1e-4 * t, "lat_deg": 40.5,
                           "alt_m": alt, "gs_mps": gs})
    cut = ground_roll(flight, IngestConfig())
    first_slow = int(np.flatnonzero((t >= 100) & (gs < 0.85 * 70.0))[0])
    assert not cut[:first_slow + 1].any() and cut[first_slow + 1:].all()
    no_roll = flight[approach].assign(flight_id="B")
    assert not ground_roll(no_roll, IngestConfig()).any()
