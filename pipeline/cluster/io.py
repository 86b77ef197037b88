"""Warehouse files of the clustering stage (docs/architecture.md, "Clustering, models, policies")."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from pipeline.lake import DataLake, LakeError

from .clustering import CLUSTER_COLUMNS
from .distances import DistanceMatrix
from .split import SPLIT_COLUMNS

SPLIT_ASSET = "train_test_split"
DISTANCES_ASSET = "trajectory_distances"
CLUSTERS_ASSET = "trajectory_clusters"
CLASSIFIER_ASSET = "cluster_classifier"
ENRICHED_TRAJECTORIES = "enriched_trajectories"
ENRICHED_FLIGHTS = "enriched_flights"


def _require(path: Path, producer: str) -> Path:
    if not path.is_file():
        raise LakeError(f"{path} does not exist (materialise {producer} first)")
    return path


def read_monthly(lake: DataLake, asset: str, columns: list[str] | None = None) -> pd.DataFrame:
    """The months of a monthly table (``warehouse/<asset>/YYYY-MM.parquet``) in the lake's training window."""
    files = lake.monthly_tables(asset)
    if not files:
        raise LakeError(f"{lake.asset_dir(asset)}: no monthly parquet files (materialise {asset} first)")
    return pd.concat([pd.read_parquet(f, columns=columns) for f in files], ignore_index=True)


# ---- split ---------------------------------------------------------------------------------------
def split_path(lake: DataLake) -> Path:
    return lake.table_path(SPLIT_ASSET, "split")


def _write_table_with_sidecar(path: Path, table: pd.DataFrame, columns: list[str], meta: dict) -> Path:
    """``path`` (Parquet, the contract's columns) and ``path.json`` (its metadata)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    table[columns].to_parquet(path, index=False)
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    return path


def write_split(lake: DataLake, table: pd.DataFrame, meta: dict) -> Path:
    return _write_table_with_sidecar(split_path(lake), table, SPLIT_COLUMNS, meta)


def read_split(lake: DataLake) -> pd.DataFrame:
    """``flight_id, route, split ("train"|"test")``."""
    return pd.read_parquet(_require(split_path(lake), SPLIT_ASSET))[SPLIT_COLUMNS]


def read_split_meta(lake: DataLake) -> dict | None:
    p = split_path(lake).with_suffix(".json")
    return json.loads(p.read_text()) if p.is_file() else None


# ---- distances -----------------------------------------------------------------------------------
def distances_path(lake: DataLake, route: str) -> Path:
    return lake.table_path(DISTANCES_ASSET, route, ext="npz")


def read_distances(lake: DataLake, route: str) -> DistanceMatrix:
    return DistanceMatrix.load(_require(distances_path(lake, route), DISTANCES_ASSET))


def read_distances_if_any(lake: DataLake, route: str) -> DistanceMatrix | None:
    p = distances_path(lake, route)
    return DistanceMatrix.load(p) if p.is_file() else None


# ---- clusters ------------------------------------------------------------------------------------
def clusters_path(lake: DataLake) -> Path:
    return lake.table_path(CLUSTERS_ASSET, "clusters")


def cluster_map_path(lake: DataLake, route: str) -> Path:
    return lake.table_path(CLUSTERS_ASSET, route, ext="png")


def write_clusters(lake: DataLake, table: pd.DataFrame, summary: dict) -> Path:
    return _write_table_with_sidecar(clusters_path(lake), table, CLUSTER_COLUMNS, summary)


def read_clusters(lake: DataLake) -> pd.DataFrame:
    """``flight_id, route, cluster_key, is_medoid`` for every clustered flight (train and test)."""
    return pd.read_parquet(_require(clusters_path(lake), CLUSTERS_ASSET))[CLUSTER_COLUMNS]


def read_cluster_summary(lake: DataLake) -> dict:
    """Per route: ``k``, ``sizes``, ``silhouette_by_k``, ``medoid_ids`` (cluster key → flight id)."""
    return json.loads(_require(clusters_path(lake).with_suffix(".json"), CLUSTERS_ASSET).read_text())


def read_medoids(lake: DataLake) -> dict[str, str]:
    """Cluster key → medoid flight id, all routes."""
    clusters = read_clusters(lake)
    medoids = clusters[clusters["is_medoid"]]
    return dict(zip(medoids["cluster_key"], medoids["flight_id"], strict=True))


# ---- classifier ----------------------------------------------------------------------------------
def classifier_dir(lake: DataLake, route: str) -> Path:
    return lake.model_dir(CLASSIFIER_ASSET, route)
