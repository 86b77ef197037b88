"""Report builder: the paper's tables with its numbers beside ours, plots and computed findings."""

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod

from pipeline.evaluate import stats
from pipeline.evaluate.config import (
    CONSENSUS,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_TRUE_CLUSTER,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
)
from pipeline.evaluate.ensemble import score_start
from pipeline.evaluate.headline import COVER, ETA, RMSE, SAME
from pipeline.evaluate.metrics import score_predictions
from pipeline.evaluate.paper import PAPER_TABLE1_RMSE_M
from pipeline.evaluate.report import HEADLINE_IMAGE, build_report

G = Geod(ellps="WGS84")


def scored_metrics(seed=0, ensemble=None):
    """Per-run metrics from real scoring: predictions are noisy copies of straight actual tracks, with
    more lateral noise for OnePolicy than for MultPolicies. With a list ``ensemble``, MultPolicies' runs of each
    start are also scored as an ensemble (``score_start``) and appended to it."""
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
                runs = []
                for run in range(1 if setting == MEDOID else 4):
                    off = np.cumsum(rng.normal(0, sigma / 10, len(future)))
                    plo, pla, _ = G.fwd(future[:, 0], future[:, 1], np.full(len(future), 340.0), off)
                    pred = np.column_stack([plo, pla, future[:, 2] + rng.normal(0, 50, len(future))])
                    s = score_predictions([pred], [future], [0], [k * 5.0], [59 * 5.0], 5.0).iloc[0]
                    rows.append({"setting": setting, "route": "LEBL-LEMD", "flight_id": f"f{flight}", "M": m,
                                 "run": run, "reached": True, **s.to_dict()})
                    runs.append(pred)
                if ensemble is not None and setting == MULT_POLICIES:
                    scores = score_start(runs, actual[k], future, k * 5.0, 59 * 5.0, 5.0, (0.5, 0.8))
                    ensemble.append({"setting": setting, "route": "LEBL-LEMD", "flight_id": f"f{flight}", "M": m,
                                     **scores})
    return pd.DataFrame(rows)


def verdicts(rep, a, b):
    c = rep.comparisons[(rep.comparisons["a"] == a) & (rep.comparisons["b"] == b)]
    return c["verdict"].tolist()


def section(markdown, heading):
    """The text of one ``## heading`` section of the report's Markdown."""
    after = markdown.split(f"## {heading}", 1)[1]
    return after.split("\n## ", 1)[0]


