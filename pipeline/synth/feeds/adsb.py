"""``adsb_noisy``: every flight as 1 Hz ADS-B state vectors with the defects of poorer receivers.

The flights are re-observed at 1 Hz (``surveillance.observe`` with every flight ADS-B, over the default's spans:
7 % stale positions, quantisation, spikes, flicker, callsign changes, gaps and duplicates at the default rates),
then three defects are added. Their rates are this generator's choices (the measured public sample of the
project's notes has stale-position jumps up to 5 km, none beyond):

* isolated position jumps: 1.5 per flight (Poisson), single airborne points 2–20 km off in a random direction;
* a time-shifted stretch in 25 % of the flights: 20–240 s of airborne rows whose positions are those of 5–60 s
  earlier or later than their timestamps (a receiver replaying buffered positions with the wrong time);
* 1.5 more altitude spikes per flight (Poisson; ±1200–6000 ft, 10 % of them above 45 000 ft), ≈ 2 in all.
"""

from __future__ import annotations

import numpy as np

from pipeline.synth.feeds import Delivery, flight_offsets
from pipeline.synth.ground import append_blocks
from pipeline.synth.kinematics import FT, Truth
from pipeline.synth.plans import FlightMeta
from pipeline.synth.surveillance import observe

JUMPS_PER_FLIGHT = 1.5
JUMP_KM = (2.0, 20.0)
SHIFTED_FLIGHT_RATE = 0.25
SHIFTED_STRETCH_S = (20.0, 240.0)
SHIFT_S = (5.0, 60.0)
EXTRA_SPIKES_PER_FLIGHT = 1.5
POS_SIGMA_M = 6.0
M_PER_DEG = 111195.0


def _isolated(rng: np.random.Generator, pool: np.ndarray, k: int) -> np.ndarray:
    """Up to ``k`` rows of ``pool``, no two adjacent."""
    taken: list[int] = []
    for j in rng.permutation(pool):
        if len(taken) == k:
            break
        if all(abs(int(j) - t) > 1 for t in taken):
            taken.append(int(j))
    return np.array(sorted(taken), dtype=np.int64)


def _jumps(rng, cols, r: np.ndarray) -> int:
    picks = _isolated(rng, r[3:-3], int(rng.poisson(JUMPS_PER_FLIGHT))) if r.size > 10 else np.zeros(0, np.int64)
    for j in picks:
        d_m, b = rng.uniform(*JUMP_KM) * 1000.0, rng.uniform(0.0, 2 * np.pi)
        cols["lat"][j] += d_m * np.cos(b) / M_PER_DEG
        cols["lon"][j] += d_m * np.sin(b) / (M_PER_DEG * np.cos(np.radians(cols["lat"][j])))
    return int(picks.size)


def _shifted_stretch(rng, cols, r: np.ndarray, truth: Truth, i: int) -> tuple[float, float]:
    if r.size < 60 or rng.random() >= SHIFTED_FLIGHT_RATE:
        return 0.0, 0.0
    t_pos = cols["lastposupdate"][r]
    length = rng.uniform(*SHIFTED_STRETCH_S)
    shift = rng.choice([-1.0, 1.0]) * rng.uniform(*SHIFT_S)
    t0 = rng.uniform(t_pos[0], max(t_pos[0], t_pos[-1] - length))
    rows = r[(t_pos >= t0) & (t_pos < t0 + length)]
    sl = slice(truth.offsets[i], truth.offsets[i + 1])
    t = truth.time_s[sl]
    at = cols["lastposupdate"][rows] + shift
    lat = np.interp(at, t, truth.lat_deg[sl]) + rng.normal(0.0, POS_SIGMA_M, rows.size) / M_PER_DEG
    cols["lon"][rows] = np.interp(at, t, truth.lon_deg[sl]) + rng.normal(0.0, POS_SIGMA_M, rows.size) / (
        M_PER_DEG * np.cos(np.radians(lat)))
    cols["lat"][rows] = lat
    return float(length), float(shift)


def _spikes(rng, cols, r: np.ndarray) -> int:
    picks = rng.permutation(r[2:-2])[: int(rng.poisson(EXTRA_SPIKES_PER_FLIGHT))] if r.size > 10 else []
    for j in picks:
        if rng.random() < 0.1:
            cols["baroaltitude"][j] = np.round(rng.uniform(46000.0, 110000.0) / 25.0) * 25.0 * FT
        else:
            cols["baroaltitude"][j] += rng.choice([-1.0, 1.0]) * np.round(rng.uniform(1200.0, 6000.0) / 25.0) * 25.0 * FT
    return len(picks)


def adsb_noisy(rng: np.random.Generator, truth: Truth, metas: list[FlightMeta], prev_callsign: dict[str, str | None],
               landing_time_s: np.ndarray, stats: list[dict], taxi: tuple[list[dict], list[dict]],
               parked: tuple[list[dict], list[dict]]) -> Delivery:
    """The flights re-observed at 1 Hz over the default's spans, with jumps, shifted stretches and spikes; the
    default's taxi and parked rows as they are (a roll-out the default reports airborne is reported so here too)."""
    windows = [st["_window_s"] if st["n_rows"] else None for st in stats]
    cols, observed = observe(rng, truth, metas, prev_callsign, 1.0, windows=windows)
    offsets = flight_offsets(observed)
    contiguous = {r["flight_id"][1:] for r in taxi[1] if r.get("taxi_mode") == "contiguous"}
    for i, (meta, st, ob) in enumerate(zip(metas, stats, observed, strict=True)):
        st.update({k: ob[k] for k in ("sensor", "n_rows", "n_stale", "n_spikes", "gap_s", "flicker_rows",
                                      "callsign_changed", "n_duplicates")}, feed_interval_s=1.0)
        r = np.arange(offsets[i], offsets[i + 1])
        if r.size == 0:
            continue
        if meta.flight_id in contiguous:
            cols["onground"][r] &= cols["time"][r] < landing_time_s[i]
        air = r[~cols["onground"][r]]
        st["n_jumps"] = _jumps(rng, cols, air)
        st["shifted_s"], st["shift_s"] = _shifted_stretch(rng, cols, air, truth, i)
        st["n_spikes"] += _spikes(rng, cols, air)
    cols = append_blocks(cols, list(taxi[0]) + list(parked[0]))
    return Delivery(cols=cols, stats=stats, ground_rows=[dict(r) for r in taxi[1]] + [dict(r) for r in parked[1]])
