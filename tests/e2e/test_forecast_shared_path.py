"""What the evaluation scores is what ``pipeline.predict`` hands out: one forecaster, the route's calibrated spec."""

import numpy as np
import pandas as pd

from pipeline.config import load_routes
from pipeline.evaluate.config import CONSENSUS, MULTI_MODEL_FORECAST, EvaluationConfig
from pipeline.evaluate.inputs import load_test_sets
from pipeline.evaluate.starts import build_starts
from pipeline.features import METAR_FEATURES
from pipeline.forecast.forecaster import start_seed
from pipeline.lake import DataLake
from pipeline.predict.api import StartState, predict_flight
from pipeline.warehouse import Warehouse


def _scored(preds: pd.DataFrame, setting: str, flight_id: str, m: float) -> pd.DataFrame:
    rows = preds[(preds["setting"].astype(str) == setting) & (preds["flight_id"].astype(str) == flight_id)
                 & np.isclose(preds["M"].astype(float), m)]
    return rows.sort_values(["run", "step"]).reset_index(drop=True)


def test_predict_flight_returns_bit_for_bit_the_track_and_runs_the_evaluation_scored(trained_lake):
    lake = DataLake(trained_lake.data_root)
    wh = Warehouse(lake)
    config = EvaluationConfig.from_preset("ci")
    routes = load_routes(lake.routes_path)
    test = load_test_sets(lake, routes, config.max_test_flights).tests[0]
    route = test.route
    starts = build_starts(test, config.start_fractions).table
    preds = wh.predictions()
    spec = wh.forecast_spec_if_any(route.name)
    assert spec is not None  # the calibration stage wrote the route's spec (calibrated, or the prior and why)
    checked = 0
    for i in (0, len(starts) - 1):
        row = starts.iloc[i]
        fid, m = str(row["flight_id"]), float(row["M"])
        fc = predict_flight(lake.root, route.name,
                            StartState(float(row["time_s"]), float(row["lon_deg"]), float(row["lat_deg"]),
                                       float(row["alt_m"]), float(row["elapsed_s"])),
                            [float(row[c]) for c in METAR_FEATURES], n_runs=config.n_runs,
                            seed=start_seed(config.seed, route.name, fid, f"{m:g}"), estimator=CONSENSUS)
        assert fc.spec == spec and fc.cluster_key == row["predicted_cluster"]
        runs = _scored(preds, MULTI_MODEL_FORECAST, fid, m)
        got = fc.runs.sort_values(["run", "step"]).reset_index(drop=True)
        assert len(got) == len(runs) and got["run"].nunique() == 2 * config.n_runs
        for c in ("run", "step"):
            assert np.array_equal(got[c].to_numpy(), runs[c].to_numpy()), c
        for c in ("lon_deg", "lat_deg", "alt_m"):
            assert np.array_equal(got[c].to_numpy(), runs[c].to_numpy()), c
        track = _scored(preds, CONSENSUS, fid, m)
        for c in ("lon_deg", "lat_deg", "alt_m"):
            assert np.array_equal(fc.steps[c].to_numpy(), track[c].to_numpy()), c
        checked += 1
    assert checked == 2
