"""Jobs, one per partitions definition (a Dagster asset job can hold only one).

Stage order for a headless run (``python -m assets.run_pipeline``): ingest_job (monthly range) →
clustering_job → cluster_training_job (one run per cluster key) → one_policy_job → evaluation_job.
"""

from __future__ import annotations

import dagster as dg

from assets.partitions import CLUSTERS, MONTHS
from pipeline.warehouse import (
    FLIGHTS,
    LANDING_INVENTORY,
    SURVEILLANCE_POINTS,
    TRAIN_TEST_SPLIT,
    TRAJECTORIES,
    TRAJECTORY_CLUSTERS,
    TRAJECTORY_DISTANCES,
)

IN_PROCESS = {"execution": {"config": {"in_process": {}}}}

STAGE_JOBS = ("ingest_job", "clustering_job", "cluster_training_job", "one_policy_job", "evaluation_job",
              "tracks_job", "track_clustering_job")
WEATHER_FREE_ASSETS = {"tracks_job": (LANDING_INVENTORY, SURVEILLANCE_POINTS, FLIGHTS, TRAJECTORIES),
                       "track_clustering_job": (TRAIN_TEST_SPLIT, TRAJECTORY_DISTANCES, TRAJECTORY_CLUSTERS)}
"""The stages that use only surveillance data: cleaning and resampling, then split, nDTW and clusters. Every stage
runs without weather (a month without GRIB or METAR is enriched without those features); these subsets stay as
jobs of their own for the UI."""
FETCH_JOB = "fetch_job"
"""Not a stage of the headless run: it fills the landing zone from the outside services (``assets/fetch.py``)."""


def _keys(assets: list[dg.AssetsDefinition], groups: set[str], partitions) -> list[dg.AssetKey]:
    keys = []
    for a in assets:
        for key in a.keys:
            if a.group_names_by_key.get(key) in groups and a.partitions_def == partitions:
                keys.append(key)
    return keys


def build_jobs(assets: list[dg.AssetsDefinition]) -> list[object]:
    """Jobs selected by group and partitions definition (empty stages get no job)."""
    specs = {
        FETCH_JOB: (_keys(assets, {"fetch"}, MONTHS), "Fetch one month of OpenSky history, IEM METAR, NOAA GFS and "
                    "ERA5 into the landing zone (new_month_sensor then ingests it)."),
        "ingest_job": (_keys(assets, {"landing", "ingest"}, MONTHS), "Monthly ingest, cleaning, 5 s resampling "
                       "and weather enrichment for one month or a range in one run (paper §5.1); a month without "
                       "GRIB or METAR is enriched without those features."),
        "clustering_job": (_keys(assets, {"clustering"}, None), "Train/test split, nDTW distances, Ward clustering "
                           "and the METAR cluster classifier (paper §4.1–4.2); registers cluster partitions."),
        "cluster_training_job": (_keys(assets, {"training"}, CLUSTERS), "BC warm start + GAIL per cluster "
                                 "(MultPolicies, paper §4.3); one run per cluster partition."),
        "one_policy_job": (_keys(assets, {"training"}, None), "BC + GAIL over all training flights with the "
                           "METAR features in the state where the lake has METAR (OnePolicy, paper §5.1)."),
        "evaluation_job": (_keys(assets, {"evaluation"}, None), "Prediction runs, metrics and the report with "
                           "the paper's Tables 1–2 (paper §5.2)."),
    }
    specs["tracks_job"] = ([dg.AssetKey(k) for k in WEATHER_FREE_ASSETS["tracks_job"]], "Weather-free ingest of "
                           "one month or a range: landing inventory, surveillance points, flights, cleaned 5 s "
                           "trajectories (radar files only).")
    specs["track_clustering_job"] = ([dg.AssetKey(k) for k in WEATHER_FREE_ASSETS["track_clustering_job"]],
                                     "Weather-free clustering: split, nDTW distances and clusters from the "
                                     "trajectories (without the cluster classifier).")
    return [
        dg.define_asset_job(name, selection=dg.AssetSelection.assets(*keys), description=desc)
        for name, (keys, desc) in specs.items()
        if keys
    ]
