"""The seed ensemble of a deterministic setting over replicate lakes (``pipeline.evaluate.seed_ensemble``),
on copies of the headless run's lake."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline.evaluate.config import MEDOID, MULT_POLICIES, MULT_POLICIES_MEAN
from pipeline.evaluate.replicates import main
from pipeline.evaluate.seed_ensemble import seed_ensemble_metrics
from pipeline.evaluate.starts import EvaluationInputError
from pipeline.lake import DataLake
from pipeline.warehouse import Warehouse


def _replicate(src, dst, training_seed, shift_lat_deg=0.0):
    """A copy of the lake whose MultPolicies-MeanAction tracks are shifted north by ``shift_lat_deg`` and whose
    policies say they were trained with ``training_seed``."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("checkpoints"))
    wh = Warehouse(DataLake(dst))
    preds = wh.predictions()
    hit = (preds["setting"] == MULT_POLICIES_MEAN) & (preds["step"] > 0)
    preds.loc[hit, "lat_deg"] += shift_lat_deg
    preds.to_parquet(DataLake(dst).table_path("predictions", "predictions"))
    for meta in dst.glob("warehouse/models/*/*/policy.json"):
        d = json.loads(meta.read_text())
        d.setdefault("meta", {})["training_seed"] = training_seed
        meta.write_text(json.dumps(d))
    return dst


def test_seed_ensemble_of_identical_replicates_is_the_setting_and_averages_shifted_ones(trained_lake, tmp_path):
    a = _replicate(trained_lake.data_root, tmp_path / "a", 0)
    b = _replicate(trained_lake.data_root, tmp_path / "b", 1)
    own = Warehouse(DataLake(a)).prediction_metrics()
    own = own[own["setting"] == MULT_POLICIES_MEAN].sort_values(["flight_id", "M"]).reset_index(drop=True)
    same = seed_ensemble_metrics([a, b], MULT_POLICIES_MEAN).sort_values(["flight_id", "M"]).reset_index(drop=True)
    assert set(same["setting"]) == {"MultPolicies-MeanAction-SeedEnsemble"} and len(same) == len(own)
    np.testing.assert_allclose(same["rmse_3d_m"], own["rmse_3d_m"], rtol=1e-9)
    # a replicate shifted 0.02° north and one shifted 0.02° south average back to the unshifted tracks
    north = _replicate(trained_lake.data_root, tmp_path / "n", 2, +0.02)
    south = _replicate(trained_lake.data_root, tmp_path / "s", 3, -0.02)
    back = seed_ensemble_metrics([north, south], MULT_POLICIES_MEAN).sort_values(["flight_id", "M"])
    np.testing.assert_allclose(back["rmse_3d_m"].to_numpy(), own["rmse_3d_m"].to_numpy(), rtol=1e-6)
    half = seed_ensemble_metrics([north, a], MULT_POLICIES_MEAN).sort_values(["flight_id", "M"])
    assert not np.allclose(half["rmse_3d_m"].to_numpy(), own["rmse_3d_m"].to_numpy())  # the shift is scored
    with pytest.raises(EvaluationInputError, match="deterministic"):
        seed_ensemble_metrics([a, b], MULT_POLICIES)
    with pytest.raises(EvaluationInputError, match="at least two"):
        seed_ensemble_metrics([a], MULT_POLICIES_MEAN)


def test_replicates_cli_compares_the_seed_ensemble_with_the_medoid(trained_lake, tmp_path, capsys):
    a = _replicate(trained_lake.data_root, tmp_path / "a", 0, +0.01)
    b = _replicate(trained_lake.data_root, tmp_path / "b", 1, -0.01)
    assert main([str(a), str(b), "--seed-ensemble", MULT_POLICIES_MEAN]) == 0
    out = capsys.readouterr().out
    rows = [r for r in out.splitlines() if r.startswith("| MultPolicies-MeanAction-SeedEnsemble |")]
    assert any(f"| {MEDOID} |" in r for r in rows) and any("| Analogue |" in r for r in rows)
    assert "Absolute ETA error (s)" in out
    assert isinstance(pd.read_parquet(DataLake(a).table_path("predictions", "predictions")), pd.DataFrame)
