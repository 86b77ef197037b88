"""Split surveillance points into flights and keep those of the configured routes (paper §5.1: "detect
incomplete trajectories starting or finishing away from any of the airports, as well as flights showing
inconsistent behavior (e.g. covering a significant distance within an unreasonably small amount of time)").

A segment is a run of one aircraft's airborne points with no gap longer than ``max_gap_s``, no callsign change
across a gap of ``callsign_split_gap_s`` or more, and no on-ground run of at least ``min_ground_s`` (shorter
on-ground runs are onground flicker and are simply dropped). A frozen tail (the last position repeated after
the feed lost the aircraft, ``frozen_tail``) is not part of it. Slow points (taxi speed) at the head or tail of
a segment are split off: transponders that report "airborne" on the ground. A segment is named by its last
callsign.

Segments that are not flights are rejected first, by reason: ``stationary`` (a parked transponder),
``implausible_altitude_on_ground`` (standing still near an airport with a missing, stuck or far-off altitude),
``taxi`` (moving at taxi speed) and ``post_landing_taxi`` (slow or standing, right after the same aircraft's
landing).

A flight *landed* at an airport when its own final descent says so (not one radius around the reference
point, which at large airports misses whole runway directions): the last airborne points are low above the
field elevation, the flight descended over its final minutes, it ends within a generous distance of the
airport and it flew a straight final (``IngestConfig`` landing fields). A flight belongs to at most one route:
it landed at the route's destination, started within ``origin_radius_m`` of its origin (any start for "any"
routes) and crossed the route's box; routes with a named origin are tried before "any" routes. A kept
flight's points start at its first point inside the route's bounding box. Flights that end near a destination
without qualifying as a landing are ``near_destination``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.airports import airports_near
from pipeline.config import RouteConfig
from pipeline.geo import angle_between_deg, bearing_deg
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.geo import group_starts, haversine_m
from pipeline.ingest.repair import repair_segments

FLIGHT_POINT_COLUMNS = ("flight_id", "route", "icao24", "callsign", "time_s", "lon_deg", "lat_deg", "alt_m",
                        "gs_mps", "track_deg", "vrate_mps")

SUMMARY_COLUMNS = ("flight_id", "icao24", "callsign", "t_first_s", "t_last_s", "n_points", "repaired_points",
                   "departure_icao", "arrival_icao", "route", "status", "last_dist_to_arp_m", "last_height_above_field_m",
                   "final_descent_m", "final_course_deg", "final_turn_deg")
"""``n_points`` counts the points left after the repair, ``repaired_points`` those it dropped
(``pipeline.ingest.repair``). ``arrival_icao`` is the configured airport the flight landed at ("" if none). The
``last_*`` columns are
measured against the route's destination for route flights, else the landing airport, else the nearest
route destination; ``final_course_deg`` is the course over the last ``final_window_s`` and ``final_turn_deg``
the course change between its two halves."""

NOT_A_FLIGHT = ("stationary", "implausible_altitude_on_ground", "taxi", "post_landing_taxi")
"""Rejection reasons of segments that are not flights at all."""


@dataclass
class FlightSelection:
    points: pd.DataFrame
    """Points of the kept flights (``FLIGHT_POINT_COLUMNS``), sorted by (flight_id, time_s)."""
    summary: pd.DataFrame
    """One row per segment (``SUMMARY_COLUMNS``): ids, times, airports, route ("" if none), status ("kept" or
    the reason it was dropped) and the final-descent measures."""
    rejections: Counter
    trimmed_points: Counter = None
    """Airborne-flagged points that are not part of a flight, by reason: ``frozen_tail`` (a repeated last
    position, any segment) and ``ground_roll`` (a kept landing's roll-out after touchdown)."""
    repaired_points: Counter = None
    """Points the repair dropped from any segment, by reason (``pipeline.ingest.repair.REPAIR_REASONS``)."""

    def with_status(self, *statuses: str) -> pd.DataFrame:
        """The summary rows of the given statuses (e.g. ``near_destination`` for the metadata listing)."""
        return self.summary[self.summary["status"].isin(statuses)].reset_index(drop=True)


def _renumber(keys: np.ndarray) -> np.ndarray:
    return np.cumsum(group_starts(keys)) - 1


def _point_speed_mps(seg: np.ndarray, t: np.ndarray, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Ground speed from the positions, for points the feed gives none: the slower of the legs from the previous
    and to the next point of the same segment (so the last standing point before a take-off reads as standing)."""
    n = len(seg)
    idx = np.arange(n)
    prev, nxt = np.maximum(idx - 1, 0), np.minimum(idx + 1, n - 1)
    prev = np.where(seg[prev] == seg, prev, idx)
    nxt = np.where(seg[nxt] == seg, nxt, idx)

    def leg(a, b):
        dt = t[b] - t[a]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(dt > 0, haversine_m(lon[a], lat[a], lon[b], lat[b]) / dt, np.nan)

    return np.fmin(leg(prev, idx), leg(idx, nxt))


def _split_slow_ends(p: pd.DataFrame, cfg: IngestConfig) -> np.ndarray:
    """Segment ids after splitting slow head/tail points (ground speed ≤ taxi speed; from the positions where
    the feed has no speed) off each segment."""
    seg = p["segment"].to_numpy()
    n = len(seg)
    if n == 0:
        return seg
    gs = p["gs_mps"].to_numpy(dtype=np.float64)
    gs = np.where(np.isfinite(gs), gs, _point_speed_mps(seg, p["time_s"].to_numpy(dtype=np.float64),
                                                         p["lon_deg"].to_numpy(dtype=np.float64),
                                                         p["lat_deg"].to_numpy(dtype=np.float64)))
    fast = gs > cfg.taxi_max_gs_mps
    slow = gs <= cfg.taxi_max_gs_mps
    starts = np.flatnonzero(group_starts(seg))
    sid = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, n)))
    idx = np.arange(n)
    first_fast = np.minimum.reduceat(np.where(fast, idx, n), starts)[sid]
    last_fast = np.maximum.reduceat(np.where(fast, idx, -1), starts)[sid]
    has_fast = last_fast >= 0
    head, tail = has_fast & (idx < first_fast), has_fast & (idx > last_fast)
    slow_head = np.add.reduceat((slow & head).astype(np.int64), starts)[sid] > 0
    slow_tail = np.add.reduceat((slow & tail).astype(np.int64), starts)[sid] > 0
    piece = np.where(head & slow_head, 0, np.where(tail & slow_tail, 2, 1))
    return _renumber(sid * 3 + piece)


def _split_at_ground_dwell(p: pd.DataFrame, seg: np.ndarray, cfg: IngestConfig) -> np.ndarray:
    """Segment ids after cutting each run of at least ``ground_dwell_s`` slower than ``ground_dwell_max_gs_mps``
    at one level (within ``ground_roll_alt_m`` of the slow run's median) out as a segment of its own: a feed
    without an on-ground flag and without a gap joins a landing, the time on the ground and the next take-off
    into one track."""
    n = len(seg)
    if n == 0:
        return seg
    t = p["time_s"].to_numpy(dtype=np.float64)
    gs = p["gs_mps"].to_numpy(dtype=np.float64)
    gs = np.where(np.isfinite(gs), gs, _point_speed_mps(seg, t, p["lon_deg"].to_numpy(dtype=np.float64),
                                                         p["lat_deg"].to_numpy(dtype=np.float64)))
    alt = p["alt_baro_m"].to_numpy(dtype=np.float64)
    slow = gs <= cfg.ground_dwell_max_gs_mps
    run = _renumber(seg * 2 + slow)  # runs of slow / not slow points within a segment
    level_alt = pd.Series(alt).groupby(run).transform("median").to_numpy()
    with np.errstate(invalid="ignore"):
        level = slow & ~(np.abs(alt - level_alt) > cfg.ground_roll_alt_m)  # missing altitudes are level
    run = _renumber(seg * 2 + level)
    g = pd.Series(t).groupby(run)
    dur = (g.max() - g.min()).to_numpy()
    dwell = level & (dur[run] >= cfg.ground_dwell_s)
    return _renumber(seg * 2 + dwell) if dwell.any() else seg


def frozen_tail(seg: np.ndarray, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Points after a segment's last position change that repeat its final position exactly.

    When a feed loses an aircraft (after touchdown, out of coverage) some exports go on repeating the last
    position every second for minutes, with whatever altitude, speed and airborne flag they last had or garbage
    (a real 3-hour hub sample: 250 ft, then 37,975 ft, at one frozen position behind a threshold). Those rows
    are not measurements; judged as part of the flight they hide its final descent. A segment that never moves
    keeps all its points (it is judged as a parked transponder)."""
    n = len(seg)
    if n < 2:
        return np.zeros(n, dtype=bool)
    repeat = np.zeros(n, dtype=bool)
    repeat[1:] = (seg[1:] == seg[:-1]) & (lon[1:] == lon[:-1]) & (lat[1:] == lat[:-1])
    idx = np.arange(n)
    starts = np.flatnonzero(group_starts(seg))
    sid = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, n)))
    last_fresh = np.maximum.reduceat(np.where(repeat, -1, idx), starts)[sid]
    moved = np.add.reduceat((~repeat).astype(np.int64), starts)[sid] >= 2
    return moved & (idx > last_fresh)


