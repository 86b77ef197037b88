"""One physical weather field over Iberia, sampled by the GRIB writer, the METAR writer and the aircraft.

The sea-level pressure is a slowly varying mean, a few moving highs/lows (Gaussian systems) and a large-scale
gradient chosen so that the surface wind at LEMD follows a designed sequence of weather regimes:
"north" (NW–NNE or light winds, North configuration) and "south" (SSE–SW winds, tailwind on runways 32/36,
South configuration), as at the real airport (North ≈ 80 % of the time, as reported for Madrid).
Winds are geostrophic above the boundary layer, plus a westerly jet growing with height (thermal wind);
near the ground they are slowed and backed by friction. Temperature follows the ISA with anomalies and a
diurnal cycle; humidity and gusts are smooth fields. Everything is an analytic function of
(lon, lat, pressure, time), so the GRIB files and the aircraft feel exactly the same field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.synth.geo import POINTS, to_xy
from pipeline.weather.isa import alt_m_from_pressure_hpa

KT = 0.514444  # m/s per knot
RHO_F = 1.2 * 2 * 7.2921e-5 * np.sin(np.radians(40.5))  # air density × Coriolis parameter at 40.5 N
FRICTION_FACTOR = 0.6
FRICTION_BACKING_DEG = 20.0
RUNWAY_TAILWIND_COURSES = (322.0, 0.0)  # LEMD North config: land 32L/R, take off 36L/R


def terrain_m(lon_deg, lat_deg):
    """Smooth Iberian plateau: ~610 m at Madrid, ~0 at Barcelona and over the sea (assumption)."""
    lon = np.asarray(lon_deg, dtype=np.float64)
    lat = np.asarray(lat_deg, dtype=np.float64)
    return 640.0 * np.exp(-(((lon + 3.7) / 3.0) ** 2) - ((lat - 40.3) / 2.2) ** 2)


def _rot(u, v, deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return c * u - s * v, s * u + c * v


def wind_from(dir_from_deg, speed):
    d = np.radians(dir_from_deg)
    return -speed * np.sin(d), -speed * np.cos(d)


def dir_speed(u, v):
    return (np.degrees(np.arctan2(-u, -v)) % 360.0), np.hypot(u, v)


def tailwind_kt(dir_from_deg, speed_kt, courses=RUNWAY_TAILWIND_COURSES):
    """Largest tailwind (kt) over the given runway courses: ``-V cos(wdir - course)``."""
    d = np.asarray(dir_from_deg, dtype=np.float64)
    return np.max([-np.asarray(speed_kt) * np.cos(np.radians(d - c)) for c in courses], axis=0)


@dataclass
class Regimes:
    knots_s: np.ndarray
    south: np.ndarray
    """Regime indicator in [0, 1] at each hourly knot (1 = southerly regime)."""
    u_sfc: np.ndarray
    v_sfc: np.ndarray
    """Designed surface wind at LEMD (m/s) at each knot."""


def _southerly_share(starts: np.ndarray, ends: np.ndarray, arrivals_s: np.ndarray, default: float) -> float:
    """Fraction of the arrivals that land inside a southerly episode (from 30 min after its start to its end);
    ``default`` when there are no arrivals."""
    in_south = np.zeros(arrivals_s.shape, dtype=bool)
    for a, b in zip(starts, ends, strict=True):
        in_south |= (arrivals_s >= a + 1800.0) & (arrivals_s <= b)
    return float(in_south.mean()) if arrivals_s.size else default


def _spaced_episodes(rng: np.random.Generator, start_s: float, end_s: float, n_days: float,
                     arrivals_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Southerly episodes placed by random spacings, each gap at least 12 h by construction.

    Over a few months or more, about one episode per five days at independent uniform starts nearly always
    puts two of them closer than 12 h, so the rejection draw of :func:`design_regimes` never succeeds there.
    Here the free time (the period less the episodes and the 12 h minimum gaps) is split at random among the
    gaps, which gives the same spread of episodes over the period without rejecting on the gap rule.
    """
    best = None
    for _attempt in range(500):
        n_ep = int(max(1, round(n_days / 5.0) + rng.integers(-1, 2)))
        share = rng.uniform(0.17, 0.23)
        dur_s = np.maximum(6.0, rng.dirichlet(np.full(n_ep, 2.0)) * share * n_days * 24.0) * 3600.0
        min_gap_s = 12 * 3600.0
        slack_s = (end_s - start_s) - dur_s.sum() - (n_ep - 1) * min_gap_s
        if slack_s <= 0.0:
            continue
        gaps_s = rng.dirichlet(np.ones(n_ep + 1)) * slack_s  # before the first, between, after the last
        lead_s = gaps_s[:-1] + np.r_[0.0, np.full(n_ep - 1, min_gap_s)]
        starts = start_s + np.cumsum(lead_s) + np.r_[0.0, np.cumsum(dur_s)[:-1]]
        ends = starts + dur_s
        frac = _southerly_share(starts, ends, arrivals_s, share)
        best = (starts, ends)
        if 0.15 <= frac <= 0.25:
            break
    if best is None:
        raise ValueError(f"cannot place southerly episodes with 12 h gaps in {n_days:.1f} days")
    return best


