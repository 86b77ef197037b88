"""``merged``: the default feed merged with a second receiver's copies of the same flights.

Receiver A delivers the default rows. Receiver B hears 80 % of the flights over one contiguous stretch covering
30–100 % of each one's rows; half its copies are identical to A's row, half near-identical (the position time
0.2–2 s off, the position 20 m off: its own clock and its own decoding). Every row reaches the merged feed
after a latency (A 0–2 s, B 1–30 s), and the files hold rows in that arrival order, cut every 6 h of arrival
time: rows are out of time order within a file, and a flight's rows are split across files (a flight over a cut,
and B's late rows past it). Rates are this generator's choices for that description; the sample of the project's
notes had no duplicates at all, the default feed 0.3 % (the notes' "occasional").
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.synth.feeds import Delivery, flight_offsets

SECOND_RECEIVER_SHARE = 0.8
COVERED_FRACTION = (0.3, 1.0)
IDENTICAL_SHARE = 0.5
NEAR_TIME_S = (0.2, 2.0)
NEAR_POS_SIGMA_M = 20.0
LATENCY_A_S = (0.0, 2.0)
LATENCY_B_S = (1.0, 30.0)
PART_S = 6 * 3600
M_PER_DEG = 111195.0


def file_part_s(time_s: np.ndarray, arrival_s: np.ndarray, end_s: float) -> np.ndarray:
    """Start (epoch s) of the 6 h block of arrival whose file holds each row, kept within the month of the row's
    time (a month's files are read together) and within the period (ending at ``end_s``)."""
    days = np.unique(time_s // 86400)
    month_end = {d: (pd.Timestamp(int(d) * 86400, unit="s").to_period("M") + 1).start_time.timestamp() for d in days}
    last = pd.Series(time_s // 86400).map(month_end).to_numpy() - PART_S
    return np.minimum(np.floor(arrival_s / PART_S) * PART_S, np.minimum(last, end_s - PART_S))


def _receiver_b(rng: np.random.Generator, cols: dict[str, np.ndarray], stats: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Rows B copies (indices into ``cols``) and whether each copy is near-identical (not identical)."""
    offsets = flight_offsets(stats)
    picked, near = [], []
    for i, st in enumerate(stats):
        n = int(offsets[i + 1] - offsets[i])
        if n < 2 or rng.random() >= SECOND_RECEIVER_SHARE:
            continue
        k = max(1, int(round(rng.uniform(*COVERED_FRACTION) * n)))
        start = int(rng.integers(0, n - k + 1))
        rows = np.arange(offsets[i] + start, offsets[i] + start + k)
        is_near = rng.random(k) >= IDENTICAL_SHARE
        picked.append(rows)
        near.append(is_near)
        st["n_copies"], st["n_near_copies"] = int((~is_near).sum()), int(is_near.sum())
    if not picked:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    return np.concatenate(picked), np.concatenate(near)


def merged(rng: np.random.Generator, cols: dict[str, np.ndarray], stats: list[dict],
           taxi: tuple[list[dict], list[dict]], parked: tuple[list[dict], list[dict]], end_s: float) -> Delivery:
    """``cols`` (the default's rows, flights first, then taxi and parked blocks) with B's copies, in arrival order."""
    n_a = cols["time"].size
    src, near = _receiver_b(rng, cols, stats)
    b = {c: v[src].copy() for c, v in cols.items()}
    m = int(near.sum())
    dt = rng.choice([-1.0, 1.0], m) * rng.uniform(*NEAR_TIME_S, m)
    b["lastposupdate"][near] += dt
    b["lastcontact"][near] += dt
    b["time"][near] = np.maximum(b["time"][near], np.ceil(b["lastcontact"][near]).astype(np.int64))
    b["lat"][near] += rng.normal(0.0, NEAR_POS_SIGMA_M, m) / M_PER_DEG
    b["lon"][near] += rng.normal(0.0, NEAR_POS_SIGMA_M, m) / (M_PER_DEG * np.cos(np.radians(b["lat"][near])))
    b["hour"] = (b["time"] // 3600) * 3600
    out = {c: np.concatenate([cols[c], b[c]]) for c in cols}
    arrival = np.r_[cols["lastcontact"] + rng.uniform(*LATENCY_A_S, n_a),
                    b["lastcontact"] + rng.uniform(*LATENCY_B_S, src.size)]
    # ---- files: which 6 h block of arrival each flight's rows fall in ------------------------------------
    part = file_part_s(out["time"], arrival, end_s)
    owner = np.full(n_a, -1, dtype=np.int64)
    offsets = flight_offsets(stats)
    for i in range(len(stats)):
        owner[offsets[i]:offsets[i + 1]] = i
    owner = np.r_[owner, owner[src]]
    pairs = np.unique(np.c_[owner, part][owner >= 0], axis=0)
    n_files = np.bincount(pairs[:, 0].astype(np.int64), minlength=len(stats))
    for i, st in enumerate(stats):
        st["n_files"] = int(n_files[i])
        st["n_rows"] += st["n_copies"] + st["n_near_copies"]
    return Delivery(cols=out, stats=stats, ground_rows=[dict(r) for r in taxi[1]] + [dict(r) for r in parked[1]],
                    arrival_s=arrival)