def test_report_leads_with_the_headline_table_and_picture_then_the_paper_tables(tmp_path):
    metrics = scored_metrics()
    rep = build_report(metrics)
    md = rep.markdown
    order = [md.index(h) for h in ("## Where we stand", "## The paper's Tables 1–2", "## Paired comparisons",
                                   "## Measures", "## All settings", "## Box plots")]
    assert order == sorted(order)
    assert "on the 3 test flights, held out from training" in md.split("## Where we stand")[0]
    lead = rep.headline
    assert lead.line == MULT_POLICIES and lead.baselines == (MEDOID, ONE_POLICY) and lead.spread is None
    assert list(lead.table.index) == [0.0, 0.5]
    for setting, name in ((MULT_POLICIES, "MultPolicies (forecast)"), (MEDOID, MEDOID), (ONE_POLICY, ONE_POLICY)):
        mean = metrics[(metrics.setting == setting) & (metrics.M == 0.5)]["rmse_3d_m"].mean()
        assert lead.table.loc[0.5, (RMSE, name)] == pytest.approx(mean)
    eta = metrics[(metrics.setting == MEDOID) & (metrics.M == 0.0)]["eta_abs_error_s"].mean()
    assert lead.table.loc[0.0, (ETA, MEDOID)] == pytest.approx(eta)
    where = section(md, "Where we stand")
    low = lead.table.loc[0.5, (RMSE, "MultPolicies (forecast)")]
    assert f"| 0.5 | **{low:,.0f}** |" in where  # the lowest 3-D RMSE of the row in bold
    assert f"]({HEADLINE_IMAGE})" in where and "Table 1" not in where
    assert rep.images[HEADLINE_IMAGE][:4] == b"\x89PNG"
    t1 = rep.table1
    assert list(t1.columns.get_level_values(0).unique()) == [ONE_POLICY, MULT_POLICIES]
    assert list(t1.columns.get_level_values(1)[:4]) == ["Long", "Lat", "Alt", "3D"]
    assert t1.loc[(0.2, "paper"), (MULT_POLICIES, "3D")] == PAPER_TABLE1_RMSE_M[MULT_POLICIES][0.2][3]
    ours = metrics[(metrics.setting == MULT_POLICIES) & (metrics.M == 0.5)]["rmse_3d_m"].mean()
    assert t1.loc[(0.5, "ours"), (MULT_POLICIES, "3D")] == pytest.approx(ours)
    assert np.isnan(t1.loc[(0.2, "ours"), (MULT_POLICIES, "3D")])  # not run: shown as a dash
    assert list(rep.table2.columns.get_level_values(1)[:4]) == ["ATE", "CTE", "V", "ETA"]
    paper = section(md, "The paper's Tables 1–2")
    assert "12652" in paper and "Table 2" in paper and "relative to the paper's Table 1" in paper
    assert "colspan='4'" in rep.html and rep.html.index("Where we stand") < rep.html.index("Table 1.")
    assert {"boxplots_M0.png", "boxplots_M0.5.png", "settings_rmse_3d.png"} <= set(rep.images)
    path = rep.write(tmp_path / "rep")
    assert path.is_file() and (tmp_path / "rep" / "report.md").is_file()
    assert (tmp_path / "rep" / "boxplots_M0.png").read_bytes()[:4] == b"\x89PNG"
    flat = pd.read_csv(tmp_path / "rep" / "headline.csv")
    assert flat.loc[1, f"{RMSE}: {MEDOID}"] == pytest.approx(lead.table.loc[0.5, (RMSE, MEDOID)])


def test_the_headline_puts_the_consensus_first_and_the_pooled_runs_coverage_beside_it():
    """With the consensus and the pooled forecast runs scored, the headline's line is the consensus and its
    coverage columns are the 10–90 % coverage of the pooled runs, as the probabilistic table has them."""
    rows = []
    metrics = scored_metrics(4, ensemble=rows)
    medoid = metrics[metrics["setting"] == MEDOID]
    metrics = pd.concat([metrics, medoid.assign(setting=CONSENSUS, rmse_3d_m=medoid["rmse_3d_m"] * 0.5)],
                        ignore_index=True)
    mult = pd.DataFrame(rows)
    ensemble = mult.assign(setting=MULTI_MODEL_FORECAST)
    rep = build_report(metrics, ensemble=pd.concat([mult, ensemble], ignore_index=True))
    lead = rep.headline
    assert lead.line == CONSENSUS and lead.spread == MULTI_MODEL_FORECAST
    assert lead.baselines == (MEDOID, MULT_POLICIES, ONE_POLICY)
    group = f"{COVER} ({MULTI_MODEL_FORECAST})"
    for kind, label in (("lateral", "lateral"), ("alt", "altitude"), ("eta", "ETA")):
        want = ensemble[ensemble["M"] == 0.5][f"{kind}_cover_80"].mean()
        assert lead.table.loc[0.5, (group, label)] == pytest.approx(want)
        assert rep.probabilistic.loc[(MULTI_MODEL_FORECAST, 0.5), f"{kind}_cover_80"] == pytest.approx(want)
    where = section(rep.markdown, "Where we stand")
    assert f"{RMSE}: Consensus (forecast)" in where and f"{group}: lateral" in where
    cover = lead.table.loc[0.0, (group, "lateral")]
    assert f"{100 * cover:.0f} %" in where
    energy = section(rep.markdown, "Probabilistic scores")
    assert "Paired comparisons of the energy score" in energy and f"{MULTI_MODEL_FORECAST} / {MULT_POLICIES}" in energy


