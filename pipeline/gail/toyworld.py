"""A small generated world for the GAIL tests and benchmark: a weather cube, a route and expert flights.

The expert is a known state-feedback law (steer toward the destination with a latitude-dependent turn, push
by the u wind, descend toward a distance-dependent glide altitude), so imitation quality can be measured
against held-out expert trajectories. This is not the project's synthetic world (``pipeline.synth``); it
only exists so the trainer can be built and tested without ingest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.airports import Airport
from pipeline.config import BoundingBox, RouteConfig
from pipeline.features import METAR_FEATURES
from pipeline.weather.cube import NOAA_FEATURES, WeatherCube

T0_S = 1_459_468_800.0  # 2016-04-01 00:00 UTC, the paper's month
TOY_DEST = Airport("TOYD", "toy destination", 40.5, -0.8, 600.0)
SPEED_DEG = 0.01
"""Ground speed in degrees per Δt (≈ 170 m/s at 5 s)."""


def toy_route(destination: Airport = TOY_DEST, name: str = "TOY-TOYD", dt_s: float = 5.0) -> RouteConfig:
    """Flights come from ~1.8° east of ``destination``; the box leaves 0.7° west and 0.9° north/south."""
    lo, la = destination.lon_deg, destination.lat_deg
    box = BoundingBox(lo - 0.7, lo + 2.3, la - 0.9, la + 0.9)
    return RouteConfig(name, None, destination, box, 5000.0, dt_s, 30000.0)


def toy_bbox_yaml(route: RouteConfig) -> dict:
    b = route.bbox
    return {"lon_min": b.lon_min, "lon_max": b.lon_max, "lat_min": b.lat_min, "lat_max": b.lat_max}


def toy_cube(route: RouteConfig | None = None, days: float = 2.0, rng: np.random.Generator | None = None) -> WeatherCube:
    """Smooth fields on a 0.25° grid around the route, 10 levels, 6-hourly, with small random ripples."""
    route = route or toy_route()
    rng = rng or np.random.default_rng(0)
    lo, la = route.destination.lon_deg, route.destination.lat_deg
    time_s = T0_S + np.arange(0.0, days * 86400.0 + 1, 6 * 3600.0)
    level = np.array([150.0, 200, 250, 300, 400, 500, 700, 850, 925, 1000])
    lat = la - 1.5 + np.arange(0.0, 3.01, 0.25)
    lon = lo - 1.2 + np.arange(0.0, 4.01, 0.25)
    T, L, Y, X = np.meshgrid(np.arange(time_s.size), level, lat, lon, indexing="ij")
    ripple = rng.normal(0, 1, (time_s.size, 1, lat.size, lon.size))
    iso = {
        "t_k": 216.0 + 72.0 * (L / 1000.0) + 1.5 * np.sin(Y - 40) + 0.5 * ripple,
        "r_pct": np.clip(50 + 30 * np.sin(X * 1.3 + T * 0.4) + 5 * ripple, 0, 100),
        "u_mps": 8.0 + 25.0 * (1 - L / 1000.0) + 4 * np.cos(Y * 2 + T * 0.3) + ripple,
        "v_mps": 3.0 * np.sin(X * 2 - T * 0.2) + ripple,
    }
    t2, y2, x2 = np.meshgrid(np.arange(time_s.size), lat, lon, indexing="ij")
    sfc = {
        "sp_pa": 101325.0 - 3000 * np.cos(y2 - 40.5) + 200 * np.sin(x2 + t2 * 0.3),
        "gust_mps": 6 + 3 * np.sin(x2 * 3 + t2),
    }
    return WeatherCube(time_s, level, lat, lon, {k: v.astype(np.float32) for k, v in iso.items()},
                       {k: v.astype(np.float32) for k, v in sfc.items()})


def expert_action(lon, lat, alt, u_mps, dest: Airport = TOY_DEST):
    """The toy expert's (Δlon, Δlat, Δalt) per Δt at a state (numpy, vectorised)."""
    dx, dy = dest.lon_deg - lon, dest.lat_deg - lat
    dist = np.hypot(dx, dy) + 1e-9
    turn = 0.6 * np.clip((lat - dest.lat_deg) / 0.5, -1, 1) * np.clip(dist - 0.2, 0, 1)
    c, s = np.cos(turn), np.sin(turn)
    hx, hy = (c * dx - s * dy) / dist, (s * dx + c * dy) / dist
    step = np.minimum(SPEED_DEG, dist)
    glide_alt = 600.0 + 7000.0 * np.clip(dist, 0, 1.3)
    return step * hx + 2e-5 * u_mps, step * hy, np.clip(0.04 * (glide_alt - alt), -40, 25)


