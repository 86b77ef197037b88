"""One tiny synthetic world per test session (3 days, 40 LEBL→LEMD flights + other traffic, a few seconds)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from pipeline.synth import WorldSpec, generate_world

TINY_SEED = 0


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("synth_tiny")
    summary = generate_world(root, WorldSpec.tiny(seed=TINY_SEED))
    return root, summary


@pytest.fixture(scope="session")
def tiny_root(tiny_world) -> Path:
    return tiny_world[0]


@pytest.fixture(scope="session")
def truth_flights(tiny_root) -> pd.DataFrame:
    return pd.read_parquet(tiny_root / "truth" / "flights.parquet")


@pytest.fixture(scope="session")
def truth_traj(tiny_root) -> pd.DataFrame:
    return pd.read_parquet(tiny_root / "truth" / "trajectories" / "2016-04.parquet")


@pytest.fixture(scope="session")
def radar(tiny_root) -> pd.DataFrame:
    """All OpenSky-layout radar rows (the traffic-layout day excluded)."""
    files = sorted((tiny_root / "landing" / "radar" / "2016-04").glob("states_*.parquet"))
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


@pytest.fixture(scope="session")
def feed_times(tiny_root, radar) -> pd.DataFrame:
    """(icao24, time) of every delivered row, both layouts."""
    t = pd.read_parquet(tiny_root / "landing" / "radar" / "2016-04" / "traffic_2016-04-02.parquet",
                        columns=["icao24", "timestamp"])
    t = pd.DataFrame({"icao24": t["icao24"], "time": t["timestamp"].astype("int64") // 1000})
    return pd.concat([radar[["icao24", "time"]], t], ignore_index=True)