def _next_slow_point(p: pd.DataFrame, cfg: IngestConfig) -> None:
    """Columns ``next_slow_t_s``, ``next_slow_lon_deg``, ``next_slow_lat_deg``: the same aircraft's next later
    row that is on the ground or at taxi speed (NaN where none), on ``p`` sorted by (icao24, time_s). For the
    last point of a segment it says where the aircraft was next seen rolling or standing."""
    n = len(p)
    gs = p["gs_mps"].to_numpy(dtype=np.float64)
    with np.errstate(invalid="ignore"):
        slow = p["on_ground"].to_numpy(dtype=bool) | (gs <= cfg.taxi_max_gs_mps)
    idx = np.arange(n)
    nxt = np.minimum.accumulate(np.where(slow, idx, n)[::-1])[::-1] if n else idx
    nxt = np.r_[nxt[1:], n] if n else nxt
    icao = p["icao24"].to_numpy()
    j = np.minimum(nxt, max(n - 1, 0))
    ok = (nxt < n) & (icao[j] == icao) if n else np.zeros(0, dtype=bool)
    for col, src in (("next_slow_t_s", "time_s"), ("next_slow_lon_deg", "lon_deg"), ("next_slow_lat_deg", "lat_deg")):
        v = p[src].to_numpy(dtype=np.float64)
        p[col] = np.where(ok, v[j], np.nan) if n else np.zeros(0)


