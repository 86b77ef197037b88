"""Point-level repair of surveillance segments before a flight is judged: drop the points that no aircraft
could have flown through, keep the rest (paper §5.1 "flights showing inconsistent behavior": here the
inconsistent *points* go, and a flight is rejected only when too little of it is left).

Two consecutive points i → j of a segment are *consistent* when

* horizontally ``d_ij ≤ v_lim · Δt + repair_position_tolerance_m``, with
  ``v_lim = min(max_speed_mps, repair_speed_ratio · v_ref + repair_speed_margin_mps)`` and ``v_ref`` the larger of
  the two points' reference speeds: the reported ground speed where the feed gives one, or else (and at least)
  the running median of the implied leg speeds around the point (the lower of those of the legs to the next
  row and of the legs between the rows either side), which a few bad points cannot move; and at least
  ``(repair_min_speed_ratio · v_low − repair_speed_margin_mps) · Δt − repair_position_tolerance_m``, with
  ``v_low`` the smaller of the two points' lower reference speeds (the smaller of the reported and the median
  speed), on legs shorter than a half turn (``180 / max_turn_rate_deg_s``): positions that stand still or run
  ahead of their time are not flown either;
* in course, for a leg longer than twice the position tolerance: its bearing lies within
  ``max_turn_rate_deg_s · Δt / 2 + repair_course_tolerance_deg`` of the course at one of its ends (the reported
  track, or the running median of the directions of the legs to the next row or between the rows either
  side), so that a stretch of positions reported behind
  the aircraft (moving backwards at a plausible speed) is not consistent;
* vertically ``|Δalt| ≤ max_vertical_rate_mps · Δt + repair_altitude_tolerance_m`` (missing altitudes pass).

Position jumps, timestamp jitter (a point's time off against its position), time-shifted stretches,
near-simultaneous rows of a merged feed and altitude spikes all break this on the legs next to them, whatever
the sampling interval, since every limit is a rate times the leg's own Δt.

The repair then keeps the largest chain of mutually consistent points:

1. **Bad points.** Around each group of inconsistent legs (8 points either side), the chain of mutually
   consistent points with the most points is kept, by a dynamic programme over the window's points; ties go
   to the chain with the smoother speed (smallest ``|log(v_leg / v_ref)|``). Jittered, jumping or spiking
   points, alone or up to three together, go; a chain that would drop a longer run (it would bridge into a
   shifted stretch) is left to pass 2.
2. **Bad stretches.** What is still inconsistent splits the segment into consistent pieces (cut there and at
   the feed's gaps); the chain of pieces with the most points whose junctions are consistent is kept (a dynamic programme over the pieces), the rest
   (a time-shifted or spoofed stretch, a run of jumps) is dropped.

Stale positions (a position repeated exactly from the previous row) are not judged here: they go with the
point they repeat (dropped with it, for its reason), and the cleaning stage drops the others as
``stale_position``.

Each dropped point gets one reason, from where it lies against the kept points either side of it:
``altitude_spike`` (horizontally consistent with them, vertically not), ``time_shift`` (on the line between its kept
neighbours but at an inconsistent time: timestamp jitter or a time-shifted stretch) or ``position_jump``
(off the track).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from pipeline.geo import angle_between_deg, bearing_deg
from pipeline.ingest.clean import running_median
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.geo import group_starts, haversine_m

REPAIR_REASONS = ("position_jump", "time_shift", "altitude_spike")
_LOCAL_HALF_WINDOW_POINTS = 8
_PIECE_GAP_MIN_S = 10.0
"""Pass 2 also cuts the pieces at legs longer than this and three times the segment's median interval."""
_MAX_LOCAL_RUN_POINTS = 3
"""Pass 1 drops runs of at most this many consecutive points (jitter, jumps, spikes, a receiver's interleaved
copies); a window whose best chain drops a longer run is left to pass 2."""
_MAX_SKIP_POINTS = _MAX_LOCAL_RUN_POINTS + 1
"""A leg of pass 1's chains skips at most the longest run it may drop."""
_ROUGHNESS_WEIGHT = 0.01
"""Weight of a leg's |log(v / v_ref)| against one point kept: only breaks ties between chains of equal size."""
_MAX_PIECES_BACK = 64
_ON_TRACK_FRACTION = 0.15
"""A dropped point lies on the track when its cross-track offset from the line joining its kept neighbours is
at most this fraction of their distance (or the position tolerance), and it lies along that line no farther
than the neighbours' distance before or beyond them (a time-shifted stretch reports positions behind or ahead)."""


