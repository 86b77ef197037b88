"""Assets of the clustering stage (paper §4.1–4.2): split, nDTW distances, clusters, classifier.

Unpartitioned; each reads every month of its input (``AllPartitionMapping``). The split, the distances and
the clusters need only positions, so they read ``trajectories`` and run without weather; the classifier reads
the METAR features of ``enriched_flights``. ``trajectory_clusters`` keeps the dynamic partitions ``clusters``
equal to the current cluster keys.
"""


import time

import dagster as dg
import numpy as np
import pandas as pd

from assets.metadata import png_md
from assets.partitions import CLUSTERS
from pipeline.cluster.assign import sample_mask
from pipeline.cluster.classifier import VARIANTS, ClassifierError, train_cluster_classifier
from pipeline.cluster.distances import compute_route_distances
from pipeline.cluster.incremental import outlier_rows, route_dtw_inputs, update_clusters
from pipeline.cluster.plot import cluster_map_png, map_flight_ids
from pipeline.cluster.runway_in_use import cluster_directions, landings_table
from pipeline.cluster.split import update_split
from pipeline.features import METAR_FEATURES, POSITION_FEATURES
from pipeline.ingest.route_status import NoKeptFlightError, no_kept_flight_message
from pipeline.warehouse import (
    ENRICHED_FLIGHTS,
    ENRICHED_TRAJECTORIES,
    FLIGHTS,
    TRAIN_TEST_SPLIT,
    TRAJECTORIES,
    Warehouse,
    write_bytes,
)
from resources.lake import DataLakeResource, SettingsResource

ALL_MONTHS_OF_TRAJECTORIES = dg.AssetDep(TRAJECTORIES, partition_mapping=dg.AllPartitionMapping())
ALL_MONTHS_OF_ENRICHED = dg.AssetDep(ENRICHED_TRAJECTORIES, partition_mapping=dg.AllPartitionMapping())


def _dtw_asset(features: tuple[str, ...]) -> str:
    """Positions come from ``trajectories``; other per-point features (a configured choice) need the
    weather-enriched table."""
    return TRAJECTORIES if set(features) <= set(POSITION_FEATURES) else ENRICHED_TRAJECTORIES


def _points_of(wh: Warehouse, columns: list[str]):
    return lambda ids: wh.read_months(TRAJECTORIES, columns=columns, filters=[("flight_id", "in", sorted(ids))])


def _routes_without_flights(lake: DataLakeResource, wh: Warehouse, present: set[str]) -> dict[str, str]:
    """Route of routes.yaml with no flight in ``trajectories`` → why (the ``flights`` tables' counts by status)."""
    if not wh.lake.routes_path.is_file():
        return {}
    missing = [r for r in lake.routes() if r.name not in present]
    if not missing:
        return {}
    summaries = {m: wh.read_month(FLIGHTS, m) for m in wh.months(FLIGHTS)}
    where = str(wh.lake.asset_dir(FLIGHTS))
    return {r.name: no_kept_flight_message(r, summaries, where) for r in missing}


def _require_flights(lake: DataLakeResource, wh: Warehouse, flights: pd.DataFrame, asset: str) -> dict[str, str]:
    """Routes without a flight → why; :class:`NoKeptFlightError` when no route has one (nothing to cluster)."""
    missing = _routes_without_flights(lake, wh, set(flights["route"].astype(str)))
    if flights.empty:
        why = "; ".join(missing.values()) or (f"{wh.lake.asset_dir(TRAJECTORIES)} has no flight in months "
                                              f"{wh.months(TRAJECTORIES)}")
        raise NoKeptFlightError(f"{asset}: no flight of any route was kept, so there is nothing to split, cluster, "
                                f"train or evaluate: {why}")
    return missing


