"""METAR reports from the synthetic surface field, the runway-configuration logic, and the IEM CSV writer.

Report rules follow WMO FM 15 (METAR): direction rounded to 10°, VRB for light
winds, a gust group only when gusts exceed the mean by ≥ 10 kt, ``dddVddd`` for ≥ 60° variation above 3 kt,
9999/CAVOK or reduced visibility with a weather group, ``M`` for negative temperatures, ``Q`` QNH in hPa,
NOSIG/TEMPO trends. Half-hourly routine reports plus SPECIs; a small rate of NIL, missing and malformed
reports. The IEM CSV layout and its derived columns follow §2.2.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.synth.atmosphere import KT, SynopticWeather, dir_speed, tailwind_kt

IEM_COLUMNS = ("station,valid,tmpf,dwpf,relh,drct,sknt,p01i,alti,mslp,vsby,gust,skyc1,skyc2,skyc3,skyc4,"
               "skyl1,skyl2,skyl3,skyl4,wxcodes,ice_accretion_1hr,ice_accretion_3hr,ice_accretion_6hr,"
               "peak_wind_gust,peak_wind_drct,peak_wind_time,feel,metar,snowdepth").split(",")
STATIONS = {"LEMD": (40.4936, -3.5668), "LEBL": (41.2971, 2.0785)}
NIL_RATE, MISSING_RATE, MALFORMED_RATE = 0.002, 0.004, 0.004
SOUTH_ON_KT, NORTH_ON_KT = 6.0, 3.0


@dataclass
class Reports:
    """All reports of one station, time-ordered (routine and SPECI)."""

    station: str
    time_s: np.ndarray
    is_speci: np.ndarray
    dir_deg: np.ndarray  # reported (rounded); NaN for VRB
    speed_kt: np.ndarray
    gust_kt: np.ndarray  # NaN without a G group
    text: list[str]
    defect: np.ndarray  # "", "nil", "missing", "malformed"
    fields: list[dict]


def _magnus_dewpoint(t_c, rh):
    a, b = 17.62, 243.12
    g = np.log(np.clip(rh, 1, 100) / 100.0) + a * t_c / (b + t_c)
    return b * g / (a - g)


def _temp_group(t):
    t = int(round(t))
    return f"M{abs(t):02d}" if t < 0 else f"{t:02d}"


def _observe(rng, w: SynopticWeather, station: str, t_s: np.ndarray) -> list[dict]:
    lat, lon = STATIONS[station]
    sf = w.surface(np.full(t_s.size, lon), np.full(t_s.size, lat), t_s)
    d, v = dir_speed(sf["u_mps"], sf["v_mps"])
    d = (d + rng.normal(0.0, 7.0, t_s.size)) % 360.0
    v_kt = np.maximum(0.0, v / KT + rng.normal(0.0, 1.0, t_s.size))
    g_kt = sf["gust_mps"] / KT + rng.normal(0.0, 2.0, t_s.size)
    t_c = sf["t_k"] - 273.15
    td_c = np.minimum(_magnus_dewpoint(t_c, sf["rh_pct"]), t_c)
    out = []
    u = rng.random((t_s.size, 6))
    for i in range(t_s.size):
        spd = int(round(v_kt[i]))
        ddd = int(round(d[i] / 10.0)) * 10 % 360 or 360
        vrb = spd <= 3 and u[i, 0] < 0.6
        if spd == 0:
            wind, ddd_r = "00000KT", 0.0
        elif vrb:
            wind, ddd_r = f"VRB{spd:02d}KT", math.nan
        else:
            wind, ddd_r = f"{ddd:03d}{spd:02d}KT", float(ddd)
        gust = int(round(g_kt[i]))
        has_gust = spd > 0 and gust >= spd + 10
        if has_gust:
            wind = wind[:-2] + f"G{gust:02d}KT"
        groups = [wind]
        if spd > 3 and not vrb and u[i, 1] < (0.25 if spd <= 10 else 0.08):
            half = int(rng.integers(3, 7)) * 10
            groups.append(f"{(ddd - half) % 360 or 360:03d}V{(ddd + half) % 360 or 360:03d}")
        rh, wet = float(sf["rh_pct"][i]), float(sf["wet"][i])
        wx, clouds, vis = "", [], 9999
        if wet > 0.55 and rh > 72:
            wx = "-RA" if u[i, 2] < 0.5 else ("RA" if u[i, 2] < 0.8 else "SHRA")
            vis = int(rng.integers(40, 99)) * 100 if wx == "-RA" else int(rng.integers(25, 70)) * 100
            clouds = [("BKN", int(rng.integers(12, 30))), ("OVC", int(rng.integers(40, 80)))]
            if wx == "SHRA":
                clouds = [("SCT", int(rng.integers(20, 35)), "CB"), ("BKN", int(rng.integers(40, 80)))]
        elif rh > 90:
            wx, vis = "BR", int(rng.integers(20, 50)) * 100
            clouds = [("BKN", int(rng.integers(4, 12)))]
        elif rh > 62:
            clouds = [("FEW", int(rng.integers(25, 45))), ("SCT", int(rng.integers(60, 100)))]
        elif rh > 45 and u[i, 3] < 0.5:
            clouds = [("FEW", int(rng.integers(50, 80)))]
        vis = 9999 if vis >= 9900 else (vis // 1000 * 1000 if vis >= 5000 else vis)
        cavok = vis == 9999 and not wx and all(c[1] >= 50 for c in clouds)
        if cavok:
            groups.append("CAVOK")
            clouds = []
        else:
            groups.append(f"{vis:04d}")
            if wx:
                groups.append(wx)
            groups += [f"{c[0]}{c[1]:03d}{c[2] if len(c) > 2 else ''}" for c in clouds] or ["NSC"]
        qnh = int(math.floor(sf["mslp_hpa"][i]))
        groups.append(f"{_temp_group(t_c[i])}/{_temp_group(td_c[i])}")
        groups.append(f"Q{qnh:04d}")
        if wx in ("-RA", "RA", "SHRA") and u[i, 4] < 0.5:
            groups.append("TEMPO SHRA" if wx == "SHRA" else f"TEMPO {int(rng.integers(30, 50)) * 100:04d} RA")
        else:
            groups.append("NOSIG")
        out.append(dict(body=" ".join(groups), dir=ddd_r, speed=float(spd), gust=float(gust) if has_gust else math.nan,
                        t_c=int(round(t_c[i])), td_c=int(round(td_c[i])), qnh=qnh, vis_m=vis, cavok=cavok, wx=wx,
                        clouds=clouds, rh=rh))
    return out


def _drop_wind_digit(body: str) -> str:
    wind, rest = body.split(" ", 1)
    return f"{wind[:3]}{wind[4:]} {rest}"  # e.g. 33008KT -> 3308KT


def _broken_qnh(body: str) -> str:
    return body.replace(" Q", " Q10/", 1)  # e.g. Q1021 -> Q10/1021


_MALFORMS = (_drop_wind_digit, _broken_qnh)


def make_reports(rng: np.random.Generator, w: SynopticWeather, station: str, start_s: float, end_s: float) -> Reports:
    routine = np.arange(start_s, end_s, 1800.0)
    # SPECI: at quarter past/to when the wind turned ≥ 60° at ≥ 10 kt since the last routine report
    probe = routine + 900.0
    lat, lon = STATIONS[station]
    sf_r = w.surface(np.full(routine.size, lon), np.full(routine.size, lat), routine)
    sf_p = w.surface(np.full(probe.size, lon), np.full(probe.size, lat), probe)
    dr, vr = dir_speed(sf_r["u_mps"], sf_r["v_mps"])
    dp, vp = dir_speed(sf_p["u_mps"], sf_p["v_mps"])
    turn = np.abs((dp - dr + 180.0) % 360.0 - 180.0)
    # SPECI criteria (simplified Annex 3): a marked wind shift or speed change, onset/end of precipitation,
    # plus a small base rate for the other criteria (cloud, visibility) this field does not model
    shift = (turn >= 45.0) & (np.maximum(vr, vp) / KT >= 8.0)
    speed_change = np.abs(vp - vr) / KT >= 5.0
    precip_change = (sf_r["wet"] > 0.55) != (sf_p["wet"] > 0.55)
    speci = shift | speed_change | precip_change | (rng.random(probe.size) < 0.01)
    speci_t = probe[speci] + rng.integers(-8, 9, size=int(speci.sum())) * 60.0
    times = np.r_[routine, speci_t]
    is_speci = np.r_[np.zeros(routine.size, bool), np.ones(speci_t.size, bool)]
    order = np.argsort(times, kind="stable")
    times, is_speci = times[order], is_speci[order]
    obs = _observe(rng, w, station, times)
    n = times.size
    defect = np.full(n, "", dtype=object)
    routine_idx = np.flatnonzero(~is_speci)
    n_bad = max(1, int(round(MALFORMED_RATE * routine_idx.size)))
    n_nil = int(round(NIL_RATE * routine_idx.size))
    n_miss = int(round(MISSING_RATE * routine_idx.size))
    pick = rng.choice(routine_idx, size=min(routine_idx.size, n_bad + n_nil + n_miss), replace=False)
    defect[pick[:n_bad]] = "malformed"
    defect[pick[n_bad : n_bad + n_nil]] = "nil"
    defect[pick[n_bad + n_nil :]] = "missing"
    texts = []
    for i in range(n):
        stamp = pd.Timestamp(times[i], unit="s", tz="UTC")
        head = f"{station} {stamp:%d%H%M}Z"
        body = obs[i]["body"]
        if defect[i] == "nil":
            text = f"{head} NIL"
        elif defect[i] == "malformed":
            text = f"{head} {_MALFORMS[int(rng.integers(0, len(_MALFORMS)))](body)}"
        else:
            text = f"{head} {body}"
        texts.append(("SPECI " if is_speci[i] else "") + text)
    return Reports(station, times, is_speci, np.array([o["dir"] for o in obs]), np.array([o["speed"] for o in obs]),
                   np.array([o["gust"] for o in obs]), texts, defect, obs)


def configuration_states(rep: Reports, courses, on_kt=SOUTH_ON_KT, off_kt=NORTH_ON_KT) -> np.ndarray:
    """Runway configuration after each report: 1 = non-preferred (LEMD South / LEBL East), 0 = preferred.

    Hysteresis (a noise-preferential runway is left when the tailwind exceeds a few knots): switch away after two consecutive reports with a tailwind
    (gusts included) above ``on_kt``; back after two consecutive below ``off_kt``. VRB/calm count as no tailwind.
    ATC sees the real wind, so NIL/missing/malformed archive rows do not stop the logic.
    """
    speed = np.fmax(rep.speed_kt, np.nan_to_num(rep.gust_kt, nan=0.0))
    tw = np.where(np.isnan(rep.dir_deg), 0.0, tailwind_kt(np.nan_to_num(rep.dir_deg), speed, courses))
    state = np.zeros(tw.size, dtype=np.int8)
    cur, run_on, run_off = 0, 0, 0
    for i, x in enumerate(tw):
        run_on = run_on + 1 if x > on_kt else 0
        run_off = run_off + 1 if x < off_kt else 0
        if cur == 0 and run_on >= 2:
            cur = 1
        elif cur == 1 and run_off >= 2:
            cur = 0
        state[i] = cur
    return state


def state_at(rep: Reports, states: np.ndarray, t_s) -> np.ndarray:
    i = np.searchsorted(rep.time_s, np.asarray(t_s), side="right") - 1
    return states[np.clip(i, 0, None)]


def _fmt(x, nd=2):
    return "M" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def write_iem_csv(rep: Reports, path: Path, start_s: float, end_s: float) -> int:
    """Write one station's reports in [start_s, end_s) as IEM ASOS CSV; returns the number of rows."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = 0
    with open(path, "w", newline="", encoding="ascii") as f:
        wr = csv.writer(f, lineterminator="\n")
        wr.writerow(IEM_COLUMNS)
        for i in range(rep.time_s.size):
            t = rep.time_s[i]
            if not start_s <= t < end_s or rep.defect[i] == "missing":
                continue
            o = rep.fields[i]
            valid = pd.Timestamp(t, unit="s", tz="UTC").strftime("%Y-%m-%d %H:%M")
            rec = dict.fromkeys(IEM_COLUMNS, "M")
            rec.update(station=rep.station, valid=valid, metar=rep.text[i].replace(",", " "))
            if rep.defect[i] == "":
                tf, dwf = o["t_c"] * 9 / 5 + 32, o["td_c"] * 9 / 5 + 32
                es = lambda c: 6.112 * math.exp(17.62 * c / (243.12 + c))  # noqa: E731
                rec.update(tmpf=_fmt(tf), dwpf=_fmt(dwf), relh=_fmt(100 * es(o["td_c"]) / es(o["t_c"])),
                           drct=_fmt(o["dir"]), sknt=_fmt(o["speed"]), alti=_fmt(o["qnh"] * 0.0295300),
                           vsby=_fmt(min(o["vis_m"], 10000) / 1609.344), gust=_fmt(o["gust"]), feel=_fmt(tf),
                           p01i="0.00" if not o["wx"] or o["wx"] == "BR" else "M",
                           wxcodes=o["wx"] or "M")
                for k, c in enumerate(o["clouds"][:4]):
                    rec[f"skyc{k + 1}"] = c[0]
                    rec[f"skyl{k + 1}"] = _fmt(float(c[1] * 100))
            wr.writerow([rec[c] for c in IEM_COLUMNS])
            rows += 1
    return rows
