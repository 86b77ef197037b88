"""``tracking_export``: the flights as a flight-tracking website's export delivers them.

Such exports (per-flight downloads of Flightradar24-like services, as the ``traffic`` library reads them) carry
one position every 20–60 s, thinned from the site's own feed, with irregular intervals where the site skipped
messages; the timestamp is when the site received the message, so a few points per flight are stamped several to
tens of seconds off their position; the airborne track stops at the last sample before touchdown and the ground
rows (reported on the ground) come back minutes later. Rates here are this generator's choices for that
description, not measurements: a base interval per flight in 20–60 s (±15 %), 15 % of intervals irregular in
30–200 s, 3–6 jittered points per flight by 50–70 % of the neighbouring interval (at most 45 s, so the implied
speed of that step is 2–3.3 times the ground speed: 450–800 m/s at cruise), ground rows after 70 % of the landings
2–7 min after touchdown, 10 m position noise.
"""

from __future__ import annotations

import numpy as np

from pipeline.synth.feeds import Delivery
from pipeline.synth.ground import post_landing_taxi
from pipeline.synth.kinematics import FT, Truth
from pipeline.synth.plans import FlightMeta
from pipeline.synth.surveillance import COLUMNS

BASE_INTERVAL_S = (20.0, 60.0)
INTERVAL_SPREAD = 0.15
IRREGULAR_SHARE = 0.15
IRREGULAR_INTERVAL_S = (30.0, 200.0)
JITTERED_PER_FLIGHT = (3, 6)
JITTER_FRACTION = (0.5, 0.65)
JITTER_MAX_S = 45.0
CRUISE_FT = 20000.0
GROUND_AFTER_LANDING = 0.7
GROUND_DELAY_S = (120.0, 420.0)
POS_SIGMA_M = 10.0
M_PER_DEG = 111195.0


def export_times(rng: np.random.Generator, t0: float, t1: float, base_s: float, landed: bool) -> np.ndarray:
    """Sample times in [t0, t1]: intervals ``base_s`` ± 15 %, 15 % of them irregular (30–200 s). A landing
    (``t1`` the touchdown) has its last sample 0–``base_s`` before it."""
    n = int(np.ceil((t1 - t0) / min(base_s * (1 - INTERVAL_SPREAD), IRREGULAR_INTERVAL_S[0]))) + 2
    iv = np.where(rng.random(n) < IRREGULAR_SHARE, rng.uniform(*IRREGULAR_INTERVAL_S, n),
                  base_s * rng.uniform(1 - INTERVAL_SPREAD, 1 + INTERVAL_SPREAD, n))
    t = t0 + rng.uniform(0.0, min(base_s, t1 - t0)) * 0.5 + np.r_[0.0, np.cumsum(iv)]
    if landed:
        last = t1 - rng.uniform(0.0, base_s)
        t = np.r_[t[t < last - (1 - INTERVAL_SPREAD) * base_s], last]
    t = t[(t >= t0) & (t <= t1)]
    return t if t.size >= 2 else np.array([t0, t1])


def timestamp_jitter(rng: np.random.Generator, t: np.ndarray, candidates: np.ndarray, base_s: float) -> np.ndarray:
    """Offsets (s) of the timestamps from the sample times: 3–6 non-adjacent candidates (regular intervals on both
    sides) stamped earlier or later by 50–70 % of the interval they shorten (≤ 45 s); zero elsewhere."""
    jitter = np.zeros(t.size)
    dt = np.diff(t)
    regular = candidates[(candidates > 0) & (candidates < t.size - 1)]
    regular = regular[(dt[regular - 1] <= base_s * (1 + INTERVAL_SPREAD) + 1.0)
                      & (dt[regular] <= base_s * (1 + INTERVAL_SPREAD) + 1.0)]
    want = int(rng.integers(JITTERED_PER_FLIGHT[0], JITTERED_PER_FLIGHT[1] + 1))
    taken: list[int] = []
    for j in rng.permutation(regular):
        if len(taken) == want:
            break
        if any(abs(int(j) - k) <= 1 for k in taken):
            continue
        taken.append(int(j))
        later = rng.random() < 0.5
        shortened = dt[j] if later else dt[j - 1]
        jitter[j] = (1.0 if later else -1.0) * min(rng.uniform(*JITTER_FRACTION) * shortened, JITTER_MAX_S)
    return jitter