@dataclass
class Repair:
    drop: np.ndarray
    """Per input point: dropped by the repair."""
    reason: np.ndarray
    """Per input point: one of ``REPAIR_REASONS`` where dropped, else ""."""

    def counts(self) -> Counter:
        return Counter({r: int((self.reason == r).sum()) for r in REPAIR_REASONS if (self.reason == r).any()})


class _Kinematics:
    """The consistency test on the participating points of all segments (arrays in segment/time order)."""

    def __init__(self, seg, t, lon, lat, alt, gs, track, cfg: IngestConfig):
        self.seg, self.t, self.lon, self.lat, self.alt, self.cfg = seg, t, lon, lat, alt, cfg
        codes = np.cumsum(group_starts(seg)) - 1
        w = cfg.repair_reference_window_points
        # Leg speeds and directions between neighbours (lag 1) and between the points either side (lag 2): when
        # every other row is bad (two interleaved records), the lag-2 legs still give the aircraft's motion.
        v1, b1 = _legs(seg, t, lon, lat, 1)
        v2, b2 = _legs(seg, t, lon, lat, 2)
        v_med = np.fmin(running_median(_per_point(v1), codes, w), running_median(np.r_[np.nan, v2, np.nan][:len(t)],
                                                                                 codes, w))
        self.v_ref = np.fmax(gs, v_med)
        self.v_low = np.fmin(gs, v_med)
        self.courses = [track]
        for b in (_per_point(b1), np.r_[np.nan, b2, np.nan][:len(t)]):
            b = np.radians(b)
            self.courses.append(np.degrees(np.arctan2(running_median(np.sin(b), codes, w),
                                                      running_median(np.cos(b), codes, w))) % 360.0)

    def consistent(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(horizontally, vertically) consistent legs i → j (same segment, t[j] ≥ t[i])."""
        c = self.cfg
        dt = np.abs(self.t[j] - self.t[i])
        d = haversine_m(self.lon[i], self.lat[i], self.lon[j], self.lat[j])
        v_ref = np.fmax(self.v_ref[i], self.v_ref[j])
        v_lim = np.where(np.isfinite(v_ref),
                         np.minimum(c.max_speed_mps, c.repair_speed_ratio * v_ref + c.repair_speed_margin_mps),
                         c.max_speed_mps)
        ok_h = d <= v_lim * dt + c.repair_position_tolerance_m
        half_turn = dt <= 180.0 / c.max_turn_rate_deg_s
        # Too slow: positions that stand still or run ahead of their time (a stretch shifted later) are not
        # flown either. A chord through at most a half turn keeps 2/π of the speed; over longer legs an orbit
        # or a hold can bring the aircraft back, so the bound applies only to legs shorter than a half turn.
        v_low = np.fmin(self.v_low[i], self.v_low[j])
        with np.errstate(invalid="ignore"):
            ok_h &= ~(half_turn & (d < (c.repair_min_speed_ratio * v_low - c.repair_speed_margin_mps) * dt
                                   - c.repair_position_tolerance_m))
        # Course: a leg longer than the position noise heads where one of its ends was heading, give or take the
        # turn an aircraft can fly in half the leg's time.
        bearing = bearing_deg(self.lon[i], self.lat[i], self.lon[j], self.lat[j])
        dev = np.full(len(d), np.nan)
        for course in self.courses:
            dev = np.fmin(dev, np.fmin(angle_between_deg(bearing, course[i]), angle_between_deg(bearing, course[j])))
        with np.errstate(invalid="ignore"):
            ok_h &= ((d <= 2.0 * c.repair_position_tolerance_m) | ~np.isfinite(dev)
                     | (dev <= c.max_turn_rate_deg_s * dt / 2.0 + c.repair_course_tolerance_deg))
            # Within a half turn no aircraft ends up behind where it was heading (a stretch shifted earlier).
            ok_h &= ~(half_turn & (d * np.cos(np.radians(dev)) < -c.repair_position_tolerance_m))
        with np.errstate(invalid="ignore"):
            bad_v = np.abs(self.alt[j] - self.alt[i]) > c.max_vertical_rate_mps * dt + c.repair_altitude_tolerance_m
        return ok_h, ~bad_v

    def ok(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        h, v = self.consistent(i, j)
        return h & v

    def roughness(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """|log(implied speed / reference speed)| of legs i → j (0 where undefined)."""
        dt = np.abs(self.t[j] - self.t[i])
        d = haversine_m(self.lon[i], self.lat[i], self.lon[j], self.lat[j])
        v_ref = np.fmax(self.v_ref[i], self.v_ref[j])
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.abs(np.log(d / dt / v_ref))
        return np.where(np.isfinite(r), r, 0.0)


def _legs(seg, t, lon, lat, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and bearing (°) from each point to the one ``lag`` rows later (NaN across segments or for
    simultaneous rows); arrays of ``len(t) - lag``."""
    if len(t) <= lag:
        return np.zeros(0), np.zeros(0)
    a, b = slice(None, -lag), slice(lag, None)
    dt = t[b] - t[a]
    ok = (seg[b] == seg[a]) & (dt > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(ok, haversine_m(lon[a], lat[a], lon[b], lat[b]) / dt, np.nan)
    return v, np.where(ok, bearing_deg(lon[a], lat[a], lon[b], lat[b]), np.nan)


def _per_point(leg: np.ndarray) -> np.ndarray:
    """Per point, the value of the leg arriving at it, or of the one leaving it where none arrives."""
    arriving, leaving = np.r_[np.nan, leg], np.r_[leg, np.nan]
    return np.where(np.isfinite(arriving), arriving, leaving)


def _bad_legs(k: _Kinematics, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (a, b) of consecutive alive points (of the same segment) whose leg is inconsistent."""
    idx = np.flatnonzero(alive)
    if idx.size < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    a, b = idx[:-1], idx[1:]
    same = k.seg[a] == k.seg[b]
    a, b = a[same], b[same]
    bad = ~k.ok(a, b)
    return a[bad], b[bad]


def _neighbours(k: _Kinematics, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the previous and next alive point of the same segment (-1 where none)."""
    n = len(alive)
    idx = np.arange(n)
    prev = np.maximum.accumulate(np.where(alive, idx, -1))
    prev = np.r_[-1, prev[:-1]]
    nxt = np.minimum.accumulate(np.where(alive, idx, n)[::-1])[::-1]
    nxt = np.r_[nxt[1:], n]
    prev = np.where((prev >= 0) & (k.seg[np.maximum(prev, 0)] == k.seg), prev, -1)
    nxt = np.where((nxt < n) & (k.seg[np.minimum(nxt, n - 1)] == k.seg), nxt, -1)
    return prev, nxt


def _windows(k: _Kinematics, alive: np.ndarray, half_points: int) -> list[tuple[np.ndarray, bool, bool]]:
    """Per group of nearby inconsistent legs, the alive points from ``half_points`` before the first to
    ``half_points`` after the last (within the segment), and whether its first / last point is the segment's."""
    idx = np.flatnonzero(alive)
    a, _ = _bad_legs(k, alive)
    if a.size == 0:
        return []
    pos = np.searchsorted(idx, a)
    seg = k.seg[idx]
    seg_lo = np.searchsorted(seg, seg[pos], "left")
    seg_hi = np.searchsorted(seg, seg[pos], "right") - 1
    lo = np.maximum(pos - half_points, seg_lo)
    hi = np.minimum(pos + 1 + half_points, seg_hi)
    out = []
    cur_lo, cur_hi, cur_seg = lo[0], hi[0], seg[pos[0]]
    for i in range(1, pos.size):
        if seg[pos[i]] == cur_seg and lo[i] <= cur_hi:
            cur_hi = max(cur_hi, hi[i])
            continue
        out.append((cur_lo, cur_hi))
        cur_lo, cur_hi, cur_seg = lo[i], hi[i], seg[pos[i]]
    out.append((cur_lo, cur_hi))
    starts = np.searchsorted(seg, seg, "left")
    ends = np.searchsorted(seg, seg, "right") - 1
    return [(idx[lo_:hi_ + 1], lo_ == starts[lo_], hi_ == ends[hi_]) for lo_, hi_ in out]


def _drop_local_outliers(k: _Kinematics, alive: np.ndarray) -> None:
    """Pass 1, in place on ``alive``: around each group of inconsistent legs, the chain of consistent points
    with the most points (ties: the smoothest speeds) that joins the window's first and last points (a free
    start or end at the segment's own). All windows advance together: one consistency call for every leg of
    every window, one dynamic-programme step per position."""
    windows = _windows(k, alive, _LOCAL_HALF_WINDOW_POINTS)
    if not windows:
        return
    lens = np.array([m.size for m, _, _ in windows])
    free_start = np.array([f for _, f, _ in windows])
    free_end = np.array([f for _, _, f in windows])
    first = np.r_[0, np.cumsum(lens)[:-1]]
    flat = np.concatenate([m for m, _, _ in windows])
    wid = np.repeat(np.arange(lens.size), lens)
    pos = np.arange(flat.size) - first[wid]
    # ok[p, h], gain[p, h]: the leg from flat position p - h to p (within the window).
    ok = np.zeros((flat.size, _MAX_SKIP_POINTS + 1), dtype=bool)
    gain = np.zeros((flat.size, _MAX_SKIP_POINTS + 1))
    legs = [(np.flatnonzero(pos >= h), h) for h in range(1, _MAX_SKIP_POINTS + 1)]
    to = np.concatenate([p for p, _ in legs])
    hs = np.concatenate([np.full(p.size, h) for p, h in legs])
    ok[to, hs] = k.ok(flat[to - hs], flat[to])
    gain[to, hs] = 1.0 - _ROUGHNESS_WEIGHT * k.roughness(flat[to - hs], flat[to])
    score = np.full(flat.size, -np.inf)
    back = np.full(flat.size, -1)
    score[first] = 1.0
    h = np.arange(1, _MAX_SKIP_POINTS + 1)
    for j in range(1, int(lens.max())):
        act = np.flatnonzero(lens > j)
        p = first[act] + j
        valid = h[None, :] <= j
        q = np.where(valid, p[:, None] - h[None, :], 0)
        cand = np.where(valid & ok[p[:, None], h[None, :]], score[q] + gain[p[:, None], h[None, :]], -np.inf)
        c = np.argmax(cand, axis=1)
        best = cand[np.arange(act.size), c]
        reach = np.isfinite(best)
        score[p[reach]], back[p[reach]] = best[reach], q[reach, c[reach]]
        score[p[~reach & free_start[act]]] = 1.0
    # Each window's chain ends at its last point, or at its best point where the segment ends there.
    last = first + lens - 1
    order = np.lexsort((-score, wid))
    best_end = order[np.r_[0, np.flatnonzero(np.diff(wid[order])) + 1]]
    last = np.where(free_end, best_end, last)
    joined = np.isfinite(score[last])  # else the window's ends cannot be joined: a stretch, left to pass 2
    chain = np.zeros(flat.size, dtype=bool)
    cur = np.where(joined, last, -1)
    while (cur >= 0).any():
        cur = cur[cur >= 0]
        chain[cur] = True
        cur = back[cur]
    # A chain that drops a longer run would bridge into a bad stretch (or drop a good one): pass 2 decides.
    dropped = ~chain
    run = np.cumsum(group_starts(wid * 2 + dropped)) - 1
    run_len = np.bincount(run)[run]
    too_long = np.zeros(lens.size, dtype=bool)
    too_long[wid[dropped & (run_len > _MAX_LOCAL_RUN_POINTS)]] = True
    accept = (joined & ~too_long)[wid]
    alive[flat[dropped & accept]] = False


def _keep_best_chain(k: _Kinematics, alive: np.ndarray) -> None:
    """Pass 2, in place on ``alive``: per segment still inconsistent, the largest consistent chain of pieces."""
    a, b = _bad_legs(k, alive)
    for s in np.unique(k.seg[a]):
        lo, hi = np.searchsorted(k.seg, s, "left"), np.searchsorted(k.seg, s, "right")
        members = lo + np.flatnonzero(alive[lo:hi])
        # Pieces end at the inconsistent legs, and at the feed's gaps: a bad stretch that ends in a gap is then a
        # piece of its own, which the chain can skip.
        dt = np.diff(k.t[members])
        gap = dt > max(_PIECE_GAP_MIN_S, 3.0 * float(np.median(dt))) if dt.size else np.zeros(0, dtype=bool)
        cut = np.isin(members[1:], b[k.seg[b] == s]) | gap
        piece_start = np.r_[0, np.flatnonzero(cut) + 1]
        piece_end = np.r_[piece_start[1:] - 1, members.size - 1]
        starts, ends = members[piece_start], members[piece_end]
        size = (piece_end - piece_start + 1).astype(np.float64)
        m = size.size
        best, back = size.copy(), np.full(m, -1)
        for q in range(1, m):
            lo = max(0, q - _MAX_PIECES_BACK)
            cands = np.arange(lo, q)
            okj = k.ok(ends[cands], np.full(cands.size, starts[q]))
            if okj.any():
                c = cands[okj][np.argmax(best[cands[okj]])]
                best[q], back[q] = size[q] + best[c], c
        q = int(np.argmax(best))
        chain = np.zeros(m, dtype=bool)
        while q >= 0:
            chain[q] = True
            q = back[q]
        for p in np.flatnonzero(~chain):
            alive[members[piece_start[p]:piece_end[p] + 1]] = False


def _reasons(k: _Kinematics, alive: np.ndarray) -> np.ndarray:
    reason = np.full(len(alive), "", dtype=object)
    dead = np.flatnonzero(~alive)
    if dead.size == 0:
        return reason
    prev, nxt = _neighbours(k, alive)
    p, q = prev[dead], nxt[dead]
    h_ok, v_bad = np.ones(dead.size, dtype=bool), np.zeros(dead.size, dtype=bool)
    for other, before in ((p, True), (q, False)):
        has = other >= 0
        o = np.maximum(other, 0)
        h, v = k.consistent(o, dead) if before else k.consistent(dead, o)
        h_ok &= ~has | h
        v_bad |= has & ~v
    # Where the dropped point lies against the chord joining its kept neighbours (local plane, metres).
    both = (p >= 0) & (q >= 0)
    pp, qq = np.maximum(p, 0), np.maximum(q, 0)
    coslat = np.cos(np.radians(k.lat[dead]))
    bx = (k.lon[qq] - k.lon[pp]) * coslat * 111195.0
    by = (k.lat[qq] - k.lat[pp]) * 111195.0
    px = (k.lon[dead] - k.lon[pp]) * coslat * 111195.0
    py = (k.lat[dead] - k.lat[pp]) * 111195.0
    chord = np.hypot(bx, by)
    with np.errstate(divide="ignore", invalid="ignore"):
        along = (px * bx + py * by) / chord
        cross = np.abs(px * by - py * bx) / chord
    tol = np.maximum(_ON_TRACK_FRACTION * chord, k.cfg.repair_position_tolerance_m)
    on_track = both & (chord > 0) & (cross <= tol) & (along >= -chord - tol) & (along <= 2.0 * chord + tol)
    reason[dead] = np.where(h_ok & v_bad, "altitude_spike", np.where(on_track, "time_shift", "position_jump"))
    return reason


def _suspect_segment(seg, t, lon, lat, alt, gs, track, use: np.ndarray, cfg: IngestConfig) -> np.ndarray:
    """Per point: its segment has a leg between used points that a cheap sufficient test cannot pass (the
    reported speed and track as the only references; the full test allows at least as much)."""
    idx = np.flatnonzero(use)
    a, b = idx[:-1], idx[1:]
    same = seg[a] == seg[b]
    a, b = a[same], b[same]
    dt = t[b] - t[a]
    d = haversine_m(lon[a], lat[a], lon[b], lat[b])
    v_lim = np.minimum(cfg.max_speed_mps, cfg.repair_speed_ratio * np.fmax(gs[a], gs[b]) + cfg.repair_speed_margin_mps)
    with np.errstate(invalid="ignore"):
        fine = d <= v_lim * dt + cfg.repair_position_tolerance_m  # NaN speeds: not fine
        fine &= (dt > 180.0 / cfg.max_turn_rate_deg_s) | (
            d >= (cfg.repair_min_speed_ratio * np.fmin(gs[a], gs[b]) - cfg.repair_speed_margin_mps) * dt
            - cfg.repair_position_tolerance_m)
        bearing = bearing_deg(lon[a], lat[a], lon[b], lat[b])
        dev = np.fmin(angle_between_deg(bearing, track[a]), angle_between_deg(bearing, track[b]))
        fine &= (d <= 2.0 * cfg.repair_position_tolerance_m) | (
            dev <= cfg.max_turn_rate_deg_s * dt / 2.0 + cfg.repair_course_tolerance_deg)
        fine &= ~(np.abs(alt[b] - alt[a]) > cfg.max_vertical_rate_mps * dt + cfg.repair_altitude_tolerance_m)
    suspect = np.zeros(seg.max() + 1 if len(seg) else 0, dtype=bool)
    suspect[seg[a[~fine]]] = True
    return suspect[seg]


def repair_segments(seg: np.ndarray, t: np.ndarray, lon: np.ndarray, lat: np.ndarray, alt: np.ndarray,
                    gs: np.ndarray, track: np.ndarray, cfg: IngestConfig) -> Repair:
    """The points to drop (and why) of segments given in (segment, time) order; see the module docstring."""
    n = len(seg)
    drop = np.zeros(n, dtype=bool)
    reason = np.full(n, "", dtype=object)
    if n < 2:
        return Repair(drop, reason)
    stale = np.zeros(n, dtype=bool)
    stale[1:] = (seg[1:] == seg[:-1]) & (lon[1:] == lon[:-1]) & (lat[1:] == lat[:-1])
    part = np.flatnonzero(~stale & _suspect_segment(seg, t, lon, lat, alt, gs, track, ~stale, cfg))
    if part.size < 2:
        return Repair(drop, reason)
    k = _Kinematics(seg[part], t[part], lon[part], lat[part], alt[part], gs[part], track[part], cfg)
    alive = np.ones(part.size, dtype=bool)
    if _bad_legs(k, alive)[0].size == 0:
        return Repair(drop, reason)
    _drop_local_outliers(k, alive)
    _keep_best_chain(k, alive)
    drop[part[~alive]] = True
    reason[part] = _reasons(k, alive)
    # A repeated position goes with the point it repeats.
    idx = np.arange(n)
    origin = np.maximum.accumulate(np.where(stale, -1, idx))
    follow = stale & drop[origin]
    drop[follow], reason[follow] = True, reason[origin[follow]]
    return Repair(drop, reason)
