"""Arrivals into LEMD from several origins through Madrid's arrival streams (``WorldSpec(origin="any")``).

Three streams, each with its entry fix (published positions): from the north-east over RBO
(the Barcelona corridor, also Paris and London), from the east over CJN (the Balearics, Valencia, Italy,
Marseille) and from the west over NVS (Portugal, Galicia). Which runway of a pair a stream uses follows the
spotting-guide rule: traffic from the east lands on the eastern runway of the pair (18L South, 32R North),
traffic from the west on the western one (18R South, 32L North). The paths between the entry fix and the
final are assumptions shaped like the real patterns (a straight-in from the north in South flow; a base turn
south-east of the field onto the 322° final in North flow).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.synth.geo import lemd_touchdown, offset, to_xy, xy_of
from pipeline.synth.kinematics import Plan
from pipeline.synth.metar_synth import Reports, state_at
from pipeline.synth.plans import (
    AIRLINES,
    FAR,
    FLEET,
    TERMINAL_RADIUS_KM,
    Fleet,
    FlightMeta,
    _choice,
    _clip_start_to_coverage,
    _great_circle_points,
    lebl_lemd_plan,
    lemd_star,
    to_xy_latlon,
)

STREAMS: dict[str, dict] = {
    "NE": dict(entry="RBO", origins=("LEBL", "LEBL", "LFPG", "EGLL", "LEBB"), runway={"South": "18L", "North": "32R"}),
    "E": dict(entry="CJN", origins=("LEPA", "LEVC", "LIRF", "LFML", "LEAL"), runway={"South": "18L", "North": "32R"}),
    "W": dict(entry="NVS", origins=("LPPT", "LEST", "LPPR"), runway={"South": "18R", "North": "32L"}),
}
STREAM_SHARES = (("NE", 0.4), ("E", 0.3), ("W", 0.3))
ANY_ORIGIN_BBOX = dict(lon_min=-5.0, lon_max=-1.5, lat_min=39.5, lat_max=41.6)
"""The box of the any-origin route the world writes: the three streams from their entry into it."""
FAR_EXTRA = {"LPPR": (41.248, -8.681)}
ASSIGN_LEAD_S = {"LEBL": 45 * 60.0, "other": 30 * 60.0}
"""The configuration is the one in force when the flight reaches the arrival fixes (first seen + this)."""


def _star_to(rng, points_lonlat: list[tuple[float, float]], runway: str, layout: str, fin_km: tuple[float, float],
             join_side_km: float | None = None) -> tuple[list, list, int, float, float]:
    """Entry fix and intermediate points (lon, lat, jittered), then the final of ``runway`` and the roll-out."""
    td, course, elev = lemd_touchdown(runway, layout)
    fin = rng.uniform(*fin_km)
    f = offset(td, course + 180.0, fin)
    pts = [np.array(to_xy(lo, la)) + rng.normal(0.0, 0.8, 2) * (i > 0) for i, (lo, la) in enumerate(points_lonlat)]
    if join_side_km is not None:  # join the centreline at 30-45° some km before the final point
        pts.append(offset(f, course + 180.0, rng.uniform(5.0, 9.0)) + np.array([join_side_km * rng.uniform(0.6, 1.2), 0.0]))
    pts += [f, td, offset(td, course, 1.6)]
    radii = [TERMINAL_RADIUS_KM * 1.5] * (len(pts) - 3) + [TERMINAL_RADIUS_KM * 1.5, 0.0, 0.0]
    return pts, radii, len(pts) - 2, fin, elev


def stream_star(rng, stream: str, config: str, layout: str) -> tuple[list, list, int, float, float]:
    """Points, radii, touchdown index, final length (km) and touchdown elevation (ft) from the entry fix."""
    runway = STREAMS[stream]["runway"][config]
    if stream == "NE":
        pts, radii, td_rel, fin, _, elev = lemd_star(rng, config, False, layout)
        return pts, radii, td_rel, fin, elev
    if stream == "E":
        if config == "South":
            return _star_to(rng, [(-2.545, 40.372), (-3.00, 40.66)], runway, layout, (17.0, 25.0), join_side_km=5.0)
        return _star_to(rng, [(-2.545, 40.372), (-3.27, 40.27)], runway, layout, (17.0, 22.0))
    if config == "South":
        return _star_to(rng, [(-4.249, 40.369), (-3.98, 40.64)], runway, layout, (17.0, 25.0), join_side_km=-5.0)
    return _star_to(rng, [(-4.249, 40.369), (-3.82, 40.23), (-3.52, 40.21)], runway, layout, (17.0, 22.0))


def arrival_plan(rng, meta: FlightMeta, layout: str) -> Plan:
    """An arrival of the any-origin world: the shuttle plan from LEBL, else first seen at the edge of
    coverage on the great circle to the stream's entry fix (or taking off inside coverage)."""
    stream = meta.extra["stream"]
    if meta.origin == "LEBL":
        return lebl_lemd_plan(rng, meta, layout)
    org = FAR.get(meta.origin) or FAR_EXTRA[meta.origin]
    entry = xy_of(STREAMS[stream]["entry"])
    first = _great_circle_points(org, tuple(reversed(to_xy_latlon(entry))), 6)[:-1]
    pts, before = _clip_start_to_coverage(first, org)
    star, star_r, td_rel, fin, elev = stream_star(rng, stream, meta.config, layout)
    meta.runway = STREAMS[stream]["runway"][meta.config]
    pts = pts + star
    pts = [p for i, p in enumerate(pts) if i == 0 or np.linalg.norm(p - pts[i - 1]) > 1e-6]
    n_pre = len(pts) - len(star)
    alt0 = float(np.clip(9000.0 + 120.0 * before, 9000.0, 34000.0)) if before > 0 else 0.0
    return Plan(flight_id=meta.flight_id, waypoints_xy=np.array(pts), radii_km=np.array([8.0] * n_pre + star_r),
                t_start_s=meta.t_start_s, cruise_ft=float(rng.choice([30000, 32000, 34000, 36000])),
                mach=rng.uniform(0.74, 0.79), climb_factor=rng.uniform(0.85, 1.15), desc_factor=rng.uniform(0.9, 1.1),
                start_alt_ft=alt0, landing_elev_ft=elev, touchdown_vertex=n_pre + td_rel, final_km=fin,
                star_fix_vertex=n_pre, vapp_kt=rng.uniform(128, 145))


