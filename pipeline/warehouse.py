"""The warehouse catalogue: every table, cube and model the pipeline writes, named once, read and written here.

``DATA_ROOT/warehouse/<asset>/<partition>.<ext>`` (docs/architecture.md). Assets, the GAIL trainer, the
evaluation and the prediction command all go through :class:`Warehouse`; nobody formats a warehouse path by
hand. Every write is atomic: the bytes go to a temporary file in the same folder, which then replaces the
target in one ``os.replace``, so an interrupted writer leaves the previous version (or nothing), never a
partial table. A read of something that was never written raises :class:`MissingTableError`, which names the
path and the asset to materialise.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.lake import DataLake, LakeError

# ---- asset names (the Dagster asset keys and the warehouse folder names) -------------------------------------
LANDING_INVENTORY = "landing_inventory"
SURVEILLANCE_POINTS = "surveillance_points"
FLIGHTS = "flights"
TRAJECTORIES = "trajectories"
METAR_OBSERVATIONS = "metar_observations"
GFS_FIELDS = "gfs_fields"
ENRICHED_TRAJECTORIES = "enriched_trajectories"
ENRICHED_FLIGHTS = "enriched_flights"
TRAIN_TEST_SPLIT = "train_test_split"
TRAJECTORY_DISTANCES = "trajectory_distances"
TRAJECTORY_CLUSTERS = "trajectory_clusters"
CLUSTER_CLASSIFIER = "cluster_classifier"
BC_CLUSTER_POLICY = "bc_cluster_policy"
CLUSTER_POLICY = "cluster_policy"
BC_ONE_POLICY = "bc_one_policy"
ONE_POLICY = "one_policy"
FORECAST_CALIBRATION = "forecast_calibration"
PREDICTIONS = "predictions"
PREDICTION_METRICS = "prediction_metrics"
ENSEMBLE_METRICS = "ensemble_metrics"
EVALUATION_REPORT = "evaluation_report"

POLICY_ASSETS = (BC_CLUSTER_POLICY, CLUSTER_POLICY, BC_ONE_POLICY, ONE_POLICY)
BC_OF = {CLUSTER_POLICY: BC_CLUSTER_POLICY, ONE_POLICY: BC_ONE_POLICY}
"""GAIL policy asset → the asset of its behavioural-cloning warm start."""
LEARNERS_NAME = "learners.pt"
"""Beside a GAIL policy: the discriminator's and the critic's ``state_dict``, with the digest of the policy they were
trained with (``pipeline.gail.policy_io``)."""

SPLIT_COLUMNS = ["flight_id", "route", "split"]
CLUSTER_COLUMNS = ["flight_id", "route", "cluster_key", "is_medoid", "assignment_ndtw"]


class MissingTableError(LakeError):
    """A table or model that was never materialised; the message names the path and the asset."""


# ---- atomic writes -------------------------------------------------------------------------------------------
def atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then move it onto ``path`` in one step."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_parquet(path: Path, table: pd.DataFrame) -> Path:
    return atomic_write(path, lambda p: table.to_parquet(p, index=False))


def write_json(path: Path, doc) -> Path:
    text = json.dumps(doc, indent=2, sort_keys=True, default=str)
    return atomic_write(path, lambda p: p.write_text(text))


def write_bytes(path: Path, data: bytes) -> Path:
    return atomic_write(path, lambda p: p.write_bytes(data))


def write_text(path: Path, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text))


def _require(path: Path, asset: str, what: str = "") -> Path:
    if not path.is_file():
        raise MissingTableError(f"{path} does not exist (materialise {asset}{' for ' + what if what else ''} first)")
    return path


@dataclass(frozen=True)
class Warehouse:
    """Typed access to ``lake.warehouse``; monthly reads honour ``lake.training_window_months``."""

    lake: DataLake

    # ---- paths ---------------------------------------------------------------------------------------------
    def path(self, asset: str, key: str, ext: str = "parquet") -> Path:
        return self.lake.asset_dir(asset) / f"{key}.{ext}"

    def model_dir(self, asset: str, key: str) -> Path:
        return self.lake.model_dir(asset, key)

    # ---- monthly tables (ingest stage) ----------------------------------------------------------------------
    def read_month(self, asset: str, month: str, columns: list[str] | None = None) -> pd.DataFrame:
        return pd.read_parquet(_require(self.path(asset, month), asset, month), columns=columns)

    def write_month(self, asset: str, month: str, table: pd.DataFrame) -> Path:
        return write_parquet(self.path(asset, month), table)

    def months(self, asset: str) -> list[str]:
        """Months of a monthly table present in the training window, oldest first."""
        return [p.name[:7] for p in self.lake.monthly_tables(asset)]

    def read_months(self, asset: str, columns: list[str] | None = None, filters=None) -> pd.DataFrame:
        """Every month of a monthly table in the training window, concatenated."""
        files = self.lake.monthly_tables(asset)
        if not files:
            raise MissingTableError(f"{self.lake.asset_dir(asset)}: no monthly parquet files (materialise {asset} first)")
        parts = [pd.read_parquet(f, columns=columns, filters=filters) for f in files]
        nonempty = [p for p in parts if len(p)]
        return pd.concat(nonempty, ignore_index=True) if nonempty else parts[0]

    def iter_months(self, asset: str, columns: list[str]):
        """Every month of a monthly table in the training window, one table at a time (bounded memory);
        ``flight_id`` and ``route`` come as categoricals (a month of points repeats each id hundreds of times)."""
        dictionary = [c for c in ("flight_id", "route") if c in columns]
        for path in self.lake.monthly_tables(asset):
            yield pd.read_parquet(path, columns=columns, read_dictionary=dictionary)

    def route_flight_ids(self, asset: str) -> pd.DataFrame:
        """``flight_id, route`` of every flight of a monthly per-point table (deduplicated in Arrow, per month)."""
        import pyarrow.parquet as pq

        files = self.lake.monthly_tables(asset)
        if not files:
            raise MissingTableError(f"{self.lake.asset_dir(asset)}: no monthly parquet files (materialise {asset} first)")
        parts = [pq.read_table(f, columns=["flight_id", "route"]).group_by(["flight_id", "route"]).aggregate([])
                 .to_pandas() for f in files]
        return (pd.concat(parts, ignore_index=True).drop_duplicates("flight_id")
                .sort_values(["route", "flight_id"], ignore_index=True))

    def flight_points(self, month: str) -> pd.DataFrame:
        """The kept flights' raw points of a month (the ``flights`` asset's second table)."""
        return self.read_month(FLIGHTS, f"{month}.points")

    def write_flights(self, month: str, summary: pd.DataFrame, points: pd.DataFrame) -> None:
        self.write_month(FLIGHTS, f"{month}.points", points)
        self.write_month(FLIGHTS, month, summary)

    # ---- weather ---------------------------------------------------------------------------------------------
    def weather_cube_path(self, month: str) -> Path:
        return self.path(GFS_FIELDS, month, "nc")

    def write_weather_cube(self, month: str, cube) -> Path:
        return cube.save(self.weather_cube_path(month))

    def weather_months(self) -> list[str]:
        return sorted(p.stem for p in self.lake.asset_dir(GFS_FIELDS).glob("????-??.nc"))

    def weather_cube(self, months, with_next_month: bool = False):
        """The months' cubes joined along time (``WeatherCube.concat``). ``with_next_month`` adds the month after
        the last one when it is present: flights landing after the last GRIB time of their month need it."""
        from pipeline.weather.cube import WeatherCube

        months = sorted(set(months))
        if not months:
            raise MissingTableError(f"{self.lake.asset_dir(GFS_FIELDS)}: no month asked for")
        for m in months:
            _require(self.weather_cube_path(m), GFS_FIELDS, m)
        if with_next_month:
            nxt = (pd.Period(months[-1], "M") + 1).strftime("%Y-%m")
            if self.weather_cube_path(nxt).is_file():
                months.append(nxt)
        return WeatherCube.concat([WeatherCube.load(self.weather_cube_path(m)) for m in months])

    def metar_observations(self, month: str, with_previous_month: bool = True) -> pd.DataFrame:
        """The month's METAR reports, after the previous month's when present (a flight early on day 1 uses
        the last report of the month before)."""
        obs = [self.read_month(METAR_OBSERVATIONS, month)]
        prev = self.path(METAR_OBSERVATIONS, (pd.Period(month, "M") - 1).strftime("%Y-%m"))
        if with_previous_month and prev.is_file():
            obs.insert(0, pd.read_parquet(prev))
        return pd.concat(obs, ignore_index=True)

    # ---- clustering stage -------------------------------------------------------------------------------------
    @property
    def split_path(self) -> Path:
        return self.path(TRAIN_TEST_SPLIT, "split")

    def split(self) -> pd.DataFrame:
        """``flight_id, route, split ("train"|"calibration"|"test")``; only "train" flights are trained on."""
        return pd.read_parquet(_require(self.split_path, TRAIN_TEST_SPLIT))[SPLIT_COLUMNS]

    def split_if_any(self) -> pd.DataFrame | None:
        return self.split() if self.split_path.is_file() else None

    def split_meta(self) -> dict | None:
        p = self.split_path.with_suffix(".json")
        return json.loads(p.read_text()) if p.is_file() else None

    def write_split(self, table: pd.DataFrame, meta: dict) -> Path:
        write_json(self.split_path.with_suffix(".json"), meta)
        return write_parquet(self.split_path, table[SPLIT_COLUMNS])

    def distances_path(self, route: str) -> Path:
        return self.path(TRAJECTORY_DISTANCES, route, "npz")

    def distances(self, route: str):
        from pipeline.cluster.distances import DistanceMatrix

        return DistanceMatrix.load(_require(self.distances_path(route), TRAJECTORY_DISTANCES, route))

    def distances_if_any(self, route: str):
        return self.distances(route) if self.distances_path(route).is_file() else None

    def write_distances(self, route: str, dist) -> Path:
        path = self.distances_path(route)
        dist.save(path)
        return path

    @property
    def clusters_path(self) -> Path:
        return self.path(TRAJECTORY_CLUSTERS, "clusters")

    def clusters(self) -> pd.DataFrame:
        """``flight_id, route, cluster_key, is_medoid, assignment_ndtw`` for every clustered flight (train and
        test); ``assignment_ndtw`` is the flight's nDTW to its cluster's nearest prototype (an outlier score)."""
        table = pd.read_parquet(_require(self.clusters_path, TRAJECTORY_CLUSTERS))
        missing = [c for c in CLUSTER_COLUMNS if c not in table.columns]
        if missing:
            raise LakeError(f"{self.clusters_path}: lacks columns {missing} (written by an older version; "
                            f"materialise {TRAJECTORY_CLUSTERS} again)")
        return table[CLUSTER_COLUMNS]

    def clusters_if_any(self) -> pd.DataFrame | None:
        return self.clusters() if self.clusters_path.is_file() else None

    def cluster_model_path(self, route: str) -> Path:
        return self.path(TRAJECTORY_CLUSTERS, f"{route}.prototypes", "npz")

    def cluster_model_if_any(self, route: str):
        """The route's cluster prototypes and assignment state (``pipeline.cluster.incremental``), or None."""
        from pipeline.cluster.incremental import ClusterModel

        path = self.cluster_model_path(route)
        return ClusterModel.from_bytes(path.read_bytes()) if path.is_file() else None

    def write_cluster_model(self, route: str, model) -> Path:
        return write_bytes(self.cluster_model_path(route), model.to_bytes())

    def cluster_summary(self) -> dict:
        """Per route: ``k``, ``sizes``, ``silhouette_by_k``, ``medoid_ids``, ``names`` …"""
        return json.loads(_require(self.clusters_path.with_suffix(".json"), TRAJECTORY_CLUSTERS).read_text())

    def write_clusters(self, table: pd.DataFrame, summary: dict) -> Path:
        write_json(self.clusters_path.with_suffix(".json"), summary)
        return write_parquet(self.clusters_path, table[CLUSTER_COLUMNS])

    def medoids(self) -> dict[str, str]:
        """Cluster key → medoid flight id, all routes."""
        c = self.clusters()
        m = c[c["is_medoid"]]
        return dict(zip(m["cluster_key"], m["flight_id"], strict=True))

    def route_of_cluster(self, cluster_key: str) -> str:
        c = self.clusters()
        routes = c.loc[c["cluster_key"] == cluster_key, "route"].unique()
        if len(routes) != 1:
            raise LakeError(f"{self.clusters_path}: cluster {cluster_key!r} has routes {list(routes)}")
        return str(routes[0])

    def cluster_map_path(self, route: str) -> Path:
        return self.path(TRAJECTORY_CLUSTERS, route, "png")

    def classifier_dir(self, route: str) -> Path:
        return self.model_dir(CLUSTER_CLASSIFIER, route)

    def classifier(self, route: str):
        from pipeline.cluster.classifier import load_classifier

        return load_classifier(self.classifier_dir(route))

    def training_flight_ids(self, route: str, cluster_key: str | None) -> list[str]:
        """Training flights of a route, optionally only those of one cluster (paper §5.1, MultPolicies)."""
        ids = self.split_flight_ids(route, cluster_key, "train")
        if not ids:
            raise LakeError(f"no training flights for route {route!r}" + (f", cluster {cluster_key!r}" if cluster_key else ""))
        return ids

    def calibration_flight_ids(self, route: str, cluster_key: str | None) -> list[str]:
        """Calibration flights of a route (of one cluster, by ``trajectory_clusters``' assignment); none is no error
        (a route too small to calibrate has none)."""
        return self.split_flight_ids(route, cluster_key, "calibration")

    def split_flight_ids(self, route: str, cluster_key: str | None, label: str) -> list[str]:
        """The flights of ``route`` with split label ``label`` (``train``, ``calibration`` or ``test``), optionally only
        those ``trajectory_clusters`` assigned to ``cluster_key``; sorted, possibly none."""
        split = self.split()
        ids = set(split.loc[(split["split"] == label) & (split["route"] == route), "flight_id"].astype(str))
        if cluster_key is not None:
            clusters = self.clusters()
            members = clusters[clusters["cluster_key"] == cluster_key]
            if members.empty:
                raise LakeError(f"{self.clusters_path}: no flights in cluster {cluster_key!r}")
            ids &= set(members["flight_id"].astype(str))
        return sorted(ids)

    def medoid_tracks(self, columns=("lon_deg", "lat_deg", "alt_m")) -> dict[str, pd.DataFrame]:
        """Cluster key → the medoid flight's trajectory (``time_s`` and ``columns``), sorted by time."""
        medoids = self.medoids()
        if not medoids:
            return {}
        traj = self.read_months(TRAJECTORIES, ["flight_id", "time_s", *columns],
                                filters=[("flight_id", "in", sorted(set(medoids.values())))])
        by_id = {fid: g.sort_values("time_s").reset_index(drop=True) for fid, g in traj.groupby("flight_id")}
        return {key: by_id[fid] for key, fid in medoids.items() if fid in by_id}

    # ---- policies ----------------------------------------------------------------------------------------------
    def policy_dir(self, asset: str, key: str) -> Path:
        if asset not in POLICY_ASSETS:
            raise ValueError(f"unknown policy asset {asset!r}; one of {POLICY_ASSETS}")
        return self.model_dir(asset, key)

    def has_policy(self, asset: str, key: str) -> bool:
        d = self.policy_dir(asset, key)
        return (d / "policy.pt").is_file() and (d / "policy.json").is_file()

    def policy(self, asset: str, key: str, device: str = "cpu"):
        """The saved policy (``pipeline.gail.policy_io``), or MissingTableError naming the asset to materialise."""
        from pipeline.gail.policy_io import load_policy

        d = self.policy_dir(asset, key)
        _require(d / "policy.json", asset, key)
        return load_policy(d, device)

    def save_policy(self, asset: str, key: str, policy, meta: dict, learners=None) -> Path:
        """``pipeline.gail.policy_io.save_policy`` into the key's policy directory (``learners``: a GAIL policy's
        (discriminator, critic))."""
        from pipeline.gail.policy_io import save_policy

        return save_policy(policy, self.policy_dir(asset, key), meta, learners)

    def policy_history_dir(self, asset: str, key: str) -> Path:
        return self.policy_dir(asset, key) / "history"

    def policy_versions(self, asset: str, key: str) -> list[Path]:
        """The saved policies of ``key``: the current one and those it replaced (``archive_policy``), as
        directories holding ``policy.{pt,json}``."""
        dirs = [self.policy_dir(asset, key)] if self.has_policy(asset, key) else []
        hist = self.policy_history_dir(asset, key)
        if hist.is_dir():
            dirs += sorted(d for d in hist.iterdir() if (d / "policy.pt").is_file() and (d / "policy.json").is_file())
        return dirs

    def archive_policy(self, asset: str, key: str, months: list[str]) -> Path | None:
        """Keep the current policy of ``key`` (with its ``learners.pt``, where it has one) under
        ``history/<first>_<last>_<n>`` of the months it was trained on before a policy of other ``months`` replaces
        it (a warm start of a later retraining may need it); None when there is nothing to keep."""
        import shutil

        d = self.policy_dir(asset, key)
        if not self.has_policy(asset, key):
            return None
        had = list(json.loads((d / "policy.json").read_text()).get("meta", {}).get("months", []))
        if not had or sorted(had) == sorted(months):
            return None
        tag = f"{min(had)}_{max(had)}_{len(had)}"
        out = self.policy_history_dir(asset, key) / tag
        tmp = out.with_name(tag + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for name in ("policy.pt", "policy.json", LEARNERS_NAME):
            if name != LEARNERS_NAME or (d / name).is_file():
                shutil.copy2(d / name, tmp / name)
        shutil.rmtree(out, ignore_errors=True)
        tmp.replace(out)
        return out

    def checkpoint_dir(self, asset: str, key: str) -> Path:
        return self.policy_dir(asset, key) / "checkpoints"

    # ---- forecast calibration -----------------------------------------------------------------------------------
    def forecast_calibration_path(self, route: str) -> Path:
        return self.path(FORECAST_CALIBRATION, route, "json")

    def forecast_calibration(self, route: str) -> dict | None:
        """The route's calibration record (``spec``, ``search``, …; ``pipeline.forecast.calibrate``), or None."""
        p = self.forecast_calibration_path(route)
        if not p.is_file():
            return None
        try:
            doc = json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise LakeError(f"{p}: not JSON ({exc}); rematerialise {FORECAST_CALIBRATION}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("spec"), dict):
            raise LakeError(f"{p}: no 'spec' object; rematerialise {FORECAST_CALIBRATION}")
        return doc

    def forecast_spec_if_any(self, route: str):
        """The route's ``ForecastSpec`` as calibrated (or the prior it fell back to), or None without a record."""
        from pipeline.forecast.spec import ForecastSpec

        doc = self.forecast_calibration(route)
        if doc is None:
            return None
        return ForecastSpec.from_dict(doc["spec"], str(self.forecast_calibration_path(route)))

    def write_forecast_calibration(self, route: str, record: dict) -> Path:
        return write_json(self.forecast_calibration_path(route), record)

    # ---- evaluation -------------------------------------------------------------------------------------------
    def predictions(self) -> pd.DataFrame:
        return pd.read_parquet(_require(self.path(PREDICTIONS, PREDICTIONS), PREDICTIONS))

    def prediction_metrics(self) -> pd.DataFrame:
        return pd.read_parquet(_require(self.path(PREDICTION_METRICS, PREDICTION_METRICS), PREDICTION_METRICS))

    def ensemble_metrics(self) -> pd.DataFrame:
        """Per (setting, route, flight, M): the runs' probabilistic scores (``pipeline.evaluate.ensemble``)."""
        return pd.read_parquet(_require(self.path(ENSEMBLE_METRICS, ENSEMBLE_METRICS), ENSEMBLE_METRICS))

    def ensemble_metrics_if_any(self) -> pd.DataFrame | None:
        path = self.path(ENSEMBLE_METRICS, ENSEMBLE_METRICS)
        return pd.read_parquet(path) if path.is_file() else None

    def write_predictions(self, predictions: pd.DataFrame, metrics: pd.DataFrame,
                          ensemble: pd.DataFrame | None = None) -> dict[str, Path]:
        """The evaluation's tables, each written atomically; ``ensemble`` only when given."""
        out = {PREDICTIONS: write_parquet(self.path(PREDICTIONS, PREDICTIONS), predictions),
               PREDICTION_METRICS: write_parquet(self.path(PREDICTION_METRICS, PREDICTION_METRICS), metrics)}
        if ensemble is not None:
            out[ENSEMBLE_METRICS] = write_parquet(self.path(ENSEMBLE_METRICS, ENSEMBLE_METRICS), ensemble)
        return out

    def report_dir(self) -> Path:
        return self.lake.report_dir() / "evaluation"


def flight_months(time_s) -> list[str]:
    """The calendar months (UTC, ``YYYY-MM``) that epoch-second times fall in."""
    t = np.asarray(time_s, dtype=np.float64)
    return sorted(set(pd.to_datetime(t, unit="s", utc=True).strftime("%Y-%m")))
