"""What every prediction starts from (paper §5.1): the test flights of a route, and per flight and M the start
state and the actual future it is compared against.

Start state at M: the actual point k = round(M × (n − 1)) of the test flight (its state M × flight duration
after t0), with its absolute time, elapsed time k·Δt and, for OnePolicy, the forecast METAR. The actual
trajectory compared against is the flight's points after k. Where the test set carries the classifier, the
cluster is predicted per start (``ClusterClassifier.predict_starts``: the runway in use before the start's time,
the flown track up to point k), so that MultPolicies and the medoid at M > 0 use the flown-track-informed
cluster.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.cluster.classifier import ClusterClassifier
from pipeline.config import RouteConfig
from pipeline.geo import GEOD


class EvaluationInputError(ValueError):
    """Test flights, clusters or policies that cannot be evaluated; the message names them."""


@dataclass(frozen=True)
class RouteTestSet:
    """The test flights of one route: trajectories plus the per-flight cluster and forecast weather.

    ``flights`` columns: flight_id, true_cluster, predicted_cluster (at the flight's start, M = 0), and the five
    ``metar_*`` forecast features (destination METAR in force at t0 + the classifier's mean training duration,
    paper §5.1; absent in a lake without METAR).
    """

    route: RouteConfig
    trajectories: pd.DataFrame
    flights: pd.DataFrame
    classifier: ClusterClassifier | None = None
    """Predicts the cluster of every start (None: every start keeps its flight's ``predicted_cluster``)."""
    landings: pd.DataFrame | None = None
    """The route's landings (``pipeline.cluster.runway_in_use.landings_table``) for the runway in use."""


@dataclass(frozen=True)
class Starts:
    """One row per (flight, M): the start state and the actual future after it."""

    table: pd.DataFrame
    """flight_id, M, k, lon_deg, lat_deg, alt_m, time_s, elapsed_s, arrival_time_s, the start velocity
    (``velocity_of_start``: course_deg, gs_mps, vrate_mps) and the flights columns; with a classifier,
    predicted_cluster / predicted_probability / classifier_inputs are the start's own and every variant's cluster
    is in ``cluster_<variant>`` (``pipeline.cluster.classifier.VARIANTS``)."""
    future: list[np.ndarray]
    """Actual points after the start, (m, 3) each, in table order."""


def velocity_of_start(xyz: np.ndarray, t: np.ndarray, k: int) -> tuple[float, float, float]:
    """(course °, ground speed m/s, vertical rate m/s) of the actual track at point k, from the step that ends
    there (k − 1 → k). At k = 0 there is no earlier point, so the first step (0 → 1) stands in: the velocity a
    surveillance report carries with the first position."""
    a, b = (k - 1, k) if k > 0 else (0, 1)
    az, _, dist = GEOD.inv(xyz[a, 0], xyz[a, 1], xyz[b, 0], xyz[b, 1])
    dt = float(t[b] - t[a])
    if dt <= 0:
        raise EvaluationInputError(f"actual track: times not increasing at points {a}, {b}")
    return float(az) % 360.0, float(dist) / dt, float(xyz[b, 2] - xyz[a, 2]) / dt


def build_starts(test: RouteTestSet, start_fractions) -> Starts:
    """Start states at every M for every test flight (paper §5.1), each with its predicted cluster."""
    traj = test.trajectories.sort_values(["flight_id", "step"], kind="stable")
    info = test.flights.set_index("flight_id")
    rows, future, flown = [], [], []
    for fid, f in traj.groupby("flight_id", sort=True):
        if fid not in info.index:
            continue
        xyz = f[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
        t = f["time_s"].to_numpy(dtype=float)
        if len(xyz) < 3 or not np.isfinite(xyz).all():
            raise EvaluationInputError(f"test flight {fid}: {len(xyz)} points or NaN positions; cannot evaluate")
        for m in start_fractions:
            k = int(round(m * (len(xyz) - 1)))
            k = min(k, len(xyz) - 2)
            course, gs, vrate = velocity_of_start(xyz, t, k)
            rows.append({"flight_id": fid, "M": float(m), "k": k, "lon_deg": xyz[k, 0], "lat_deg": xyz[k, 1],
                         "alt_m": xyz[k, 2], "time_s": t[k], "elapsed_s": t[k] - t[0], "arrival_time_s": t[-1],
                         "course_deg": course, "gs_mps": gs, "vrate_mps": vrate})
            future.append(xyz[k + 1:])
            flown.append(xyz[:k + 1])
    missing = sorted(set(info.index) - set(traj["flight_id"]))
    if missing:
        raise EvaluationInputError(f"route {test.route.name}: test flights without trajectories, e.g. {missing[:5]}")
    table = pd.DataFrame(rows).merge(test.flights, on="flight_id", how="left")
    if test.classifier is not None:
        pred = test.classifier.predict_starts(table, flown, test.landings)
        table = table.drop(columns=[c for c in pred.columns if c in table.columns])
        table = pd.concat([table, pred.set_axis(table.index)], axis=1)
    return Starts(table, future)
