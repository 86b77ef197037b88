"""Weather enrichment of resampled trajectories (paper §5.1: "demonstrated trajectories are enriched with
eleven numerical variables": six NOAA/GFS features at each point's position, pressure level and time, and
five METAR features of the destination airport at arrival).

The GFS features come from ``WeatherCube.sample`` (ISA pressure level from the barometric ``alt_m``, linear
in time and pressure, bilinear in lat/lon). A point outside the cube is an error naming the flight.
The METAR features are those of the destination's last report at or before arrival that has all five
features, at most ``metar_max_age_s`` old, with the architecture's conventions: VRB → 0° and
``metar_wind_is_vrb``; no gust group → 0 kt.

Either source may be absent for a month (no GRIB files, or no METAR report valid in it): ``cube`` or
``observations`` is then None and the tables have no columns for that source (``pipeline.inputs``); nothing
stands in for the missing values.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.config import RouteConfig
from pipeline.features import METAR_FEATURES
from pipeline.ingest.geo import group_starts
from pipeline.weather.cube import NOAA_FEATURES, WeatherCoverageError, WeatherCube

FLIGHT_BASE_COLUMNS = ("flight_id", "route", "month", "t0_s", "arrival_time_s", "duration_s", "n_points")
FLIGHT_METAR_COLUMNS = ("metar_report_time_s", *METAR_FEATURES, "metar_wind_is_vrb")
FLIGHT_COLUMNS = FLIGHT_BASE_COLUMNS + FLIGHT_METAR_COLUMNS
"""``enriched_flights`` with METAR; without it the month's table has ``FLIGHT_BASE_COLUMNS`` only."""


class EnrichmentError(ValueError):
    """Enrichment impossible for some flights (weather or METAR coverage); the message names them."""


class FlightWeatherCoverageError(EnrichmentError, WeatherCoverageError):
    """Trajectory points outside the GFS cube; ``flight_ids`` lists the flights concerned."""

    def __init__(self, message: str, flight_ids: list[str]):
        super().__init__(message)
        self.flight_ids = flight_ids


def _outside_cube(cube: WeatherCube, lon, lat, alt, t) -> np.ndarray:
    def out(x, c):
        return ~np.isfinite(x) | (x < c[0]) | (x > c[-1])

    return out(lon, cube.lon_deg) | out(lat, cube.lat_deg) | out(t, cube.time_s) | ~np.isfinite(alt)


def sample_noaa_features(traj: pd.DataFrame, cube: WeatherCube) -> dict[str, np.ndarray]:
    """The six NOAA features at every trajectory point; raises naming the flights the cube does not cover."""
    args = (traj["lon_deg"].to_numpy(), traj["lat_deg"].to_numpy(), traj["alt_m"].to_numpy(), traj["time_s"].to_numpy())
    try:
        outside = _outside_cube(cube, *args)
        if outside.any():  # checked here too: a cube with a single valid time does not flag times itself
            raise WeatherCoverageError(f"{int(outside.sum())} of {outside.size} points outside the cube (time "
                                       f"{cube.time_s[0]:.0f}…{cube.time_s[-1]:.0f} s, lat {cube.lat_deg[0]}…"
                                       f"{cube.lat_deg[-1]}, lon {cube.lon_deg[0]}…{cube.lon_deg[-1]})", outside)
        return cube.sample(*args)
    except WeatherCoverageError as exc:
        bad = np.asarray(exc.bad_mask).ravel() if exc.bad_mask is not None else np.ones(len(traj), dtype=bool)
        sub = traj.loc[bad]
        per_flight = sub.groupby("flight_id", sort=True)["time_s"].agg(["min", "max", "size"])
        ids = per_flight.index.tolist()
        listing = "; ".join(
            f"{fid} ({int(r['size'])} points, {pd.Timestamp(r['min'], unit='s', tz='UTC'):%Y-%m-%d %H:%M}…"
            f"{pd.Timestamp(r['max'], unit='s', tz='UTC'):%H:%M} UTC)" for fid, r in per_flight.head(5).iterrows())
        raise FlightWeatherCoverageError(
            f"weather cube does not cover {len(ids)} flight(s): {listing}{' …' if len(ids) > 5 else ''}. "
            f"Cube: {exc}", ids) from None