def _sample_flight(rng, truth: Truth, i: int, meta: FlightMeta, t0: float, t1: float, base_s: float, landed: bool):
    sl = slice(truth.offsets[i], truth.offsets[i + 1])
    t = truth.time_s[sl]
    ts = export_times(rng, t0, t1, base_s, landed)
    n = ts.size
    on_g = np.interp(ts, t, truth.on_ground[sl].astype(float)) > 0.5
    lat = np.interp(ts, t, truth.lat_deg[sl]) + rng.normal(0.0, POS_SIGMA_M, n) / M_PER_DEG
    lon = np.interp(ts, t, truth.lon_deg[sl]) + rng.normal(0.0, POS_SIGMA_M, n) / (M_PER_DEG * np.cos(np.radians(lat)))
    trk = np.radians(truth.track_deg[sl])
    track = np.degrees(np.arctan2(np.interp(ts, t, np.sin(trk)), np.interp(ts, t, np.cos(trk)))) % 360.0
    baro_ft = np.round(np.interp(ts, t, truth.alt_baro_m[sl]) / FT / 25.0) * 25.0
    vr = np.interp(ts, t, np.gradient(truth.alt_geo_m[sl], t))
    gs = np.maximum(0.0, np.interp(ts, t, truth.gs_mps[sl]) + rng.normal(0.0, 0.5, n))
    cruise = np.flatnonzero(~on_g & (baro_ft > CRUISE_FT))
    cand = cruise if cruise.size >= 2 * JITTERED_PER_FLIGHT[1] else np.flatnonzero(~on_g)
    jitter = timestamp_jitter(rng, ts, cand, base_s)
    stamp = np.round(ts + jitter)
    baro_m = np.where(on_g, np.nan, baro_ft * FT)
    rows = {"time": stamp.astype(np.int64), "icao24": np.full(n, meta.icao24, dtype=object), "lat": lat, "lon": lon,
            "velocity": gs, "heading": track, "vertrate": np.round(vr / FT * 60.0 / 64.0) * 64.0 * FT / 60.0,
            "callsign": np.full(n, f"{meta.callsign:<8}", dtype=object), "onground": on_g,
            "alert": np.zeros(n, dtype=bool), "spi": np.zeros(n, dtype=bool),
            "squawk": np.full(n, meta.extra.get("squawk", "1000"), dtype=object), "baroaltitude": baro_m,
            "geoaltitude": np.full(n, np.nan), "lastposupdate": stamp.astype(float), "lastcontact": stamp.astype(float),
            "hour": (stamp.astype(np.int64) // 3600) * 3600}
    air = np.flatnonzero(~on_g)
    return rows, dict(n_jittered=int((jitter != 0).sum()), jitter_max_s=float(np.abs(jitter).max()),
                      last_air_s=float(ts[air[-1]]) if air.size else np.nan)


def _thin(t: np.ndarray, interval_s: float) -> np.ndarray:
    """Indices of the rows kept when at most one row per ``interval_s`` is exported (the first always)."""
    keep, last = [], -np.inf
    for j, tj in enumerate(t):
        if tj - last >= interval_s:
            keep.append(j)
            last = tj
    return np.array(keep, dtype=np.int64)


def _as_ground_rows(block: dict, rows: np.ndarray, shift_s: float) -> dict:
    """A taxi block's kept rows, ``shift_s`` later, reported on the ground without altitude."""
    out = {c: np.asarray(block[c])[rows].copy() for c in COLUMNS}
    t = out["time"] + int(round(shift_s))
    out.update(time=t, lastposupdate=t.astype(float), lastcontact=t.astype(float), hour=(t // 3600) * 3600,
               onground=np.ones(rows.size, dtype=bool), baroaltitude=np.full(rows.size, np.nan),
               geoaltitude=np.full(rows.size, np.nan), vertrate=np.full(rows.size, np.nan))
    return out


def _export_taxi(rng, block: dict, row: dict, index: dict, landing_time_s: np.ndarray, base: np.ndarray):
    """A taxi segment as the export shows it: on the ground, at the flight's rate, 2–7 min after touchdown."""
    i = index[row["flight_id"][1:]]
    start = landing_time_s[i] + rng.uniform(*GROUND_DELAY_S)
    shift = max(0.0, start - float(block["time"][0]))
    keep = _thin(np.asarray(block["time"], dtype=float), base[i] if np.isfinite(base[i]) else BASE_INTERVAL_S[1])
    g = _as_ground_rows(block, keep, shift)
    return g, {**row, "first_time_s": float(g["time"][0]), "last_time_s": float(g["time"][-1]), "n_rows": int(keep.size)}


def tracking_export(rng: np.random.Generator, truth: Truth, metas: list[FlightMeta], landing_time_s: np.ndarray,
                    stats: list[dict], taxi: tuple[list[dict], list[dict]], parked: tuple[list[dict], list[dict]],
                    end_s: float) -> Delivery:
    """Every delivered flight re-sampled from the truth over the default's span (cut at touchdown), the taxi
    segments (the default's and new ones, up to 70 % of the landings) reported on the ground minutes after
    touchdown, the parked transponders thinned to the export's rate."""
    parts, base = [], np.full(len(metas), np.nan)
    for i, (meta, st) in enumerate(zip(metas, stats, strict=True)):
        if st["n_rows"] == 0:
            continue
        t0, t1, truncated = st["_window_s"]
        landed = np.isfinite(landing_time_s[i]) and truncated != "end" and t0 < landing_time_s[i] <= t1
        if landed:
            t1 = float(landing_time_s[i])
        base[i] = rng.uniform(*BASE_INTERVAL_S)
        rows, info = _sample_flight(rng, truth, i, meta, t0, t1, base[i], landed)
        parts.append(rows)
        st.update(sensor="tracking", n_rows=int(rows["time"].size), n_stale=0, n_spikes=0, gap_s=0.0, flicker_rows=0,
                  callsign_changed=False, n_duplicates=0, feed_interval_s=float(base[i]),
                  n_jittered=info["n_jittered"], jitter_max_s=info["jitter_max_s"],
                  last_airborne_to_touchdown_s=float(landing_time_s[i] - info["last_air_s"]) if landed else np.nan)
    # ---- ground rows after landings: the default's taxi segments, then new ones up to GROUND_AFTER_LANDING --------
    taxi_blocks, taxi_rows = list(taxi[0]), [dict(r) for r in taxi[1]]
    index = {m.flight_id: i for i, m in enumerate(metas)}
    has_taxi = {index[r["flight_id"][1:]] for r in taxi_rows}
    landings = [i for i, st in enumerate(stats) if st["n_rows"] and np.isfinite(landing_time_s[i])]
    extra_share = max(0.0, GROUND_AFTER_LANDING - len(has_taxi) / max(1, len(landings)))
    extra_share /= max(1e-9, 1.0 - len(has_taxi) / max(1, len(landings)))
    masked = [{**st, "n_rows": 0} if i in has_taxi else st for i, st in enumerate(stats)]
    scratch = {"onground": np.zeros(sum(st["n_rows"] for st in masked), dtype=bool),
               "time": np.zeros(sum(st["n_rows"] for st in masked), dtype=np.int64)}
    new_blocks, new_rows = post_landing_taxi(rng, truth, metas, landing_time_s, masked, scratch, min(1.0, extra_share),
                                             end_s)
    ground_blocks, ground_truth = [], []
    for block, row in zip(taxi_blocks, taxi_rows, strict=True):
        g, r = _export_taxi(rng, block, row, index, landing_time_s, base)
        ground_blocks.append(g)
        ground_truth.append(r)
    # ---- parked transponders at the export's rate ------------------------------------------------------------
    for block, row in zip(*parked, strict=True):
        keep = _thin(np.asarray(block["time"], dtype=float), rng.uniform(*BASE_INTERVAL_S))
        ground_blocks.append({c: np.asarray(block[c])[keep] for c in COLUMNS})
        ground_truth.append({**row, "n_rows": int(keep.size), "last_time_s": float(block["time"][keep[-1]])})
    # the new ground segments last, so that the truth rows the default has keep their order
    for block, row in zip(new_blocks, new_rows, strict=True):
        g, r = _export_taxi(rng, block, {**row, "taxi_mode": "export"}, index, landing_time_s, base)
        ground_blocks.append(g)
        ground_truth.append(r)
    blocks = parts + ground_blocks
    cols = {c: np.concatenate([np.asarray(b[c], dtype=parts[0][c].dtype if parts else None) for b in blocks])
            for c in COLUMNS}
    return Delivery(cols=cols, stats=stats, ground_rows=ground_truth)
