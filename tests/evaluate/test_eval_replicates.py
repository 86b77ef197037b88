"""Pooling the evaluation of training replicates (lakes trained with different TRAINING_SEED)."""

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.evaluate.config import MULT_POLICIES, ONE_POLICY
from pipeline.evaluate.replicates import ReplicateError, load_replicates, main, per_replicate_means
from pipeline.evaluate.stats import LOWER, TIE, paired_difference
from pipeline.lake import DataLake


def write_lake(root, training_seed, mult_offset_m, flights=30, seed=0):
    """A lake holding prediction_metrics (MultPolicies = OnePolicy + offset + noise) and a policy.json."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(2000, 6000, flights)
    rows = []
    for f in range(flights):
        for r in range(4):
            for setting, off in ((ONE_POLICY, 0.0), (MULT_POLICIES, mult_offset_m)):
                rows.append({"setting": setting, "route": "LEBL-LEMD", "flight_id": f"f{f}", "M": 0.2, "run": r,
                             "rmse_3d_m": base[f] + off + rng.normal(0, 400)})
    dl = DataLake(root)
    path = dl.table_path("prediction_metrics", "prediction_metrics")
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_parquet(path)
    meta = root / "warehouse" / "models" / "cluster_policy" / "LEBL-LEMD-c0" / "policy.json"
    meta.parent.mkdir(parents=True)
    meta.write_text(json.dumps({"meta": {"training_seed": training_seed}}))
    return root


def test_pooling_averages_each_flight_over_replicates_before_the_bootstrap(tmp_path):
    # replicate 0: MultPolicies 150 m better; replicate 1: 50 m worse → expected over seeds: 50 m better
    a = write_lake(tmp_path / "a", 0, -150.0, seed=1)
    b = write_lake(tmp_path / "b", 1, +50.0, seed=2)
    pooled = load_replicates([a, b])
    assert set(pooled["replicate"]) == {0, 1} and set(pooled["training_seed"]) == {0, 1}
    means = per_replicate_means(pooled, (MULT_POLICIES, ONE_POLICY))
    assert list(means.columns) == ["MultPolicies r0", "MultPolicies r1", "OnePolicy r0", "OnePolicy r1"]
    r = paired_difference(pooled, MULT_POLICIES, ONE_POLICY, 0.2)
    assert r.n_flights == 30 and -90 < r.diff < -10
    one = paired_difference(pooled[pooled["replicate"] == 1], MULT_POLICIES, ONE_POLICY, 0.2)
    assert one.diff > 0 and paired_difference(pooled[pooled["replicate"] == 0], MULT_POLICIES, ONE_POLICY,
                                              0.2).verdict == LOWER
    assert r.verdict in (LOWER, TIE)


def test_lakes_that_cannot_be_pooled_are_named(tmp_path):
    a = write_lake(tmp_path / "a", 0, 0.0)
    with pytest.raises(ReplicateError, match="at least two"):
        load_replicates([a])
    same = write_lake(tmp_path / "same", 0, 0.0)
    with pytest.raises(ReplicateError, match="share TRAINING_SEED"):
        load_replicates([a, same])
    other = write_lake(tmp_path / "other", 1, 0.0, flights=29)
    with pytest.raises(ReplicateError, match=r"other.*other starts"):
        load_replicates([a, other])
    with pytest.raises(ReplicateError, match=r"empty/warehouse/prediction_metrics/prediction_metrics.parquet does not exist"):
        load_replicates([a, tmp_path / "empty"])


def test_cli_prints_and_writes_the_markdown(tmp_path, capsys):
    a, b = write_lake(tmp_path / "a", 0, -100.0), write_lake(tmp_path / "b", 2, -100.0, seed=3)
    assert main([str(a), str(b), "--out", str(tmp_path / "rep.md")]) == 0
    out = capsys.readouterr().out
    assert "Training replicates (2 lakes" in out and "| MultPolicies | OnePolicy | 0.2 | 30 |" in out
    assert (tmp_path / "rep.md").read_text() == out.rstrip("\n") + "\n"


def test_energy_scores_of_the_forecast_are_pooled_when_every_lake_has_them(tmp_path, capsys):
    from pipeline.evaluate.config import MULT_POLICIES_FORECAST

    roots = [write_lake(tmp_path / n, s, 0.0, seed=s) for n, s in (("a", 0), ("b", 1))]
    assert "Energy score" not in (main([str(r) for r in roots]) == 0 and capsys.readouterr().out)
    rng = np.random.default_rng(5)
    for root in roots:
        rows = [{"setting": setting, "route": "LEBL-LEMD", "flight_id": f"f{f}", "M": 0.2,
                 "energy_score_m": 3000.0 + f * 10 + off + rng.normal(0, 50)}
                for f in range(30) for setting, off in ((MULT_POLICIES, 0.0), (MULT_POLICIES_FORECAST, -800.0))]
        path = DataLake(root).table_path("ensemble_metrics", "ensemble_metrics")
        path.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(rows).to_parquet(path)
    assert main([str(r) for r in roots]) == 0
    out = capsys.readouterr().out
    section = out[out.index("Energy score"):]
    assert "| MultPolicies-Forecast | MultPolicies | 0.2 | 30 |" in section and LOWER in section