def build_arrivals(rng: np.random.Generator, times_s: np.ndarray, lemd: Reports, lemd_state, lebl: Reports,
                   lebl_state) -> tuple[list[FlightMeta], dict[str, str | None]]:
    """One arrival per time: a stream, an origin on it, an airline and aircraft, the configuration in force."""
    fleets = {a: Fleet(rng, 0x340000 + 0x1000 * k, 14) for k, (a, _) in enumerate(AIRLINES)}
    foreign = Fleet(rng, 0x400000, 120)
    metas: list[FlightMeta] = []
    prev_cs: dict[str, str | None] = {}
    for k, t in enumerate(times_s):
        stream = _choice(rng, STREAM_SHARES)
        origins = STREAMS[stream]["origins"]
        origin = origins[int(rng.integers(0, len(origins)))]
        if origin == "LEBL":
            airline = _choice(rng, AIRLINES)
            fl = fleets[airline]
        else:
            airline = ("IBE", "VLG", "AEA", "RYR", "EZY", "TAP", "AFR", "BAW", "ITY")[int(rng.integers(0, 9))]
            fl = foreign
        tail = fl.take(t, 4 * 3600.0)
        cs = f"{airline}{int(rng.integers(100, 9999)):d}"
        t_assign = t + ASSIGN_LEAD_S["LEBL" if origin == "LEBL" else "other"]
        meta = FlightMeta(
            flight_id=f"A{pd.Timestamp(t, unit='s', tz='UTC'):%Y%m%d}-{k:04d}", kind="lemd_arrival",
            icao24=fl.codes[tail], callsign=cs, aircraft_type=_choice(rng, FLEET), origin=origin, destination="LEMD",
            t_start_s=float(t), config="South" if state_at(lemd, lemd_state, t_assign) else "North",
            lebl_config="East" if state_at(lebl, lebl_state, t) else "West",
        )
        meta.extra["stream"] = stream
        meta.extra["squawk"] = "".join(str(d) for d in rng.integers(0, 8, 4))
        prev_cs[meta.flight_id] = fl.last_callsign[tail]
        fl.last_callsign[tail] = cs
        metas.append(meta)
    return metas, prev_cs
