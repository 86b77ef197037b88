"""Who flies when and where: the LEBL→LEMD schedule, the other traffic, and each flight's lateral plan.

LEBL→LEMD: LEBL SID by configuration (West 25L / East 07R, the latter turning north,
sometimes beyond the box's 41.4 N edge), the UN870 corridor to RBO with per-flight shortcuts and offsets, then
the LEMD pattern of the configuration in use: South = RBO → 18L centreline → straight in; North = RBO → east
downwind (lon ≈ −3.30) → base near PDT → 32R final (322°). Controller variability: downwind extension,
intercept distance, occasional holding at RBO.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.synth.geo import POINTS, RUNWAYS, UN870, lemd_touchdown, offset, to_xy, xy_of
from pipeline.synth.kinematics import Plan

FLEET = (("A320", 0.55), ("A321", 0.20), ("A319", 0.15), ("B738", 0.05), ("E190", 0.05))
AIRLINES = (("IBE", 0.45), ("VLG", 0.40), ("AEA", 0.15))
BANKS_UTC_H = np.array([5.3, 6.5, 7.75, 9.25, 10.75, 12.25, 13.75, 15.25, 16.5, 17.75, 19.0, 20.0])
ROUTE_WAYPOINT_RADIUS_KM = 9.0
TERMINAL_RADIUS_KM = 2.2


@dataclass
class FlightMeta:
    flight_id: str
    kind: str
    """lebl_lemd | lebl_other | other_lemd | lemd_lebl | overflight"""
    icao24: str
    callsign: str
    aircraft_type: str
    origin: str
    destination: str
    t_start_s: float
    config: str = ""
    """LEMD arrival configuration North/South ('' when not landing at LEMD)."""
    runway: str = ""
    """LEMD landing runway ('' when not landing at LEMD); set by the plan."""
    lebl_config: str = ""
    holding: bool = False
    shortcut: bool = False
    extra: dict = field(default_factory=dict)


def _choice(rng, table):
    names, p = zip(*table, strict=False)
    return names[int(rng.choice(len(names), p=np.array(p) / sum(p)))]


def lebl_lemd_departures(rng: np.random.Generator, start_s: float, n_days: int, total: int) -> np.ndarray:
    """Take-off-roll start times in schedule-like banks (06–22 local = 04–20 UTC in April)."""
    per_day = rng.multinomial(total, np.full(n_days, 1.0 / n_days))
    times = []
    for d, n in enumerate(per_day):
        slots = rng.choice(BANKS_UTC_H.size, size=n, replace=True)
        h = np.clip(BANKS_UTC_H[slots] + rng.normal(0.0, 0.35, n), 5.0, 20.3)
        t = np.sort(start_s + d * 86400.0 + np.round(h * 3600.0 / 60.0) * 60.0)
        for i in range(1, t.size):  # at least 3 min between shuttle departures
            t[i] = max(t[i], t[i - 1] + 180.0)
        times.append(t)
    return np.concatenate(times) if times else np.zeros(0)


class Fleet:
    """Aircraft (icao24) rotate through the schedule; a tail is reused after a turnaround."""

    def __init__(self, rng: np.random.Generator, prefix: int, n: int):
        self.codes = [f"{c:06x}" for c in (prefix + rng.choice(0xFFFF, size=n, replace=False))]
        self.free_at = np.zeros(n)
        self.last_callsign: list[str | None] = [None] * n
        self.rng = rng

    def take(self, t_s: float, busy_s: float) -> int:
        ok = np.flatnonzero(self.free_at <= t_s)
        i = int(self.rng.choice(ok)) if ok.size else int(np.argmin(self.free_at))
        self.free_at[i] = t_s + busy_s
        return i


def _jitter(rng, p_xy, sigma_km):
    return p_xy + rng.normal(0.0, sigma_km, 2)


def lebl_sid(rng, config: str) -> tuple[list, list, float]:
    """Departure waypoints from the start of the take-off roll; returns (points, radii, elev_ft)."""
    if config == "West":
        rw = RUNWAYS["LEBL_25L"]
        p0 = np.array(to_xy(rw["pt"][1], rw["pt"][0]))
        pts = [p0, offset(p0, rw["course"], 3.0), offset(p0, rw["course"], rng.uniform(9.0, 13.0))]
        return pts, [0.0, 0.0, 3.5], rw["elev_ft"]
    rw = RUNWAYS["LEBL_07R"]
    p0 = np.array(to_xy(rw["pt"][1], rw["pt"][0]))
    out = offset(p0, rw["course"], rng.uniform(8.0, 11.0))
    north = np.array(to_xy(2.05 + rng.uniform(-0.08, 0.08), rng.uniform(41.36, 41.50)))  # turn north (SLL side)
    west = np.array(to_xy(1.55, 41.33 + rng.uniform(-0.05, 0.08)))
    return [p0, offset(p0, rw["course"], 3.0), out, north, west], [0.0, 0.0, 3.0, 4.0, 6.0], rw["elev_ft"]


def lemd_star(rng, config: str, hold: bool, layout: str = "lemd") -> tuple[list, list, int, int, tuple | None, float]:
    """From RBO to the end of the roll-out (South: 18L, North: 32R). Returns points, radii, touchdown index
    relative to the first point, final length, hold vertices and touchdown elevation."""
    rbo = xy_of("RBO")
    pts, radii = [rbo], [TERMINAL_RADIUS_KM * 1.5]
    hold_v = None
    if hold:
        d_in = np.array([-0.95, -0.31])  # inbound ≈ 252°, right-hand racetrack of 1-min legs
        n_r = np.array([-d_in[1], d_in[0]]) * -1.0
        leg, r = 6.5, 2.2
        loop = [rbo + d_in * r, rbo + d_in * r + n_r * 2 * r, rbo - d_in * leg + n_r * 2 * r, rbo - d_in * leg, rbo]
        pts += loop
        radii += [r] * len(loop)
        hold_v = (0, len(pts) - 1)
    if config == "South":
        td, course, elev = lemd_touchdown("18L", layout)
        rw = dict(course=course, elev_ft=elev)
        fin = rng.uniform(17.0, 25.0)
        f = offset(td, rw["course"] + 180.0, fin)
        # intercept the 18L centreline from the north-east at ~30-45° (no 90° turn onto the final)
        join = offset(f, rw["course"] + 180.0, rng.uniform(5.0, 9.0)) + np.array([rng.uniform(3.0, 6.0), 0.0])
        pts += [join, f, td, offset(td, rw["course"], 1.6)]
        radii += [TERMINAL_RADIUS_KM * 1.5, TERMINAL_RADIUS_KM * 1.5, 0.0, 0.0]
    else:
        td, course, elev = lemd_touchdown("32R", layout)
        rw = dict(course=course, elev_ft=elev)
        fin = rng.uniform(17.0, 22.0)
        f = offset(td, rw["course"] + 180.0, fin)
        ext = rng.uniform(0.0, 9.0)  # downwind extension ("trombone") by the controller
        lon_dw = -3.30 + rng.normal(0.0, 0.02)
        d1 = np.array(to_xy(lon_dw, 40.62 + rng.normal(0, 0.02)))
        d2 = np.array(to_xy(lon_dw + 0.01, 40.33)) + np.array([0.0, -ext])
        base = np.array(to_xy(-3.33, 40.255)) + np.array([rng.normal(0, 0.8), -ext])
        pts += [d1, d2, base, f, td, offset(td, rw["course"], 1.6)]
        radii += [TERMINAL_RADIUS_KM, TERMINAL_RADIUS_KM, TERMINAL_RADIUS_KM, TERMINAL_RADIUS_KM, 0.0, 0.0]
    return pts, radii, len(pts) - 2, fin, hold_v, rw["elev_ft"]


def lebl_lemd_plan(rng, meta: FlightMeta, layout: str = "lemd") -> Plan:
    sid, sid_r, elev_dep = lebl_sid(rng, meta.lebl_config)
    names = list(UN870[:-1])
    if rng.random() < 0.35:  # shortcut: direct to a later fix
        k0 = int(rng.integers(0, 4))
        k1 = int(rng.integers(k0 + 2, k0 + 5))
        names = names[:k0] + names[k1:]
        meta.shortcut = True
    lateral = rng.normal(0.0, 1.5)
    enroute = [xy_of(n) + np.array([0.0, lateral]) + rng.normal(0, 0.6, 2) for n in names]
    star, star_r, td_rel, fin, hold_v, elev_arr = lemd_star(rng, meta.config, meta.holding, layout)
    meta.runway = "18L" if meta.config == "South" else "32R"
    pts = sid + enroute + star
    radii = sid_r + [ROUTE_WAYPOINT_RADIUS_KM] * len(enroute) + star_r
    base = len(sid) + len(enroute)
    return Plan(
        flight_id=meta.flight_id, waypoints_xy=np.array(pts), radii_km=np.array(radii), t_start_s=meta.t_start_s,
        cruise_ft=float(rng.choice([30000, 32000, 34000, 36000], p=[0.15, 0.25, 0.40, 0.20])),
        mach=rng.uniform(0.73, 0.77), climb_ias_kt=rng.uniform(260, 290), desc_ias_kt=rng.uniform(250, 280),
        climb_factor=rng.uniform(0.88, 1.12) * (0.93 if meta.aircraft_type == "A321" else 1.0),
        desc_factor=rng.uniform(0.9, 1.1), takeoff_elev_ft=elev_dep, landing_elev_ft=elev_arr,
        touchdown_vertex=base + td_rel, final_km=fin, star_fix_vertex=base,
        hold_vertices=(base + hold_v[0], base + hold_v[1]) if hold_v else None, vapp_kt=rng.uniform(128, 145),
    )


# ---- other traffic ------------------------------------------------------------------------------
FAR = {  # (lat, lon) of far origins/destinations (airport reference points, rounded)
    "LEMG": (36.675, -4.499), "LPPT": (38.781, -9.136), "LEAL": (38.282, -0.558), "LEPA": (39.552, 2.739),
    "LEVC": (39.489, -0.482), "LEZG": (41.666, -1.042), "LFPG": (49.010, 2.548), "EGLL": (51.470, -0.454),
    "LIRF": (41.800, 12.239), "LEBB": (43.301, -2.911), "LEST": (42.896, -8.415), "LFML": (43.437, 5.215),
}


def _great_circle_points(a_latlon, b_latlon, n):
    lat = np.linspace(a_latlon[0], b_latlon[0], n)
    lon = np.linspace(a_latlon[1], b_latlon[1], n)
    return [np.array(to_xy(lo, la)) for la, lo in zip(lat, lon, strict=False)]


def _dist_km(a_xy, b_latlon):
    return float(np.linalg.norm(np.asarray(to_xy(b_latlon[1], b_latlon[0])) - a_xy))


def other_plan(rng, meta: FlightMeta, layout: str = "lemd") -> Plan:
    """Simple plans for traffic that ingest must filter out."""
    fl_even = float(rng.choice([30000, 32000, 34000, 36000, 38000]))
    fl_odd = float(rng.choice([31000, 33000, 35000, 37000]))
    common = dict(flight_id=meta.flight_id, t_start_s=meta.t_start_s, mach=rng.uniform(0.76, 0.8),
                  climb_factor=rng.uniform(0.85, 1.15), desc_factor=rng.uniform(0.9, 1.1))
    if meta.kind == "lebl_other":
        sid, sid_r, elev = lebl_sid(rng, meta.lebl_config)
        dest = FAR[meta.destination]
        mid = np.array(to_xy(1.0, 40.9 + rng.normal(0, 0.2))) if dest[1] < 1.0 else np.array(to_xy(2.6, 40.6))
        pts = sid + [mid] + _great_circle_points(tuple(reversed(to_xy_latlon(mid))), dest, 6)[1:]
        # stop the plan at the edge of coverage; the rest of the trip is "beyond"
        pts, beyond = _clip_to_coverage(pts, dest)
        return Plan(waypoints_xy=np.array(pts), radii_km=np.array(sid_r + [8.0] * (len(pts) - len(sid))),
                    cruise_ft=fl_even if dest[1] < 1.0 else fl_odd, takeoff_elev_ft=elev, beyond_end_km=beyond,
                    end_alt_ft=0.0, **common)
    if meta.kind == "other_lemd":
        org = FAR[meta.origin]
        star, star_r, td_rel, fin, hold_v, elev = lemd_star(rng, meta.config, False, layout)
        meta.runway = "18L" if meta.config == "South" else "32R"
        entry = xy_of("CJN") if org[0] < 40.6 else xy_of("RBO")
        first = _great_circle_points(org, tuple(reversed(to_xy_latlon(entry))), 6)[:-1]
        pts, before = _clip_start_to_coverage(first, org)
        pts = pts + ([entry] if entry is not star[0] else []) + star
        pts = [p for i, p in enumerate(pts) if i == 0 or np.linalg.norm(p - pts[i - 1]) > 1e-6]
        n_pre = len(pts) - len(star)
        alt0 = float(np.clip(9000.0 + 120.0 * before, 9000.0, 34000.0)) if before > 0 else 0.0
        return Plan(waypoints_xy=np.array(pts), radii_km=np.array([8.0] * n_pre + star_r), cruise_ft=fl_even,
                    start_alt_ft=alt0, landing_elev_ft=elev, touchdown_vertex=n_pre + td_rel, final_km=fin,
                    star_fix_vertex=n_pre, **common)
    if meta.kind == "lemd_lebl":
        rw = RUNWAYS["LEMD_36L" if meta.config == "North" else "LEMD_14L"]
        p0 = np.array(to_xy(rw["pt"][1], rw["pt"][0]))
        climb = [p0, offset(p0, rw["course"], 3.0), offset(p0, rw["course"], 12.0)]
        corridor = [np.array(to_xy(lo, la + 0.15)) for la, lo in (POINTS[n] for n in ("SEGRE", "PISUS", "PONEN", "VILAR", "BISES"))]
        if meta.lebl_config == "West":  # land 25R from the east, over the sea
            td = np.array(to_xy(2.1000, 41.3010))
            app = [np.array(to_xy(1.2, 41.15)), np.array(to_xy(2.9, 41.05)), offset(td, 65.5, 20.0)]
            course = 245.5
        else:
            td = np.array(to_xy(2.0600, 41.2880))
            app = [offset(td, 245.5, 20.0)]
            course = 65.5
        pts = climb + corridor + app + [td, offset(td, course, 1.6)]
        radii = [0.0, 0.0, 3.0] + [9.0] * len(corridor) + [4.0] * len(app) + [0.0, 0.0]
        return Plan(waypoints_xy=np.array(pts), radii_km=np.array(radii), cruise_ft=fl_odd,
                    takeoff_elev_ft=rw["elev_ft"], landing_elev_ft=14.0, touchdown_vertex=len(pts) - 2,
                    final_km=18.5, star_fix_vertex=len(pts) - 4, **common)
    # overflight: from one far airport to another, seen only while inside coverage
    a, b = FAR[meta.origin], FAR[meta.destination]
    line = _great_circle_points(a, b, 40)
    pts, before = _clip_start_to_coverage(line, a)
    pts, beyond = _clip_to_coverage(pts, b)
    cruise = fl_odd if b[1] > a[1] else fl_even
    return Plan(waypoints_xy=np.array(pts), radii_km=np.full(len(pts), 10.0), cruise_ft=cruise,
                start_alt_ft=cruise, beyond_end_km=max(beyond, 250.0), end_alt_ft=0.0, **common)


COVERAGE = dict(lon_min=-5.2, lon_max=4.2, lat_min=39.2, lat_max=42.4)
"""Region the surveillance feed covers (wider than the paper's box, so tracks leave and re-enter it)."""


def to_xy_latlon(p_xy):
    from pipeline.synth.geo import to_lonlat

    lon, lat = to_lonlat(p_xy[0], p_xy[1])
    return float(lon), float(lat)


def _inside(p_xy, margin=0.3):
    lon, lat = to_xy_latlon(p_xy)
    c = COVERAGE
    return c["lon_min"] - margin <= lon <= c["lon_max"] + margin and c["lat_min"] - margin <= lat <= c["lat_max"] + margin


def _clip_to_coverage(pts, dest_latlon):
    keep = [pts[0]]
    for p in pts[1:]:
        keep.append(p)
        if not _inside(p):
            break
    return keep, _dist_km(keep[-1], dest_latlon)


def _clip_start_to_coverage(pts, org_latlon):
    i = 0
    while i < len(pts) - 2 and not _inside(pts[i + 1]):
        i += 1
    return pts[i:], _dist_km(pts[i], org_latlon)
