"""Future-trajectory classifier (paper §4.2, §5.1): a random forest from the destination's METAR.

Trained on the training flights' actual METAR at arrival and their clusters; at prediction time it
is fed the *forecast* METAR at the estimated arrival time (departure + mean training duration).
Saved with ``skops`` (no pickle) plus a JSON sidecar holding the file's sha256; loading accepts only
a model directory of our warehouse whose hash matches and whose only non-default type is the tree.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import sklearn
import skops.io as sio
from sklearn.ensemble import RandomForestClassifier
from sklearn.model_selection import GridSearchCV, StratifiedKFold, train_test_split

from pipeline.features import METAR_FEATURES
from pipeline.warehouse import CLUSTER_CLASSIFIER, write_bytes, write_json

from .config import ClusterConfig
from .split import CALIBRATION, TEST, TRAIN

MODEL_FILE = "model.skops"
META_FILE = "classifier.json"
# The one type skops does not trust by default in a fitted random forest; anything else is refused.
TRUSTED_SKOPS_TYPES = ("sklearn.tree._tree.Tree",)


class ClassifierError(ValueError):
    """Bad training/prediction input or an untrusted model file; the message says which."""


def check_metar_features(frame: pd.DataFrame, feature_names=METAR_FEATURES, what: str = "flights") -> np.ndarray:
    """The feature matrix, or a ClassifierError naming the missing column or the rows with NaN."""
    missing = [c for c in feature_names if c not in frame.columns]
    if missing:
        raise ClassifierError(f"{what}: missing METAR feature columns {missing}")
    x = frame[list(feature_names)].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        label = frame["flight_id"] if "flight_id" in frame.columns else pd.Series(frame.index, index=frame.index)
        rows = list(label[bad].astype(str)[:5])
        cols = [c for c, b in zip(feature_names, (~np.isfinite(x[bad])).any(axis=0), strict=True) if b]
        raise ClassifierError(f"{what}: non-finite METAR features {cols} for {int(bad.sum())} rows, e.g. {rows}")
    return x


@dataclass(frozen=True)
class ClusterClassifier:
    route: str
    model: RandomForestClassifier
    cluster_keys: tuple[str, ...]
    """Every cluster of the route (columns of predict_proba), in label order."""
    mean_duration_s: float
    """Mean duration of the training flights: ETA = departure + this (paper §4.2)."""
    feature_names: tuple[str, ...] = METAR_FEATURES
    params: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)

    def predict_proba(self, metar_features: pd.DataFrame) -> pd.DataFrame:
        x = check_metar_features(metar_features, self.feature_names, "metar_features")
        proba = pd.DataFrame(self.model.predict_proba(x), columns=list(self.model.classes_), index=metar_features.index)
        return proba.reindex(columns=list(self.cluster_keys), fill_value=0.0)

    def predict(self, metar_features: pd.DataFrame) -> np.ndarray:
        proba = self.predict_proba(metar_features)
        return np.asarray(proba.columns)[proba.to_numpy().argmax(axis=1)].astype(str)

    def save(self, model_dir: Path) -> None:
        """``model.skops`` then ``classifier.json`` (its sha256), each written atomically: a reader sees the old
        pair, or a new model whose hash the old sidecar refuses, never a half-written file."""
        blob = sio.dumps(self.model)
        write_bytes(Path(model_dir) / MODEL_FILE, blob)
        meta = {
            "route": self.route,
            "cluster_keys": list(self.cluster_keys),
            "feature_names": list(self.feature_names),
            "mean_duration_s": self.mean_duration_s,
            "params": self.params,
            "metrics": self.metrics,
            "skops_sha256": hashlib.sha256(blob).hexdigest(),
            "sklearn_version": sklearn.__version__,
        }
        write_json(Path(model_dir) / META_FILE, meta)


def load_classifier(model_dir: str | Path) -> ClusterClassifier:
    """Load ``warehouse/models/cluster_classifier/{route}/`` written by :meth:`ClusterClassifier.save`."""
    model_dir = Path(model_dir).resolve()
    parents = [p.name for p in model_dir.parents[:3]]
    if parents != [CLUSTER_CLASSIFIER, "models", "warehouse"]:
        raise ClassifierError(f"{model_dir}: not a warehouse/models/{CLUSTER_CLASSIFIER}/<route> directory; refusing to load")
    meta_path, model_path = model_dir / META_FILE, model_dir / MODEL_FILE
    for p in (meta_path, model_path):
        if not p.is_file():
            raise ClassifierError(f"{p}: missing (materialise the {CLUSTER_CLASSIFIER} asset first)")
    meta = json.loads(meta_path.read_text())
    blob = model_path.read_bytes()
    if hashlib.sha256(blob).hexdigest() != meta.get("skops_sha256"):
        raise ClassifierError(f"{model_path}: sha256 does not match {meta_path.name}; refusing to load")
    untrusted = sio.get_untrusted_types(data=blob)
    unexpected = sorted(set(untrusted) - set(TRUSTED_SKOPS_TYPES))
    if unexpected:
        raise ClassifierError(f"{model_path}: contains untrusted types {unexpected}; refusing to load")
    model = sio.loads(blob, trusted=list(untrusted))
    if not isinstance(model, RandomForestClassifier):
        raise ClassifierError(f"{model_path}: holds a {type(model).__name__}, expected RandomForestClassifier")
    return ClusterClassifier(
        route=meta["route"],
        model=model,
        cluster_keys=tuple(meta["cluster_keys"]),
        mean_duration_s=float(meta["mean_duration_s"]),
        feature_names=tuple(meta["feature_names"]),
        params=meta["params"],
        metrics=meta["metrics"],
    )


def _labelled_flights(flights: pd.DataFrame, clusters: pd.DataFrame, split: pd.DataFrame) -> pd.DataFrame:
    table = flights.merge(clusters[["flight_id", "cluster_key"]], on="flight_id", how="inner", validate="1:1")
    table = table.merge(split[["flight_id", "split"]], on="flight_id", how="inner", validate="1:1")
    if len(table) < len(clusters):
        lost = sorted(set(clusters["flight_id"]) - set(table["flight_id"]))[:5]
        raise ClassifierError(f"{len(clusters) - len(table)} clustered flights lack METAR or split rows, e.g. {lost}")
    return table.sort_values("flight_id", ignore_index=True)


def repeated_split_accuracy(
    x: np.ndarray, y: np.ndarray, params: dict, *, n_repeats: int, test_fraction: float, seed: int
) -> np.ndarray:
    """Accuracy of a forest with ``params`` over ``n_repeats`` stratified random splits (paper: 100)."""
    scores = np.empty(n_repeats)
    for r in range(n_repeats):
        xtr, xte, ytr, yte = train_test_split(x, y, test_size=test_fraction, stratify=y, random_state=seed + r)
        model = RandomForestClassifier(**params, random_state=seed + r).fit(xtr, ytr)
        scores[r] = float((model.predict(xte) == yte).mean())
    return scores


def _accuracy(model: RandomForestClassifier, x: np.ndarray, y: np.ndarray) -> float:
    """Share of ``x`` whose predicted cluster is ``y`` (NaN for no flight)."""
    return float((model.predict(x) == y).mean()) if len(y) else float("nan")


def train_cluster_classifier(
    flights: pd.DataFrame, clusters: pd.DataFrame, split: pd.DataFrame, config: ClusterConfig
) -> ClusterClassifier:
    """Grid-searched random forest for one route (``flights``: enriched_flights rows of the route).

    Fitted on the route's ``train`` flights only; ``heldout_test_accuracy`` is its accuracy on the test flights
    alone and ``heldout_calibration_accuracy`` on the calibration flights alone (NaN where a route has none)."""
    table = _labelled_flights(flights, clusters, split)
    route = str(clusters["route"].iloc[0])
    keys = tuple(sorted(clusters["cluster_key"].unique(), key=lambda k: int(k.rsplit("-c", 1)[1])))
    x_all = check_metar_features(table, METAR_FEATURES, f"route {route} enriched_flights")
    y_all = table["cluster_key"].to_numpy(dtype=str)
    train = (table["split"] == TRAIN).to_numpy()
    x, y = x_all[train], y_all[train]
    counts = pd.Series(y).value_counts()
    if len(counts) < 2 or counts.min() < config.cv_folds:
        raise ClassifierError(
            f"route {route}: training flights per cluster {counts.to_dict()}; need ≥ 2 clusters with ≥ "
            f"cv_folds={config.cv_folds} flights each"
        )
    # GRID SEARCH: the paper's optimum is candidate 0, so it wins ties (paper §5.1).
    grid = [{k: [v] for k, v in config.rf_default_params.items()}] + ([config.rf_grid] if config.rf_grid else [])
    search = GridSearchCV(
        RandomForestClassifier(random_state=config.seed),
        grid,
        cv=StratifiedKFold(n_splits=config.cv_folds, shuffle=True, random_state=config.seed),
        scoring="accuracy",
        n_jobs=1,
    ).fit(x, y)
    best = dict(search.best_params_)
    # ACCURACY: repeated random splits of all clustered flights (paper: 0.976 ± 0.0094 over 100).
    scores = repeated_split_accuracy(
        x_all, y_all, best, n_repeats=config.n_accuracy_repeats,
        test_fraction=config.accuracy_test_fraction, seed=config.seed,
    )
    # HELD OUT: the test flights and the calibration flights apart; neither was trained on.
    test = (table["split"] == TEST).to_numpy()
    calibration = (table["split"] == CALIBRATION).to_numpy()
    metrics = {
        "cv_accuracy": float(search.best_score_),
        "accuracy_mean": float(scores.mean()),
        "accuracy_std": float(scores.std()),
        "n_accuracy_repeats": int(len(scores)),
        "heldout_test_accuracy": _accuracy(search.best_estimator_, x_all[test], y_all[test]),
        "heldout_calibration_accuracy": _accuracy(search.best_estimator_, x_all[calibration], y_all[calibration]),
        "n_train": int(train.sum()),
        "n_test": int(test.sum()),
        "n_calibration": int(calibration.sum()),
        "n_grid_candidates": int(len(search.cv_results_["params"])),
    }
    return ClusterClassifier(
        route=route,
        model=search.best_estimator_,
        cluster_keys=keys,
        mean_duration_s=float(table.loc[train, "duration_s"].mean()),
        params=best,
        metrics=metrics,
    )


def predict_future_cluster(
    clf: ClusterClassifier, departure_time_s, metar_forecast: pd.DataFrame
) -> pd.DataFrame:
    """Cluster probabilities of future flights departing at ``departure_time_s`` (epoch s, scalar or array).

    ``metar_forecast`` has ``valid_time_s`` and the five ``metar_*`` columns (forecast reports for the
    destination); the report in force at ETA = departure + ``clf.mean_duration_s`` is used (paper §4.2).
    Returns one row per departure: ``departure_time_s, eta_s, forecast_valid_time_s``, the features,
    one probability column per cluster key and ``cluster_key`` (the most probable).
    """
    dep = np.atleast_1d(np.asarray(departure_time_s, dtype=np.float64))
    if "valid_time_s" not in metar_forecast.columns:
        raise ClassifierError("metar_forecast: missing column valid_time_s")
    fc = metar_forecast.sort_values("valid_time_s", kind="stable", ignore_index=True)
    eta = dep + clf.mean_duration_s
    idx = np.searchsorted(fc["valid_time_s"].to_numpy(dtype=np.float64), eta, side="right") - 1
    if (idx < 0).any():
        first = float(eta[idx < 0][0])
        raise ClassifierError(f"metar_forecast: no report valid at or before ETA {first:.0f} s (starts later)")
    rows = fc.iloc[idx].reset_index(drop=True)
    proba = clf.predict_proba(rows)
    out = pd.DataFrame({"departure_time_s": dep, "eta_s": eta, "forecast_valid_time_s": rows["valid_time_s"]})
    out = pd.concat([out, rows[list(clf.feature_names)], proba], axis=1)
    out["cluster_key"] = np.asarray(proba.columns)[proba.to_numpy().argmax(axis=1)]
    return out