@dg.asset(
    group_name="clustering",
    code_version="4",
    deps=[ALL_MONTHS_OF_TRAJECTORIES],
    description="Held-out test flights and calibration flights per route, each drawn by its own seeded hash of "
    "the flight id so that a new month never moves an old flight between train, calibration and test. How many "
    "test flights at a route's first split scales with its size: test_fraction of its flights, at least "
    "test_min, at most test_max (the paper month: 50 of 528); a route too small for the floor holds none out (it "
    "clusters and trains; the held-out accuracy and the evaluation skip it). Calibration flights (for the "
    "forecast's post-processing constants, never trained on) come from the non-test flights only: "
    "calibration_fraction of the route's flights, at least calibration_min, at most calibration_max, none when "
    "fewer than twice that many training flights would remain or the route has no test set (its forecast then "
    "uses the default constants); the test set is the same with or without them. A route of routes.yaml without "
    "any kept flight is listed with the flights table's counts by status; with no flight at all the stage stops "
    "saying why.",
)
def train_test_split(context: dg.AssetExecutionContext, lake: DataLakeResource,
                     settings: SettingsResource) -> dg.MaterializeResult:
    wh, config = lake.warehouse(), settings.cluster_config()
    flights = wh.read_months(TRAJECTORIES, columns=["flight_id", "route"]).drop_duplicates("flight_id")
    without_flights = _require_flights(lake, wh, flights, TRAIN_TEST_SPLIT)
    for why in without_flights.values():
        context.log.warning(f"{why}; its clustering, training and evaluation do not run")
    rule, calibration = config.holdout(), config.calibration()
    table, meta = update_split(flights, holdout=rule, calibration=calibration, seed=config.seed,
                               previous=wh.split_if_any(), previous_meta=wh.split_meta())
    path = wh.write_split(table, {**meta, "routes_without_flights": without_flights})
    no_test = {r: meta["notes"].get(r, f"route {r}: no test flight") for r, n in meta["n_test"].items() if n == 0}
    for why in no_test.values():
        context.log.warning(why)
    no_calibration = {r: meta["calibration_notes"].get(r, f"route {r}: no calibration flight")
                      for r, n in meta["n_calibration"].items() if n == 0}
    for why in no_calibration.values():
        context.log.info(why)
    if meta["calibration_redrawn"]:
        context.log.warning(meta["calibration_redrawn"])
    counts = (table.groupby(["route", "split"]).size().unstack(fill_value=0)
              .reindex(columns=["train", "calibration", "test"], fill_value=0).reset_index())
    return dg.MaterializeResult(
        metadata={
            "n_flights": dg.MetadataValue.int(len(table)),
            "n_train": dg.MetadataValue.int(int((table["split"] == "train").sum())),
            "n_calibration": dg.MetadataValue.int(int((table["split"] == "calibration").sum())),
            "n_test": dg.MetadataValue.int(int((table["split"] == "test").sum())),
            "held_out": dg.MetadataValue.json({r: {"flights": meta["n_flights"][r], "test": meta["n_test"][r],
                                                   "calibration": meta["n_calibration"][r]}
                                               for r in meta["n_flights"]}),
            "held_out_rule": dg.MetadataValue.text(rule.describe()),
            "held_out_notes": dg.MetadataValue.json(meta["notes"]),
            "calibration_rule": dg.MetadataValue.text(calibration.describe() if calibration is not None else
                                                      "none (calibration_fraction 0): every non-test flight trains"),
            "calibration_notes": dg.MetadataValue.json(meta["calibration_notes"]),
            "calibration_redrawn": dg.MetadataValue.text(meta["calibration_redrawn"] or "no"),
            "routes_without_test_set": dg.MetadataValue.json(no_test),
            "routes_without_calibration_set": dg.MetadataValue.json(no_calibration),
            "routes_without_flights": dg.MetadataValue.json(without_flights),
            "reused_previous_split": dg.MetadataValue.bool(meta["reused_previous"]),
            "reused_previous_calibration": dg.MetadataValue.bool(meta["calibration_reused_previous"]),
            "per_route": dg.MetadataValue.md(counts.to_markdown(index=False)),
            "path": dg.MetadataValue.path(str(path)),
        }
    )


