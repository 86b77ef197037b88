"""Fixtures of the fetch tests: the tiny synthetic world (every radar day in the OpenSky layout), the local
services serving it, and an empty lake with the world's routes.yaml."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
from fetch_services import FakeServices, SqliteOpenSky, noaa_idx, with_unwanted_levels

from pipeline.fetch import GfsSource, HttpClient, RetryPolicy
from pipeline.lake import DataLake
from pipeline.synth import WorldSpec, generate_world

MONTH = "2016-04"
DAYS = 3


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> DataLake:
    root = tmp_path_factory.mktemp("world")
    generate_world(root, dataclasses.replace(WorldSpec.tiny(), traffic_layout_day=None))
    return DataLake(root)


@pytest.fixture(scope="session")
def gfs_served(world, tmp_path_factory) -> dict[str, bytes]:
    """URL path → bytes in NOAA's bucket layout: each world GRIB2 file with unwanted levels, and its .idx."""
    tmp = tmp_path_factory.mktemp("gfs-served")
    files = {}
    for p in world.gfs_files(MONTH):
        _, _, ymd, hhmm, fff = p.stem.split("_")
        path = f"/gfs/gfs.{ymd}/{hhmm[:2]}/atmos/gfs.t{hhmm[:2]}z.pgrb2.0p25.f{fff}"
        data = with_unwanted_levels(p, tmp)
        files[path] = data
        files[path + ".idx"] = noaa_idx(data).encode()
    return files


@pytest.fixture
def services(world, gfs_served):
    s = FakeServices(iem_dir=world.metar_dir)
    s.files.update(gfs_served)
    yield s
    s.close()


@pytest.fixture
def gfs_source(services) -> GfsSource:
    return GfsSource("test", services.url + "/gfs", "gfs.{ymd}/{hh}/atmos/gfs.t{hh}z.pgrb2.0p25.f{fff}", ".idx")


@pytest.fixture
def waits() -> list[float]:
    return []


@pytest.fixture
def client(waits) -> HttpClient:
    """No rate limit and recorded (not slept) waits: the tests assert the waits instead of spending them."""
    return HttpClient(RetryPolicy(max_attempts=3, backoff_s=2.0, min_interval_s=0.0, timeout_s=10.0,
                                  chunk_bytes=8192),
                      sleep=waits.append)


@pytest.fixture
def empty_lake(world, tmp_path) -> DataLake:
    root = tmp_path / "lake"
    root.mkdir()
    shutil.copy2(world.routes_path, root / "routes.yaml")
    return DataLake(root)


@pytest.fixture(scope="session")
def opensky(world) -> SqliteOpenSky:
    return SqliteOpenSky(world.radar_files(MONTH))


def landed(lake: DataLake) -> list[Path]:
    return sorted(p for p in lake.landing.rglob("*") if p.is_file()) if lake.landing.exists() else []