def destination_metar(arrivals: pd.DataFrame, observations: pd.DataFrame, max_age_s: float) -> pd.DataFrame:
    """For each (flight_id, station, arrival_time_s): the five METAR features of the last complete report."""
    obs = observations.copy()
    obs["metar_wind_dir_deg"] = np.where(obs["wind_is_vrb"], 0.0, obs["wind_dir_deg"])
    obs["metar_wind_speed_kt"] = obs["wind_speed_kt"]
    obs["metar_altimeter_inhg"] = obs["altimeter_inhg"]
    obs["metar_visibility_mi"] = obs["visibility_mi"]
    obs["metar_gust_kt"] = obs["gust_kt"].fillna(0.0)
    obs = obs[np.isfinite(obs[list(METAR_FEATURES)].to_numpy()).all(axis=1)]
    out = []
    for station, group in arrivals.groupby("station", sort=False):
        rep = obs[obs["station"] == station].sort_values("valid_time_s", kind="stable")
        t_rep = rep["valid_time_s"].to_numpy()
        i = np.searchsorted(t_rep, group["arrival_time_s"].to_numpy(), side="right") - 1
        ok = i >= 0
        age = np.where(ok, group["arrival_time_s"].to_numpy() - t_rep[np.maximum(i, 0)] if len(t_rep) else np.inf, np.inf)
        bad = ~ok | (age > max_age_s)
        if bad.any():
            fl = group.loc[bad, "flight_id"].tolist()
            raise EnrichmentError(
                f"no complete {station} METAR within {max_age_s / 3600:.1f} h before arrival for {len(fl)} "
                f"flight(s): {', '.join(fl[:5])}{' …' if len(fl) > 5 else ''} ({len(t_rep)} usable {station} reports)")
        sel = rep.iloc[i]
        frame = pd.DataFrame({"flight_id": group["flight_id"].to_numpy(),
                              "metar_report_time_s": sel["valid_time_s"].to_numpy()})
        for c in METAR_FEATURES:
            frame[c] = sel[c].to_numpy(dtype=np.float64)
        frame["metar_wind_is_vrb"] = sel["wind_is_vrb"].to_numpy(dtype=bool)
        out.append(frame)
    if not out:
        return pd.DataFrame(columns=["flight_id", "metar_report_time_s", *METAR_FEATURES, "metar_wind_is_vrb"])
    return pd.concat(out, ignore_index=True)


def enrich_trajectories(traj: pd.DataFrame, cube: WeatherCube | None, observations: pd.DataFrame | None,
                        routes: list[RouteConfig], month: str, metar_max_age_s: float = 3 * 3600.0
                        ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``enriched_trajectories`` and ``enriched_flights`` (docs/architecture.md) for one month.

    ``cube`` None: the month has no GRIB, so the points get no NOAA columns; ``observations`` None: no METAR,
    so neither table gets METAR columns."""
    traj = traj.sort_values(["flight_id", "step"], kind="stable", ignore_index=True)
    noaa = None
    if cube is not None:
        noaa = sample_noaa_features(traj, cube) if len(traj) else {k: np.zeros(0) for k in NOAA_FEATURES}
    fid = traj["flight_id"].to_numpy()
    first = np.flatnonzero(group_starts(fid))
    last = np.append(first[1:] - 1, len(fid) - 1) if len(fid) else first
    dest = {r.name: r.destination.icao for r in routes}
    route = traj["route"].to_numpy()[first]
    unknown = sorted(set(route) - set(dest))
    if unknown:
        raise EnrichmentError(f"trajectories reference route(s) {unknown} that routes.yaml does not define")
    t = traj["time_s"].to_numpy()
    flights = pd.DataFrame({
        "flight_id": fid[first], "route": route, "month": month, "t0_s": t[first], "arrival_time_s": t[last],
        "duration_s": t[last] - t[first], "n_points": (last - first + 1).astype(np.int64),
        "station": [dest[r] for r in route],
    })
    if observations is not None:
        met = destination_metar(flights[["flight_id", "station", "arrival_time_s"]], observations, metar_max_age_s)
        flights = flights.drop(columns="station").merge(met, on="flight_id", how="left", validate="one_to_one")
        flights = flights[list(FLIGHT_COLUMNS)]
    else:
        flights = flights[list(FLIGHT_BASE_COLUMNS)]
    if flights.empty:  # a month without a kept flight: the same dtypes as a month with some
        metar_types = ({"metar_report_time_s": np.float64, **dict.fromkeys(METAR_FEATURES, np.float64),
                        "metar_wind_is_vrb": bool} if observations is not None else {})
        flights = flights.astype({"flight_id": object, "route": object, "month": object, **metar_types})

    enriched = traj.copy()
    if noaa is not None:
        for k in NOAA_FEATURES:
            enriched[k] = np.asarray(noaa[k], dtype=np.float64)
    if observations is not None:
        per_point = np.repeat(np.arange(len(first)), last - first + 1) if len(fid) else np.zeros(0, dtype=np.int64)
        for c in METAR_FEATURES:
            enriched[c] = flights[c].to_numpy(dtype=np.float64)[per_point]
    return enriched, flights