@dg.asset(
    group_name="clustering",
    code_version="3",
    deps=[ALL_MONTHS_OF_TRAJECTORIES],
    description="Normalised DTW (paper §4.1, DTW/sqrt(d·max(|Ti|,|Tj|))) between the flights of each route on "
    "standardised features, dtaidistance C/OpenMP: all flights up to exact_max_flights, beyond it a seeded-hash "
    "sample of that many; incremental: a new month computes only its new pairs.",
)
def trajectory_distances(
    context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource
) -> dg.MaterializeResult:
    wh, config = lake.warehouse(), settings.cluster_config()
    features = tuple(config.dtw_features)
    flights = wh.route_flight_ids(_dtw_asset(features))
    _require_flights(lake, wh, flights, "trajectory_distances")
    per_route = {}
    for route, group in flights.groupby("route", sort=True):
        t0 = time.perf_counter()
        ids = np.sort(group["flight_id"].to_numpy(dtype=str))
        sample = ids[sample_mask(ids, config)]
        points = wh.read_months(_dtw_asset(features), columns=["flight_id", "route", "step", *features],
                                filters=[("flight_id", "in", list(sample))])
        dist, stats = compute_route_distances(points, str(route), config, wh.distances_if_any(str(route)))
        wh.write_distances(str(route), dist)
        per_route[str(route)] = {**stats, "n_route_flights": len(ids), "seconds": round(time.perf_counter() - t0, 2)}
        context.log.info(f"{route}: {per_route[str(route)]}")
    return dg.MaterializeResult(
        metadata={
            "n_pairs_computed": dg.MetadataValue.int(sum(r["n_pairs_computed"] for r in per_route.values())),
            "n_pairs_reused": dg.MetadataValue.int(sum(r["n_pairs_reused"] for r in per_route.values())),
            "per_route": dg.MetadataValue.json(per_route),
            "settings": dg.MetadataValue.json({"features": list(config.dtw_features), "stride": config.dtw_stride,
                                               "window_frac": config.dtw_window_frac,
                                               "exact_max_flights": config.exact_max_flights}),
        }
    )


def _sync_cluster_partitions(context: dg.AssetExecutionContext, keys: list[str]) -> tuple[list[str], list[str]]:
    existing = set(context.instance.get_dynamic_partitions(CLUSTERS.name))
    added = [k for k in keys if k not in existing]
    removed = sorted(existing - set(keys))
    if added:
        context.instance.add_dynamic_partitions(CLUSTERS.name, added)
    for key in removed:
        context.instance.delete_dynamic_partition(CLUSTERS.name, key)
    return added, removed


