"""A real public ADS-B sample (Paris, 2021-10-07; tests/data/README.md) through the ingest with defaults:
landings in both runway directions at both airports are kept, not-a-flight segments are rejected by reason."""

from pathlib import Path

import pytest

from pipeline.airports import airport
from pipeline.config import BoundingBox, RouteConfig
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import NOT_A_FLIGHT, select_route_flights
from pipeline.ingest.radar import read_radar_files

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "traffic_quickstart_paris_excerpt.parquet"
BOX = BoundingBox(0.8, 4.1, 47.7, 50.0)


@pytest.fixture(scope="module")
def selection():
    read = read_radar_files([SAMPLE], IngestConfig())
    assert read.files == [{"file": SAMPLE.name, "layout": "traffic", "rows": 21061}]
    routes = [RouteConfig("ANY-LFPG", None, airport("LFPG"), BOX), RouteConfig("ANY-LFPO", None, airport("LFPO"), BOX)]
    return select_route_flights(read.points, routes, IngestConfig()), read


def _kept(sel, icao24: str):
    s = sel.summary
    return s[(s["icao24"] == icao24) & (s["status"] == "kept")]


@pytest.mark.parametrize("icao24, route, course_deg", [
    ("0101de", "ANY-LFPG", 266), ("06a2b1", "ANY-LFPG", 266), ("3944e1", "ANY-LFPG", 266),  # westbound, far end
    ("392af9", "ANY-LFPG", 86), ("3944ed", "ANY-LFPG", 86),                                   # eastbound
    ("a06310", "ANY-LFPG", 86),  # ends 6.8 km west of CDG's reference point, 5.5 km from Le Bourget's
    ("02a195", "ANY-LFPO", 62), ("344695", "ANY-LFPO", 254), ("4400ec", "ANY-LFPO", 254),     # Orly, both ways
])
def test_landings_in_every_runway_direction_are_kept(selection, icao24, route, course_deg):
    sel, _ = selection
    k = _kept(sel, icao24)
    assert len(k) == 1 and k["route"].iloc[0] == route
    diff = (k["final_course_deg"].iloc[0] - course_deg + 180.0) % 360.0 - 180.0
    assert abs(diff) < 10.0


def test_westbound_lfpg_landings_end_beyond_the_papers_5_km(selection):
    sel, _ = selection
    west = sel.summary[sel.summary["icao24"].isin(["0101de", "06a2b1", "3944e1"]) & (sel.summary["status"] == "kept")]
    assert (west["last_dist_to_arp_m"] > 5000.0).all() and (west["last_dist_to_arp_m"] < 6500.0).all()


def test_the_frozen_tail_after_touchdown_is_not_part_of_the_flight(selection):
    """MSR799's export repeats its last position for ~4 minutes (altitude 250 ft) after the landing: the feed
    has those rows, the flight ends at the first of them."""
    sel, read = selection
    raw = read.points[read.points["icao24"] == "0101de"]
    pts = sel.points[sel.points["icao24"] == "0101de"].sort_values("time_s")
    last = pts.iloc[-1]
    frozen = raw[(raw["lon_deg"] == last["lon_deg"]) & (raw["lat_deg"] == last["lat_deg"])
                 & (raw["time_s"] > last["time_s"])]
    assert len(frozen) > 200 and frozen["time_s"].max() == raw["time_s"].max()
    assert pts["time_s"].max() == last["time_s"] < frozen["time_s"].min()


def test_not_a_flight_segments_are_rejected_by_reason(selection):
    sel, _ = selection
    s = sel.summary
    assert "stationary" in set(s.loc[s["icao24"] == "393324", "status"])
    assert "implausible_altitude_on_ground" in set(s.loc[s["icao24"] == "3950c7", "status"])
    kept = s[s["status"] == "kept"]
    assert (kept["final_descent_m"] >= IngestConfig().landing_min_descent_m).all()
    assert not set(kept["status"]) & set(NOT_A_FLIGHT)
    assert sum(sel.rejections[r] for r in NOT_A_FLIGHT) >= 2


def test_landings_at_le_bourget_are_not_landings_at_cdg(selection):
    """Le Bourget's runway 07 ends 9.6–10.3 km from Paris-CDG's reference point, inside the landing distance;
    those final descents end nearer Le Bourget, so they are other traffic."""
    sel, _ = selection
    s = sel.summary[sel.summary["icao24"].isin(["3999e4", "4079e9"])]
    assert "kept" not in set(s["status"]) and "near_destination" not in set(s["status"])
    landing = s.sort_values("n_points").groupby("icao24").tail(1)
    assert (landing["status"] == "other_traffic").all() and (landing["final_descent_m"] > 400).all()


def test_points_that_are_not_part_of_a_flight_are_counted(selection):
    sel, _ = selection
    assert sel.trimmed_points["frozen_tail"] > 500  # minutes of repeated positions after several landings
