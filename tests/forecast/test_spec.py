"""The forecast spec: every constant of the stack, frozen, validated and written as JSON and read back."""

import json

import pytest

from pipeline.forecast.spec import CALIBRATED, PRIOR, PRIOR_SPEC, STAGES, ForecastSpec, ForecastSpecError
from pipeline.predict.envelope import KinematicEnvelope


def test_a_spec_survives_json_exactly():
    spec = PRIOR_SPEC.replace(sampling_log_std=0.4, near_log_std=None, approach_radius_m=30_000.0,
                              consensus_weights=(("Medoid", 0.6), ("MultPolicies-MeanAction", 0.4)),
                              consensus_eta_half_s=None, limits=KinematicEnvelope(max_ground_speed_mps=300.0),
                              source=CALIBRATED, fitted_on="12 calibration flights")
    back = ForecastSpec.from_json(spec.to_json())
    assert back == spec
    assert isinstance(back.limits, KinematicEnvelope) and back.limits.max_ground_speed_mps == 300.0
    assert json.loads(spec.to_json())["consensus_weights"] == [["Medoid", 0.6], ["MultPolicies-MeanAction", 0.4]]


def test_the_prior_is_the_default_and_says_where_it_was_chosen():
    assert ForecastSpec() == PRIOR_SPEC and PRIOR_SPEC.source == PRIOR
    assert "paper month" in PRIOR_SPEC.fitted_on
    assert PRIOR_SPEC.approach_edges_m == (0.0, 5_000.0, 10_000.0, 15_000.0, 20_000.0)


@pytest.mark.parametrize("changes, field", [
    ({"smooth_points": 4}, "smooth_points"),
    ({"noise_correlation": 1.0}, "noise_correlation"),
    ({"approach_radius_m": 12_000.0}, "approach_radius_m"),
    ({"approach_radius_m": 45_000.0}, "approach_radius_m"),
    ({"envelope": False}, "approach"),
    ({"envelope": False, "approach": False}, "time_spread"),
    ({"consensus_weights": (("Medoid", 0.5), ("MultPolicies-MeanAction", 0.4))}, "consensus_weights"),
    ({"consensus_weights": (("MultPolicies-MeanAction", 1.0),)}, "consensus_weights"),
    ({"consensus_eta_half_s": 0.0}, "consensus_eta_half_s"),
    ({"source": "guessed"}, "source"),
])
def test_an_impossible_spec_is_an_error_naming_its_field(changes, field):
    with pytest.raises(ForecastSpecError, match=rf"ForecastSpec\.{field}"):
        PRIOR_SPEC.replace(**changes)


def test_reading_a_bad_record_names_the_file_and_the_field():
    with pytest.raises(ForecastSpecError, match=r"spec\.json: unknown fields \['sigma'\]"):
        ForecastSpec.from_dict({"sigma": 1.0}, "spec.json")
    with pytest.raises(ForecastSpecError, match=r"spec\.json: not JSON"):
        ForecastSpec.from_json("{", "spec.json")
    with pytest.raises(ForecastSpecError, match=r"spec\.json: .*smooth_points"):
        ForecastSpec.from_dict({"smooth_points": 2}, "spec.json")


def test_every_ablation_stage_switches_something_off_and_gives_a_valid_spec():
    for stage, changes in STAGES.items():
        off = PRIOR_SPEC.replace(**changes)
        assert off != PRIOR_SPEC, stage