def segment_flights(points: pd.DataFrame, cfg: IngestConfig) -> pd.DataFrame:
    """Airborne points with an integer ``segment`` column (one per segment), sorted by (icao24, time_s)."""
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
    _next_slow_point(p, cfg)
    p = p.loc[~ground].reset_index(drop=True)
    frozen = frozen_tail(p["segment"].to_numpy(), p["lon_deg"].to_numpy(), p["lat_deg"].to_numpy())
    p = p.loc[~frozen].reset_index(drop=True)
    p.attrs["frozen_tail_points"] = int(frozen.sum())
    p["segment"] = _split_at_ground_dwell(p, _split_slow_ends(p, cfg), cfg)
    # The callsign at arrival names the flight (an early one may be the previous flight's).
    p["callsign"] = p.groupby("segment", sort=False)["callsign"].transform("last").to_numpy()
    return p


def _flight_ids(icao: np.ndarray, callsign: np.ndarray, t0: np.ndarray) -> np.ndarray:
    stamp = pd.to_datetime(t0, unit="s", utc=True).strftime("%Y%m%dT%H%M%S")
    cs = np.where(callsign == "", "NOCS", callsign)
    ids = np.array([f"{a}-{c}-{s}" for a, c, s in zip(icao, cs, stamp, strict=True)], dtype=object)
    # Pieces split off one aircraft's track never share a first second in practice; keep ids unique anyway.
    dup = pd.Series(ids).duplicated(keep=False).to_numpy()
    if dup.any():
        k = pd.Series(ids[dup]).groupby(ids[dup]).cumcount().to_numpy()
        ids[dup] = [f"{i}-{j}" for i, j in zip(ids[dup], k, strict=True)]
    return ids


@dataclass
class _Final:
    """Per-segment measures of the end of the track, independent of any airport."""

    alt_m: np.ndarray
    """Median of the last three finite altitudes within ``final_altitude_span_s`` of the last one."""
    descent_m: np.ndarray
    """Median altitude in the descent window minus ``alt_m`` (NaN without points there)."""
    course_deg: np.ndarray
    turn_deg: np.ndarray
    """Angle between the principal axes of the final window's two halves (NaN below two points per half)."""
    next_slow_dt_s: np.ndarray
    """Seconds from the last point to the same aircraft's next row on the ground or at taxi speed (NaN: none)."""
    next_slow_lon_deg: np.ndarray
    next_slow_lat_deg: np.ndarray
    end: np.ndarray
    """Index of the point the final descent ends at: the segment's last, or the first of its trailing level run."""
    rolled_out: np.ndarray
    """The track went on at that level and slowed down (a roll-out reported airborne)."""


def sampling_interval_s(seg: np.ndarray, t: np.ndarray, nf: int, last_n: int = 10) -> np.ndarray:
    """Per segment, the feed's sampling interval near its end: the median of its last ``last_n`` intervals."""
    if len(t) < 2:
        return np.full(nf, np.nan)
    same = seg[1:] == seg[:-1]
    s, dt = seg[1:][same], np.diff(t)[same]
    tail = pd.DataFrame({"seg": s, "dt": dt}).groupby("seg", sort=False).tail(last_n)
    return tail.groupby("seg")["dt"].median().reindex(range(nf)).to_numpy()


