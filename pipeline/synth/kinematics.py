"""Airliner kinematics along a lateral path: A320-family climb/cruise/descent, speed schedule, wind.

Vertical profile (A320-family): climb gradient falling with altitude (≈100 NM to FL340), cruise at an
even westbound level, descent ≈3 NM per 1000 ft above FL100, a level deceleration segment at FL100,
≈110 ft/km on the intermediate approach and the 3° glide (171.7 ft/km) on the last 10 NM.
Speeds: 250 kt below FL100, 220 kt at the arrival fixes, 180 kt on base/intercept, 160 kt to 4 NM,
Vapp ≈ 135 kt. Ground speed = true airspeed + the wind of the synthetic field along track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.synth.atmosphere import KT, SynopticWeather
from pipeline.synth.geo import fillet_path, to_lonlat
from pipeline.weather.isa import alt_m_from_pressure_hpa

FT = 0.3048
DS_KM = 0.3
LIFTOFF_KM = 1.8
ROLLOUT_KM = 1.6

# climb gradient (ft per km of path) vs altitude (ft)
_CLIMB_H = np.array([0.0, 5000.0, 9999.0, 10000.0, 11000.0, 11001.0, 15000.0, 20000.0, 25000.0, 30000.0, 36000.0, 41000.0])
_CLIMB_G = np.array([400.0, 360.0, 320.0, 170.0, 170.0, 220.0, 220.0, 180.0, 150.0, 115.0, 80.0, 60.0])


def _climb_table(factor: float):
    h = np.linspace(0.0, 41000.0, 821)
    g = np.interp(h, _CLIMB_H, _CLIMB_G) * factor
    s = np.r_[0.0, np.cumsum(np.diff(h) / (0.5 * (g[1:] + g[:-1])))]
    return s, h  # distance (km) to climb from 0 ft to h


@dataclass
class Plan:
    """Everything that defines one flight's truth trajectory."""

    flight_id: str
    waypoints_xy: np.ndarray
    radii_km: np.ndarray
    t_start_s: float
    cruise_ft: float
    mach: float = 0.78
    climb_ias_kt: float = 290.0
    desc_ias_kt: float = 285.0
    climb_factor: float = 1.0
    desc_factor: float = 1.0
    takeoff_elev_ft: float | None = None
    """Set when the first waypoint is the start of a take-off roll."""
    landing_elev_ft: float | None = None
    """Set when the flight ends with a landing at waypoint ``touchdown_vertex`` plus a roll-out."""
    touchdown_vertex: int = -2
    final_km: float = 18.52
    star_fix_vertex: int | None = None
    """Vertex of the arrival fix from which 220 kt applies (RBO/CJN)."""
    start_alt_ft: float = 0.0
    """For flights first seen airborne (no take-off): altitude at the first waypoint."""
    beyond_end_km: float = 0.0
    """For flights leaving the area airborne: remaining distance to their (far) destination."""
    end_alt_ft: float = 2000.0
    hold_vertices: tuple[int, int] | None = None
    vapp_kt: float = 135.0


@dataclass
class Geometry:
    plan: Plan
    x_km: np.ndarray
    y_km: np.ndarray
    s_km: np.ndarray
    alt_ft: np.ndarray
    tas_mps: np.ndarray
    on_ground: np.ndarray
    ground_speed_mps: np.ndarray  # NaN where airborne (wind decides)
    track_deg: np.ndarray
    s_liftoff_km: float
    s_touchdown_km: float


def _cas_to_tas(cas_kt, alt_ft):
    # density ratio from the ISA troposphere; compressibility is a few % and is ignored
    h_m = np.minimum(alt_ft * FT, 11000.0)
    sigma = (1 - 0.0065 * h_m / 288.15) ** 4.2559
    strat = np.exp(-(np.maximum(alt_ft * FT, 11000.0) - 11000.0) / 6341.6)
    return cas_kt * KT / np.sqrt(sigma * strat)


def _mach_to_tas(mach, alt_ft):
    t = 288.15 - 0.0065 * np.minimum(alt_ft * FT, 11000.0)
    return mach * np.sqrt(1.4 * 287.05 * t)


