"""The forecast's calibration on the toy world: every candidate scored by the evaluation's functions, the best
one kept, the record read back by the warehouse; too few flights keep the prior and say so."""

import json

import numpy as np
import pytest

from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.starts import RouteTestSet
from pipeline.forecast.calibrate import calibrate_route, search_png
from pipeline.forecast.search import CI_SEARCH
from pipeline.forecast.spec import CALIBRATED, PRIOR_SPEC, STAGES, ForecastSpec
from pipeline.lake import DataLake
from pipeline.warehouse import Warehouse

CONFIG = EvaluationConfig(start_fractions=(0.0, 0.5), n_runs=3, max_steps=120, calibration=CI_SEARCH)


@pytest.fixture(scope="module")
def calibrated(toy):
    return calibrate_route(toy["test"], toy["models"], toy["weather"], CONFIG, PRIOR_SPEC)


def test_every_constant_is_searched_and_the_chosen_candidate_is_the_best_by_its_objective(calibrated):
    spec, search = calibrated.spec, calibrated.search
    assert spec.source == CALIBRATED and "4 calibration flights" in spec.fitted_on
    assert calibrated.n_starts == 8
    params = set(search["parameter"])
    assert params == {"sampling_log_std", "near_log_std", "approach_radius_m", "time_spread", "alt_spread",
                      "consensus_weights", "consensus_eta_half_s"}
    for p, rows in search.groupby("parameter"):
        assert rows["chosen"].sum() == 1, p
        assert rows.loc[rows["chosen"], "objective_value"].iat[0] == pytest.approx(rows["objective_value"].min()), p
    chosen = search[search["chosen"]].set_index("parameter")["value"]
    assert float(chosen["sampling_log_std"]) == spec.sampling_log_std
    assert float(chosen["time_spread"]) == spec.time_spread and float(chosen["alt_spread"]) == spec.alt_spread
    # the scores are real: the candidates differ
    assert search.loc[search["parameter"] == "sampling_log_std", "energy_score_m"].nunique() == 2
    assert np.isfinite(search["objective_value"]).all()


def test_the_ablation_switches_each_stage_off_on_the_calibration_flights(calibrated):
    ab = calibrated.ablation
    assert set(ab["switched_off"]) == {"none (the spec as it is)", *STAGES}
    scored = ab[ab["note"] == ""]
    assert {"rmse_3d_m", "energy_score_m", "lateral_cover", "eta_cover"} <= set(scored.columns)
    assert scored["rmse_3d_m"].notna().all()


def test_the_record_is_json_and_the_warehouse_reads_the_spec_back(calibrated, tmp_path):
    lake = DataLake(tmp_path / "lake")
    wh = Warehouse(lake)
    assert wh.forecast_spec_if_any("TOY-TOYD") is None
    wh.write_forecast_calibration("TOY-TOYD", calibrated.record())
    doc = json.loads(wh.forecast_calibration_path("TOY-TOYD").read_text())
    assert doc["n_flights"] == 4 and len(doc["search"]) == len(calibrated.search)
    assert wh.forecast_spec_if_any("TOY-TOYD") == calibrated.spec
    assert ForecastSpec.from_dict(doc["spec"]) == calibrated.spec
    assert search_png(calibrated.search)[:4] == b"\x89PNG"


def test_too_few_calibration_flights_keep_the_prior_and_say_so(toy):
    test = toy["test"]
    one = test.flights["flight_id"].iloc[:1]
    small = RouteTestSet(test.route, test.trajectories[test.trajectories["flight_id"].isin(one)],
                         test.flights[test.flights["flight_id"].isin(one)])
    cal = calibrate_route(small, toy["models"], toy["weather"], CONFIG, PRIOR_SPEC)
    assert cal.spec == PRIOR_SPEC and cal.search.empty
    assert "fewer than the 3 a calibration needs" in cal.notes[0] and "prior" in cal.notes[0]