def _last_two_legs(starts, end, t, lon, lat, max_span_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per segment, the course change between its last two legs up to ``end`` and the last leg's course (NaN
    without three points within ``max_span_s``)."""
    i0, i1, i2 = end, end - 1, end - 2
    ok = (i2 >= starts) & (t[end] - t[np.maximum(i2, 0)] <= max_span_s)
    i1, i2 = np.maximum(i1, 0), np.maximum(i2, 0)
    b_last, b_prev = bearing_deg(lon[i1], lat[i1], lon[i0], lat[i0]), bearing_deg(lon[i2], lat[i2], lon[i1], lat[i1])
    return np.where(ok, angle_between_deg(b_last, b_prev), np.nan), np.where(ok, b_last, np.nan)


def _touchdown(seg: np.ndarray, t, alt, gs, last_alt: np.ndarray, cfg: IngestConfig
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per segment, (index of the point its final descent ends at, rolled out after it). Where the track goes
    on at the level it ended at for ``touchdown_level_s`` or more (a roll-out and taxi that the feed reports
    airborne, or at any level a hold before the track is lost), the descent ends at the first point of that
    level run; it *rolled out* when the speed then fell to ``ground_roll_speed_ratio`` of the speed there."""
    n = len(seg)
    idx = np.arange(n)
    starts = np.flatnonzero(group_starts(seg))
    ends = np.append(starts[1:], n) - 1
    with np.errstate(invalid="ignore"):
        high = alt > last_alt[seg] + cfg.ground_roll_alt_m  # missing altitudes (surface messages) are not high
    last_high = np.maximum.reduceat(np.where(high, idx, -1), starts)
    g0 = last_high + 1
    level = (last_high >= starts) & (g0 < ends) & (t[ends] - t[np.minimum(g0, ends)] >= cfg.touchdown_level_s)
    end = np.where(level, g0, ends)
    with np.errstate(invalid="ignore"):
        slowed = gs[ends] <= cfg.ground_roll_speed_ratio * gs[end]
    return end, level & slowed


def _final_measures(seg: np.ndarray, t: np.ndarray, lon, lat, alt, gs, nf: int, cfg: IngestConfig,
                    next_slow: tuple[np.ndarray, np.ndarray, np.ndarray]) -> _Final:
    """The end-of-track measures, taken at the end of the final descent (``_touchdown``), with windows scaled
    to each segment's own sampling interval (``sampling_interval_s``)."""
    ok = np.isfinite(alt)

    def last_altitude(upto: np.ndarray) -> np.ndarray:
        use = ok & (np.arange(len(seg)) <= upto[seg])
        fin = pd.DataFrame({"seg": seg[use], "alt": alt[use], "t": t[use]})
        tail = fin.groupby("seg", sort=False).tail(3)
        tail = tail[tail["t"] >= tail.groupby("seg")["t"].transform("max") - cfg.final_altitude_span_s]
        return tail.groupby("seg")["alt"].median().reindex(range(nf)).to_numpy()

    starts = np.flatnonzero(group_starts(seg))
    ends = np.append(starts[1:], len(seg)) - 1
    end, rolled_out = _touchdown(seg, t, alt, gs, last_altitude(ends), cfg)
    before = np.arange(len(seg)) <= end[seg]
    t_end = t[end][seg]
    dt_feed = np.nan_to_num(sampling_interval_s(seg[before], t[before], nf), nan=0.0)
    alt_last = last_altitude(end)
    w0 = np.maximum(cfg.descent_window_s[0], 4.0 * dt_feed)[seg]
    w1 = np.maximum(cfg.descent_window_s[1], 2.0 * dt_feed)[seg]
    in_w = ok & (t >= t_end - w0) & (t <= t_end - w1)
    alt_w = pd.Series(alt[in_w]).groupby(seg[in_w]).median().reindex(range(nf)).to_numpy()
    # A window that falls in a gap of the feed: the last altitude before it, if not older than twice its start.
    earlier = ok & (t < t_end - w0) & (t >= t_end - 2.0 * w0)
    alt_before = pd.Series(alt[earlier]).groupby(seg[earlier]).last().reindex(range(nf)).to_numpy()
    alt_w = np.where(np.isfinite(alt_w), alt_w, alt_before)
    # Straight final: the principal axes (total least squares) of the window's two halves agree.
    win = np.maximum(cfg.final_window_s, 3.5 * dt_feed)[seg]
    in_f = before & (t >= t_end - win)
    sf = seg[in_f]
    last_of = end[sf]  # coordinates relative to the end of the descent
    x = (lon[in_f] - lon[last_of]) * np.cos(np.radians(lat[last_of])) * 111195.0
    y = (lat[in_f] - lat[last_of]) * 111195.0
    half = (t[in_f] >= t_end[in_f] - win[in_f] / 2).astype(np.int64)
    theta_all, n_all = _principal_axis(sf, x, y, nf)
    theta_h, n_h = _principal_axis(sf * 2 + half, x, y, 2 * nf)
    d = np.abs(np.degrees(theta_h[1::2] - theta_h[0::2])) % 180.0
    turn = np.where((n_h[0::2] >= 2) & (n_h[1::2] >= 2), np.minimum(d, 180.0 - d), np.nan)
    fx = pd.Series(x).groupby(sf).agg(["first", "last"]).reindex(range(nf))
    fy = pd.Series(y).groupby(sf).agg(["first", "last"]).reindex(range(nf))
    along = ((fx["last"] - fx["first"]).to_numpy() * np.cos(theta_all)
             + (fy["last"] - fy["first"]).to_numpy() * np.sin(theta_all))
    course = np.where(n_all >= 2, (90.0 - np.degrees(theta_all) + np.where(along < 0, 180.0, 0.0)) % 360.0, np.nan)
    # Irregular coarse rows (a half with fewer than two points): the last two legs, if within final_max_span_s.
    leg_turn, leg_course = _last_two_legs(starts, end, t, lon, lat, cfg.final_max_span_s)
    coarse = ~np.isfinite(turn)
    turn = np.where(coarse, leg_turn, turn)
    course = np.where(coarse & np.isfinite(leg_course), leg_course, course)
    nt, nlon, nlat = next_slow
    return _Final(alt_last, alt_w - alt_last, course, turn, nt - t[ends], nlon, nlat, end, rolled_out)