def _smooth(x, n):
    if n <= 1 or x.size < n:
        return x
    k = np.ones(n) / n
    pad = np.r_[np.full(n // 2, x[0]), x, np.full(n - 1 - n // 2, x[-1])]
    return np.convolve(pad, k, mode="valid")


def build_geometry(plan: Plan) -> Geometry:
    path, marks = fillet_path(plan.waypoints_xy, plan.radii_km, DS_KM)
    seg = np.diff(path, axis=0)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))]
    track = np.degrees(np.arctan2(seg[:, 0], seg[:, 1])) % 360.0
    track = np.r_[track, track[-1]]
    total = s[-1]
    # effective distance: a holding pattern adds path but no progress in the vertical profile
    s_eff = s.copy()
    if plan.hold_vertices is not None:
        h0, h1 = marks[plan.hold_vertices[0]], marks[plan.hold_vertices[1]]
        s_eff = s - np.clip(s - h0, 0.0, h1 - h0)
    s_td = marks[plan.touchdown_vertex] if plan.landing_elev_ft is not None else total
    s_td_eff = np.interp(s_td, s, s_eff)
    d_eff = s_td_eff - s_eff + plan.beyond_end_km  # distance to go (km)
    # ---- vertical profile ----------------------------------------------------------------------
    c_s, c_h = _climb_table(plan.climb_factor)
    if plan.takeoff_elev_ft is not None:
        s_lift = LIFTOFF_KM
        h0 = plan.takeoff_elev_ft
        s_air = s_eff - s_lift
        h_climb = np.where(s_air <= 0, h0, h0 + np.interp(s_air, c_s, c_h))
    else:
        s_lift = -1.0
        s0 = np.interp(plan.start_alt_ft, c_h, c_s)
        h_climb = np.interp(s_eff + s0, c_s, c_h)
    h_elev = plan.landing_elev_ft if plan.landing_elev_ft is not None else plan.end_alt_ft
    f = plan.desc_factor
    fin = plan.final_km
    h_fin = h_elev + 171.7 * fin
    d_10k = fin + max(0.0, 10000.0 - h_fin) / (110.0 * f)
    h_desc = np.where(
        d_eff <= fin, h_elev + 171.7 * np.maximum(d_eff, 0.0),
        np.where(d_eff <= d_10k, h_fin + 110.0 * f * (d_eff - fin),
                 np.where(d_eff <= d_10k + 8.0, max(10000.0, h_fin), max(10000.0, h_fin) + 175.0 * f * (d_eff - d_10k - 8.0))))
    if plan.landing_elev_ft is not None:
        h_desc = np.where(s > s_td, h_elev, h_desc)
    alt = np.minimum(np.minimum(h_climb, h_desc), plan.cruise_ft)
    climbing = (h_climb <= h_desc) & (h_climb < plan.cruise_ft)
    # ---- speed schedule --------------------------------------------------------------------------
    agl = alt - (plan.takeoff_elev_ft or 0.0)
    ias_climb = np.where(alt < 10000.0, 150.0 + 100.0 * np.clip(agl / 3000.0, 0, 1), plan.climb_ias_kt)
    if plan.takeoff_elev_ft is None:
        ias_climb = np.where(alt < 10000.0, 250.0, plan.climb_ias_kt)
    d_star = (s_td_eff - np.interp(marks[plan.star_fix_vertex], s, s_eff)) if plan.star_fix_vertex is not None else 55.0
    ias_desc = np.where(alt > 10000.0 + 1.0, plan.desc_ias_kt, 250.0)
    ias_desc = np.where(d_eff <= d_star, np.minimum(ias_desc, 220.0), ias_desc)
    ias_desc = np.where(d_eff <= fin + 12.0, np.minimum(ias_desc, 190.0), ias_desc)
    ias_desc = np.where(d_eff <= fin + 4.0, np.minimum(ias_desc, 175.0), ias_desc)
    ias_desc = np.where(d_eff <= 7.4, 160.0 - (160.0 - plan.vapp_kt) * (1 - np.clip(d_eff, 0, 7.4) / 7.4), ias_desc)
    ias = np.where(climbing, ias_climb, ias_desc)
    tas = np.minimum(_cas_to_tas(ias, alt), _mach_to_tas(plan.mach, alt))
    tas = _smooth(tas, 15)
    # ---- ground segments -----------------------------------------------------------------------
    on_ground = np.zeros(s.shape, dtype=bool)
    gspd = np.full(s.shape, np.nan)
    if plan.takeoff_elev_ft is not None:
        roll = s <= s_lift
        on_ground |= roll
        v_rot = 150.0 * KT
        gspd[roll] = np.maximum(6.0, v_rot * np.sqrt(np.clip(s[roll] / s_lift, 0, 1)))
    if plan.landing_elev_ft is not None:
        roll = s >= s_td
        on_ground |= roll
        v_app = plan.vapp_kt * KT
        frac = np.clip((s[roll] - s_td) / max(total - s_td, 1e-3), 0, 1)
        gspd[roll] = np.sqrt(np.maximum(v_app**2 * (1 - frac) + (20 * KT) ** 2 * frac, 25.0))
    return Geometry(plan, path[:, 0], path[:, 1], s, alt, tas, on_ground, gspd, track, s_lift, s_td)


