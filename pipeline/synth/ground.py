"""Surveillance rows that are not flights, as real feeds carry them.

* **Parked transponders** at the airports' stands keep transmitting with the airborne flag set, standing
  still, with an altitude that is missing, slightly negative, stuck at an old cruise level (10,000–12,000 m)
  or the field's; some deliver only two or three rows.
* **Post-landing taxi**: after a share of the landings the same aircraft taxis to a stand reporting
  "airborne" — either after a short silence, or straight on from a roll-out that was itself reported
  airborne (a transponder without air/ground switching).

Each segment gets a truth row (kind ``parked`` or ``taxi``) so tests can check that none becomes a flight.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.airports import airport
from pipeline.synth.kinematics import FT, Truth
from pipeline.synth.plans import FlightMeta
from pipeline.synth.surveillance import COLUMNS

STUCK_ALT_M = (10668.0, 11277.6, 11887.2, 10058.4)
"""Old cruise levels a parked transponder may keep reporting (FL350, FL370, FL390, FL330)."""
ALT_MODES = (("missing", 0.3), ("negative", 0.2), ("stuck", 0.3), ("field", 0.2))
M_PER_DEG = 111195.0


def _rows(t, lon, lat, gs, track, alt, callsign, squawk, icao24, rng) -> dict[str, np.ndarray]:
    n = t.size
    exact = t - rng.uniform(0.0, 0.6, n)
    return {"time": t.astype(np.int64), "icao24": np.full(n, icao24, dtype=object), "lat": lat, "lon": lon,
            "velocity": gs, "heading": track, "vertrate": np.where(np.isfinite(gs), 0.0, np.nan),
            "callsign": np.full(n, callsign, dtype=object), "onground": np.zeros(n, dtype=bool),
            "alert": np.zeros(n, dtype=bool), "spi": np.zeros(n, dtype=bool), "squawk": np.full(n, squawk, dtype=object),
            "baroaltitude": alt, "geoaltitude": np.full(n, np.nan), "lastposupdate": exact,
            "lastcontact": np.minimum(t, exact + 0.3), "hour": (t.astype(np.int64) // 3600) * 3600}


def _alt(rng, mode: str, field_ft: float, n: int) -> np.ndarray:
    if mode == "missing":
        return np.full(n, np.nan)
    if mode == "negative":
        return np.full(n, -np.round(rng.uniform(25.0, 200.0) / 25.0) * 25.0 * FT)
    if mode == "stuck":
        return np.full(n, STUCK_ALT_M[int(rng.integers(0, len(STUCK_ALT_M)))])
    return np.full(n, np.round((field_ft + rng.normal(0.0, 150.0)) / 25.0) * 25.0 * FT)


def _choice(rng, table):
    names, p = zip(*table, strict=True)
    return names[int(rng.choice(len(names), p=np.array(p) / sum(p)))]


def parked_transponders(rng: np.random.Generator, airports: tuple[str, ...], start_s: float, n_days: int,
                        per_day: float) -> tuple[list[dict], list[dict]]:
    """Row blocks (``surveillance.COLUMNS``) and truth rows of parked transponders at ``airports``."""
    blocks, truth = [], []
    codes = iter(0x4B0000 + rng.choice(0xFFFF, size=max(1, int(per_day * n_days * len(airports) * 3) + 10),
                                       replace=False))
    j = 0
    for d in range(n_days):
        for code in airports:
            ap = airport(code)
            for _ in range(int(rng.poisson(per_day))):
                t0 = np.round(start_s + d * 86400.0 + rng.uniform(4.0, 22.0) * 3600.0)
                period = 1.0 if rng.random() < 0.5 else float(rng.integers(5, 31))
                n = int(rng.integers(2, 6)) if rng.random() < 0.25 else int(rng.uniform(120.0, 1200.0) // period) + 2
                t = t0 + period * np.arange(n)
                bearing, dist_m = rng.uniform(0.0, 2 * np.pi), rng.uniform(400.0, 1800.0)
                lat = ap.lat_deg + dist_m * np.cos(bearing) / M_PER_DEG + rng.normal(0.0, 3.0, n) / M_PER_DEG
                lon = ap.lon_deg + (dist_m * np.sin(bearing) + rng.normal(0.0, 3.0, n)) / (
                    M_PER_DEG * np.cos(np.radians(ap.lat_deg)))
                mode = _choice(rng, ALT_MODES)
                alt = _alt(rng, mode, ap.elevation_m / FT, n)
                gs = np.zeros(n) if rng.random() < 0.5 else np.full(n, np.nan)
                track = np.full(n, np.round(rng.uniform(0.0, 360.0), 1)) if rng.random() < 0.5 else np.full(n, np.nan)
                cs = f"{('IBE', 'VLG', 'RYR', 'AEA')[int(rng.integers(0, 4))]}{int(rng.integers(10, 9999))}"
                icao24 = f"{next(codes):06x}"
                fid = f"P{pd.Timestamp(t0, unit='s', tz='UTC'):%Y%m%d}-{j:04d}"
                blocks.append(_rows(t, lon, lat, gs, track, alt, f"{cs:<8}" if rng.random() < 0.5 else None, None,
                                    icao24, rng))
                truth.append(dict(flight_id=fid, kind="parked", icao24=icao24, callsign=cs, origin=code,
                                  destination=code, first_time_s=float(t[0]), last_time_s=float(t[-1]), n_rows=n,
                                  ground_alt_mode=mode))
                j += 1
    return blocks, truth


def post_landing_taxi(rng: np.random.Generator, truth: Truth, metas: list[FlightMeta], landing_time_s: np.ndarray,
                      stats: list[dict], cols: dict[str, np.ndarray], fraction: float,
                      end_s: float) -> tuple[list[dict], list[dict]]:
    """Taxi row blocks after a share ``fraction`` of the delivered landings, and their truth rows.

    In the ``contiguous`` mode the flight's own roll-out rows in ``cols`` are flipped to airborne in place.
    """
    offsets = np.r_[0, np.cumsum([st["n_rows"] for st in stats])]
    blocks, rows = [], []
    for i, m in enumerate(metas):
        st = stats[i]
        if not np.isfinite(landing_time_s[i]) or st["n_rows"] == 0 or st["truncated"] == "end" or rng.random() >= fraction:
            continue
        sl = slice(truth.offsets[i], truth.offsets[i + 1])
        t_end = float(truth.time_s[sl][-1])
        if t_end + 900.0 > end_s:
            continue
        mode = "contiguous" if rng.random() < 0.5 else "after_silence"
        period = 1.0 if st["sensor"] == "adsb" else float(rng.uniform(4.0, 5.0))
        if mode == "contiguous":
            r = slice(offsets[i], offsets[i + 1])
            roll = cols["onground"][r] & (cols["time"][r] >= landing_time_s[i])
            cols["onground"][r] = cols["onground"][r] & ~roll
            t0 = t_end + period
        else:
            t0 = t_end + rng.uniform(30.0, 120.0)
        ap = airport(m.destination)
        lon0, lat0 = float(truth.lon_deg[sl][-1]), float(truth.lat_deg[sl][-1])
        trk = float(truth.track_deg[sl][-1])
        speed = rng.uniform(5.0, 12.0)
        # leave the runway at right angles, then head for a stand near the terminal
        kx = M_PER_DEG * np.cos(np.radians(lat0))
        side = np.radians(trk + (90.0 if rng.random() < 0.5 else -90.0))
        p1 = np.array([lon0 + rng.uniform(150.0, 400.0) * np.sin(side) / kx,
                       lat0 + rng.uniform(150.0, 400.0) * np.cos(side) / M_PER_DEG])
        b, dist = rng.uniform(0.0, 2 * np.pi), rng.uniform(400.0, 1500.0)
        p2 = np.array([ap.lon_deg + dist * np.sin(b) / kx, ap.lat_deg + dist * np.cos(b) / M_PER_DEG])
        legs = np.array([[lon0, lat0], p1, p2])
        leg_m = np.hypot(np.diff(legs[:, 0]) * kx, np.diff(legs[:, 1]) * M_PER_DEG)
        s_m = np.r_[0.0, np.cumsum(leg_m)]
        n = max(3, int(min(s_m[-1] / speed, 900.0) // period))
        t = np.round(t0 + period * np.arange(n))
        t = np.unique(t)
        s = np.minimum((t - t[0]) * speed, s_m[-1])
        lon = np.interp(s, s_m, legs[:, 0]) + rng.normal(0.0, 5.0, t.size) / kx
        lat = np.interp(s, s_m, legs[:, 1]) + rng.normal(0.0, 5.0, t.size) / M_PER_DEG
        course = np.degrees(np.arctan2(np.diff(legs[:, 0]) * kx, np.diff(legs[:, 1]) * M_PER_DEG)) % 360.0
        track = course[np.minimum(np.searchsorted(s_m, s, side="right") - 1, 1)]
        alt_mode = _choice(rng, (("field", 0.5), ("missing", 0.3), ("stuck", 0.2)))
        field_ft = float(truth.alt_baro_m[sl][-1]) / FT
        alt = _alt(rng, alt_mode, field_ft, t.size) if alt_mode != "field" else np.full(
            t.size, np.round(field_ft / 25.0) * 25.0 * FT)
        gs = np.maximum(0.0, speed + rng.normal(0.0, 0.5, t.size))
        blocks.append(_rows(t, lon, lat, gs, track, alt, f"{m.callsign:<8}", m.extra.get("squawk"), m.icao24, rng))
        rows.append(dict(flight_id=f"T{m.flight_id}", kind="taxi", icao24=m.icao24, callsign=m.callsign,
                         origin=m.destination, destination=m.destination, first_time_s=float(t[0]),
                         last_time_s=float(t[-1]), n_rows=int(t.size), ground_alt_mode=alt_mode, taxi_mode=mode))
    return blocks, rows


def append_blocks(cols: dict[str, np.ndarray], blocks: list[dict]) -> dict[str, np.ndarray]:
    """``cols`` with the row blocks appended (column dtypes kept)."""
    if not blocks:
        return cols
    return {c: np.concatenate([cols[c]] + [np.asarray(b[c], dtype=cols[c].dtype if cols[c].size else None)
                                           for b in blocks]) for c in COLUMNS}