@dg.asset(
    group_name="clustering",
    code_version="4",
    deps=[trajectory_distances, train_test_split, ALL_MONTHS_OF_TRAJECTORIES],
    description="Ward agglomerative clusters of the nDTW matrix with K chosen by maximum silhouette (paper §4.1), "
    "over every flight (train, calibration and test); beyond exact_max_flights the sample is clustered and every "
    "other flight goes to "
    "the cluster of its nearest prototype (lower-bound pruned DTW), its nDTW kept as assignment_ndtw (outlier "
    "score). A new month is assigned to the existing clusters unless drift is detected; a re-clustering keeps the "
    "old keys by Hungarian matching of medoids. Clusters are nested in landing directions (final courses grouped "
    "by circular gaps), so each cluster lands one way; labels ordered by landing direction, then the medoid's "
    "final-approach course, each cluster named by its entry direction and landing direction (e.g. 'from NE, final "
    "322°'). Registers the keys "
    "'{route}-c{k}' as dynamic partitions 'clusters' and removes vanished ones.",
)
def trajectory_clusters(
    context: dg.AssetExecutionContext, lake: DataLakeResource, settings: SettingsResource
) -> dg.MaterializeResult:
    wh, config = lake.warehouse(), settings.cluster_config()
    features = tuple(config.dtw_features)
    flights = wh.route_flight_ids(_dtw_asset(features))
    _require_flights(lake, wh, flights, "trajectory_clusters")
    distances = {str(r): wh.distances(str(r)) for r in sorted(flights["route"].unique())}
    landing = ["time_s", "lon_deg", "lat_deg"]  # each flight's landing direction (pipeline.cluster.landing)
    inputs = route_dtw_inputs(wh.iter_months(_dtw_asset(features),
                                             list(dict.fromkeys(["flight_id", "route", "step", *landing, *features]))),
                              distances, config)
    points_of = _points_of(wh, ["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg"])
    models = {r: wh.cluster_model_if_any(r) for r in distances}
    routes = {r.name: r for r in lake.routes()} if wh.lake.routes_path.is_file() else {}
    split = wh.split()
    table, summary, models = update_clusters(
        inputs, distances, points_of, config, models, wh.clusters_if_any() if any(models.values()) else None,
        destinations={n: r.destination for n, r in routes.items()},
        train_ids=set(split.loc[split["split"] == "train", "flight_id"].astype(str)))
    for route, s in summary.items():
        if s["landing_rare"]["n_flights"]:
            context.log.warning(f"{route}: {s['landing_rare']['n_flights']} flights left out of the clusters, landing "
                                f"courses {s['landing_rare']['landing_course_deg'][:10]}: {s['landing_rare']['reason']}")
    path = wh.write_clusters(table, summary)
    for route, model in models.items():
        wh.write_cluster_model(route, model)
    maps = {}
    for route in summary:
        box = routes[route].bbox if route in routes else None
        route_table = table[table["route"] == route]
        png = cluster_map_png(
            points_of(map_flight_ids(route_table)), route_table, title=f"{route}: K={summary[route]['k']}",
            bbox=None if box is None else (box.lon_min, box.lon_max, box.lat_min, box.lat_max),
            names=summary[route].get("names"),
        )
        write_bytes(wh.cluster_map_path(route), png)
        maps[f"map_{route}"] = png_md(png, f"clusters of {route}")
    keys = [k for r in sorted(summary) for k in summary[r]["sizes"]]  # route, then c0, c1, … (range order)
    added, removed = _sync_cluster_partitions(context, keys)
    context.log.info(f"cluster partitions added {added}, removed {removed}")
    return dg.MaterializeResult(
        metadata={
            "k": dg.MetadataValue.json({r: s["k"] for r, s in summary.items()}),
            "cluster_sizes": dg.MetadataValue.json({k: v for s in summary.values() for k, v in s["sizes"].items()}),
            "silhouette_by_k": dg.MetadataValue.json({r: s["silhouette_by_k"] for r, s in summary.items()}),
            "medoid_ids": dg.MetadataValue.json({k: v for s in summary.values() for k, v in s["medoid_ids"].items()}),
            "cluster_names": dg.MetadataValue.json({k: v for s in summary.values() for k, v in s.get("names", {}).items()}),
            "reclustered": dg.MetadataValue.json({r: s["recluster_reason"] for r, s in summary.items()}),
            "drift": dg.MetadataValue.json({r: s["drift"] for r, s in summary.items()}),
            "keys_vanished": dg.MetadataValue.json({r: s["keys_vanished"] for r, s in summary.items()}),
            "assignment": dg.MetadataValue.json({r: s["assignment"] for r, s in summary.items()}),
            "n_outliers": dg.MetadataValue.json({r: s["n_outliers"] for r, s in summary.items()}),
            "landing_directions": dg.MetadataValue.json({r: {"directions": s["landing_directions"],
                                                             "n_skipped": s["landing_skipped"]["n_flights"],
                                                             "n_rare": s["landing_rare"]["n_flights"]}
                                                         for r, s in summary.items()}),
            "assignment_ndtw_top_outliers": dg.MetadataValue.md(outlier_rows(table).to_markdown(index=False)),
            "partitions_added": dg.MetadataValue.json(added),
            "partitions_removed": dg.MetadataValue.json(removed),
            "path": dg.MetadataValue.path(str(path)),
            **maps,
        }
    )


def _classifier_flights(wh: Warehouse) -> tuple[pd.DataFrame, list[str]]:
    """One row per flight (flight_id, route, duration_s and the METAR features) and the months without METAR. A
    month whose enriched table has no METAR columns (no METAR source) takes METAR out of every route's classifier,
    so that one model never mixes flights with and without it; holes in a present source stay an error."""
    months = wh.months(ENRICHED_FLIGHTS)
    if not months:
        raise ClassifierError(f"{wh.lake.asset_dir(ENRICHED_FLIGHTS)}: no month (materialise {ENRICHED_FLIGHTS})")
    parts, without = [], []
    for month in months:
        part = wh.read_month(ENRICHED_FLIGHTS, month)
        if not set(METAR_FEATURES) <= set(part.columns):
            without.append(month)
        parts.append(part)
    table = pd.concat(parts, ignore_index=True)
    columns = ["flight_id", "route", "duration_s"] + ([] if without else list(METAR_FEATURES))
    return table[columns], without


