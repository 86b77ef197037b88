"""The seed ensemble: one deterministic setting's track averaged over training replicates.

Given warehouses trained on the same data with their own ``TRAINING_SEED`` (``pipeline.evaluate.replicates``),
each holds, per test flight and M, one track of a deterministic setting (e.g. ``MultPolicies-MeanAction``).
Their per-step mean (``pipeline.predict.tracks.mean_track``: ended tracks held at their last point, cut at the
mean length) is one prediction whose policy error is averaged over training seeds. It is scored exactly like
the evaluation's own settings (same starts, DTW matching and measures) and named ``<setting>-SeedEnsemble``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.config import load_routes
from pipeline.evaluate.config import DETERMINISTIC_SETTINGS, EvaluationConfig
from pipeline.evaluate.inputs import load_test_sets
from pipeline.evaluate.metrics import score_predictions
from pipeline.evaluate.starts import EvaluationInputError, build_starts
from pipeline.lake import DataLake
from pipeline.predict.tracks import mean_track
from pipeline.warehouse import Warehouse

SUFFIX = "-SeedEnsemble"


def _tracks(predictions: pd.DataFrame, setting: str, route: str) -> dict[tuple[str, float], np.ndarray]:
    """(flight_id, M) → the points after the start of ``setting``'s single run on ``route``."""
    d = predictions[(predictions["setting"] == setting) & (predictions["route"] == route) & (predictions["run"] == 0)
                    & (predictions["step"] > 0)]
    return {(str(fid), round(float(m), 6)): g.sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy(float)
            for (fid, m), g in d.groupby(["flight_id", "M"], observed=True)}


def seed_ensemble_metrics(roots: list[str | Path], setting: str,
                          config: EvaluationConfig | None = None) -> pd.DataFrame:
    """``prediction_metrics``-like rows (one per route × flight × M) of ``setting``'s seed ensemble over the
    lakes ``roots``; the first lake's test flights and routes."""
    if setting not in DETERMINISTIC_SETTINGS:
        raise EvaluationInputError(f"seed ensemble of {setting!r}: only a deterministic setting has one track per "
                                   f"start; choose from {sorted(DETERMINISTIC_SETTINGS)}")
    if len(roots) < 2:
        raise EvaluationInputError(f"a seed ensemble needs at least two lakes, got {len(roots)}")
    config = config or EvaluationConfig()
    first = DataLake(roots[0])
    inputs = load_test_sets(first, load_routes(first.routes_path), config.max_test_flights)
    predictions = [Warehouse(DataLake(r)).predictions() for r in roots]
    rows = []
    for test in inputs.tests:
        starts = build_starts(test, config.start_fractions)
        table = starts.table
        per_lake = [_tracks(p, setting, test.route.name) for p in predictions]
        keys = [(str(f), round(float(m), 6)) for f, m in zip(table["flight_id"], table["M"], strict=True)]
        for root, tracks in zip(roots, per_lake, strict=True):
            missing = [k for k in keys if k not in tracks]
            if missing:
                raise EvaluationInputError(f"{root}: no {setting} track for {len(missing)} starts of route "
                                           f"{test.route.name}, e.g. {missing[:2]} (evaluate it there first)")
        preds = [mean_track([t[k] for t in per_lake]) for k in keys]
        scored = score_predictions(preds, starts.future, np.arange(len(keys)), table["time_s"].to_numpy(),
                                   table["arrival_time_s"].to_numpy(), test.route.dt_s, course=config.course,
                                   window_steps=config.dtw_window_steps)
        meta = pd.DataFrame({"setting": setting + SUFFIX, "route": test.route.name,
                             "flight_id": table["flight_id"].to_numpy(), "M": table["M"].to_numpy(), "run": 0})
        rows.append(pd.concat([meta, scored], axis=1))
    return pd.concat(rows, ignore_index=True)
