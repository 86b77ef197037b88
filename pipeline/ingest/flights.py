"""Split surveillance points into flights and keep those of the configured routes (paper §5.1: "detect
incomplete trajectories starting or finishing away from any of the airports, as well as flights showing
inconsistent behavior (e.g. covering a significant distance within an unreasonably small amount of time)").

A flight is a run of one aircraft's airborne points with no gap longer than ``max_gap_s``, no callsign change
across a gap of ``callsign_split_gap_s`` or more, and no on-ground run of at least ``min_ground_s`` (shorter
on-ground runs are onground flicker and are simply dropped). A flight is named by its last callsign. A flight belongs to at most one route: routes with a named origin are tried before "any" routes.
A kept flight's points start at its first point inside the route's bounding box.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.config import RouteConfig
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.geo import group_starts, haversine_m

FLIGHT_POINT_COLUMNS = ("flight_id", "route", "icao24", "callsign", "time_s", "lon_deg", "lat_deg", "alt_m",
                        "gs_mps", "track_deg", "vrate_mps")


SUMMARY_COLUMNS = ("flight_id", "icao24", "callsign", "t_first_s", "t_last_s", "n_points", "departure_icao",
                   "arrival_icao", "route", "status")


@dataclass
class FlightSelection:
    points: pd.DataFrame
    """Points of the kept flights (``FLIGHT_POINT_COLUMNS``), sorted by (flight_id, time_s)."""
    summary: pd.DataFrame
    """One row per segmented flight: ids, times, airports, route ("" if none) and status ("kept" or reason)."""
    rejections: Counter


def segment_flights(points: pd.DataFrame, cfg: IngestConfig) -> pd.DataFrame:
    """Airborne points with an integer ``segment`` column (one per flight), sorted by (icao24, time_s)."""
    p = points.sort_values(["icao24", "time_s"], kind="stable", ignore_index=True)
    icao = p["icao24"].to_numpy()
    new_aircraft = group_starts(icao)
    # An empty callsign means "not transmitted", not "changed": fill it from the same aircraft.
    cs = p["callsign"].replace("", np.nan)
    cs = cs.groupby(p["icao24"], sort=False).ffill().groupby(p["icao24"], sort=False).bfill().fillna("")
    p["callsign"] = cs.to_numpy()
    t = p["time_s"].to_numpy()
    ground = p["on_ground"].to_numpy(dtype=bool)

    run_start = new_aircraft | group_starts(ground)
    run_id = np.cumsum(run_start) - 1
    starts = np.flatnonzero(run_start)
    run_duration = np.maximum.reduceat(t, starts) - np.minimum.reduceat(t, starts) if len(t) else np.array([])
    long_ground = ground & (run_duration[run_id] >= cfg.min_ground_s) if len(t) else ground

    brk = new_aircraft.copy()
    if len(t) > 1:
        gap = np.diff(t)
        cs_change = cs.to_numpy()[1:] != cs.to_numpy()[:-1]
        brk[1:] |= (cs_change & (gap >= cfg.callsign_split_gap_s)) | (gap > cfg.max_gap_s)
        brk[1:] |= long_ground[1:] != long_ground[:-1]
    p["segment"] = np.cumsum(brk) - 1
    p = p.loc[~ground].reset_index(drop=True)
    # The callsign at arrival names the flight (an early one may be the previous flight's).
    p["callsign"] = p.groupby("segment", sort=False)["callsign"].transform("last").to_numpy()
    return p


def _flight_ids(icao: np.ndarray, callsign: np.ndarray, t0: np.ndarray) -> np.ndarray:
    stamp = pd.to_datetime(t0, unit="s", utc=True).strftime("%Y%m%dT%H%M%S")
    cs = np.where(callsign == "", "NOCS", callsign)
    return np.array([f"{a}-{c}-{s}" for a, c, s in zip(icao, cs, stamp, strict=True)], dtype=object)


def _nearest_airport(lon, lat, airports, radius_m: float) -> np.ndarray:
    out = np.full(len(lon), "", dtype=object)
    best = np.full(len(lon), np.inf)
    for ap in airports:
        d = haversine_m(lon, lat, ap.lon_deg, ap.lat_deg)
        hit = (d <= radius_m) & (d < best)
        out[hit], best[hit] = ap.icao, d[hit]
    return out


def select_route_flights(points: pd.DataFrame, routes: list[RouteConfig], cfg: IngestConfig) -> FlightSelection:
    """Segment points into flights, drop incomplete/inconsistent ones and assign each kept flight a route."""
    seg = segment_flights(points, cfg)
    reasons: Counter = Counter()
    if seg.empty:
        empty = pd.DataFrame({c: pd.Series(dtype=object if c in ("flight_id", "route", "icao24", "callsign")
                                           else np.float64) for c in FLIGHT_POINT_COLUMNS})
        summary = pd.DataFrame({c: pd.Series(dtype=object) for c in SUMMARY_COLUMNS})
        return FlightSelection(empty, summary, reasons)
    sid = seg["segment"].to_numpy()
    first = np.flatnonzero(group_starts(sid))
    last = np.append(first[1:] - 1, len(sid) - 1)
    n_pts = last - first + 1
    lon, lat, t = (seg[c].to_numpy() for c in ("lon_deg", "lat_deg", "time_s"))
    nf = len(first)
    flight_of_point = np.repeat(np.arange(nf), n_pts)
    summary = pd.DataFrame({
        "flight_id": _flight_ids(seg["icao24"].to_numpy()[first], seg["callsign"].to_numpy()[first], t[first]),
        "icao24": seg["icao24"].to_numpy()[first], "callsign": seg["callsign"].to_numpy()[first],
        "t_first_s": t[first], "t_last_s": t[last], "n_points": n_pts.astype(np.int64),
    })
    status = np.full(nf, "", dtype=object)
    status[n_pts < cfg.min_points] = "too_few_points"

    # Inconsistent behaviour: a long jump at an implied speed no airliner flies.
    d = haversine_m(lon[:-1], lat[:-1], lon[1:], lat[1:])
    dt = np.diff(t)
    same = flight_of_point[1:] == flight_of_point[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        jump = same & (d > cfg.inconsistent_jump_m) & (d > cfg.max_speed_mps * dt)
    bad_flight = np.zeros(nf, dtype=bool)
    bad_flight[flight_of_point[1:][jump]] = True
    status[(status == "") & bad_flight] = "inconsistent_speed"

    airports = {ap.icao: ap for r in routes for ap in (r.origin, r.destination) if ap is not None}
    radius = max(r.origin_radius_m for r in routes)
    summary["departure_icao"] = _nearest_airport(lon[first], lat[first], airports.values(), radius)
    summary["arrival_icao"] = _nearest_airport(lon[last], lat[last], airports.values(),
                                               max(r.arrival_radius_m for r in routes))

    route_of = np.full(nf, "", dtype=object)
    entry = np.full(nf, -1, dtype=np.int64)
    arrives_any = np.zeros(nf, dtype=bool)
    departs_any = np.zeros(nf, dtype=bool)
    crosses_any = np.zeros(nf, dtype=bool)
    for r in sorted(routes, key=lambda r: r.origin is None):
        arrives = haversine_m(lon[last], lat[last], r.destination.lon_deg, r.destination.lat_deg) <= r.arrival_radius_m
        departs = (np.ones(nf, dtype=bool) if r.origin is None else
                   haversine_m(lon[first], lat[first], r.origin.lon_deg, r.origin.lat_deg) <= r.origin_radius_m)
        inside = np.asarray(r.bbox.contains(lon, lat), dtype=bool)
        # Index of the first in-box point of each flight (or past the end if none).
        pos = np.where(inside, np.arange(len(lon)), len(lon))
        first_in = np.minimum.reduceat(pos, first)
        crosses = first_in <= last
        ok = (status == "") & (route_of == "") & arrives & departs & crosses
        route_of[ok], entry[ok] = r.name, first_in[ok]
        arrives_any |= arrives
        departs_any |= departs & (r.origin is not None)
        crosses_any |= crosses
    unmatched = (status == "") & (route_of == "")
    status[unmatched & arrives_any & ~crosses_any] = "outside_bbox"
    status[unmatched & arrives_any & crosses_any] = "not_from_route_origin"
    status[unmatched & ~arrives_any & departs_any] = "incomplete_arrival"
    status[unmatched & ~arrives_any & ~departs_any] = "other_traffic"
    status[status == ""] = "kept"
    summary["route"] = route_of
    summary["status"] = status
    summary = summary[list(SUMMARY_COLUMNS)]
    reasons.update(s for s in status if s != "kept")

    kept = np.flatnonzero(status == "kept")
    keep_pt = np.zeros(len(lon), dtype=bool)
    if kept.size:
        lengths = last[kept] - entry[kept] + 1
        idx = np.repeat(entry[kept] - np.cumsum(np.append(0, lengths[:-1])), lengths) + np.arange(lengths.sum())
        keep_pt[idx] = True
    out = seg.loc[keep_pt].copy()
    f_of = flight_of_point[keep_pt]
    out["flight_id"] = summary["flight_id"].to_numpy()[f_of]
    out["route"] = route_of[f_of]
    out = out.rename(columns={"alt_baro_m": "alt_m"})
    out = out[list(FLIGHT_POINT_COLUMNS)].sort_values(["flight_id", "time_s"], kind="stable", ignore_index=True)
    return FlightSelection(points=out, summary=summary, rejections=reasons)
