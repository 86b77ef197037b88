"""ClusterConfig presets carry the paper's values; invalid settings are refused."""

import pytest

from pipeline.cluster.config import PAPER_RF_PARAMS, POSITION_FEATURES, ClusterConfig


def test_paper_preset_is_the_paper():
    c = ClusterConfig.from_preset("paper")
    assert c == ClusterConfig()
    assert (c.test_fraction, c.test_min, c.test_max) == (0.1, 5, 50)
    assert (c.calibration_fraction, c.calibration_min, c.calibration_max) == (0.1, 5, 50)
    assert c.calibration().size(528, c.holdout().size(528)) == 50
    assert c.holdout().size(528) == 50 and c.cv_folds == 5 and c.n_accuracy_repeats == 100
    assert c.rf_default_params == PAPER_RF_PARAMS == {
        "n_estimators": 20, "max_depth": 20, "min_samples_leaf": 1, "min_samples_split": 2, "bootstrap": True}
    assert c.dtw_features == POSITION_FEATURES and c.dtw_window_frac is None
    for name, values in c.rf_grid.items():  # the optimum is also a point of the full grid
        assert PAPER_RF_PARAMS[name] in values


@pytest.mark.parametrize("name", ["quick", "ci"])
def test_smaller_presets(name):
    c = ClusterConfig.from_preset(name)
    assert c.n_accuracy_repeats < 100 and c.rf_default_params == PAPER_RF_PARAMS


@pytest.mark.parametrize(
    "kwargs", [{"test_fraction": 0.0}, {"test_fraction": 0.5}, {"test_min": 0}, {"test_max": 4}, {"k_max": 1}, {"dtw_stride": 0}, {"dtw_features": ()}, {"dtw_window_frac": 0.0},
               {"cv_folds": 1}, {"exact_max_flights": 8}, {"prototypes_per_cluster": 0}, {"outlier_quantile": 1.0},
               {"drift_median_ratio": 1.0}, {"drift_outlier_fraction": 0.0}]
)
def test_invalid_settings(kwargs):
    with pytest.raises(ValueError):
        ClusterConfig(**kwargs)


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        ClusterConfig.from_preset("fast")


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"test_fraction": 0.6}, r"test_fraction must be in \(0, 0.5\), got 0.6"),
    ({"test_min": 0}, "test_min must be an integer ≥ 1, got 0"),
    ({"test_min": 2.5}, "test_min must be an integer ≥ 1, got 2.5"),
    ({"test_min": 20, "test_max": 10}, "test_max must be an integer ≥ test_min=20, got 10"),
    ({"calibration_fraction": 0.5}, r"calibration_fraction must be in \(0, 0.5\), got 0.5"),
    ({"calibration_fraction": -0.1}, r"calibration_fraction must be in \(0, 0.5\), got -0.1"),
    ({"calibration_min": 0}, "calibration_min must be an integer ≥ 1, got 0"),
    ({"calibration_min": 20, "calibration_max": 10}, "calibration_max must be an integer ≥ calibration_min=20, got 10"),
])
def test_the_held_out_rule_is_validated_with_its_field_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ClusterConfig(**kwargs)