def _accuracy_by_m_md(route: str, by_m: dict | None) -> str:
    if not by_m:
        return f"{route}: no test flight"
    table = pd.DataFrame(by_m).T.rename(columns={v: VARIANTS.get(v, v) for v in next(iter(by_m.values()))})
    table.index.name = "M"
    return f"{route} (test flights; METAR: actual at arrival)\n\n" + table.to_markdown(floatfmt=".3f")


@dg.asset(
    group_name="clustering",
    code_version="3",
    deps=[trajectory_clusters, train_test_split, ALL_MONTHS_OF_ENRICHED, ALL_MONTHS_OF_TRAJECTORIES],
    description="Which cluster a flight will fly, per route (paper §4.2 and beyond it): the paper's random forest "
    "on the destination's five METAR features at arrival; a forest on the runway configuration in use (the "
    "landing directions and clusters of the last landings before the flight's start, how many and how old; the "
    "look-back chosen by cross-validation on the training flights); a forest on both; and, for tactical starts, "
    "a Bayesian update by the flown track (open-end nDTW to each cluster's medoid, its temperature fitted on "
    "the training flights). METAR is optional: a lake without it gets runway in use + flown track, and the record "
    "says which inputs were used. Fitted on the training flights, 5-fold grid search with the paper's optimum as "
    "default, accuracy over repeated random splits, held-out accuracy on the test flights per M and variant and, "
    "apart, on the calibration flights; skops models + JSON per route under warehouse/models/cluster_classifier/.",
)
def cluster_classifier(context: dg.AssetExecutionContext, lake: DataLakeResource,
                       settings: SettingsResource) -> dg.MaterializeResult:
    wh, config = lake.warehouse(), settings.cluster_config()
    flights, without_metar = _classifier_flights(wh)
    clusters, split = wh.clusters(), wh.split()
    if clusters.empty:
        raise ClassifierError(f"{wh.clusters_path}: no clustered flight of any route (materialise trajectory_clusters; "
                              f"its metadata and train_test_split's say which routes have no flight)")
    if without_metar:
        context.log.warning(f"no METAR for months {without_metar}: every route's classifier uses the runway in use "
                            f"and the flown track only")
    tracks = wh.read_months(TRAJECTORIES, ["flight_id", "route", "step", "time_s", *POSITION_FEATURES])
    summary = wh.cluster_summary()
    notes = (wh.split_meta() or {}).get("notes", {})
    rows, no_test, by_m = [], {}, {}
    for route, route_clusters in clusters.groupby("route", sort=True):
        route_tracks = tracks[tracks["route"] == route]
        directions = cluster_directions(summary.get(str(route)), sorted(set(route_clusters["cluster_key"])),
                                        config.landing_gap_deg)
        clf = train_cluster_classifier(flights[flights["route"] == route], route_clusters, split, config,
                                       landings=landings_table(route_clusters, route_tracks), tracks=route_tracks,
                                       directions=directions)
        clf.save(wh.classifier_dir(str(route)))
        m = clf.metrics
        by_m[str(route)] = m["accuracy_by_m"]
        rows.append({"route": route, "inputs": "+".join(m["inputs"]), "strategic_forest": m["strategic_forest"],
                     **{k: v for k, v in m.items() if isinstance(v, int | float)},
                     "runway_n_last": m["runway_in_use"]["n_last"], "runway_window_h": m["runway_in_use"]["window_h"],
                     **{f"param_{k}": v for k, v in clf.params.items()}})
        context.log.info(f"{route}: inputs {m['inputs']}, accuracy {m['accuracy_mean']:.3f} ± {m['accuracy_std']:.4f}")
        if m["n_test"] == 0:
            no_test[str(route)] = (f"route {route}: held-out accuracy skipped, no test flight "
                                   f"({notes.get(str(route), 'none held out')}); the repeated-split accuracy "
                                   f"over its clustered flights stands")
            context.log.warning(no_test[str(route)])
    table = pd.DataFrame(rows)
    return dg.MaterializeResult(
        metadata={
            "accuracy_mean": dg.MetadataValue.float(float(table["accuracy_mean"].min())),
            "accuracy": dg.MetadataValue.md(
                "\n".join(f"- {r.route}: {r.accuracy_mean:.3f} ± {r.accuracy_std:.4f} "
                          f"({r.n_accuracy_repeats} splits, strategic forest {r.strategic_forest}; paper 0.976 ± "
                          f"0.0094 on METAR)" for r in table.itertuples())
            ),
            "inputs": dg.MetadataValue.json({r.route: r.inputs for r in table.itertuples()}),
            "months_without_metar": dg.MetadataValue.json(without_metar),
            "accuracy_by_m": dg.MetadataValue.md("\n\n".join(_accuracy_by_m_md(r, v) for r, v in by_m.items())),
            "per_route": dg.MetadataValue.md(table.to_markdown(index=False)),
            "heldout_accuracy_skipped": dg.MetadataValue.int(len(no_test)),
            "heldout_accuracy_skipped_routes": dg.MetadataValue.json(no_test),
        }
    )


