"""Moving a verified download into the landing zone, and what one fetch did.

A file is downloaded under ``DATA_ROOT/.fetch-partial/`` (same file system, outside ``landing/`` so the lake and
the new-month sensor never see it), verified, and only then linked into ``landing/`` under its final name. The
link fails if that name exists, so a landed file is never rewritten, even by two fetches racing each other.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.fetch.http import FetchError
from pipeline.lake import DataLake

PARTIAL_DIR = ".fetch-partial"


def partial_path(lake: DataLake, final: Path) -> Path:
    """Where ``final`` (a path under ``landing/``) is downloaded before it is verified."""
    rel = final.relative_to(lake.landing)
    return lake.root / PARTIAL_DIR / rel.parent / (rel.name + ".part")


def land(part: Path, final: Path) -> None:
    """Atomically give the verified ``part`` its final name in the landing zone; never overwrite."""
    with open(part, "rb") as fh:
        os.fsync(fh.fileno())
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(part, final)
    except FileExistsError:
        raise FetchError(f"{final} already exists in the landing zone; landed files are never rewritten") from None
    part.unlink()


def discard(part: Path) -> None:
    """Drop a download that failed verification (it must not be resumed either)."""
    part.unlink(missing_ok=True)


@dataclass
class FetchReport:
    """What one source's fetch of one month did (asset metadata, CLI output)."""

    source: str
    month: str
    landed: list[str] = field(default_factory=list)
    """Files moved into ``landing/`` by this fetch (paths relative to it)."""
    already_landed: list[str] = field(default_factory=list)
    """Files that were already there and were left untouched."""
    empty: list[str] = field(default_factory=list)
    """Requests the service answered with no data (e.g. a day without traffic in the box); nothing landed."""
    bytes_landed: int = 0
    http: dict = field(default_factory=dict)
    """Requests, retries and seconds waited (rate limit excluded)."""

    def summary(self) -> dict:
        return {"source": self.source, "month": self.month, "landed": len(self.landed),
                "already_landed": len(self.already_landed), "empty": len(self.empty),
                "bytes_landed": self.bytes_landed, **self.http}

    def add_landed(self, lake: DataLake, final: Path) -> None:
        self.landed.append(str(final.relative_to(lake.landing)))
        self.bytes_landed += final.stat().st_size
