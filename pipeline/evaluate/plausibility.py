"""Physical plausibility of predicted tracks: what an airliner cannot do, counted per run.

For every predicted point (step ≥ 1; the step from the start state to the first predicted point counts as
predicted motion), with Δt the time between consecutive points:

* ``n_below_floor``: the point lies below the ground floor of the route (``pipeline.forecast.ground``),
  anywhere along it: within ``EvaluationConfig.floor_radius_m`` of the destination its field elevation
  (``Airport.elevation_m``, from airportsdata), within that radius of the origin (when the route has one) the
  origin's, and elsewhere sea level (lower where an aerodrome of the route lies below it): the project has no
  terrain model, so away from the aerodromes only a point below sea level is known to be underground. Track
  altitudes are pressure altitudes (referenced to 1013.25 hPa, as surveillance reports them), so the
  destination's floor is its field pressure altitude under the destination's QNH
  (``field_pressure_altitude_m``): on a 1030 hPa day a flight over the runway reads about 140 m below the
  field elevation. Without a QNH the field elevation itself is the floor. Points less than ``floor_margin_m``
  below the floor are not counted (the aerodrome elevation is the landing area's highest point; the runway
  ends lie lower);
* ``n_overspeed``: ground speed of the step ending at the point (great-circle distance / Δt) above
  ``max_ground_speed_mps``;
* ``n_vertical_rate``: |Δalt / Δt| of that step above ``max_vertical_rate_mps``;
* ``n_turn_rate``: at a point between two steps, each at least ``min_turn_step_m`` long, the change of course
  (geodesic azimuths, wrapped to ±180°) over Δt above ``max_turn_rate_deg_s``.

``plausibility_counts`` gives one row per run; ``summarise_plausibility`` per setting and M the fraction of
runs with at least one violation and the violations per 1000 predicted points.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.config import RouteConfig
from pipeline.evaluate.config import EvaluationConfig
from pipeline.features import METAR_FEATURES
from pipeline.forecast.ground import GroundFloor
from pipeline.geo import GEOD
from pipeline.weather.isa import field_pressure_altitude_m

RUN_KEYS = ["setting", "route", "flight_id", "M", "run"]
VIOLATIONS = ("n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate")
ALTIMETER = METAR_FEATURES[2]
"""The METAR feature holding the altimeter setting (QNH, inHg)."""


def flight_floors_m(tests) -> dict[tuple[str, str], float]:
    """(route, flight_id) → the destination's floor (within ``floor_radius_m`` of it): its field pressure
    altitude under the flight's forecast destination QNH (``RouteTestSet.flights``' altimeter feature)."""
    out = {}
    for test in tests:
        qnh = test.flights[ALTIMETER] if ALTIMETER in test.flights else pd.Series(np.nan, index=test.flights.index)
        floors = field_pressure_altitude_m(test.route.destination.elevation_m, qnh.to_numpy(dtype=float))
        out.update({(test.route.name, str(f)): float(z) for f, z in zip(test.flights["flight_id"], floors, strict=True)})
    return out


def point_violations(lon_deg, lat_deg, alt_m, time_s, track_start, route: RouteConfig, config: EvaluationConfig,
                     floor_m=None) -> dict[str, np.ndarray]:
    """Boolean per point of concatenated tracks (``track_start`` True at each track's step 0) for each check;
    ``floor_m`` (per point or one value; default the field elevation) is the destination's floor, the rest of
    the ground floor is the route's (``GroundFloor.for_route`` with ``config.floor_radius_m``)."""
    lon, lat, alt, t = (np.asarray(a, dtype=float) for a in (lon_deg, lat_deg, alt_m, time_s))
    first = np.asarray(track_start, dtype=bool)
    n = len(lon)
    floor = GroundFloor.for_route(route, config.floor_radius_m).at(lon, lat, floor_m)
    below = ~first & (alt < floor - config.floor_margin_m)
    # step k → k + 1 (valid where k + 1 continues the same track)
    az, _, dist = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:]) if n > 1 else (np.zeros(0),) * 3
    dist, az = np.asarray(dist, dtype=float), np.asarray(az, dtype=float)
    same = ~first[1:]
    dt = np.where(same, np.diff(t), np.nan) if n > 1 else np.zeros(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fast = same & (dist / dt > config.max_ground_speed_mps)
        steep = same & (np.abs(np.diff(alt)) / dt > config.max_vertical_rate_mps)
        moving = same & (dist >= config.min_turn_step_m)
        turn = (az[1:] - az[:-1] + 180.0) % 360.0 - 180.0
        sharp = moving[:-1] & moving[1:] & (np.abs(turn) / dt[1:] > config.max_turn_rate_deg_s)
    pad = np.zeros(1, dtype=bool)
    return {"n_below_floor": below, "n_overspeed": np.r_[pad, fast], "n_vertical_rate": np.r_[pad, steep],
            "n_turn_rate": np.r_[pad, sharp, pad] if n > 1 else np.zeros(n, dtype=bool)}


def plausibility_counts(predictions: pd.DataFrame, routes: dict[str, RouteConfig], config: EvaluationConfig,
                        floors_m: dict[tuple[str, str], float] | None = None) -> pd.DataFrame:
    """One row per run of ``predictions``: RUN_KEYS, n_pred_points and the VIOLATIONS counts. ``floors_m``
    (``flight_floors_m``) gives each flight's destination floor; flights not in it get the field elevation.
    Below-floor points count anywhere along the route (``point_violations``)."""
    parts = []
    for route_name, p in predictions.groupby("route", observed=True, sort=True):
        if route_name not in routes:
            raise ValueError(f"plausibility_counts: predictions for route {route_name!r}, which is not configured")
        p = p.sort_values(RUN_KEYS + ["step"], kind="stable")
        step = p["step"].to_numpy()
        route = routes[route_name]
        floor = None
        if floors_m:
            floor = np.array([floors_m.get((str(route_name), str(f)), route.destination.elevation_m)
                              for f in p["flight_id"].astype(str)])
        v = point_violations(p["lon_deg"], p["lat_deg"], p["alt_m"], p["time_s"], step == 0, route, config, floor)
        flags = pd.DataFrame({k: v[k].astype(np.int64) for k in VIOLATIONS})
        flags["n_pred_points"] = (step > 0).astype(np.int64)
        keys = p[RUN_KEYS].reset_index(drop=True)
        parts.append(pd.concat([keys, flags], axis=1).groupby(RUN_KEYS, observed=True, sort=True).sum().reset_index())
    cols = [*RUN_KEYS, "n_pred_points", *VIOLATIONS]
    return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)


