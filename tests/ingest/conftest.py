"""Fixtures of the ingest tests (builders in ingest_builders.py)."""

from pathlib import Path

import pytest
from ingest_builders import build_lake


@pytest.fixture
def tiny_lake(tmp_path) -> Path:
    return build_lake(tmp_path / "lake")