@dataclass
class Truth:
    """Noiseless state on the path points (``DS_KM`` apart)."""

    flight_id: np.ndarray
    time_s: np.ndarray
    lon_deg: np.ndarray
    lat_deg: np.ndarray
    alt_geo_m: np.ndarray
    alt_baro_m: np.ndarray
    tas_mps: np.ndarray
    gs_mps: np.ndarray
    track_deg: np.ndarray
    u_mps: np.ndarray
    v_mps: np.ndarray
    on_ground: np.ndarray
    offsets: np.ndarray
    """Start index of each flight (len n_flights + 1)."""


def fly(geoms: list[Geometry], weather: SynopticWeather, iterations: int = 1) -> Truth:
    """Integrate time along every path at once: dt = ds / ground speed, with the wind at the point and time."""
    sizes = np.array([g.s_km.size for g in geoms])
    offsets = np.r_[0, np.cumsum(sizes)]
    cat = lambda attr: np.concatenate([getattr(g, attr) for g in geoms])  # noqa: E731
    x, y, s = cat("x_km"), cat("y_km"), cat("s_km")
    alt_ft, tas, trk = cat("alt_ft"), cat("tas_mps"), cat("track_deg")
    gspd, on_ground = cat("ground_speed_mps"), cat("on_ground")
    lon, lat = to_lonlat(x, y)
    t0 = np.repeat([g.plan.t_start_s for g in geoms], sizes)
    first = np.zeros(s.size, dtype=bool)
    first[offsets[:-1]] = True
    ds_m = np.diff(s, prepend=0.0) * 1000.0
    ds_m[first] = 0.0
    chi = np.radians(trk)
    gs = np.where(on_ground, gspd, tas)
    alt_m = alt_ft * FT
    for _ in range(iterations + 1):
        vmid = 0.5 * (gs + np.roll(gs, 1))
        dt = np.where(first, 0.0, ds_m / np.maximum(vmid, 3.0))
        c = np.cumsum(dt)
        t = t0 + c - np.repeat(c[offsets[:-1]], sizes)
        w = weather.at_altitude(lon, lat, alt_m, t)
        p_hpa = w["p_hpa"]
        along = w["u_mps"] * np.sin(chi) + w["v_mps"] * np.cos(chi)
        cross = w["u_mps"] * np.cos(chi) - w["v_mps"] * np.sin(chi)
        gs = np.where(on_ground, gspd, along + np.sqrt(np.maximum(tas**2 - cross**2, 1.0)))
    fid = np.repeat(np.array([g.plan.flight_id for g in geoms], dtype=object), sizes)
    return Truth(fid, t, lon, lat, alt_m, alt_m_from_pressure_hpa(p_hpa), tas, gs, trk, w["u_mps"], w["v_mps"],
                 on_ground, offsets)
