"""The warehouse catalogue: atomic writes survive a killed writer, reads name what to materialise."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline.lake import DataLake
from pipeline.warehouse import TRAJECTORIES, MissingTableError, Warehouse, write_parquet

ROOT = Path(__file__).resolve().parents[2]


def test_a_killed_writer_leaves_the_previous_table(tmp_path):
    wh = Warehouse(DataLake(tmp_path))
    before = pd.DataFrame({"flight_id": ["a", "b"], "step": [0, 1]})
    path = wh.write_month(TRAJECTORIES, "2016-04", before)
    started = tmp_path / "started"
    script = textwrap.dedent(f"""
        import time
        from pathlib import Path
        import numpy as np, pandas as pd
        from pipeline.warehouse import atomic_write

        big = pd.DataFrame({{"x": np.arange(2_000_000)}})

        def slow(p):
            big.to_parquet(p, index=False)     # the new table is fully on disk under the temporary name ...
            Path({str(started)!r}).write_text("1")
            time.sleep(60)                     # ... when the writer is killed, before the replace

        atomic_write(Path({str(path)!r}), slow)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 60
        while not started.exists():
            assert proc.poll() is None, "writer exited early"
            assert time.monotonic() < deadline, "writer never started"
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    pd.testing.assert_frame_equal(wh.read_month(TRAJECTORIES, "2016-04"), before)
    assert wh.months(TRAJECTORIES) == ["2016-04"]  # the leftover temporary file is not a month


def test_write_parquet_replaces_and_reads_name_the_asset(tmp_path):
    wh = Warehouse(DataLake(tmp_path))
    with pytest.raises(MissingTableError, match=r"trajectories/2016-05.parquet does not exist \(materialise "
                                                r"trajectories for 2016-05 first\)"):
        wh.read_month(TRAJECTORIES, "2016-05")
    with pytest.raises(MissingTableError, match="no monthly parquet files"):
        wh.read_months(TRAJECTORIES)
    p = write_parquet(tmp_path / "t.parquet", pd.DataFrame({"a": [1]}))
    write_parquet(p, pd.DataFrame({"a": [2, 3]}))
    assert pd.read_parquet(p)["a"].tolist() == [2, 3]
    assert [f.name for f in tmp_path.iterdir() if f.name.endswith(".tmp")] == []


def test_environment_is_read_only_by_the_wiring_and_command_lines():
    """``os.environ`` appears only in assets/settings.py (the deployment's environment, read once) and in the
    command-line entry points' argument defaults."""
    allowed = {"assets/settings.py", "assets/run_pipeline.py", "pipeline/predict/__main__.py",
               "pipeline/fetch/__main__.py", "pipeline/serve/__main__.py"}
    offenders = []
    for package in ("pipeline", "assets", "resources"):
        for f in sorted((ROOT / package).rglob("*.py")):
            rel = str(f.relative_to(ROOT))
            text = f.read_text()
            if ("os.environ" in text or "getenv(" in text) and rel not in allowed:
                offenders.append(rel)
    assert not offenders, f"environment read outside the wiring: {offenders}"
