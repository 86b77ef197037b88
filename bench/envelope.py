"""The kinematic envelope's re-flight (``pipeline.predict.envelope.fly_within``) against its per-step reference.

A forecast re-flies its runs within the envelope twice and its consensus track once, one step of all rows at a time;
each step is a few dozen small numpy operations and two pyproj geodesic calls, so its cost is per step, not per row.
``fly_within`` makes the step's constants once per flight (the limits per step, the aerodromes' haversine terms),
keeps the stepping rows gathered until the set of them changes, and skips the aerodromes' floors where no point is
near one. The reference (``reference_fly``) is the same flight as a loop of one self-contained step function, which
gathers the stepping rows, makes the constants and computes every floor at every step.

This bench forecasts the route's example start (``GET /routes``' ``example``) with ``--runs`` runs for ``--seeds``
seeds, records every ``fly_within`` call the forecast makes, replays each both ways (``--repeats`` times,
alternating), checks that both give the same points bit for bit, and prints the total of each per forecast and
their ratio. Usage::

    python bench/envelope.py --data-root DATA [--route LEBL-LEMD] [--runs 40] [--seeds 4] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forecast_latency import example_forecast  # noqa: E402

import pipeline.predict.api as api  # noqa: E402
from pipeline.forecast import forecaster  # noqa: E402
from pipeline.geo import GEOD, haversine_m  # noqa: E402
from pipeline.predict import envelope  # noqa: E402


def reference_step(here_xyz, target_xyz, prev_az_deg, dt_s, e, destination_lon_lat, floor_m, floor_radius_m, ground):
    """One step as a function of its inputs alone: the limits, the zones and their terms made anew
    (``GroundFloor.zone_terms`` / ``at_terms``), the aerodromes' floors tested whether or not a point is near one."""
    x0, y0, z0 = here_xyz[:, 0], here_xyz[:, 1], here_xyz[:, 2]
    az, _, dist = GEOD.inv(x0, y0, target_xyz[:, 0], target_xyz[:, 1])
    az = np.asarray(az, dtype=float)
    dist = np.minimum(np.asarray(dist, dtype=float), e.safety * e.max_ground_speed_mps * dt_s)
    turn_max_deg = e.safety * e.max_turn_rate_deg_s * dt_s
    turn = (az - prev_az_deg + 180.0) % 360.0 - 180.0
    sharp = np.isfinite(turn) & (np.abs(turn) > turn_max_deg)
    az = np.where(sharp, prev_az_deg + np.sign(turn) * turn_max_deg, az)
    x1, y1, _ = GEOD.fwd(x0, y0, az, dist)
    x1, y1 = np.asarray(x1, dtype=float), np.asarray(y1, dtype=float)
    climb_max_m = e.safety * e.max_vertical_rate_mps * dt_s
    z1 = z0 + np.clip(target_xyz[:, 2] - z0, -climb_max_m, climb_max_m)
    if ground is not None:
        dest_floor = ground.destination_elevation_m if floor_m is None else floor_m
        terms = ground.zone_terms(x1, y1)
        hold = ground.within_terms(terms, ground.radius_m * e.floor_hold_factor)
        for z, zone_floor in enumerate([dest_floor, *(elev for _, _, elev in ground.aerodromes)]):
            if hold[z].any():
                z1 = np.where(hold[z], np.maximum(z1, np.minimum(zone_floor, z0 + climb_max_m)), z1)
        z1 = np.maximum(z1, ground.at_terms(terms, dest_floor))
    elif floor_m is not None:
        near = haversine_m(x1, y1, *destination_lon_lat) <= floor_radius_m * e.floor_hold_factor
        if near.any():
            z1 = np.where(near, np.maximum(z1, np.minimum(floor_m, z0 + climb_max_m)), z1)
    return np.column_stack([x1, y1, z1]), np.where(dist >= e.min_turn_step_m, az, np.nan)


def reference_fly(start_xyz, points, dt_s, env, *, destination_lon_lat=None, floor_m=None, floor_radius_m=30_000.0,
                  ground=None) -> np.ndarray:
    """``fly_within`` as a loop of ``reference_step``: the stepping rows gathered, and the constants made, every
    step."""
    start = np.asarray(start_xyz, dtype=float).reshape(-1, 3)
    pts = np.asarray(points, dtype=float)
    n_rows = len(start)
    floor = None
    if ground is not None:
        floor = np.broadcast_to(np.asarray(ground.destination_elevation_m if floor_m is None else floor_m,
                                           dtype=float), (n_rows,))
    elif floor_m is not None:
        floor = np.broadcast_to(np.asarray(floor_m, dtype=float), (n_rows,))
    out = np.full_like(pts, np.nan)
    here = start.copy()
    prev_az = np.full(n_rows, np.nan)
    finite = np.isfinite(pts).all(axis=2)
    stepping = np.flatnonzero(finite.any(axis=0))
    for k in range(int(stepping[-1]) + 1 if len(stepping) else 0):
        go = finite[:, k]
        n_go = int(np.count_nonzero(go))
        if n_go == 0:
            continue
        idx = slice(None) if n_go == n_rows else np.flatnonzero(go)
        here[idx], prev_az[idx] = reference_step(here[idx], pts[idx, k], prev_az[idx], dt_s, env,
                                                destination_lon_lat, None if floor is None else floor[idx],
                                                floor_radius_m, ground)
        out[idx, k] = here[idx]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", required=True, type=Path)
    ap.add_argument("--route", default=None, help="route name (default: the lake's first)")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    name, models, start, weather, _ = example_forecast(args.data_root, args.route)

    calls = []
    fly = envelope.fly_within

    def recording(*a, **k):
        calls.append((a, k))
        return fly(*a, **k)

    envelope.fly_within = forecaster.fly_within = recording
    try:
        for seed in range(args.seeds):
            api.forecast_flight(models, start, weather, n_runs=args.runs, seed=seed)
    finally:
        envelope.fly_within = forecaster.fly_within = fly
    steps = sum(a[1].shape[1] for a, _ in calls)
    print(f"route {name}, runs {args.runs}, {args.seeds} forecasts: {len(calls)} fly_within calls, {steps} steps "
          f"({steps / args.seeds:.0f} per forecast), rows {sorted({a[1].shape[0] for a, _ in calls})}")

    times = {"reference": [], "fly_within": []}
    for r in range(args.repeats):
        order = [("reference", reference_fly), ("fly_within", fly)]
        for label, f in order if r % 2 == 0 else order[::-1]:
            t = time.perf_counter()
            outs = [f(*a, **k) for a, k in calls]
            times[label].append((time.perf_counter() - t) / args.seeds)
            if label == "reference":
                want = outs
            else:
                got = outs
        for w, g in zip(want, got, strict=True):
            if not np.array_equal(w, g, equal_nan=True):
                raise SystemExit("fly_within and its per-step reference differ")
    ref, ours = statistics.median(times["reference"]), statistics.median(times["fly_within"])
    print(f"per forecast: per-step reference {ref:.3f} s, fly_within {ours:.3f} s (p50 of {args.repeats}); "
          f"ratio {ref / ours:.2f}x faster; the same points bit for bit")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
