"""What ``GET /routes`` says of each route: its region and destination, the inputs its models take, its clusters
with the provenance of their policies, and an example forecast request the service answers.

The example is a tactical start on the route's largest cluster's medoid a third of the way along it, at the
medoid's own time (so its month has the weather the policies were trained on), with the medoid flight's
destination METAR features where the models take METAR.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.features import METAR_FEATURES
from pipeline.inputs import InputSet
from pipeline.lake import LakeError
from pipeline.predict.api import RouteModels
from pipeline.predict.estimators import ESTIMATORS
from pipeline.predict.settings import MULT_POLICIES, ONE_POLICY
from pipeline.warehouse import ENRICHED_FLIGHTS, Warehouse

PROVENANCE_KEYS = ("months", "seed", "training_seed", "preset", "iterations", "started_from", "configuration",
                   "n_flights", "weather_source", "policy_std", "box_margin_deg", "arrival_radius_m")
"""Metadata of a policy (``policy.json``'s ``meta``) that ``/routes`` hands out as its provenance."""
EXAMPLE_FRACTION = 1 / 3
"""Where along the medoid the example request starts."""
EXAMPLE_RUNS = 20


def provenance(policy) -> dict:
    meta = getattr(policy, "meta", {}) or {}
    return {k: _plain(meta[k]) for k in PROVENANCE_KEYS if k in meta}


def _plain(v):
    """JSON-safe: NaN/inf → None, numpy scalars → Python."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _loaded_policy(models: RouteModels, pipeline: str, key: str):
    found = models.policies.get((pipeline, key))
    return None if found is None or found.error is not None else found.value


def model_inputs(models: RouteModels) -> tuple[InputSet, bool]:
    """(the inputs the route's models take, whether they need the destination METAR)."""
    clf = models.classifier.value
    policies = [p for (_, _), f in models.policies.items() if (p := f.value) is not None]
    clf_metar = clf is not None and any(c in METAR_FEATURES for c in getattr(clf, "feature_names", ()))
    metar = clf_metar or any(p.uses_metar for p in policies)
    noaa = any(p.uses_noaa for p in policies)
    return InputSet(noaa=noaa, metar=metar), metar


def describe_inputs(inputs: InputSet) -> str:
    """``radar + GRIB + METAR``, naming only the inputs taken."""
    return " + ".join(["radar"] + (["GRIB"] if inputs.noaa else []) + (["METAR"] if inputs.metar else []))


def _medoid_features(wh: Warehouse, flight_id: str) -> dict[str, float] | None:
    """The five destination METAR features of flight ``flight_id`` as enriched, short names; None where absent."""
    cols = ["flight_id", *METAR_FEATURES]
    try:
        rows = wh.read_months(ENRICHED_FLIGHTS, cols, filters=[("flight_id", "in", [flight_id])])
    except (LakeError, KeyError, ValueError):
        return None
    if rows.empty:
        return None
    r = rows.iloc[0]
    out = {}
    for name in METAR_FEATURES:
        v = float(r[name])
        if not math.isfinite(v):
            if name in ("metar_gust_kt", "metar_wind_dir_deg"):  # no gust group / variable wind
                v = 0.0
            else:
                return None
        out[name.removeprefix("metar_")] = v
    return out


def example_request(wh: Warehouse, models: RouteModels, sizes: dict[str, int], needs_metar: bool) -> dict | None:
    """A complete ``POST /forecast`` body for the route (module doc), or None without a medoid to start on."""
    keys = [k for k in sorted(models.medoids, key=lambda k: -sizes.get(k, 0))]
    if not keys:
        return None
    key = keys[0]
    track = models.medoids[key]
    j = int(round(EXAMPLE_FRACTION * (len(track) - 1)))
    row = track.iloc[j]
    body = {"route": models.route.name,
            "time": pd.Timestamp(float(row["time_s"]), unit="s", tz="UTC").strftime("%Y-%m-%dT%H:%M:%SZ"),
            "lon_deg": round(float(row["lon_deg"]), 5), "lat_deg": round(float(row["lat_deg"]), 5),
            "alt_m": round(float(row["alt_m"]), 1),
            "elapsed_s": float(row["time_s"] - track["time_s"].iloc[0]),
            "setting": MULT_POLICIES, "runs": EXAMPLE_RUNS, "seed": 0}
    if needs_metar:
        try:
            fid = wh.medoids().get(key)
        except LakeError:
            fid = None
        feats = None if fid is None else _medoid_features(wh, fid)
        if feats is None:
            return None
        body["features"] = feats
    return body


def describe_route(wh: Warehouse, models: RouteModels) -> dict:
    """The ``GET /routes`` entry of one route (docs/serve.md)."""
    route = models.route
    try:
        summary = wh.cluster_summary().get(route.name, {})
    except (LakeError, ValueError):
        summary = {}
    names = summary.get("names", {}) or {}
    sizes = {}
    table = wh.clusters_if_any()
    if table is not None:
        counts = table[table["route"] == route.name]["cluster_key"].value_counts()
        sizes = {str(k): int(v) for k, v in counts.items()}
    inputs, needs_metar = model_inputs(models)
    clusters = []
    for key in models.cluster_keys:
        p = _loaded_policy(models, MULT_POLICIES, key)
        clusters.append({"key": key, "name": names.get(key, key), "n_flights": sizes.get(key),
                         "policy": None if p is None else provenance(p)})
    one = _loaded_policy(models, ONE_POLICY, route.name)
    b = route.bbox
    return {
        "name": route.name, "origin": None if route.origin is None else route.origin.icao,
        "destination": route.destination.icao,
        "bbox": {"lon_min": b.lon_min, "lon_max": b.lon_max, "lat_min": b.lat_min, "lat_max": b.lat_max},
        "destination_lon_deg": route.destination.lon_deg, "destination_lat_deg": route.destination.lat_deg,
        "inputs": describe_inputs(inputs), "needs_metar": needs_metar,
        "clusters": clusters, "one_policy": None if one is None else provenance(one),
        "settings": [s for s, ok in ((MULT_POLICIES, any(c["policy"] for c in clusters)), (ONE_POLICY, one is not None))
                     if ok],
        "estimators": list(ESTIMATORS),
        "example": example_request(wh, models, sizes, needs_metar),
    }
