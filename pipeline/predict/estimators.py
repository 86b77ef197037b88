"""Which single track a forecast hands the user: the estimator the evaluation scored best.

The forecast samples its runs with its spec's noise (``pipeline.forecast.spec``). Four single tracks can
be read from a setting: the per-step median of those runs (``MedianTrack``), the policy rolled out with its mean
action (``MeanAction``), or — for MultPolicies, which picks a cluster — the predicted cluster's medoid continued
from the start (``Medoid``) and the consensus of that medoid with both pipelines' mean-action tracks
(``Consensus``, ``pipeline.predict.consensus``). The evaluation scores them on held-out flights (the settings
``…-Forecast-MedianTrack``, ``…-MeanAction``, ``Medoid`` and ``Consensus``); the forecast uses the one with the
lowest 3-D RMSE averaged over the start fractions M, and says which and why. The runs still give the corridor,
the altitude band and the ETA interval whichever track is chosen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from pipeline.predict.settings import (
    CONSENSUS,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULT_POLICIES_MEAN,
    ONE_POLICY,
    ONE_POLICY_FORECAST_MEDIAN,
    ONE_POLICY_MEAN,
)

MEDIAN_TRACK = "MedianTrack"
MEAN_ACTION = "MeanAction"
ESTIMATORS: tuple[str, ...] = (MEDIAN_TRACK, MEAN_ACTION, MEDOID, CONSENSUS)
"""In the order ties are broken."""

CANDIDATES: dict[str, dict[str, str]] = {
    MULT_POLICIES: {MEDIAN_TRACK: MULT_POLICIES_FORECAST_MEDIAN, MEAN_ACTION: MULT_POLICIES_MEAN, MEDOID: MEDOID,
                    CONSENSUS: CONSENSUS},
    ONE_POLICY: {MEDIAN_TRACK: ONE_POLICY_FORECAST_MEDIAN, MEAN_ACTION: ONE_POLICY_MEAN},
}
"""Pipeline → estimator → the evaluation setting that scores it."""


@dataclass(frozen=True)
class EstimatorChoice:
    estimator: str
    """One of ``ESTIMATORS``."""
    reason: str
    """Why: the scores compared, or that there was no evaluation to compare."""
    rmse_3d_m: dict[str, float] = field(default_factory=dict)
    """Estimator → its 3-D RMSE (m), the mean over M of the per-M means, for the route's held-out flights."""


def choose_estimator(metrics: pd.DataFrame | None, setting: str, route: str) -> EstimatorChoice:
    """The estimator of ``setting`` (``MultPolicies`` or ``OnePolicy``) with the lowest evaluated 3-D RMSE on
    ``route``, from the evaluation's ``prediction_metrics`` table; ``MedianTrack`` when nothing was evaluated.

    Only estimators scored at every M the evaluation used are compared, so none wins by missing a hard M."""
    if setting not in CANDIDATES:
        raise ValueError(f"choose_estimator: setting must be one of {tuple(CANDIDATES)}, got {setting!r}")
    if metrics is None or metrics.empty:
        return EstimatorChoice(MEDIAN_TRACK, "no evaluation in the warehouse: the median of the runs")
    rows = metrics[metrics["route"].astype(str) == route] if "route" in metrics else metrics
    all_m = set(rows["M"].unique())
    scores: dict[str, float] = {}
    for estimator, evaluated in CANDIDATES[setting].items():
        r = rows[rows["setting"] == evaluated]
        per_m = r.groupby("M")["rmse_3d_m"].mean()
        if len(per_m) and set(per_m.index) == all_m and per_m.notna().all():
            scores[estimator] = float(per_m.mean())
    if not scores:
        return EstimatorChoice(MEDIAN_TRACK, f"no {setting} estimator evaluated on {route}: the median of the runs")
    best = min(scores, key=lambda e: (scores[e], ESTIMATORS.index(e)))
    listed = ", ".join(f"{e} {v:,.0f} m" for e, v in sorted(scores.items(), key=lambda kv: kv[1]))
    return EstimatorChoice(best, f"lowest evaluated 3-D RMSE on {route} (mean over M = "
                           f"{', '.join(f'{m:g}' for m in sorted(all_m))}): {listed}", scores)
