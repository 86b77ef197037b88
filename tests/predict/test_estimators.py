"""The single track a forecast hands out is the estimator the evaluation scored best, and it says why."""

import pandas as pd
import pytest

from pipeline.predict.estimators import MEAN_ACTION, MEDIAN_TRACK, choose_estimator
from pipeline.predict.settings import MEDOID


def _metrics(rows):
    return pd.DataFrame([{"setting": s, "route": r, "M": m, "flight_id": f"f{i}", "rmse_3d_m": v}
                         for i, (s, r, m, v) in enumerate(rows)])


def test_lowest_mean_rmse_over_m_wins_per_setting_and_route():
    rows = []
    for m in (0.0, 0.5):
        rows += [("MultPolicies-Forecast-MedianTrack", "A-B", m, 3000.0), ("MultPolicies-MeanAction", "A-B", m, 1500.0),
                 ("Medoid", "A-B", m, 1400.0 if m == 0.0 else 1700.0),  # mean 1550: mean action wins
                 ("OnePolicy-Forecast-MedianTrack", "A-B", m, 2000.0), ("OnePolicy-MeanAction", "A-B", m, 2500.0),
                 ("Medoid", "C-D", m, 10.0), ("MultPolicies-Forecast-MedianTrack", "C-D", m, 20.0)]
    metrics = _metrics(rows)
    mult = choose_estimator(metrics, "MultPolicies", "A-B")
    assert mult.estimator == MEAN_ACTION
    assert mult.rmse_3d_m == {MEDIAN_TRACK: 3000.0, MEAN_ACTION: 1500.0, MEDOID: 1550.0}
    assert "MeanAction 1,500 m" in mult.reason and "M = 0, 0.5" in mult.reason
    assert choose_estimator(metrics, "OnePolicy", "A-B").estimator == MEDIAN_TRACK  # no medoid for OnePolicy
    assert choose_estimator(metrics, "MultPolicies", "C-D").estimator == MEDOID


def test_an_estimator_missing_an_m_is_not_compared_and_no_evaluation_means_the_median():
    rows = [("MultPolicies-Forecast-MedianTrack", "A-B", m, 3000.0) for m in (0.0, 0.7)]
    rows += [("Medoid", "A-B", 0.0, 100.0)]  # scored only at the easy M
    choice = choose_estimator(_metrics(rows), "MultPolicies", "A-B")
    assert choice.estimator == MEDIAN_TRACK and set(choice.rmse_3d_m) == {MEDIAN_TRACK}
    none = choose_estimator(None, "MultPolicies", "A-B")
    assert none.estimator == MEDIAN_TRACK and "no evaluation" in none.reason
    assert choose_estimator(_metrics(rows), "MultPolicies", "X-Y").estimator == MEDIAN_TRACK
    with pytest.raises(ValueError, match="setting must be one of"):
        choose_estimator(None, "Medoid", "A-B")