def _principal_axis(key: np.ndarray, x: np.ndarray, y: np.ndarray, n_keys: int) -> tuple[np.ndarray, np.ndarray]:
    """Per key 0..n_keys-1: angle (radians from east, modulo π) of the points' principal axis, and the count."""
    g = pd.DataFrame({"n": 1.0, "x": x, "y": y, "xx": x * x, "yy": y * y, "xy": x * y}).groupby(key).sum()
    g = g.reindex(range(n_keys))
    n = g["n"].to_numpy()
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my = g["x"].to_numpy() / n, g["y"].to_numpy() / n
        cxx, cyy = g["xx"].to_numpy() / n - mx * mx, g["yy"].to_numpy() / n - my * my
        cxy = g["xy"].to_numpy() / n - mx * my
    return 0.5 * np.arctan2(2.0 * cxy, cxx - cyy), np.nan_to_num(n)


def _final_descent_to(final: _Final, dist: np.ndarray, ap, cfg: IngestConfig) -> np.ndarray:
    """The final-descent tests against one aerodrome: low above its field and close, and then descending on a
    straight final, or next seen on the ground (or at taxi speed) near it, or rolled out there."""
    height = final.alt_m - ap.elevation_m
    with np.errstate(invalid="ignore"):
        low_close = ((dist <= cfg.landing_max_distance_m) & (height <= cfg.landing_max_height_m)
                     & (height >= -cfg.ground_alt_tolerance_m))
        descended = final.descent_m >= cfg.landing_min_descent_m
        straight = final.turn_deg <= cfg.final_max_turn_deg
        on_ground_after = ((final.next_slow_dt_s <= cfg.landing_ground_evidence_s)
                           & (haversine_m(final.next_slow_lon_deg, final.next_slow_lat_deg, ap.lon_deg, ap.lat_deg)
                              <= cfg.landing_max_distance_m))
    return low_close & ((descended & straight) | on_ground_after | final.rolled_out)


