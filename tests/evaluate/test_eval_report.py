"""Report builder: the paper's tables with its numbers beside ours, plots and computed findings."""

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod

from pipeline.evaluate.config import MEDOID, MULT_POLICIES, MULT_POLICIES_TRUE_CLUSTER, ONE_POLICY
from pipeline.evaluate.metrics import score_predictions
from pipeline.evaluate.paper import PAPER_TABLE1_RMSE_M
from pipeline.evaluate.report import build_report

G = Geod(ellps="WGS84")


def scored_metrics(seed=0):
    """Per-run metrics from real scoring: predictions are noisy copies of straight actual tracks, with
    more lateral noise for OnePolicy than for MultPolicies."""
    rng = np.random.default_rng(seed)
    rows = []
    for flight in range(3):
        d = np.arange(60) * 700.0
        lo, la, _ = G.fwd(np.full(60, 1.5), np.full(60, 41.0 - 0.1 * flight), np.full(60, 250.0), d)
        actual = np.column_stack([lo, la, np.linspace(9000, 600, 60)])
        for m in (0.0, 0.5):
            k = int(m * 59)
            future = actual[k + 1:]
            for setting, sigma in ((MULT_POLICIES, 300.0), (ONE_POLICY, 3000.0), (MEDOID, 1500.0)):
                for run in range(1 if setting == MEDOID else 4):
                    off = np.cumsum(rng.normal(0, sigma / 10, len(future)))
                    plo, pla, _ = G.fwd(future[:, 0], future[:, 1], np.full(len(future), 340.0), off)
                    pred = np.column_stack([plo, pla, future[:, 2] + rng.normal(0, 50, len(future))])
                    s = score_predictions([pred], [future], [0], [k * 5.0], [59 * 5.0], 5.0).iloc[0]
                    rows.append({"setting": setting, "route": "LEBL-LEMD", "flight_id": f"f{flight}", "M": m,
                                 "run": run, "reached": True, **s.to_dict()})
    return pd.DataFrame(rows)


def test_report_has_paper_layout_numbers_and_findings(tmp_path):
    metrics = scored_metrics()
    rep = build_report(metrics)
    t1 = rep.table1
    assert list(t1.columns.get_level_values(0).unique()) == [ONE_POLICY, MULT_POLICIES]
    assert list(t1.columns.get_level_values(1)[:4]) == ["Long", "Lat", "Alt", "3D"]
    assert t1.loc[(0.2, "paper"), (MULT_POLICIES, "3D")] == PAPER_TABLE1_RMSE_M[MULT_POLICIES][0.2][3]
    ours = metrics[(metrics.setting == MULT_POLICIES) & (metrics.M == 0.5)]["rmse_3d_m"].mean()
    assert t1.loc[(0.5, "ours"), (MULT_POLICIES, "3D")] == pytest.approx(ours)
    assert np.isnan(t1.loc[(0.2, "ours"), (MULT_POLICIES, "3D")])  # not run: shown as a dash
    assert list(rep.table2.columns.get_level_values(1)[:4]) == ["ATE", "CTE", "V", "ETA"]
    assert any("lower 3-D RMSE than OnePolicy at every M" in f for f in rep.findings)
    assert "12652" in rep.markdown and "Table 2" in rep.markdown and "colspan='4'" in rep.html
    assert {"boxplots_M0.png", "boxplots_M0.5.png", "settings_rmse_3d.png"} <= set(rep.images)
    path = rep.write(tmp_path / "rep")
    assert path.is_file() and (tmp_path / "rep" / "report.md").is_file()
    assert (tmp_path / "rep" / "boxplots_M0.png").read_bytes()[:4] == b"\x89PNG"


def test_findings_say_when_the_pipeline_loses():
    metrics = scored_metrics(1)
    swapped = metrics.replace({"setting": {MULT_POLICIES: ONE_POLICY, ONE_POLICY: MULT_POLICIES}})
    rep = build_report(swapped)
    assert any("lower 3-D RMSE than OnePolicy at no M" in f for f in rep.findings)


def test_a_difference_within_flight_to_flight_noise_is_called_indistinguishable(tmp_path):
    metrics = scored_metrics(2)
    mult = metrics[metrics["setting"] == MULT_POLICIES]
    twin = mult.assign(setting=ONE_POLICY, rmse_3d_m=mult["rmse_3d_m"] * np.where(mult["run"] % 2 == 0, 1.01, 0.99))
    rep = build_report(pd.concat([mult, twin, metrics[metrics["setting"] == MEDOID]], ignore_index=True))
    claim = next(f for f in rep.findings if f.startswith("MultPolicies has a lower 3-D RMSE than OnePolicy"))
    assert "at no M; indistinguishable at M ∈ {0, 0.5}" in claim and "95 % CI" in claim
    c = rep.comparisons[(rep.comparisons["a"] == MULT_POLICIES) & (rep.comparisons["b"] == ONE_POLICY)]
    assert len(c) == 2 and (c["ci95_low"] <= 0).all() and (c["ci95_high"] >= 0).all()
    rep.write(tmp_path / "r")
    assert (tmp_path / "r" / "comparisons.csv").is_file() and "How sure" in rep.markdown


def test_identical_settings_are_called_untestable_not_indistinguishable():
    """A baseline that reuses another setting's runs everywhere (MultPolicies-TrueCluster when the classifier is
    right on every flight) is not evidence either way, and the finding says so."""
    metrics = scored_metrics(3)
    mult = metrics[metrics["setting"] == MULT_POLICIES]
    rep = build_report(pd.concat([metrics, mult.assign(setting=MULT_POLICIES_TRUE_CLUSTER)], ignore_index=True))
    claim = next(f for f in rep.findings if f.startswith("Knowing the true cluster"))
    assert "not testable here" in claim and "same predictions" in claim
    assert any("lower 3-D RMSE than OnePolicy at every M" in f for f in rep.findings)