def toy_flights(cube: WeatherCube, n_flights: int, rng: np.random.Generator, max_points: int = 600,
                route: RouteConfig | None = None) -> pd.DataFrame:
    """Enriched-trajectory rows (docs/architecture.md columns) of ``n_flights`` expert flights."""
    route = route or toy_route()
    dest = route.destination
    rows = []
    for f in range(n_flights):
        lon, lat = dest.lon_deg + 1.8 + rng.uniform(-0.15, 0.15), dest.lat_deg + rng.uniform(-0.6, 0.6)
        alt = rng.uniform(8500, 10500)
        t0 = T0_S + rng.uniform(0, 86400.0)
        metar = [rng.uniform(0, 360), rng.uniform(0, 25), rng.uniform(29.6, 30.3), 6.21, 0.0]
        pts = []
        for k in range(max_points):
            t = t0 + k * route.dt_s
            pts.append((k, t, lon, lat, alt))
            d_m = 6_371_008.8 * np.deg2rad(np.hypot((lon - dest.lon_deg) * np.cos(np.deg2rad(lat)), lat - dest.lat_deg))
            if d_m <= route.arrival_radius_m * 0.8:
                break
            u = cube.sample(lon, lat, alt, t)["u_mps"]
            a = expert_action(lon, lat, alt, float(u), dest)
            lon, lat, alt = lon + float(a[0]), lat + float(a[1]), alt + float(a[2])
        p = np.array(pts)
        feats = cube.sample(p[:, 2], p[:, 3], p[:, 4], p[:, 1])
        df = pd.DataFrame({"flight_id": f"toy{f:04d}", "route": route.name, "step": p[:, 0].astype(np.int32),
                           "time_s": p[:, 1], "lon_deg": p[:, 2], "lat_deg": p[:, 3], "alt_m": p[:, 4]})
        for k in NOAA_FEATURES:
            df[k] = feats[k]
        for k, v in zip(METAR_FEATURES, metar, strict=True):
            df[k] = v
        rows.append(df)
    return pd.concat(rows, ignore_index=True)


def write_training_lake(root: Path, n_flights: int, cluster_keys: list[str], rng: np.random.Generator,
                        n_test: int = 2) -> Path:
    """A data lake holding exactly what the training stage reads, for route ``LEBL-LEMD``.

    The toy route ends at Madrid-Barajas (so ``routes.yaml`` names real airports) and the warehouse gets
    ``enriched_trajectories`` and ``gfs_fields`` of April 2016, a ``train_test_split`` with ``n_test`` test
    flights, and ``trajectory_clusters`` dealing the flights round-robin to ``cluster_keys`` — the tables
    the cluster and OnePolicy training assets load, without running ingest and clustering first.
    """
    import yaml

    from pipeline.airports import airport
    from pipeline.lake import DataLake

    if n_flights < n_test + len(cluster_keys):
        raise ValueError(f"{n_flights} flights cannot give {n_test} test flights and one per cluster {cluster_keys}")
    route = toy_route(airport("LEMD"), name="LEBL-LEMD")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    (root / "routes.yaml").write_text(yaml.safe_dump({"routes": [{
        "name": route.name, "origin": "LEBL", "destination": "LEMD", "bbox": toy_bbox_yaml(route),
        "arrival_radius_km": 5.0, "dt_s": route.dt_s}]}))
    cube = toy_cube(route)
    df = toy_flights(cube, n_flights, rng, route=route)
    lake = DataLake(root)
    paths = {"enriched": lake.table_path("enriched_trajectories", "2016-04"),
             "gfs": lake.table_path("gfs_fields", "2016-04", "nc"),
             "split": lake.table_path("train_test_split", "split"),
             "clusters": lake.table_path("trajectory_clusters", "clusters")}
    for p in paths.values():
        p.parent.mkdir(parents=True, exist_ok=True)
    df.to_parquet(paths["enriched"])
    cube.save(paths["gfs"])
    ids = sorted(df["flight_id"].unique())
    pd.DataFrame({"flight_id": ids, "route": route.name,
                  "split": ["test"] * n_test + ["train"] * (len(ids) - n_test)}).to_parquet(paths["split"])
    pd.DataFrame({"flight_id": ids, "route": route.name,
                  "cluster_key": [cluster_keys[i % len(cluster_keys)] for i in range(len(ids))],
                  "is_medoid": False, "assignment_ndtw": 0.0}).to_parquet(paths["clusters"])
    return root
