"""``bench/gail_policy_time.py`` (the end-to-end policy timing the GPU check runs) trains and times a policy."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "bench" / "gail_policy_time.py"


def _load():
    spec = importlib.util.spec_from_file_location("gail_policy_time", _PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("gail_policy_time", mod)
    spec.loader.exec_module(mod)
    return mod


def test_policy_time_trains_bc_and_gail_on_the_toy_world_and_reports_both(capsys):
    _load().main(["--preset", "ci", "--iterations", "2", "--flights", "8", "--device", "cpu"])
    out = capsys.readouterr().out
    assert "preset ci: 2 BC folds × 5 epochs, 2 GAIL iterations of 640 pairs; 8 expert flights (toy)" in out
    bc = float(re.search(r"BC: ([\d.]+) s", out).group(1))
    gail = float(re.search(r"GAIL: ([\d.]+) s", out).group(1))
    total = float(re.search(r"policy end to end: ([\d.]+) s", out).group(1))
    assert abs(bc + gail - total) <= 0.11
    assert "health: {'finite': True" in out


def test_policy_time_needs_both_lake_arguments(capsys):
    with pytest.raises(SystemExit):
        _load().main(["--data-root", "somewhere"])
    assert "--data-root and --key go together" in capsys.readouterr().err
