"""The ingest chain run on worlds of one seed delivered as different feed profiles, and the measures that compare
them: landings kept per runway direction, false keeps, the flyability of the kept 5 s trajectories, and how far
apart the same flight's trajectories lie in two profiles.

The chain is the one the ingest assets run: ``read_radar_files`` → ``select_route_flights`` → ``clean_flights``
→ ``resample_flights`` (the routes' Δt, 5 s), with the given ``IngestConfig``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.synth.score import selection_scores

M_PER_DEG = 111195.0
ARRIVAL_MATCH_S = 600.0
"""Two profiles' kept flights are the same flight when they are the same aircraft and their last points (the
arrival) lie within this of each other (one aircraft's arrivals are hours apart)."""


@dataclass
class IngestRun:
    """One world's ingest: the flight summary, the kept 5 s trajectories and the world's truth flights."""

    summary: pd.DataFrame
    trajectories: pd.DataFrame
    truth: pd.DataFrame
    scores: dict
    """``pipeline.synth.score.selection_scores`` of the summary against the truth."""


def ingest_world(root: Path, cfg=None) -> IngestRun:
    """Run the ingest chain on the world under ``root`` (all its radar files, its ``routes.yaml``)."""
    from pipeline.config import load_routes
    from pipeline.ingest.clean import clean_flights
    from pipeline.ingest.config import IngestConfig
    from pipeline.ingest.flights import select_route_flights
    from pipeline.ingest.radar import read_radar_files
    from pipeline.ingest.resample import resample_flights

    cfg = cfg or IngestConfig()
    routes = load_routes(Path(root) / "routes.yaml")
    read = read_radar_files(sorted((Path(root) / "landing" / "radar").rglob("*.parquet")), cfg)
    sel = select_route_flights(read.points, routes, cfg)
    cleaned, _ = clean_flights(sel.points, cfg)
    traj = resample_flights(cleaned, {r.name: r.dt_s for r in routes})
    truth = pd.read_parquet(Path(root) / "truth" / "flights.parquet")
    return IngestRun(summary=sel.summary, trajectories=traj, truth=truth, scores=selection_scores(sel.summary, truth))


def step_rates(traj: pd.DataFrame) -> pd.DataFrame:
    """Per kept flight: the largest horizontal speed (m/s, great-circle distance over time) and vertical rate
    (|Δalt_m| over time, m/s) between consecutive trajectory points."""
    if traj.empty:
        return pd.DataFrame(columns=["flight_id", "max_step_mps", "max_vrate_mps"])
    t = traj.sort_values(["flight_id", "time_s"], kind="stable")
    fid = t["flight_id"].to_numpy()
    same = fid[1:] == fid[:-1]
    lon, lat = np.radians(t["lon_deg"].to_numpy()), np.radians(t["lat_deg"].to_numpy())
    a = np.sin(np.diff(lat) / 2) ** 2 + np.cos(lat[1:]) * np.cos(lat[:-1]) * np.sin(np.diff(lon) / 2) ** 2
    d = 2 * 6371008.8 * np.arcsin(np.sqrt(np.minimum(a, 1.0)))
    dt = np.diff(t["time_s"].to_numpy(dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(same, d / dt, np.nan)
        vr = np.where(same, np.abs(np.diff(t["alt_m"].to_numpy(dtype=float))) / dt, np.nan)
    steps = pd.DataFrame({"flight_id": fid[1:], "v": v, "vr": vr})[same]
    return steps.groupby("flight_id").agg(max_step_mps=("v", "max"), max_vrate_mps=("vr", "max")).reset_index()


def profile_scores(run: IngestRun) -> dict:
    """Landings kept per runway direction (``per_runway``: complete, kept, kept_share), the number of kept
    segments that are not a complete flight (``false_keeps``), and the largest step speed and vertical rate
    over the kept trajectories (``max_step_mps``, ``max_vrate_mps``)."""
    rates = step_rates(run.trajectories)
    per = run.scores["per_runway"][["config", "runway", "complete", "kept", "kept_share"]]
    return dict(per_runway=per.reset_index(drop=True), false_keeps=int(len(run.scores["wrongly_kept"])),
                kept=int((run.summary["status"] == "kept").sum()),
                max_step_mps=float(rates["max_step_mps"].max()) if len(rates) else np.nan,
                max_vrate_mps=float(rates["max_vrate_mps"].max()) if len(rates) else np.nan)


def match_kept_flights(a: IngestRun, b: IngestRun) -> pd.DataFrame:
    """Pairs (``flight_id_a``, ``flight_id_b``) of kept flights of two profiles that are the same aircraft with
    last points within ``ARRIVAL_MATCH_S``, the nearest such one; ``same_truth`` says whether both segments match
    the same truth flight (a check of the matching, not part of it)."""
    cols = ["flight_id", "icao24", "t_last_s"]
    ka = a.summary.loc[a.summary["status"] == "kept", cols].assign(truth=a.scores["truth_id"])
    kb = b.summary.loc[b.summary["status"] == "kept", cols].assign(truth=b.scores["truth_id"])
    m = ka.merge(kb, on="icao24", suffixes=("_a", "_b"))
    m["dt"] = (m["t_last_s_a"] - m["t_last_s_b"]).abs()
    m = m[m["dt"] <= ARRIVAL_MATCH_S].sort_values("dt", kind="stable")
    m = m.drop_duplicates("flight_id_a").drop_duplicates("flight_id_b")
    m["same_truth"] = m["truth_a"] == m["truth_b"]
    return m[["flight_id_a", "flight_id_b", "icao24", "dt", "same_truth"]].reset_index(drop=True)


def lateral_distance_m(lon_a, lat_a, t_a, lon_b, lat_b, t_b) -> np.ndarray:
    """For each point of trajectory a inside b's time span, the distance (m) to the nearest point of b's polyline
    (its 5 s points joined by straight segments, in a local equirectangular plane)."""
    inside = (t_a >= t_b[0]) & (t_a <= t_b[-1])
    lon_a, lat_a = lon_a[inside], lat_a[inside]
    if lon_a.size == 0 or lon_b.size < 2:
        return np.zeros(0)
    lat0 = np.radians(np.median(lat_b))
    xa, ya = lon_a * M_PER_DEG * np.cos(lat0), lat_a * M_PER_DEG
    xb, yb = lon_b * M_PER_DEG * np.cos(lat0), lat_b * M_PER_DEG
    x0, y0, dx, dy = xb[:-1], yb[:-1], np.diff(xb), np.diff(yb)
    seg2 = np.maximum(dx * dx + dy * dy, 1e-9)
    out = np.empty(xa.size)
    for k in range(0, xa.size, 256):
        px, py = xa[k:k + 256, None], ya[k:k + 256, None]
        u = np.clip(((px - x0) * dx + (py - y0) * dy) / seg2, 0.0, 1.0)
        out[k:k + 256] = np.hypot(px - x0 - u * dx, py - y0 - u * dy).min(axis=1)
    return out


def cross_profile(a: IngestRun, b: IngestRun) -> dict:
    """The same flights in two profiles: ``matched`` (pairs), and per pair the median over a's trajectory points
    (within b's time span) of the distance to b's trajectory polyline (``per_flight_m``); ``median_lateral_m`` is
    the median of those over the pairs, ``p90_lateral_m`` their 90th percentile."""
    pairs = match_kept_flights(a, b)
    ta, tb = dict(tuple(a.trajectories.groupby("flight_id"))), dict(tuple(b.trajectories.groupby("flight_id")))
    med = []
    for fa, fb in zip(pairs["flight_id_a"], pairs["flight_id_b"], strict=True):
        ga, gb = ta.get(fa), tb.get(fb)
        if ga is None or gb is None:
            med.append(np.nan)
            continue
        d = lateral_distance_m(ga["lon_deg"].to_numpy(), ga["lat_deg"].to_numpy(), ga["time_s"].to_numpy(float),
                               gb["lon_deg"].to_numpy(), gb["lat_deg"].to_numpy(), gb["time_s"].to_numpy(float))
        med.append(float(np.median(d)) if d.size else np.nan)
    pairs["median_lateral_m"] = med
    finite = pairs["median_lateral_m"].dropna()
    return dict(matched=pairs, per_flight_m=pairs["median_lateral_m"],
                median_lateral_m=float(finite.median()) if len(finite) else np.nan,
                p90_lateral_m=float(finite.quantile(0.9)) if len(finite) else np.nan)
