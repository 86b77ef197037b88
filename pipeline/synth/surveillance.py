"""Surveillance as real feeds deliver it: sampling, noise and the defects measured on real data.

Rates are those measured on a real 3-hour ADS-B sample around a major hub: ADS-B-like 1 Hz rows with ~7 % stale positions, radar-like
4–5 s (terminal) / 8–12 s (en route) plots, 25 ft altitude and 64 ft/min vertical-rate quantisation,
pressure altitude (negative near sea level on high-QNH days), NaN altitude on the ground, ~0.5 altitude
spikes per flight (some above 45 000 ft), gaps ≥ 60 s in ~3 % of flights, on-ground flicker in ~17 %,
callsign changes for ~10 %, occasional duplicate rows, truncated tracks.
"""

from __future__ import annotations

import numpy as np

from pipeline.synth.geo import haversine_m
from pipeline.synth.kinematics import FT, Truth
from pipeline.synth.plans import COVERAGE, FlightMeta

STALE_RATE = 0.07
SPIKES_PER_FLIGHT = 0.5
GAP_FLIGHT_RATE = 0.03
FLICKER_FLIGHT_RATE = 0.17
CALLSIGN_CHANGE_RATE = 0.10
DUPLICATE_ROW_RATE = 0.003
TRUNCATED_RATE = 0.04
GEOID_M = 52.0  # EGM geoid undulation over central Spain (≈ 50 m), added to the GNSS height
TERMINAL_KM = 60.0

COLUMNS = ("time", "icao24", "lat", "lon", "velocity", "heading", "vertrate", "callsign", "onground", "alert",
           "spi", "squawk", "baroaltitude", "geoaltitude", "lastposupdate", "lastcontact", "hour")


def _sample_times(rng, t, dist_term_km, adsb: bool, t_first: float, t_last: float):
    if adsb:
        ts = np.arange(np.ceil(t_first), np.floor(t_last) + 1.0)
        exact = ts - rng.uniform(0.0, 0.6, ts.size)
        return ts, np.maximum(exact, t_first)
    en_route = rng.uniform(8.0, 12.0)
    term = rng.uniform(4.0, 5.0)
    interval = np.where(dist_term_km < TERMINAL_KM, term, en_route)
    phase = np.r_[0.0, np.cumsum(np.diff(t) / (0.5 * (interval[1:] + interval[:-1])))]
    p0, p1 = np.interp([t_first, t_last], t, phase)
    k = np.arange(np.ceil(p0), np.floor(p1) + 1.0)
    exact = np.interp(k + rng.uniform(-0.08, 0.08, k.size), phase, t)
    ts, idx = np.unique(np.ceil(exact), return_index=True)  # state-vector second at or after the plot
    return ts, exact[idx]


