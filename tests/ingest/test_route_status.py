"""Why a route kept no flight: the flights table's counts by status for the route's candidates."""

import pandas as pd

from pipeline.airports import airport
from pipeline.config import RouteConfig
from pipeline.ingest.route_status import (
    no_kept_flight_message,
    route_candidates,
    routes_without_kept_flights,
)

LEBL_LEMD = RouteConfig("LEBL-LEMD", airport("LEBL"), airport("LEMD"))
ANY_LFPG = RouteConfig("ANY-LFPG", None, airport("LFPG"))


def _summary(rows):
    """A flights summary with the columns the reasons read (route, status, departure/arrival airports)."""
    return pd.DataFrame(rows, columns=["flight_id", "route", "status", "departure_icao", "arrival_icao"])


MONTH = _summary([
    ("a", "", "incomplete_arrival", "LEBL", ""),
    ("b", "", "near_destination", "LEBL", ""),
    ("c", "", "not_from_route_origin", "", "LEMD"),
    ("d", "", "not_from_route_origin", "", "LEMD"),
    ("e", "", "other_traffic", "LEMD", ""),
    ("f", "", "stationary", "", ""),
])


def test_a_named_route_lists_its_candidates_and_the_month():
    assert list(route_candidates(MONTH, LEBL_LEMD)["flight_id"]) == ["a", "b", "c", "d"]
    why = routes_without_kept_flights([LEBL_LEMD], "2016-04", MONTH)
    assert why == {"LEBL-LEMD": (
        "route LEBL-LEMD: no flight kept in 2016-04: 4 candidate segments (started near LEBL or landed at LEMD) by "
        "status: 2 not_from_route_origin, 1 incomplete_arrival, 1 near_destination; the month's 6 segments by "
        "status: 2 not_from_route_origin, 1 incomplete_arrival, 1 near_destination, 1 other_traffic, 1 stationary")}


def test_an_any_origin_route_lists_the_month_and_its_near_destination_and_other_counts():
    why = routes_without_kept_flights([ANY_LFPG], "2016-04", MONTH)["ANY-LFPG"]
    assert why == (
        "route ANY-LFPG: no flight kept in 2016-04: any origin, so every segment is a candidate; the month's 6 "
        "segments by status: 2 not_from_route_origin, 1 incomplete_arrival, 1 near_destination, 1 other_traffic, "
        "1 stationary; near_destination (ended near a destination without a landing) 1, other_traffic 1")


def test_a_route_with_a_kept_flight_needs_no_reason_and_a_route_without_candidates_says_so():
    kept = pd.concat([MONTH, _summary([("g", "LEBL-LEMD", "kept", "LEBL", "LEMD")])], ignore_index=True)
    lepa = RouteConfig("LEMD-LEPA", airport("LEMD"), airport("LEPA"))
    why = routes_without_kept_flights([LEBL_LEMD, lepa], "2016-04", kept)
    assert set(why) == {"LEMD-LEPA"}
    assert why["LEMD-LEPA"] == ("route LEMD-LEPA: no flight kept in 2016-04: 1 candidate segment (started near LEMD "
                                "or landed at LEPA) by status: 1 other_traffic; the month's 7 segments by status: 2 "
                                "not_from_route_origin, 1 incomplete_arrival, 1 kept, 1 near_destination, 1 "
                                "other_traffic, 1 stationary")
    lonely = _summary([("h", "", "stationary", "", "")])
    assert routes_without_kept_flights([LEBL_LEMD], "2016-05", lonely)["LEBL-LEMD"] == (
        "route LEBL-LEMD: no flight kept in 2016-05: no candidate segment (started near LEBL or landed at LEMD); "
        "the month's 1 segment by status: 1 stationary")


def test_the_message_over_months_names_each_month_and_the_table():
    msg = no_kept_flight_message(LEBL_LEMD, {"2016-05": _summary([]), "2016-04": MONTH}, "WH/flights")
    assert msg.startswith("route LEBL-LEMD: no flight kept in any of 2 months 2016-04…2016-05 (flights table "
                          "WH/flights): 2016-04: 4 candidate segments")
    assert msg.endswith("; 2016-05: the flights table has no segment at all (no surveillance point formed a flight)")
    assert no_kept_flight_message(LEBL_LEMD, {}, "WH/flights") == (
        "route LEBL-LEMD: no flight kept, and no flights table under WH/flights (materialise flights first)")