def _landed(final: _Final, lon_last, lat_last, ap, cfg: IngestConfig
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(landed, distance of the last point to the ARP, height above the field, landed at a neighbour) for one
    airport. A final descent that ends close to another aerodrome of the database (``neighbour_landing_radius_m``)
    and nearer to it than to this one's reference point is a landing there, not here (Le Bourget lies 9.3 km
    from Paris-CDG, Torrejón 10.2 km from Madrid)."""
    dist = haversine_m(lon_last, lat_last, ap.lon_deg, ap.lat_deg)
    here = _final_descent_to(final, dist, ap, cfg)
    at_other = np.zeros(len(dist), dtype=bool)
    for other in airports_near(ap, cfg.landing_max_distance_m * 2):
        d_other = haversine_m(lon_last, lat_last, other.lon_deg, other.lat_deg)
        at_other |= ((d_other < dist) & (d_other <= cfg.neighbour_landing_radius_m)
                     & _final_descent_to(final, d_other, other, cfg))
    return here & ~at_other, dist, final.alt_m - ap.elevation_m, at_other


def _not_a_flight(seg, lon, lat, alt, gs, t, first, last, airports, landed_any, icao, cfg) -> np.ndarray:
    """Per segment, a ``NOT_A_FLIGHT`` reason or ""."""
    nf = len(first)
    df = pd.DataFrame({"seg": seg, "lon": lon, "lat": lat, "alt": alt, "gs": gs})
    g = df.groupby("seg", sort=True)
    mlon, mlat = g["lon"].median().to_numpy(), g["lat"].median().to_numpy()
    d_med = haversine_m(lon, lat, mlon[seg], mlat[seg])
    spread = pd.Series(d_med).groupby(seg).quantile(0.9).to_numpy()
    speed = g["gs"].median().to_numpy()
    dur = t[last] - t[first]
    with np.errstate(divide="ignore", invalid="ignore"):
        chord_speed = haversine_m(lon[first], lat[first], lon[last], lat[last]) / dur
    speed = np.where(np.isfinite(speed), speed, chord_speed)
    multi = last > first
    slow = multi & ~(speed > cfg.taxi_max_gs_mps)
    standing = slow & (spread <= cfg.stationary_radius_m)
    alt_med = g["alt"].median().to_numpy()
    alt_ok = np.zeros(nf, dtype=bool)
    near_ap = np.zeros(nf, dtype=bool)
    for ap in airports:
        near = haversine_m(mlon, mlat, ap.lon_deg, ap.lat_deg) <= cfg.airport_vicinity_m
        near_ap |= near
        with np.errstate(invalid="ignore"):
            alt_ok |= near & (np.abs(alt_med - ap.elevation_m) <= cfg.ground_alt_tolerance_m)
    reason = np.full(nf, "", dtype=object)
    reason[slow] = "taxi"
    reason[standing] = "stationary"
    reason[standing & near_ap & ~alt_ok] = "implausible_altitude_on_ground"
    # Time since the same aircraft's latest earlier landing (a taxi may be followed by more standing segments).
    land_end = pd.Series(np.where(landed_any, t[last], np.nan))
    prev_land_end = land_end.groupby(icao[first]).shift().groupby(icao[first]).ffill().to_numpy()
    after = t[first] - prev_land_end <= cfg.post_landing_window_s
    reason[slow & after] = "post_landing_taxi"
    return reason


def _longest_dropped_run_s(seg: np.ndarray, t: np.ndarray, drop: np.ndarray, nf: int) -> np.ndarray:
    """Per segment, the longest time spanned by one run of consecutive dropped points (0 without any)."""
    run_start = drop & ~np.r_[False, drop[:-1] & (seg[1:] == seg[:-1])]
    run_id = np.cumsum(run_start) - 1
    out = np.zeros(nf)
    if drop.any():
        r = pd.DataFrame({"run": run_id[drop], "seg": seg[drop], "t": t[drop]}).groupby("run").agg(
            seg=("seg", "first"), t0=("t", "min"), t1=("t", "max"))
        np.maximum.at(out, r["seg"].to_numpy(), (r["t1"] - r["t0"]).to_numpy())
    return out


def _empty_selection() -> FlightSelection:
    empty = pd.DataFrame({c: pd.Series(dtype=object if c in ("flight_id", "route", "icao24", "callsign")
                                       else np.float64) for c in FLIGHT_POINT_COLUMNS})
    summary = pd.DataFrame({c: pd.Series(dtype=object) for c in SUMMARY_COLUMNS})
    return FlightSelection(empty, summary, Counter(), Counter(), Counter())


def select_route_flights(points: pd.DataFrame, routes: list[RouteConfig], cfg: IngestConfig) -> FlightSelection:
    """Segment points, reject not-a-flight segments and incomplete/inconsistent flights, and assign each kept
    flight (a landing at a route's destination) its route."""
    seg = segment_flights(points, cfg)
    if seg.empty:
        return _empty_selection()
    sid = seg["segment"].to_numpy()
    # Segment ids run 0..n-1 and the repair never empties a segment, so they stay the flight index.
    n_before = np.bincount(sid)
    rep = repair_segments(sid, *(seg[c].to_numpy(dtype=np.float64) for c in
                                 ("time_s", "lon_deg", "lat_deg", "alt_baro_m", "gs_mps", "track_deg")), cfg)
    repaired = np.bincount(sid, weights=rep.drop, minlength=len(n_before)).astype(np.int64)
    repaired_span = _longest_dropped_run_s(sid, seg["time_s"].to_numpy(dtype=np.float64), rep.drop, len(n_before))
    seg = seg.loc[~rep.drop].reset_index(drop=True)
    sid = seg["segment"].to_numpy()
    first = np.flatnonzero(group_starts(sid))
    last = np.append(first[1:] - 1, len(sid) - 1)
    n_pts = last - first + 1
    lon, lat, t = (seg[c].to_numpy(dtype=np.float64) for c in ("lon_deg", "lat_deg", "time_s"))
    alt, gs = seg["alt_baro_m"].to_numpy(dtype=np.float64), seg["gs_mps"].to_numpy(dtype=np.float64)
    icao = seg["icao24"].to_numpy()
    nf = len(first)
    flight_of_point = np.repeat(np.arange(nf), n_pts)
    summary = pd.DataFrame({
        "flight_id": _flight_ids(icao[first], seg["callsign"].to_numpy()[first], t[first]),
        "icao24": icao[first], "callsign": seg["callsign"].to_numpy()[first],
        "t_first_s": t[first], "t_last_s": t[last], "n_points": n_pts.astype(np.int64), "repaired_points": repaired,
    })

    # ---- landings at every configured airport ------------------------------------------------------
    next_slow = tuple(seg[c].to_numpy(dtype=np.float64)[last]
                      for c in ("next_slow_t_s", "next_slow_lon_deg", "next_slow_lat_deg"))
    gs_pos = np.where(np.isfinite(gs), gs, _point_speed_mps(flight_of_point, t, lon, lat))
    final = _final_measures(flight_of_point, t, lon, lat, alt, gs_pos, nf, cfg, next_slow)
    airports = {ap.icao: ap for r in routes for ap in (r.origin, r.destination) if ap is not None}
    arrival = np.full(nf, "", dtype=object)
    best = np.full(nf, np.inf)
    landed_at: dict[str, tuple] = {}
    elsewhere = np.zeros(nf, dtype=bool)
    for code, ap in airports.items():
        landed, dist, height, at_neighbour = _landed(final, lon[final.end], lat[final.end], ap, cfg)
        landed_at[code] = (landed, dist, height)
        hit = landed & (dist < best)
        arrival[hit], best[hit] = code, dist[hit]
        elsewhere |= at_neighbour
    landed_any = arrival != ""
    elsewhere &= ~landed_any

    # ---- segments that are not flights, then the paper's incomplete/inconsistent flights ----------
    status = _not_a_flight(flight_of_point, lon, lat, alt, gs, t, first, last, airports.values(), landed_any | elsewhere,
                           icao, cfg)
    status[(status == "") & (n_pts < cfg.min_points)] = "too_few_points"
    # A segment that the repair had to cut too much of, or a stretch longer than a gap that splits flights, is
    # not the track of one flying aircraft: two incompatible tracks, neither of which can be trusted (paper
    # §5.1 "inconsistent behavior").
    status[(status == "") & ((repaired > cfg.max_repaired_fraction * n_before)
                             | (repaired_span > cfg.max_gap_s))] = "inconsistent_speed"

    radius = max(r.origin_radius_m for r in routes)
    dep = np.full(nf, "", dtype=object)
    best = np.full(nf, np.inf)
    for ap in airports.values():
        dd = haversine_m(lon[first], lat[first], ap.lon_deg, ap.lat_deg)
        hit = (dd <= radius) & (dd < best)
        dep[hit], best[hit] = ap.icao, dd[hit]
    summary["departure_icao"] = dep
    summary["arrival_icao"] = arrival

    # ---- routes ------------------------------------------------------------------------------------
    route_of = np.full(nf, "", dtype=object)
    entry = np.full(nf, -1, dtype=np.int64)
    ref_dist, ref_height = np.full(nf, np.nan), np.full(nf, np.nan)
    arrives_any, departs_any = np.zeros(nf, dtype=bool), np.zeros(nf, dtype=bool)
    crosses_any, near_any = np.zeros(nf, dtype=bool), np.zeros(nf, dtype=bool)
    for r in sorted(routes, key=lambda r: r.origin is None):
        arrives, dist, height = landed_at[r.destination.icao]
        departs = (np.ones(nf, dtype=bool) if r.origin is None else
                   haversine_m(lon[first], lat[first], r.origin.lon_deg, r.origin.lat_deg) <= r.origin_radius_m)
        inside = np.asarray(r.bbox.contains(lon, lat), dtype=bool)
        # Index of the first in-box point of each flight (or past the end if none).
        pos = np.where(inside, np.arange(len(lon)), len(lon))
        first_in = np.minimum.reduceat(pos, first)
        crosses = first_in <= last
        ok = (status == "") & (route_of == "") & arrives & departs & crosses
        route_of[ok], entry[ok] = r.name, first_in[ok]
        ref_dist[ok], ref_height[ok] = dist[ok], height[ok]
        arrives_any |= arrives
        departs_any |= departs & (r.origin is not None)
        crosses_any |= crosses
        near_any |= ~arrives & (dist <= cfg.near_destination_m)
    unmatched = (status == "") & (route_of == "")
    status[unmatched & arrives_any & ~crosses_any] = "outside_bbox"
    status[unmatched & arrives_any & crosses_any] = "not_from_route_origin"
    status[unmatched & ~arrives_any & near_any & ~elsewhere] = "near_destination"
    near_any &= ~elsewhere  # landed at a neighbouring aerodrome: other traffic
    status[unmatched & ~arrives_any & ~near_any & departs_any] = "incomplete_arrival"
    status[unmatched & ~arrives_any & ~near_any & ~departs_any] = "other_traffic"
    status[status == ""] = "kept"
    summary["route"] = route_of
    summary["status"] = status
    _reference_measures(summary, final, landed_at, routes, ref_dist, ref_height)
    summary = summary[list(SUMMARY_COLUMNS)]
    reasons = Counter(s for s in status if s != "kept")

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
    roll = ground_roll(out, cfg)
    trimmed = Counter({"frozen_tail": seg.attrs.get("frozen_tail_points", 0), "ground_roll": int(roll.sum())})
    out = out.loc[~roll].reset_index(drop=True)
    return FlightSelection(points=out, summary=summary, rejections=reasons, trimmed_points=trimmed,
                           repaired_points=rep.counts())


def ground_roll(points: pd.DataFrame, cfg: IngestConfig) -> np.ndarray:
    """Points of a landing's roll-out that the feed reported airborne: after the first point of the trailing
    ground-level run (altitude within ``ground_roll_alt_m`` of the final altitude) whose ground speed has
    fallen below ``ground_roll_speed_ratio`` × the approach speed just before that run. A flight whose feed
    flags touchdown ends at its flare, keeps every point, and so does one whose speed does not drop."""
    n = len(points)
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    fid = points["flight_id"].to_numpy()
    t = points["time_s"].to_numpy(dtype=np.float64)
    alt = points["alt_m"].to_numpy(dtype=np.float64)
    gs = points["gs_mps"].to_numpy(dtype=np.float64)
    starts = np.flatnonzero(group_starts(fid))
    seg = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, n)))
    gs = np.where(np.isfinite(gs), gs, _point_speed_mps(seg, t, points["lon_deg"].to_numpy(dtype=np.float64),
                                                         points["lat_deg"].to_numpy(dtype=np.float64)))
    idx = np.arange(n)
    ends = np.append(starts[1:], n) - 1
    ok = np.isfinite(alt)
    final_alt = (pd.DataFrame({"seg": seg[ok], "alt": alt[ok]}).groupby("seg").tail(3).groupby("seg")["alt"]
                 .median().reindex(range(len(starts))).to_numpy())
    with np.errstate(invalid="ignore"):
        high = alt > final_alt[seg] + cfg.ground_roll_alt_m  # missing altitudes (surface messages) are not high
    last_high = np.maximum.reduceat(np.where(high, idx, -1), starts)
    g0 = np.maximum(last_high + 1, starts)  # first point of the trailing ground-level run
    t_g0 = t[np.minimum(g0, ends)]
    before = (t >= t_g0[seg] - 60.0) & (t < t_g0[seg] - 5.0)
    ref = pd.Series(np.where(before, gs, np.nan)).groupby(seg).median().to_numpy()
    with np.errstate(invalid="ignore"):
        slow = (idx >= g0[seg]) & (gs < cfg.ground_roll_speed_ratio * ref[seg])
    first_slow = np.minimum.reduceat(np.where(slow, idx, n), starts)
    return idx > first_slow[seg]


