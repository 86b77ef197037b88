"""The day-by-day traffic list: LEBL→LEMD shuttles plus the other traffic the feed also carries."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.synth.metar_synth import Reports, state_at
from pipeline.synth.plans import AIRLINES, FLEET, Fleet, FlightMeta, _choice

OTHER_KINDS = (("lebl_other", 0.25), ("other_lemd", 0.25), ("lemd_lebl", 0.25), ("overflight", 0.25))
LEBL_OTHER_DEST = ("LEMG", "LPPT", "LEAL", "LEPA", "LEST")
OTHER_LEMD_ORIGIN = ("LEPA", "LEVC", "LEZG", "LFPG", "LIRF", "LFML")
OVERFLIGHTS = (("LFPG", "LEMG"), ("EGLL", "LEAL"), ("LIRF", "LPPT"), ("LFML", "LEST"), ("LEPA", "LEBB"))
FOREIGN_PREFIXES = (0x340000, 0x3C0000, 0x400000, 0x380000, 0x4CA000, 0x300000)
ASSIGN_LEAD_S = 45 * 60.0
"""The LEMD arrival configuration is the one in force when the flight reaches the arrival fixes (≈ t0 + 45 min)."""


def _callsign(airline: str, t_s: float, used: set) -> str:
    slot = int((t_s % 86400.0) // 1800.0)
    base = {"IBE": 400, "VLG": 1000, "AEA": 5000}[airline] + 2 * slot
    num = base
    day = int(t_s // 86400)
    while (day, airline, num) in used:
        num += 1
    used.add((day, airline, num))
    return f"{airline}{num:04d}"


def build_traffic(rng: np.random.Generator, dep_s: np.ndarray, spec, lemd: Reports, lemd_state, lebl: Reports,
                  lebl_state) -> tuple[list[FlightMeta], dict[str, str | None]]:
    fleets = {a: Fleet(rng, 0x340000 + 0x1000 * k, 14) for k, (a, _) in enumerate(AIRLINES)}
    used: set = set()
    metas: list[FlightMeta] = []
    prev_cs: dict[str, str | None] = {}
    change_times = lemd.time_s[np.flatnonzero(np.diff(lemd_state.astype(int)) != 0) + 1]
    for k, t in enumerate(dep_s):
        airline = _choice(rng, AIRLINES)
        fl = fleets[airline]
        tail = fl.take(t, 4 * 3600.0)
        cs = _callsign(airline, t, used)
        day = pd.Timestamp(t, unit="s", tz="UTC").strftime("%Y%m%d")
        t_assign = t + ASSIGN_LEAD_S
        recent_change = np.any((change_times <= t_assign) & (change_times > t_assign - 3600.0))
        meta = FlightMeta(
            flight_id=f"S{day}-{k:04d}", kind="lebl_lemd", icao24=fl.codes[tail], callsign=cs,
            aircraft_type=_choice(rng, FLEET), origin="LEBL", destination="LEMD", t_start_s=float(t),
            config="South" if state_at(lemd, lemd_state, t_assign) else "North",
            lebl_config="East" if state_at(lebl, lebl_state, t) else "West",
            holding=bool(rng.random() < (0.25 if recent_change else 0.05)),
        )
        meta.extra["squawk"] = "".join(str(d) for d in rng.integers(0, 8, 4))
        prev_cs[meta.flight_id] = fl.last_callsign[tail]
        fl.last_callsign[tail] = cs
        metas.append(meta)
    other, other_prev = other_traffic(rng, spec, lemd, lemd_state, lebl, lebl_state)
    prev_cs.update(other_prev)
    return metas + other, prev_cs


def other_traffic(rng: np.random.Generator, spec, lemd: Reports, lemd_state, lebl: Reports, lebl_state,
                  kinds=OTHER_KINDS) -> tuple[list[FlightMeta], dict[str, str | None]]:
    """``spec.other_per_day`` flights a day of the other ``kinds`` the feed also carries."""
    metas: list[FlightMeta] = []
    prev_cs: dict[str, str | None] = {}
    foreign = [Fleet(rng, p, 60) for p in FOREIGN_PREFIXES]
    n_days = spec.n_days
    counts = rng.poisson(spec.other_per_day, n_days)
    j = 0
    for d in range(n_days):
        day0 = spec.start_s + d * 86400.0
        times = np.sort(day0 + np.round(rng.uniform(4.5, 20.5, counts[d]) * 60.0) * 60.0)
        for t in times:
            kind = _choice(rng, kinds)
            fl = foreign[int(rng.integers(0, len(foreign)))]
            tail = fl.take(t, 3 * 3600.0)
            if kind == "lebl_other":
                org, dst = "LEBL", LEBL_OTHER_DEST[int(rng.integers(0, len(LEBL_OTHER_DEST)))]
            elif kind == "other_lemd":
                org, dst = OTHER_LEMD_ORIGIN[int(rng.integers(0, len(OTHER_LEMD_ORIGIN)))], "LEMD"
            elif kind == "lemd_lebl":
                org, dst = "LEMD", "LEBL"
            else:
                org, dst = OVERFLIGHTS[int(rng.integers(0, len(OVERFLIGHTS)))]
                if rng.random() < 0.5:
                    org, dst = dst, org
            airline = ("RYR", "EZY", "DLH", "AFR", "BAW", "IBE", "VLG")[int(rng.integers(0, 7))]
            cs = f"{airline}{int(rng.integers(10, 9999)):d}"
            cfg_t = t + (ASSIGN_LEAD_S if kind != "lemd_lebl" else 0.0)
            meta = FlightMeta(
                flight_id=f"O{pd.Timestamp(t, unit='s', tz='UTC'):%Y%m%d}-{j:04d}", kind=kind,
                icao24=fl.codes[tail], callsign=cs, aircraft_type=_choice(rng, FLEET), origin=org, destination=dst,
                t_start_s=float(t), config="South" if state_at(lemd, lemd_state, cfg_t) else "North",
                lebl_config="East" if state_at(lebl, lebl_state, t + (3300.0 if kind == "lemd_lebl" else 0.0)) else "West",
            )
            if kind in ("lebl_other", "overflight"):
                meta.config = ""
            meta.extra["squawk"] = "".join(str(x) for x in rng.integers(0, 8, 4))
            prev_cs[meta.flight_id] = fl.last_callsign[tail]
            fl.last_callsign[tail] = cs
            metas.append(meta)
            j += 1
    return metas, prev_cs
