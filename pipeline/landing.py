"""Inventory of the landing zone: what a user dropped in, per month (read-only)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from pipeline.lake import DataLake


@dataclass(frozen=True)
class MonthInventory:
    month: str
    files: pd.DataFrame
    """One row per file: kind (radar|gfs|metar), name, size_bytes, sha256_16 (first 16 hex digits)."""

    @property
    def complete(self) -> bool:
        kinds = set(self.files["kind"]) if len(self.files) else set()
        return {"radar", "gfs", "metar"} <= kinds

    def summary(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for kind in ("radar", "gfs", "metar"):
            sel = self.files[self.files["kind"] == kind]
            out[f"{kind}_files"] = int(len(sel))
            out[f"{kind}_bytes"] = int(sel["size_bytes"].sum()) if len(sel) else 0
        return out


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def inventory_month(lake: DataLake, month: str) -> MonthInventory:
    """List the month's radar and GRIB files and all METAR archives, with sizes and content digests.

    The digests let a rerun prove that landing files were not modified.
    """
    rows = []
    for kind, paths in (("radar", lake.radar_files(month)), ("gfs", lake.gfs_files(month)), ("metar", lake.metar_files())):
        for p in paths:
            rows.append({"kind": kind, "name": str(p.relative_to(lake.landing)), "size_bytes": p.stat().st_size,
                         "sha256_16": _digest(p)})
    files = pd.DataFrame(rows, columns=["kind", "name", "size_bytes", "sha256_16"])
    return MonthInventory(month=month, files=files)