def summarise_plausibility(counts: pd.DataFrame) -> pd.DataFrame:
    """Per (setting, M): runs, the fraction of runs with ≥ 1 violation (any check and each) and violations per
    1000 predicted points (each check)."""
    c = counts.assign(M=counts["M"].astype(float), any=(counts[list(VIOLATIONS)].sum(axis=1) > 0))
    g = c.groupby(["setting", "M"], observed=True, sort=True)
    out = pd.DataFrame({"runs": g.size(), "runs_violating": g["any"].mean()})
    for k in VIOLATIONS:
        name = k.removeprefix("n_")
        out[f"runs_{name}"] = g[k].apply(lambda s: float((s > 0).mean()))
    points = g["n_pred_points"].sum()
    for k in VIOLATIONS:
        out[f"{k.removeprefix('n_')}_per_1000_points"] = 1000.0 * g[k].sum() / points
    return out.reset_index()


def with_plausibility(metrics: pd.DataFrame, counts: pd.DataFrame) -> pd.DataFrame:
    """``metrics`` (one row per run) with the VIOLATIONS counts of ``plausibility_counts`` as extra columns.
    M is matched to 6 decimals (the predictions table stores it as float32); a run without counts is an error."""
    def key(frame: pd.DataFrame) -> pd.DataFrame:
        k = frame[RUN_KEYS].astype({"setting": str, "route": str, "flight_id": str, "run": np.int64})
        return k.assign(M=frame["M"].astype(float).round(6))

    counts = counts.reset_index(drop=True)
    right = pd.concat([key(counts), counts[list(VIOLATIONS)]], axis=1)
    merged = key(metrics.reset_index(drop=True)).merge(right, on=RUN_KEYS, how="left", validate="one_to_one")
    if merged[list(VIOLATIONS)].isna().any().any():
        missing = merged.loc[merged[list(VIOLATIONS)].isna().any(axis=1), RUN_KEYS].head(3).to_dict("records")
        raise ValueError(f"with_plausibility: runs without plausibility counts, e.g. {missing}")
    out = metrics.reset_index(drop=True).copy()
    for k in VIOLATIONS:
        out[k] = merged[k].astype(np.int64).to_numpy()
    return out


ACTUAL_FLIGHTS = "actual flights"
"""The setting label of the test flights' own points in the plausibility table (the checks' reference)."""


def actual_plausibility(tests, config: EvaluationConfig) -> pd.DataFrame:
    """``plausibility_counts`` of the test flights' own points after each start (labelled ``ACTUAL_FLIGHTS``):
    how often the checks flag real flights, the reference the predictions' counts are read against."""
    from pipeline.evaluate.starts import build_starts

    parts = []
    for test in tests:
        starts = build_starts(test, config.start_fractions)
        t = starts.table
        for i, future in enumerate(starts.future):
            xyz = np.vstack([t[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)[i][None, :], future])
            parts.append(pd.DataFrame({
                "setting": ACTUAL_FLIGHTS, "route": test.route.name, "flight_id": t["flight_id"].iat[i],
                "M": float(t["M"].iat[i]), "run": 0, "step": np.arange(len(xyz)),
                "time_s": float(t["time_s"].iat[i]) + test.route.dt_s * np.arange(len(xyz)),
                "lon_deg": xyz[:, 0], "lat_deg": xyz[:, 1], "alt_m": xyz[:, 2]}))
    if not parts:
        return pd.DataFrame(columns=[*RUN_KEYS, "n_pred_points", *VIOLATIONS])
    routes = {t.route.name: t.route for t in tests}
    return plausibility_counts(pd.concat(parts, ignore_index=True), routes, config, flight_floors_m(tests))