def design_regimes(rng: np.random.Generator, start_s: float, end_s: float, arrivals_s: np.ndarray) -> Regimes:
    """Place southerly episodes so that 15–25 % of the expected LEBL→LEMD arrivals fall in them."""
    knots = np.arange(start_s - 12 * 3600.0, end_s + 13 * 3600.0, 3600.0)
    n_days = (end_s - start_s) / 86400.0
    best = None
    for _attempt in range(500):
        n_ep = int(max(1, round(n_days / 5.0) + rng.integers(-1, 2)))
        share = rng.uniform(0.17, 0.23)
        dur_h = np.maximum(6.0, rng.dirichlet(np.full(n_ep, 2.0)) * share * n_days * 24.0)
        starts = np.sort(rng.uniform(start_s, end_s - dur_h.min() * 3600.0, n_ep))
        ends = starts + dur_h * 3600.0
        if n_ep > 1 and np.any(starts[1:] - ends[:-1] < 12 * 3600.0):
            continue
        frac = _southerly_share(starts, ends, arrivals_s, share)
        best = (starts, ends)
        if 0.15 <= frac <= 0.25:
            break
    if best is None:
        best = _spaced_episodes(rng, start_s, end_s, n_days, arrivals_s)
    starts, ends = best
    south = np.zeros(knots.shape)
    for a, b in zip(starts, ends, strict=False):
        # 2-hour ramps: the wind dies and backs/veers through the transition
        south = np.maximum(south, np.clip(np.minimum((knots - a) / 7200.0, (b - knots) / 7200.0) + 0.5, 0.0, 1.0))
    n = knots.size
    hours_utc = (knots % 86400.0) / 3600.0
    diurnal = 1.0 + 0.35 * np.cos(2 * np.pi * (hours_utc - 14.0) / 24.0)

    def ar1(sigma, n_, phi=0.92):
        e = rng.normal(0.0, sigma, n_)
        out = np.empty(n_)
        acc = 0.0
        for i in range(n_):
            acc = phi * acc + e[i]
            out[i] = acc
        return out

    # North regime: from 290–030 (headwind on 32 and 36), 2–16 kt, lighter at night.
    day_idx = ((knots - knots[0]) // (3 * 86400.0)).astype(int)
    n_blocks = day_idx.max() + 1
    dir_n_mean = 340.0 + rng.uniform(-35.0, 35.0, n_blocks)[day_idx]
    dir_n = 340.0 + np.clip(dir_n_mean - 340.0 + ar1(6.0, n), -48.0, 48.0)
    spd_n = np.clip((rng.uniform(5.0, 11.0, n_blocks)[day_idx] + ar1(0.8, n)) * diurnal, 1.0, 17.0)
    # South regime: from 165–220, 9–28 kt (tailwind > 6 kt on 32 or 36).
    dir_s = np.clip(rng.uniform(180.0, 210.0, n_blocks)[day_idx] + ar1(5.0, n), 165.0, 220.0)
    spd_s = np.clip(rng.uniform(11.0, 18.0, n_blocks)[day_idx] + ar1(1.0, n), 9.0, 28.0)
    un, vn = wind_from(dir_n, spd_n * KT)
    us, vs = wind_from(dir_s, spd_s * KT)
    return Regimes(knots, south, (1 - south) * un + south * us, (1 - south) * vn + south * vs)


class SynopticWeather:
    """The analytic weather field. All methods are vectorised over numpy arrays of equal shape."""

    def __init__(self, rng: np.random.Generator, start_s: float, end_s: float, arrivals_s: np.ndarray):
        self.regimes = design_regimes(rng, start_s, end_s, np.asarray(arrivals_s, dtype=np.float64))
        k = self.regimes.knots_s
        n = k.size
        self._knots = k
        # moving pressure systems (hPa, km, s)
        n_sys = int(max(3, round((end_s - start_s) / 86400.0 / 2.5) + 2))
        self._sys_tc = rng.uniform(start_s - 86400.0, end_s + 86400.0, n_sys)
        self._sys_life = rng.uniform(1.5, 3.0, n_sys) * 86400.0
        speed = rng.uniform(6.0, 14.0, n_sys) / 1000.0  # km/s
        heading = np.radians(rng.uniform(60.0, 120.0, n_sys))
        self._sys_vx, self._sys_vy = speed * np.sin(heading), speed * np.cos(heading)
        self._sys_x0 = rng.uniform(-600.0, 600.0, n_sys)
        self._sys_y0 = rng.uniform(-700.0, 700.0, n_sys)
        self._sys_amp = rng.choice([-1.0, 1.0], n_sys) * rng.uniform(3.0, 9.0, n_sys)
        self._sys_sig = rng.uniform(500.0, 1000.0, n_sys)
        # slowly varying uniform parts, daily random walks
        walk = np.cumsum(rng.normal(0.0, 0.12, n))
        self._p0 = np.clip(6.0 + 8.0 * np.sin(walk) + rng.normal(0, 0.3, n).cumsum() * 0.05, -8.0, 18.0)
        self._p0 -= 5.0 * self.regimes.south
        self._dT = np.clip(np.cumsum(rng.normal(0.0, 0.08, n)), -4.0, 4.0) + 3.0 * self.regimes.south
        jet_spd = np.clip(19.0 + np.cumsum(rng.normal(0.0, 0.8, n)), 6.0, 40.0)
        jet_dir = np.clip(270.0 + np.cumsum(rng.normal(0.0, 1.5, n)), 240.0, 300.0)
        self._jet_u, self._jet_v = wind_from(jet_dir, jet_spd)
        self._jet_lat = np.clip(42.0 + np.cumsum(rng.normal(0.0, 0.15, n)), 37.0, 47.0)
        self._wet = np.clip(0.9 * self.regimes.south + 0.3 * np.sin(np.cumsum(rng.normal(0, 0.1, n))), 0.0, 1.0)
        self._rh_phase = rng.uniform(0, 2 * np.pi, 3)
        # large-scale gradient that makes the LEMD surface wind the designed one
        lemd_lat, lemd_lon = POINTS["LEMD_32R"]
        self._x_ref, self._y_ref = (float(a) for a in to_xy(lemd_lon, lemd_lat))
        ug, vg = _rot(self.regimes.u_sfc / FRICTION_FACTOR, self.regimes.v_sfc / FRICTION_FACTOR, -FRICTION_BACKING_DEG)
        _, bgx, bgy = self._systems(np.full(n, self._x_ref), np.full(n, self._y_ref), k)
        self._gx = vg * RHO_F / 0.1 - bgx
        self._gy = -ug * RHO_F / 0.1 - bgy

    # ---- building blocks -----------------------------------------------------------------------
    def _at(self, series, t):
        return np.interp(t, self._knots, series)

    def _systems(self, x, y, t):
        """Pressure (hPa) of the moving systems and its gradient (hPa/km).

        A system is skipped where its life envelope is below 1e-4 (|t - t_c| > 3 lifetimes).
        """
        x, y, t = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(t, float))
        shape = x.shape
        x, y, t = x.ravel(), y.ravel(), t.ravel()
        p = np.zeros(x.size)
        gx = np.zeros(x.size)
        gy = np.zeros(x.size)
        for i in range(self._sys_tc.size):
            dt = t - self._sys_tc[i]
            act = np.flatnonzero(np.abs(dt) < 3.0 * self._sys_life[i])
            if act.size == 0:
                continue
            full = act.size == x.size
            dti = dt if full else dt[act]
            xi = x if full else x[act]
            yi = y if full else y[act]
            env = self._sys_amp[i] * np.exp(-((dti / self._sys_life[i]) ** 2))
            dx = xi - (self._sys_x0[i] + self._sys_vx[i] * dti)
            dy = yi - (self._sys_y0[i] + self._sys_vy[i] * dti)
            inv2 = 1.0 / self._sys_sig[i] ** 2
            g = env * np.exp(-(dx * dx + dy * dy) * (0.5 * inv2))
            p[act] += g
            gx[act] -= g * dx * inv2
            gy[act] -= g * dy * inv2
        return p.reshape(shape), gx.reshape(shape), gy.reshape(shape)

    def mslp_and_geostrophic(self, lon, lat, t):
        x, y = to_xy(lon, lat)
        p, gx, gy = self._systems(x, y, t)
        pgx, pgy = self._at(self._gx, t), self._at(self._gy, t)
        mslp = 1013.25 + self._at(self._p0, t) + p + pgx * (x - self._x_ref) + pgy * (y - self._y_ref)
        gx, gy = gx + pgx, gy + pgy
        return mslp, -0.1 * gy / RHO_F, 0.1 * gx / RHO_F

    def surface(self, lon, lat, t):
        """Surface fields: ``mslp_hpa, sp_pa, u_mps, v_mps`` (10 m wind), ``gust_mps, t_k, rh_pct, wet``."""
        lon, lat, t = np.broadcast_arrays(np.asarray(lon, float), np.asarray(lat, float), np.asarray(t, float))
        mslp, ug, vg = self.mslp_and_geostrophic(lon, lat, t)
        us, vs = _rot(FRICTION_FACTOR * ug, FRICTION_FACTOR * vg, FRICTION_BACKING_DEG)
        sp_hpa = mslp * (1.0 - 0.0065 * terrain_m(lon, lat) / 288.15) ** 5.2559
        day = self._diurnal(lon, t)
        gust = 1.5 * np.hypot(us, vs) + 0.5 + 1.0 * np.clip(day, 0, None) + 1.5 * self._at(self._wet, t)
        t_k = self._temperature(lon, lat, sp_hpa, t, sp_hpa)
        rh = self._rh(lon, lat, sp_hpa, t, sp_hpa)
        return dict(mslp_hpa=mslp, sp_pa=sp_hpa * 100.0, u_mps=us, v_mps=vs, gust_mps=gust, t_k=t_k, rh_pct=rh,
                    wet=self._at(self._wet, t))

    def _diurnal(self, lon, t):
        solar_h = (np.asarray(t) % 86400.0) / 3600.0 + np.asarray(lon) / 15.0
        return np.cos(2 * np.pi * (solar_h - 15.0) / 24.0)

    def _temperature(self, lon, lat, p_hpa, t, sp_hpa):
        isa = 288.15 - 0.0065 * np.minimum(alt_m_from_pressure_hpa(p_hpa), 11000.0)
        near_ground = 1.0 - np.clip((sp_hpa - p_hpa) / 250.0, 0.0, 1.0)
        return (isa + 1.5 + self._at(self._dT, t) - 0.6 * (np.asarray(lat) - 40.5)
                + 6.0 * near_ground * self._diurnal(lon, t))

    def _rh(self, lon, lat, p_hpa, t, sp_hpa):
        x, y = to_xy(lon, lat)
        ph = self._rh_phase
        pattern = 18.0 * np.sin(x / 300.0 + ph[0] - np.asarray(t) / 86400.0) * np.cos(y / 400.0 + ph[1])
        near_ground = 1.0 - np.clip((sp_hpa - p_hpa) / 250.0, 0.0, 1.0)
        aloft = np.clip((650.0 - p_hpa) / 400.0, 0.0, 1.0)
        rh = 52.0 + pattern + 38.0 * self._at(self._wet, t) - 18.0 * near_ground * self._diurnal(lon, t) - 30.0 * aloft
        return np.clip(rh, 4.0, 100.0)

    # ---- the 3-D field -------------------------------------------------------------------------
    def isobaric(self, lon, lat, p_hpa, t):
        """``u_mps, v_mps, t_k, r_pct`` at pressure ``p_hpa`` (hPa)."""
        lon, lat, p_hpa, t = np.broadcast_arrays(*(np.asarray(a, float) for a in (lon, lat, p_hpa, t)))
        mslp, ug, vg = self.mslp_and_geostrophic(lon, lat, t)
        sp_hpa = mslp * (1.0 - 0.0065 * terrain_m(lon, lat) / 288.15) ** 5.2559
        u, v = self._wind(lon, lat, p_hpa, t, mslp, ug, vg)
        return dict(u_mps=u, v_mps=v, t_k=self._temperature(lon, lat, p_hpa, t, sp_hpa),
                    r_pct=self._rh(lon, lat, p_hpa, t, sp_hpa))

    def at_altitude(self, lon, lat, alt_msl_m, t):
        """What an aircraft at geometric altitude ``alt_msl_m`` feels: ``p_hpa`` and ``u_mps, v_mps``.

        The same field as :meth:`isobaric` (evaluated at the static pressure of the point), computed once.
        """
        lon, lat, alt, t = np.broadcast_arrays(*(np.asarray(a, float) for a in (lon, lat, alt_msl_m, t)))
        mslp, ug, vg = self.mslp_and_geostrophic(lon, lat, t)
        p_hpa = mslp * np.clip(1.0 - alt / 44330.8, 1e-6, None) ** 5.2559
        u, v = self._wind(lon, lat, p_hpa, t, mslp, ug, vg)
        return dict(p_hpa=p_hpa, u_mps=u, v_mps=v)

    def _wind(self, lon, lat, p_hpa, t, mslp, ug, vg):
        sp_hpa = mslp * (1.0 - 0.0065 * terrain_m(lon, lat) / 288.15) ** 5.2559
        us, vs = _rot(FRICTION_FACTOR * ug, FRICTION_FACTOR * vg, FRICTION_BACKING_DEG)
        shape = np.where(p_hpa >= 250.0, np.clip((1000.0 - p_hpa) / 750.0, 0.0, 1.0) ** 1.3,
                         np.clip(1.0 - (250.0 - p_hpa) / 300.0, 0.3, 1.0))
        lat_shape = 0.6 + 0.4 * np.exp(-(((lat - self._at(self._jet_lat, t)) / 5.0) ** 2))
        ju = self._at(self._jet_u, t) * shape * lat_shape
        jv = self._at(self._jet_v, t) * shape * lat_shape
        bl = np.clip((sp_hpa - p_hpa) / 120.0, 0.0, 1.0)
        return (1 - bl) * us + bl * (ug + ju), (1 - bl) * vs + bl * (vg + jv)

    def pressure_hpa_at(self, lon, lat, alt_msl_m, t):
        """Static pressure (hPa) at a geometric altitude above MSL: the ISA shape on the local sea-level pressure."""
        mslp, _, _ = self.mslp_and_geostrophic(lon, lat, t)
        return mslp * np.clip(1.0 - np.asarray(alt_msl_m) / 44330.8, 1e-6, None) ** 5.2559, mslp