# ---- quality gates (blocking) ----------------------------------------------------
@dg.asset_check(asset=trajectory_clusters, blocking=True,
                description="Every cluster has at least min_train_flights_per_cluster training flights.")
def clusters_have_enough_training_flights(lake: DataLakeResource, settings: SettingsResource) -> dg.AssetCheckResult:
    wh, config = lake.warehouse(), settings.cluster_config()
    clusters = wh.clusters().merge(wh.split(), on=["flight_id", "route"], how="left")
    train = clusters[clusters["split"] == "train"].groupby("cluster_key").size()
    counts = train.reindex(sorted(clusters["cluster_key"].unique()), fill_value=0)
    short = {k: int(v) for k, v in counts.items() if v < config.min_train_flights_per_cluster}
    return dg.AssetCheckResult(
        passed=not short,
        description=None if not short else f"clusters below {config.min_train_flights_per_cluster} training "
        f"flights: {short}",
        metadata={"train_flights_per_cluster": dg.MetadataValue.json({k: int(v) for k, v in counts.items()}),
                  "minimum": dg.MetadataValue.int(config.min_train_flights_per_cluster)},
    )


@dg.asset_check(asset=cluster_classifier, blocking=True,
                description="Every route's classifier exceeds min_classifier_accuracy: its strategic forest's mean "
                "repeated-split accuracy, or the accuracy of the cluster it predicts at the start (flown track "
                "included) on the calibration flights.")
def classifier_accuracy_above_floor(lake: DataLakeResource, settings: SettingsResource) -> dg.AssetCheckResult:
    wh, config = lake.warehouse(), settings.cluster_config()
    routes = sorted(wh.clusters()["route"].unique())
    metrics = {r: wh.classifier(r).metrics for r in routes}
    acc = {r: m["accuracy_mean"] for r, m in metrics.items()}
    # The cluster the forecast uses is the combined prediction (the strategic forest updated by the flown track):
    # where entry streams decide the cluster (arrivals from every side) the forest alone cannot know it but the
    # first positions do. Its accuracy at the start on the calibration flights (never the test flights) counts too.
    used = {r: m.get("heldout_calibration_accuracy") for r, m in metrics.items()}
    floor = config.min_classifier_accuracy
    low = {r: {"forest_repeated_split": acc[r], "predicted_on_calibration": used[r]} for r in routes
           if not (acc[r] > floor or (used[r] is not None and np.isfinite(used[r]) and used[r] > floor))}
    return dg.AssetCheckResult(
        passed=not low,
        description=None if not low else f"accuracy not above {floor} (neither the strategic forest's repeated-split "
                                         f"accuracy nor the predicted cluster's on the calibration flights): {low}",
        metadata={"accuracy_mean": dg.MetadataValue.json(acc),
                  "predicted_accuracy_on_calibration": dg.MetadataValue.json(used),
                  "floor": dg.MetadataValue.float(floor)},
    )
