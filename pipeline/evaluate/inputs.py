"""Loading what the evaluation needs from the data lake: test flights, their true and predicted clusters,
forecast METAR features, the month's weather and every trained model.

The classifier's input is the destination METAR in force at t0 + mean training duration (paper §5.1:
"t^f estimated by considering the average duration"), taken from ``metar_observations`` — the observed
report stands in for a forecast (a perfect forecast). OnePolicy gets the same five features.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.cluster.classifier import load_classifier
from pipeline.cluster.io import classifier_dir, read_clusters, read_monthly, read_split
from pipeline.config import RouteConfig
from pipeline.evaluate.runs import PolicyBank, RouteTestSet
from pipeline.features import METAR_FEATURES
from pipeline.ingest.enrich import destination_metar
from pipeline.lake import DataLake, LakeError
from pipeline.weather.cube import WeatherCube

CLUSTER_POLICY_ASSET = "cluster_policy"
ONE_POLICY_ASSET = "one_policy"
BC_PREFIX = "bc_"
"""BC warm starts are the training stage's ``bc_cluster_policy`` / ``bc_one_policy`` assets:
``models/bc_<asset>/<key>/``."""
METAR_MAX_AGE_S = 3 * 3600.0


def _policy_dirs(lake: DataLake, asset: str, key: str, bc: bool) -> list[Path]:
    if not bc:
        return [lake.model_dir(asset, key)]
    return [lake.model_dir(BC_PREFIX + asset, key)]


def _load_if_any(dirs: list[Path], device: str):
    from pipeline.gail.policy_io import load_policy

    for d in dirs:
        if (d / "policy.pt").is_file() and (d / "policy.json").is_file():
            return load_policy(d, device)
    return None


def load_policy_bank(lake: DataLake, routes: list[RouteConfig], cluster_keys: list[str], medoids: dict[str, np.ndarray],
                     device: str = "cpu") -> PolicyBank:
    """Every model present in the warehouse; absent ones leave their setting to be skipped (and reported)."""
    banks = {"cluster": {}, "cluster_bc": {}, "one": {}, "one_bc": {}}
    for key in cluster_keys:
        for bc, name in ((False, "cluster"), (True, "cluster_bc")):
            p = _load_if_any(_policy_dirs(lake, CLUSTER_POLICY_ASSET, key, bc), device)
            if p is not None:
                banks[name][key] = p
    for route in routes:
        for bc, name in ((False, "one"), (True, "one_bc")):
            p = _load_if_any(_policy_dirs(lake, ONE_POLICY_ASSET, route.name, bc), device)
            if p is not None:
                banks[name][route.name] = p
    # a cluster setting needs every cluster's policy; a partial set is an error at run time, so keep only full sets
    for name in ("cluster", "cluster_bc"):
        if banks[name] and set(banks[name]) != set(cluster_keys):
            missing = sorted(set(cluster_keys) - set(banks[name]))
            raise LakeError(f"{lake.warehouse / 'models'}: {name} policies missing for clusters {missing} "
                            f"(materialise {CLUSTER_POLICY_ASSET} for every cluster partition)")
    return PolicyBank(**banks, medoids=medoids)


def load_weather(lake: DataLake, months: list[str]) -> WeatherCube:
    cubes = [WeatherCube.load(lake.table_path("gfs_fields", m, ext="nc")) for m in sorted(months)]
    return WeatherCube.concat(cubes)


@dataclass
class LakeInputs:
    tests: list[RouteTestSet]
    trajectories: pd.DataFrame
    """All enriched trajectory rows (positions only), for the cluster map and medoids."""
    clusters: pd.DataFrame
    months: list[str]
    classifier_accuracy: dict[str, float]


def load_test_sets(lake: DataLake, routes: list[RouteConfig], max_test_flights: int | None) -> LakeInputs:
    """Test flights per route with true cluster, predicted cluster and forecast METAR (see module doc)."""
    traj = read_monthly(lake, "enriched_trajectories", ["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg", "alt_m"])
    split, clusters = read_split(lake), read_clusters(lake)
    obs = read_monthly(lake, "metar_observations")
    tests, accuracy = [], {}
    for route in routes:
        ids = sorted(split.loc[(split["route"] == route.name) & (split["split"] == "test"), "flight_id"])
        ids = [i for i in ids if i in set(clusters["flight_id"])]
        if max_test_flights is not None:
            ids = ids[:max_test_flights]
        if not ids:
            continue
        clf = load_classifier(classifier_dir(lake, route.name))
        accuracy[route.name] = float(clf.metrics.get("heldout_test_accuracy", np.nan))
        t0 = traj[traj["flight_id"].isin(ids)].groupby("flight_id")["time_s"].min()
        arrivals = pd.DataFrame({"flight_id": t0.index, "station": route.destination.icao,
                                 "arrival_time_s": t0.to_numpy() + clf.mean_duration_s})
        feats = destination_metar(arrivals, obs, METAR_MAX_AGE_S)
        feats = feats.set_index("flight_id").loc[t0.index].reset_index()
        info = feats[["flight_id", *METAR_FEATURES]].copy()
        info["predicted_cluster"] = clf.predict(feats[list(clf.feature_names)])
        info["predicted_probability"] = clf.predict_proba(feats[list(clf.feature_names)]).max(axis=1).to_numpy()
        info = info.merge(clusters[["flight_id", "cluster_key"]].rename(columns={"cluster_key": "true_cluster"}),
                          on="flight_id")
        tests.append(RouteTestSet(route, traj[traj["flight_id"].isin(ids)], info))
    if not tests:
        raise LakeError(f"{lake.warehouse}: no test flights with clusters for routes {[r.name for r in routes]}")
    months = sorted({p.stem for p in lake.monthly_tables("enriched_trajectories")})
    return LakeInputs(tests, traj, clusters, months, accuracy)


def medoid_tracks(trajectories: pd.DataFrame, clusters: pd.DataFrame) -> dict[str, np.ndarray]:
    med = clusters[clusters["is_medoid"]]
    out = {}
    for key, fid in zip(med["cluster_key"], med["flight_id"], strict=True):
        f = trajectories[trajectories["flight_id"] == fid].sort_values("step")
        if len(f):
            out[key] = f[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
    return out
