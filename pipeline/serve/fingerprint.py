"""Which warehouse files the served models come from, and a cheap fingerprint of them (stat only, no reads).

A fingerprint is the sorted tuple of ``(path relative to the lake, inode, mtime_ns, size)`` of every file the
models of :func:`pipeline.predict.api.load_route_models` are read from: the routes, the classifiers, the GAIL
policies (``policy.pt`` and ``policy.json``), the clusters and split, the forecast calibrations, the evaluation's
metrics, the trajectories the medoids, landings and approach schedules come from, and the weather cubes. The
warehouse writes every file to a temporary file it then renames (``pipeline.warehouse.atomic_write``), so each
new version is a new inode: a rewrite shows even within the file system's timestamp granularity.

``Warehouse.save_policy`` writes ``policy.pt`` and then ``policy.json``, each atomically but not together; between
the two the directory holds the new weights with the old metadata. :func:`half_written_policies` names such
directories (a ``policy.pt`` newer than its ``policy.json``, or one of the two alone) so that a reload waits.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from pipeline.lake import DataLake
from pipeline.warehouse import (
    CLUSTER_CLASSIFIER,
    CLUSTER_POLICY,
    ENRICHED_FLIGHTS,
    ENRICHED_TRAJECTORIES,
    FORECAST_CALIBRATION,
    GFS_FIELDS,
    ONE_POLICY,
    PREDICTION_METRICS,
    TRAIN_TEST_SPLIT,
    TRAJECTORIES,
    TRAJECTORY_CLUSTERS,
)

Entry = tuple[str, int, int, int]
"""(path relative to the lake root, inode, mtime_ns, size)."""
Fingerprint = tuple[Entry, ...]

POLICY_FILES = ("policy.pt", "policy.json")
MODEL_ASSETS = (CLUSTER_CLASSIFIER, CLUSTER_POLICY, ONE_POLICY)
"""Model folders (``warehouse/models/<asset>/<key>/``) whose files are fingerprinted; their sub-folders
(training checkpoints) are not."""
TABLE_ASSETS = (TRAJECTORY_CLUSTERS, TRAIN_TEST_SPLIT, FORECAST_CALIBRATION, PREDICTION_METRICS, TRAJECTORIES,
                ENRICHED_TRAJECTORIES, ENRICHED_FLIGHTS, GFS_FIELDS)
"""Table folders (``warehouse/<asset>/``) whose files are fingerprinted (not temporary files)."""


def _files(folder: Path):
    try:
        with os.scandir(folder) as it:
            for e in it:
                if e.is_file(follow_symlinks=False) and not e.name.startswith("."):
                    yield Path(e.path)
    except FileNotFoundError:
        return


def source_files(lake: DataLake) -> list[Path]:
    """The files the served models are read from (module doc); those that exist now."""
    files = [lake.routes_path] if lake.routes_path.is_file() else []
    for asset in MODEL_ASSETS:
        base = lake.warehouse / "models" / asset
        if base.is_dir():
            for key in sorted(p for p in base.iterdir() if p.is_dir()):
                files += _files(key)
    for asset in TABLE_ASSETS:
        files += _files(lake.asset_dir(asset))
    return sorted(set(files))


def take(lake: DataLake) -> Fingerprint:
    """The fingerprint of :func:`source_files` now; a file removed between listing and stat is left out."""
    root = lake.root
    out = []
    for p in source_files(lake):
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        out.append((p.relative_to(root).as_posix(), st.st_ino, st.st_mtime_ns, st.st_size))
    return tuple(out)


def half_written_policies(fp: Fingerprint) -> list[str]:
    """Policy folders of ``fp`` whose ``policy.pt`` is newer than their ``policy.json`` or that hold only one of
    the two: a ``save_policy`` in progress."""
    by_dir: dict[str, dict[str, int]] = {}
    for rel, _, mtime_ns, _ in fp:
        folder, _, name = rel.rpartition("/")
        if name in POLICY_FILES and any(f"/models/{a}/" in f"/{folder}/" for a in (CLUSTER_POLICY, ONE_POLICY)):
            by_dir.setdefault(folder, {})[name] = mtime_ns
    out = []
    for folder, times in sorted(by_dir.items()):
        if len(times) != 2 or times["policy.pt"] > times["policy.json"]:
            out.append(folder)
    return out


def digest(fp: Fingerprint, only=None) -> str:
    """A short hex digest of ``fp`` (of the entries whose path ``only(path)`` accepts, when given)."""
    h = hashlib.sha256()
    for entry in fp:
        if only is None or only(entry[0]):
            h.update(repr(entry).encode())
    return h.hexdigest()[:16]
