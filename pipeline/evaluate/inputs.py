"""Loading what the evaluation needs from the data lake: test flights, their true and predicted clusters,
forecast METAR features, the month's weather and every trained model.

The classifier's METAR input is the destination METAR in force at t0 + mean training duration (paper §5.1:
"t^f estimated by considering the average duration"), taken from ``metar_observations`` — the observed
report stands in for a forecast (a perfect forecast). OnePolicy gets the same five features. A lake without
METAR has none of these columns. Its other inputs are the route's landings (``runway_in_use.landings_table``:
each clustered flight's cluster and last-point time) and, per start, the flown track; the test set carries the
classifier and the landings so that ``build_starts`` predicts the cluster of every (flight, M) start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pipeline.cluster.runway_in_use import landings_table
from pipeline.config import RouteConfig
from pipeline.evaluate.baselines import AnalogueLibrary, analogue_library
from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.rolling import PolicyBank
from pipeline.evaluate.starts import RouteTestSet
from pipeline.features import METAR_FEATURES
from pipeline.ingest.enrich import destination_metar
from pipeline.lake import DataLake, LakeError
from pipeline.predict.approach import SCHEDULE_EDGES_M, cluster_speed_schedule
from pipeline.predict.policies import policy_asset
from pipeline.predict.settings import MULT_POLICIES, ONE_POLICY
from pipeline.warehouse import ENRICHED_TRAJECTORIES, METAR_OBSERVATIONS, Warehouse

METAR_MAX_AGE_S = 3 * 3600.0
HELD_OUT_ACCURACY = {"test": "heldout_test_accuracy", "calibration": "heldout_calibration_accuracy"}
"""Held-out set of the split (``train_test_split``) → the classifier's metric of its accuracy on that set."""


def load_policy_bank(lake: DataLake, routes: list[RouteConfig], cluster_keys: list[str], medoids: dict[str, np.ndarray],
                     device: str = "cpu", analogues: dict[str, AnalogueLibrary] | None = None,
                     approach_speeds: dict[str, np.ndarray] | None = None) -> PolicyBank:
    """Every model present in the warehouse; absent ones leave their setting to be skipped (and reported).
    ``analogues`` (``analogue_libraries``) are the analogue baseline's training flights per route,
    ``approach_speeds`` (``approach_schedules``) the clusters' approach speed schedules."""
    wh = Warehouse(lake)
    banks = {"cluster": {}, "cluster_bc": {}, "one": {}, "one_bc": {}}
    wanted = [(MULT_POLICIES, k) for k in cluster_keys] + [(ONE_POLICY, r.name) for r in routes]
    for pipeline, key in wanted:
        for bc in (False, True):
            asset = policy_asset(pipeline, bc)
            if wh.has_policy(asset, key):
                name = ("cluster" if pipeline == MULT_POLICIES else "one") + ("_bc" if bc else "")
                banks[name][key] = wh.policy(asset, key, device)
    # a cluster setting needs every cluster's policy; a partial set is an error at run time, so keep only full sets
    for name in ("cluster", "cluster_bc"):
        if banks[name] and set(banks[name]) != set(cluster_keys):
            missing = sorted(set(cluster_keys) - set(banks[name]))
            raise LakeError(f"{lake.warehouse / 'models'}: {name} policies missing for clusters {missing} "
                            f"(materialise {policy_asset(MULT_POLICIES)} for every cluster partition)")
    return PolicyBank(**banks, medoids=medoids, analogues=analogues or {}, approach_speeds=approach_speeds or {})


@dataclass
class LakeInputs:
    tests: list[RouteTestSet]
    trajectories: pd.DataFrame
    """All enriched trajectory rows (positions only), for the cluster map and medoids."""
    clusters: pd.DataFrame
    months: list[str]
    classifier_accuracy: dict[str, float]
    training: dict[str, pd.DataFrame] = field(default_factory=dict)
    """Route name → its training flights' trajectory rows (``train_test_split`` train rows), for the analogues."""
    cluster_names: dict[str, str] = field(default_factory=dict)
    """Cluster key → its name (entry direction and final course, ``trajectory_clusters``)."""
    skipped_routes: dict[str, str] = field(default_factory=dict)
    """Route name → why it is not evaluated (no kept flight, no held-out test flight, none clustered)."""


