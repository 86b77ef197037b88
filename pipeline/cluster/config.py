"""Configuration of the clustering stage (paper §4.1–4.2, §5.1): one frozen dataclass, named presets."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.cluster.split import CalibrationHoldOut, HoldOut
from pipeline.features import METAR_FEATURES, NOAA_FEATURES, POSITION_FEATURES
from pipeline.presets import from_registry

__all__ = ["METAR_FEATURES", "NOAA_FEATURES", "POSITION_FEATURES", "PAPER_RF_PARAMS", "ClusterConfig"]

# The paper's random-forest optimum (§5.1): 20 trees, depth 20, 1 per leaf, 2 to split, bootstrap.
PAPER_RF_PARAMS: dict[str, object] = {
    "n_estimators": 20,
    "max_depth": 20,
    "min_samples_leaf": 1,
    "min_samples_split": 2,
    "bootstrap": True,
}


@dataclass(frozen=True)
class ClusterConfig:
    """Train/test split, nDTW distances, Ward clustering and the future-trajectory classifier."""

    test_fraction: float = 0.1
    """Held-out test flights at a route's first split: this fraction of its flights (half up), bounded by
    ``test_min`` and ``test_max`` (``pipeline.cluster.split.HoldOut``). The paper holds out 50 of 528."""
    test_min: int = 5
    """Floor of the held-out set; a route with fewer than twice this many flights holds none out (it still
    clusters and trains; the held-out accuracy and the evaluation skip it)."""
    test_max: int = 50
    """Cap of the held-out set (the paper's 50: the 528-flight paper month holds out exactly these)."""
    calibration_fraction: float = 0.1
    """Calibration flights at a route's first calibration split, drawn from its non-test flights by a second,
    independent hash: this fraction of its flights (half up), bounded by ``calibration_min`` and
    ``calibration_max`` (``pipeline.cluster.split.CalibrationHoldOut``); they are neither trained on nor tested
    on. 0 turns the calibration set off (every non-test flight trains, as in the paper)."""
    calibration_min: int = 5
    """Floor of the calibration set; a route where it would leave fewer training flights than twice the count,
    or without a test set, holds none out (the forecast then uses its default constants there)."""
    calibration_max: int = 50
    """Cap of the calibration set (the paper month's 528 flights: 50 test, 50 calibration, 428 training)."""
    seed: int = 0
    """Seed of the flight-id hash (split) and of every random generator in this stage."""
    k_max: int = 8
    """Largest number of clusters tried; K is the silhouette maximiser over 2…k_max (paper §4.1)."""
    dtw_features: tuple[str, ...] = POSITION_FEATURES
    """Per-point columns that enter the DTW, each standardised (position by default; NOAA features allowed)."""
    dtw_stride: int = 6
    """Keep every n-th point for the DTW only (5 s → 30 s; ~12× fewer cells than full resolution).
    The paper states no DTW resolution; bench/clustering.py measures ARI 1.0 vs stride 1 at 528 flights."""
    dtw_window_frac: float | None = None
    """Sakoe–Chiba band as a fraction of the longer series (None = unconstrained, as in the paper)."""
    dtw_parallel: bool = True
    """Use dtaidistance's OpenMP C implementation in parallel."""
    approach_window_s: float = 300.0
    """Final-approach course of a medoid is measured over its last this-many seconds (label order)."""
    landing_window_s: float = 120.0
    """A flight's landing direction is its course over its last this-many seconds (``pipeline.cluster.landing``):
    at ~70 m/s the last ~8 km, on the final approach segment; a track shorter than this is not measurable."""
    landing_gap_deg: float = 20.0
    """Landing courses sorted on the circle are cut into directions at every gap wider than this (one runway
    direction spreads a few degrees, crossing runways lie ≥ 30° apart); clusters are nested in the directions."""
    exact_max_flights: int = 2000
    """Largest route clustered exactly (full nDTW matrix, Ward, silhouette); a bigger route is clustered on a
    hash-drawn sample of this many flights and every other flight is assigned to its nearest prototype."""
    prototypes_per_cluster: int = 3
    """Prototypes a flight is compared with per cluster: the medoid, plus medoids of a Ward sub-cut."""
    outlier_quantile: float = 0.99
    """Assignment distances of the clustered flights above this quantile mark an outlier (drift test)."""
    drift_median_ratio: float = 1.5
    """Re-cluster when new flights' median assignment nDTW exceeds this multiple of the clustering's."""
    drift_outlier_fraction: float = 0.1
    """Re-cluster when more than this fraction of new flights lie beyond the outlier threshold."""
    force_recluster: bool = False
    """Re-cluster even without drift (a scheduled re-clustering); keys still matched to the old clusters."""
    rf_default_params: dict = field(default_factory=lambda: dict(PAPER_RF_PARAMS))
    """Random-forest hyper-parameters used as default (paper optimum); always in the grid, first."""
    rf_grid: dict = field(
        default_factory=lambda: {
            "n_estimators": [10, 20, 50],
            "max_depth": [5, 10, 20, None],
            "min_samples_leaf": [1, 2, 4],
            "min_samples_split": [2, 5],
            "bootstrap": [True, False],
        }
    )
    """Grid of the 5-fold cross-validated search (scikit-learn parameter names)."""
    cv_folds: int = 5
    """Folds of the grid search (paper: 5)."""
    n_accuracy_repeats: int = 100
    """Repeated random splits for the accuracy mean ± std (paper: 100 → 0.976 ± 0.0094)."""
    accuracy_test_fraction: float = 50 / 528
    """Test fraction of each repeated split (the paper's 50 of 528)."""
    min_train_flights_per_cluster: int = 10
    """Quality gate: every cluster needs at least this many training flights to train a policy."""
    min_classifier_accuracy: float = 0.8
    """Quality gate: the classifier's mean repeated-split accuracy must exceed this floor."""

    def __post_init__(self) -> None:
        self.holdout()  # test_fraction in (0, 0.5), 1 ≤ test_min ≤ test_max
        self.calibration()  # calibration_fraction 0 or in (0, 0.5), 1 ≤ calibration_min ≤ calibration_max
        if self.k_max < 2:
            raise ValueError(f"k_max must be ≥ 2, got {self.k_max}")
        if self.dtw_stride < 1:
            raise ValueError(f"dtw_stride must be ≥ 1, got {self.dtw_stride}")
        if not self.dtw_features:
            raise ValueError("dtw_features must name at least one per-point column")
        if self.dtw_window_frac is not None and not 0 < self.dtw_window_frac <= 1:
            raise ValueError(f"dtw_window_frac must be in (0, 1], got {self.dtw_window_frac}")
        if self.landing_window_s <= 0:
            raise ValueError(f"landing_window_s must be > 0, got {self.landing_window_s}")
        if not 0 < self.landing_gap_deg < 180:
            raise ValueError(f"landing_gap_deg must be in (0, 180), got {self.landing_gap_deg}")
        if self.exact_max_flights <= self.k_max:
            raise ValueError(f"exact_max_flights must exceed k_max={self.k_max}, got {self.exact_max_flights}")
        if self.prototypes_per_cluster < 1:
            raise ValueError(f"prototypes_per_cluster must be ≥ 1, got {self.prototypes_per_cluster}")
        if not 0 < self.outlier_quantile < 1:
            raise ValueError(f"outlier_quantile must be in (0, 1), got {self.outlier_quantile}")
        if self.drift_median_ratio <= 1:
            raise ValueError(f"drift_median_ratio must exceed 1, got {self.drift_median_ratio}")
        if not 0 < self.drift_outlier_fraction < 1:
            raise ValueError(f"drift_outlier_fraction must be in (0, 1), got {self.drift_outlier_fraction}")
        if self.cv_folds < 2:
            raise ValueError(f"cv_folds must be ≥ 2, got {self.cv_folds}")

    def holdout(self) -> HoldOut:
        """The held-out rule of the train/test split."""
        return HoldOut(self.test_fraction, self.test_min, self.test_max)

    def calibration(self) -> CalibrationHoldOut | None:
        """The calibration rule of the split, or None when ``calibration_fraction`` is 0 (no calibration set)."""
        if self.calibration_fraction == 0:
            return None
        return CalibrationHoldOut(self.calibration_fraction, self.calibration_min, self.calibration_max)

    @classmethod
    def from_preset(cls, name: str, **overrides) -> ClusterConfig:
        """``paper`` (defaults), ``quick`` (smaller grid and repeats), ``ci`` (tiny worlds, seconds)."""
        return from_registry(PRESETS, name, **overrides)


_SMALL_RF_GRID = {"n_estimators": [10, 20], "max_depth": [5, 20], "min_samples_leaf": [1], "min_samples_split": [2],
                  "bootstrap": [True]}

PRESETS: dict[str, ClusterConfig] = {
    "paper": ClusterConfig(),
    "quick": ClusterConfig(rf_grid=_SMALL_RF_GRID, n_accuracy_repeats=30),
    "ci": ClusterConfig(test_min=4, test_max=4, calibration_min=4, calibration_max=4, k_max=4,
                        rf_grid=_SMALL_RF_GRID, cv_folds=3, n_accuracy_repeats=10,
                        accuracy_test_fraction=0.25, min_train_flights_per_cluster=3, min_classifier_accuracy=0.5),
}