def test_paired_comparisons_are_rows_with_a_verdict_when_the_pipeline_wins_and_loses():
    rep = build_report(scored_metrics())
    assert verdicts(rep, MULT_POLICIES, ONE_POLICY) == [stats.LOWER, stats.LOWER]
    rows = section(rep.markdown, "Paired comparisons")
    line = next(x for x in rows.splitlines() if x.startswith("| MultPolicies has a lower 3-D RMSE than OnePolicy"))
    c = rep.comparisons[(rep.comparisons["a"] == MULT_POLICIES) & (rep.comparisons["b"] == ONE_POLICY)].iloc[0]
    cells = [x.strip() for x in line.strip("|").split("|")]
    assert cells[1:] == ["0", "MultPolicies / OnePolicy", f"{c.mean_a:,.0f} / {c.mean_b:,.0f}",
                         f"{c.diff_a_minus_b:+,.0f}", f"[{c.ci95_low:+,.0f}, {c.ci95_high:+,.0f}]", "holds (a lower)",
                         "3"]
    swapped = scored_metrics(1).replace({"setting": {MULT_POLICIES: ONE_POLICY, ONE_POLICY: MULT_POLICIES}})
    lost = build_report(swapped)
    assert verdicts(lost, MULT_POLICIES, ONE_POLICY) == [stats.HIGHER, stats.HIGHER]
    assert "opposite (a higher)" in section(lost.markdown, "Paired comparisons")


def test_a_difference_within_flight_to_flight_noise_is_called_indistinguishable(tmp_path):
    metrics = scored_metrics(2)
    mult = metrics[metrics["setting"] == MULT_POLICIES]
    twin = mult.assign(setting=ONE_POLICY, rmse_3d_m=mult["rmse_3d_m"] * np.where(mult["run"] % 2 == 0, 1.01, 0.99))
    rep = build_report(pd.concat([mult, twin, metrics[metrics["setting"] == MEDOID]], ignore_index=True))
    assert verdicts(rep, MULT_POLICIES, ONE_POLICY) == [stats.TIE, stats.TIE]
    c = rep.comparisons[(rep.comparisons["a"] == MULT_POLICIES) & (rep.comparisons["b"] == ONE_POLICY)]
    assert len(c) == 2 and (c["ci95_low"] <= 0).all() and (c["ci95_high"] >= 0).all()
    assert "indistinguishable (interval spans 0)" in section(rep.markdown, "Paired comparisons")
    rep.write(tmp_path / "r")
    written = pd.read_csv(tmp_path / "r" / "comparisons.csv")
    assert "comparison" in written.columns and stats.TIE in set(written["verdict"])


def test_identical_settings_are_called_untestable_not_indistinguishable():
    """A baseline that reuses another setting's runs everywhere (MultPolicies-TrueCluster when the classifier is
    right on every flight) is not evidence either way, and the verdict says so."""
    metrics = scored_metrics(3)
    mult = metrics[metrics["setting"] == MULT_POLICIES]
    rep = build_report(pd.concat([metrics, mult.assign(setting=MULT_POLICIES_TRUE_CLUSTER)], ignore_index=True))
    assert verdicts(rep, MULT_POLICIES_TRUE_CLUSTER, MULT_POLICIES) == [SAME, SAME]
    assert "not testable: same predictions" in section(rep.markdown, "Paired comparisons")
    assert verdicts(rep, MULT_POLICIES, ONE_POLICY) == [stats.LOWER, stats.LOWER]


def test_the_report_says_which_flights_chose_the_forecast_constants():
    record = {"spec": {"source": "calibrated", "fitted_on": "4 calibration flights of LEBL-LEMD"}, "ablation": []}
    rep = build_report(scored_metrics(), calibration={"LEBL-LEMD": record})
    top = rep.markdown.split("## Where we stand")[0]
    assert "LEBL-LEMD: 4 calibration flights of LEBL-LEMD (calibrated spec)" in top
    assert "## Forecast calibration: LEBL-LEMD" in rep.markdown