def load_test_sets(lake: DataLake, routes: list[RouteConfig], max_test_flights: int | None,
                   split_name: str = "test") -> LakeInputs:
    """Test flights per route with true cluster, predicted cluster and forecast METAR (see module doc).

    ``split_name`` ``"calibration"`` loads the calibration flights the same way instead (the held-out flights a
    later stage fits the forecast's constants on), with the classifier's accuracy on them; ``"train"`` is not
    a held-out set and is refused."""
    if split_name not in HELD_OUT_ACCURACY:
        raise ValueError(f"split_name must be one of {sorted(HELD_OUT_ACCURACY)}, got {split_name!r}")
    wh = Warehouse(lake)
    traj = wh.read_months(ENRICHED_TRAJECTORIES, ["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg", "alt_m"])
    split, clusters = wh.split(), wh.clusters()
    obs = wh.read_months(METAR_OBSERVATIONS) if wh.months(METAR_OBSERVATIONS) else None  # None: no METAR
    meta = wh.split_meta() or {}
    tests, accuracy, training, skipped = [], {}, {}, {}
    for route in routes:
        train_ids = set(split.loc[(split["route"] == route.name) & (split["split"] == "train"), "flight_id"])
        training[route.name] = traj[traj["flight_id"].isin(train_ids)]
        held_out = sorted(split.loc[(split["route"] == route.name) & (split["split"] == split_name), "flight_id"])
        ids = [i for i in held_out if i in set(clusters["flight_id"])]
        if max_test_flights is not None:
            ids = ids[:max_test_flights]
        if not ids:
            skipped[route.name] = _why_no_test_flights(route.name, split, held_out, meta, split_name)
            continue
        clf = wh.classifier(route.name)
        accuracy[route.name] = float(clf.metrics.get(HELD_OUT_ACCURACY[split_name], np.nan))
        route_traj = traj[traj["route"] == route.name]
        landings = landings_table(clusters[clusters["route"] == route.name], route_traj)
        first = traj[traj["flight_id"].isin(ids)].sort_values(["flight_id", "step"]).groupby("flight_id").head(1)
        first = first.set_index("flight_id").loc[ids]
        info = pd.DataFrame({"flight_id": ids, "time_s": first["time_s"].to_numpy(dtype=float)})
        if obs is not None:
            arrivals = pd.DataFrame({"flight_id": ids, "station": route.destination.icao,
                                     "arrival_time_s": info["time_s"].to_numpy() + clf.mean_duration_s})
            feats = destination_metar(arrivals, obs, METAR_MAX_AGE_S).set_index("flight_id").loc[ids]
            info[list(METAR_FEATURES)] = feats[list(METAR_FEATURES)].to_numpy(dtype=float)
        # the flight's own prediction at its start (M = 0); build_starts predicts again at every start
        flown = [p[None, :] for p in first[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)]
        pred = clf.predict_starts(info, flown, landings)
        info = info.drop(columns="time_s")
        for c in ("predicted_cluster", "predicted_probability", "classifier_inputs"):
            info[c] = pred[c].to_numpy()
        info = info.merge(clusters[["flight_id", "cluster_key"]].rename(columns={"cluster_key": "true_cluster"}),
                          on="flight_id")
        tests.append(RouteTestSet(route, traj[traj["flight_id"].isin(ids)], info, classifier=clf, landings=landings))
    if not tests:
        raise LakeError(f"{lake.warehouse}: no {split_name} flights with clusters for routes "
                        f"{[r.name for r in routes]}: "
                        + "; ".join(skipped.values()))
    months = wh.months(ENRICHED_TRAJECTORIES)
    names = {k: v for r in wh.cluster_summary().values() for k, v in r.get("names", {}).items()}
    return LakeInputs(tests, traj, clusters, months, accuracy, training, names, skipped)


def _why_no_test_flights(route: str, split: pd.DataFrame, held_out: list[str], meta: dict,
                         split_name: str = "test") -> str:
    """Why ``route`` has nothing to evaluate (or calibrate on), from the split and its sidecar
    (``train_test_split``)."""
    if not (split["route"] == route).any():
        return meta.get("routes_without_flights", {}).get(route, f"route {route}: no flight in the split")
    if not held_out and split_name == "calibration":
        note = meta.get("calibration_notes", {}).get(route)
        if note is None and meta.get("calibration") is None:
            note = "the split was made without a calibration rule"
        return f"route {route}: no calibration flights" + (f" ({note})" if note else " in the split")
    if not held_out:
        return meta.get("notes", {}).get(route, f"route {route}: no held-out test flight in the split")
    return f"route {route}: none of its {len(held_out)} {split_name} flights is clustered"


def analogue_libraries(inputs: LakeInputs, config: EvaluationConfig) -> dict[str, AnalogueLibrary]:
    """The analogue search over each tested route's training flights; a route without any has no analogues
    (the setting is then skipped for every route and the report says so)."""
    out = {}
    for test in inputs.tests:
        train = inputs.training.get(test.route.name)
        if train is not None and len(train):
            out[test.route.name] = analogue_library(test.route, train, config.analogue_horizontal_scale_m,
                                                    config.analogue_vertical_scale_m, config.analogue_elapsed_scale_s)
    return out


def approach_schedules(inputs: LakeInputs) -> dict[str, np.ndarray]:
    """Cluster key → the approach speed schedule of its training flights (``pipeline.predict.approach``), for every
    cluster of a tested route; the test flights are left out."""
    out = {}
    routes = {t.route.name: t.route for t in inputs.tests}
    for key, group in inputs.clusters.groupby("cluster_key"):
        route = routes.get(str(group["route"].iat[0]))
        train = inputs.training.get(route.name) if route is not None else None
        if train is None:
            continue
        out[str(key)] = cluster_speed_schedule(train, set(group["flight_id"]), route, SCHEDULE_EDGES_M)
    return out


def medoid_tracks(trajectories: pd.DataFrame, clusters: pd.DataFrame) -> dict[str, np.ndarray]:
    med = clusters[clusters["is_medoid"]]
    out = {}
    for key, fid in zip(med["cluster_key"], med["flight_id"], strict=True):
        f = trajectories[trajectories["flight_id"] == fid].sort_values("step")
        if len(f):
            out[key] = f[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
    return out
