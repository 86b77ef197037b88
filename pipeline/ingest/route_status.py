"""Why a route has no kept flight: the ``flights`` table's segments by status, for the route's candidates.

A route's candidates in a month are the segments that could have been its flights: for a route with a named
origin, those that started near the origin or landed at the destination (``departure_icao``,
``arrival_icao``); for an ``origin: any`` route every segment of the month is one, so the month's counts are
given, with the ``near_destination`` (ended near a destination without a landing) and ``other_traffic`` counts
named apart. The messages go into the ``flights`` metadata and stop the route's clustering, training and
evaluation (:class:`NoKeptFlightError`) with the reason.
"""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

from pipeline.config import RouteConfig


class NoKeptFlightError(ValueError):
    """No flight of a route (or of any route) was kept; the message gives the counts by status and where."""


def _segments(n: int, what: str = "segment") -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def _counts(frame: pd.DataFrame) -> str:
    counts = frame["status"].astype(str).value_counts()
    counts = counts.sort_index().sort_values(ascending=False, kind="stable")
    return ", ".join(f"{int(n)} {status}" for status, n in counts.items()) if len(counts) else "none"


def route_candidates(summary: pd.DataFrame, route: RouteConfig) -> pd.DataFrame:
    """The segments of a month's ``flights`` summary that could have been ``route``'s flights."""
    if route.origin is None or summary.empty:
        return summary
    mine = summary["route"].astype(str) == route.name
    free = summary["route"].astype(str) == ""
    near_end = (summary["departure_icao"].astype(str) == route.origin.icao) | (
        summary["arrival_icao"].astype(str) == route.destination.icao)
    return summary[mine | (free & near_end)]


def no_kept_flight_reason(route: RouteConfig, month: str, summary: pd.DataFrame) -> str:
    """One month's reason, e.g. ``2016-04: 2 candidate segments (started near LEBL or landed at LEMD): 1
    other_traffic, 1 not_from_route_origin; the month's 5 segments: …``."""
    if summary.empty:
        return f"{month}: the flights table has no segment at all (no surveillance point formed a flight)"
    every = f"the month's {_segments(len(summary))} by status: {_counts(summary)}"
    if route.origin is None:
        near = int((summary["status"] == "near_destination").sum())
        other = int((summary["status"] == "other_traffic").sum())
        return (f"{month}: any origin, so every segment is a candidate; {every}; near_destination (ended near a "
                f"destination without a landing) {near}, other_traffic {other}")
    cand = route_candidates(summary, route)
    where = f"started near {route.origin.icao} or landed at {route.destination.icao}"
    if cand.empty:
        return f"{month}: no candidate segment ({where}); {every}"
    return f"{month}: {_segments(len(cand), 'candidate segment')} ({where}) by status: {_counts(cand)}; {every}"


def no_kept_flight_message(route: RouteConfig, summaries: Mapping[str, pd.DataFrame], where: str) -> str:
    """Why ``route`` has no kept flight in the months of ``summaries`` (month → ``flights`` summary table);
    ``where`` names the folder of the flights tables."""
    if not summaries:
        return f"route {route.name}: no flight kept, and no flights table under {where} (materialise flights first)"
    months = sorted(summaries)
    span = months[0] if len(months) == 1 else f"any of {len(months)} months {months[0]}…{months[-1]}"
    reasons = "; ".join(no_kept_flight_reason(route, m, summaries[m]) for m in months)
    return f"route {route.name}: no flight kept in {span} (flights table {where}): {reasons}"


def routes_without_kept_flights(routes: list[RouteConfig], month: str, summary: pd.DataFrame) -> dict[str, str]:
    """Route name → the reason it kept no flight in ``month`` (only routes without a kept flight)."""
    kept = set(summary.loc[summary["status"] == "kept", "route"].astype(str)) if len(summary) else set()
    return {r.name: f"route {r.name}: no flight kept in {no_kept_flight_reason(r, month, summary)}"
            for r in routes if r.name not in kept}
