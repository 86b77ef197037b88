"""One headless run of the whole pipeline on the tiny synthetic world (``ci`` presets), shared by the
end-to-end tests: exactly what ``make demo PRESET=ci`` runs (``python -m assets.run_pipeline``)."""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class TrainedLake:
    data_root: Path
    dagster_home: Path
    log: str


@pytest.fixture(scope="session")
def trained_lake(tmp_path_factory) -> TrainedLake:
    base = tmp_path_factory.mktemp("e2e")
    data_root, home = base / "lake", base / "dagster_home"
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("DATA_ROOT", None)
    proc = subprocess.run(
        [sys.executable, "-m", "assets.run_pipeline", "--preset", "ci", "--data-root", str(data_root),
         "--dagster-home", str(home)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=1500,
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"headless pipeline failed:\n{log[-6000:]}"
    return TrainedLake(data_root, home, log)