def observe(rng: np.random.Generator, truth: Truth, metas: list[FlightMeta], prev_callsign: dict[str, str | None],
            adsb_fraction: float, windows: list[tuple[float, float, str] | None] | None = None,
            ) -> tuple[dict[str, np.ndarray], list[dict]]:
    """Sample every flight and inject defects; returns OpenSky columns and per-flight defect counts.

    Each flight's stats carry ``_window_s`` = (first, last, truncated): the span it is delivered over. Given
    ``windows`` (one such span per flight, or None for a flight not delivered), the spans are taken from there
    instead of drawn, so another feed of the same world delivers the same flights over the same spans.
    """
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    stats = []
    cov = COVERAGE
    for i, meta in enumerate(metas):
        sl = slice(truth.offsets[i], truth.offsets[i + 1])
        t = truth.time_s[sl]
        lon, lat = truth.lon_deg[sl], truth.lat_deg[sl]
        inside = (lon >= cov["lon_min"]) & (lon <= cov["lon_max"]) & (lat >= cov["lat_min"]) & (lat <= cov["lat_max"])
        st = dict(flight_id=meta.flight_id, sensor="", n_rows=0, truncated="", n_stale=0, n_spikes=0, gap_s=0.0,
                  flicker_rows=0, callsign_changed=False, n_duplicates=0)
        stats.append(st)
        if not inside.any():
            continue
        t_first, t_last = t[np.argmax(inside)], t[len(inside) - 1 - np.argmax(inside[::-1])]
        if windows is not None:
            if windows[i] is None:
                continue
            t_first, t_last, st["truncated"] = windows[i]
        elif meta.kind == "lebl_lemd" and rng.random() < TRUNCATED_RATE:
            if rng.random() < 0.5:
                t_first += rng.uniform(600.0, 1500.0)
                st["truncated"] = "start"
            else:
                t_last -= rng.uniform(300.0, 1200.0)
                st["truncated"] = "end"
        st["_window_s"] = (float(t_first), float(t_last), st["truncated"])
        adsb = rng.random() < adsb_fraction
        st["sensor"] = "adsb" if adsb else "radar"
        d_term = np.minimum(haversine_m(lon, lat, 2.0785, 41.2971), haversine_m(lon, lat, -3.5668, 40.4936)) / 1000.0
        ts, exact = _sample_times(rng, t, d_term, adsb, t_first, t_last)
        if ts.size < 2:
            continue
        # ---- interpolate the truth ---------------------------------------------------------------
        alt_geo = truth.alt_geo_m[sl]
        vrate_truth = np.gradient(alt_geo, t)
        on_g = np.interp(exact, t, truth.on_ground[sl].astype(float)) > 0.5
        s_lat = np.interp(exact, t, lat)
        s_lon = np.interp(exact, t, lon)
        trk = np.radians(truth.track_deg[sl])
        heading = np.degrees(np.arctan2(np.interp(exact, t, np.sin(trk)), np.interp(exact, t, np.cos(trk)))) % 360.0
        gs = np.interp(exact, t, truth.gs_mps[sl])
        baro = np.interp(exact, t, truth.alt_baro_m[sl])
        geo = np.interp(exact, t, alt_geo) + GEOID_M
        vr = np.interp(exact, t, vrate_truth)
        n = ts.size
        pos_sigma_m = 6.0 if adsb else 55.0
        s_lat = s_lat + rng.normal(0.0, pos_sigma_m, n) / 111195.0
        s_lon = s_lon + rng.normal(0.0, pos_sigma_m, n) / (111195.0 * np.cos(np.radians(s_lat)))
        gs = np.maximum(0.0, gs + rng.normal(0.0, 0.25 if adsb else 1.2, n))
        heading = (heading + rng.normal(0.0, 0.15 if adsb else 0.8, n)) % 360.0
        lastpos = exact.copy()
        airborne = ~on_g
        # ---- stale repeated positions (ADS-B: position message not renewed) -----------------------
        if adsb:
            stale = airborne & (rng.random(n) < STALE_RATE)
            stale[0] = False
            for j in np.flatnonzero(stale):  # forward fill, so runs of stale rows repeat the same point
                s_lat[j], s_lon[j], lastpos[j] = s_lat[j - 1], s_lon[j - 1], lastpos[j - 1]
            st["n_stale"] = int(stale.sum())
        # ---- altitude encoding --------------------------------------------------------------------
        baro_ft = np.round(baro / FT / 25.0) * 25.0
        n_spk = int(rng.poisson(SPIKES_PER_FLIGHT))
        cand = np.flatnonzero(airborne)
        if n_spk and cand.size > 10:
            for j in rng.choice(cand[2:-2], size=min(n_spk, cand.size - 4), replace=False):
                if rng.random() < 0.1:
                    baro_ft[j] = np.round(rng.uniform(46000.0, 110000.0) / 25.0) * 25.0
                else:
                    baro_ft[j] += rng.choice([-1.0, 1.0]) * np.round(rng.uniform(1200.0, 6000.0) / 25.0) * 25.0
            st["n_spikes"] = int(min(n_spk, cand.size - 4))
        baro_m = baro_ft * FT
        baro_m[on_g & (rng.random(n) < 0.95)] = np.nan
        baro_m[airborne & (rng.random(n) < 0.002)] = np.nan
        geo_m = np.round(geo / FT / 25.0) * 25.0 * FT if adsb else np.full(n, np.nan)
        if adsb:
            geo_m[on_g] = np.nan
        vr_m = np.round(vr / FT * 60.0 / 64.0) * 64.0 * FT / 60.0
        # ---- on-ground flicker --------------------------------------------------------------------
        onground = on_g.copy()
        if rng.random() < FLICKER_FLIGHT_RATE and cand.size > 10:
            low = cand[(baro[cand] - baro[cand].min()) < 900.0]
            pool = low if low.size >= 3 else cand
            k = rng.choice(pool, size=min(int(rng.integers(1, 4)), pool.size), replace=False)
            onground[k] = True
            st["flicker_rows"] = int(k.size)
        # ---- callsign --------------------------------------------------------------------------
        cs = np.full(n, f"{meta.callsign:<8}", dtype=object)
        if rng.random() < CALLSIGN_CHANGE_RATE:
            old = prev_callsign.get(meta.flight_id)
            cut = ts[0] + rng.uniform(60.0, 900.0)
            cs[ts < cut] = f"{old:<8}" if old else None
            st["callsign_changed"] = True
        squawk = np.full(n, meta.extra.get("squawk", "1000"), dtype=object)
        squawk[rng.random(n) < 0.02] = None
        keep = np.ones(n, dtype=bool)
        # ---- gaps -------------------------------------------------------------------------------
        if rng.random() < GAP_FLIGHT_RATE and ts[-1] - ts[0] > 1800.0:
            g0 = rng.uniform(ts[0] + 600.0, ts[-1] - 900.0)
            glen = rng.uniform(60.0, 440.0)
            keep &= ~((ts >= g0) & (ts < g0 + glen))
            st["gap_s"] = float(glen)
        # ---- duplicates ---------------------------------------------------------------------------
        rows = np.flatnonzero(keep)
        dup = rows[rng.random(rows.size) < DUPLICATE_ROW_RATE]
        rows = np.sort(np.r_[rows, dup])
        st["n_duplicates"] = int(dup.size)
        st["n_rows"] = int(rows.size)
        lastcontact = np.minimum(ts, exact + rng.uniform(0.0, 0.4, n))
        for name, arr in (("time", ts.astype(np.int64)), ("lat", s_lat), ("lon", s_lon), ("velocity", gs),
                          ("heading", heading), ("vertrate", vr_m), ("callsign", cs), ("onground", onground),
                          ("squawk", squawk), ("baroaltitude", baro_m), ("geoaltitude", geo_m),
                          ("lastposupdate", lastpos), ("lastcontact", np.maximum(lastcontact, lastpos))):
            cols[name].append(arr[rows])
        cols["icao24"].append(np.full(rows.size, meta.icao24, dtype=object))
        cols["alert"].append(np.zeros(rows.size, dtype=bool))
        cols["spi"].append(np.zeros(rows.size, dtype=bool))
        cols["hour"].append((ts[rows].astype(np.int64) // 3600) * 3600)
    out = {c: np.concatenate(v) if v else np.zeros(0) for c, v in cols.items()}
    return out, stats