def _reference_measures(summary, final: _Final, landed_at, routes, ref_dist, ref_height) -> None:
    """Fill the ``last_*``/``final_*`` columns: against the route's destination (route flights), else the
    airport landed at, else the nearest route destination."""
    dist, height = ref_dist.copy(), ref_height.copy()
    arrival = summary["arrival_icao"].to_numpy()
    for code, (_, d_ap, h_ap) in landed_at.items():
        use = ~np.isfinite(dist) & (arrival == code)
        dist[use], height[use] = d_ap[use], h_ap[use]
    best = np.full(len(dist), np.inf)
    fill_d, fill_h = np.full(len(dist), np.nan), np.full(len(dist), np.nan)
    for r in routes:
        d_ap, h_ap = landed_at[r.destination.icao][1:]
        hit = d_ap < best
        fill_d[hit], fill_h[hit], best[hit] = d_ap[hit], h_ap[hit], d_ap[hit]
    missing = ~np.isfinite(dist)
    dist[missing], height[missing] = fill_d[missing], fill_h[missing]
    summary["last_dist_to_arp_m"] = dist
    summary["last_height_above_field_m"] = height
    summary["final_descent_m"] = final.descent_m
    summary["final_course_deg"] = final.course_deg
    summary["final_turn_deg"] = final.turn_deg
