"""Future-trajectory classifier (paper §4.2, §5.1): which cluster a flight will fly, from what is known at a start.

The paper's classifier is a random forest on the destination's five METAR features: trained on the training
flights' actual METAR at arrival, fed at prediction time the *forecast* METAR at the estimated arrival time
(departure + mean training duration). Two more signals are known from the feed itself, and this module combines
them with it (docs/decisions.md, "The cluster from the runway in use and the flown track"):

* the runway configuration in use (``pipeline.cluster.runway_in_use``): the landing directions and clusters of the
  last landings at the destination strictly before the prediction time;
* for a tactical start, the flown track (``pipeline.cluster.flown_track``): its open-end nDTW to each cluster's
  medoid, a likelihood that updates the strategic probability as a prior (Bayes).

Forests: ``metar`` (the paper's), ``runway`` (runway in use only) and ``metar_runway`` (both); the *strategic*
forest is the better of ``metar_runway`` and ``metar`` by cross-validation on the training flights (``runway``
without METAR). METAR is optional: without it the classifier is ``runway`` + flown track, and its record
(``inputs``) says so. Every constant (the look-back, the forests' hyper-parameters, the likelihood's temperature
and prior floor) is chosen on the training flights only.

Saved with ``skops`` (no pickle), one file per forest, plus a JSON sidecar holding each file's sha256; loading
accepts only a model directory of our warehouse whose hashes match and whose only non-default type is the tree.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import sklearn
import skops.io as sio
from sklearn.ensemble import RandomForestClassifier
from sklearn.model_selection import GridSearchCV, StratifiedKFold, cross_val_score, train_test_split

from pipeline.features import METAR_FEATURES, POSITION_FEATURES
from pipeline.warehouse import CLUSTER_CLASSIFIER, TRAJECTORIES, MissingTableError, write_bytes, write_json

from .config import ClusterConfig
from .flown_track import FIT_FRACTIONS, FlownTrackModel, fit_temperature, posterior, start_index
from .runway_in_use import N_LAST_GRID, WINDOW_S_GRID, RunwayInUse, landings_table
from .split import CALIBRATION, TEST, TRAIN

MODEL_FILE = "model.skops"
META_FILE = "classifier.json"
# The one type skops does not trust by default in a fitted random forest; anything else is refused.
TRUSTED_SKOPS_TYPES = ("sklearn.tree._tree.Tree",)

METAR, RUNWAY, METAR_RUNWAY = "metar", "runway", "metar_runway"
"""Forest names: the paper's METAR forest, the runway-in-use forest, the forest on both."""
FREQUENCY = "frequency"
"""The prior of the flown track alone: the training clusters' frequencies."""
INPUT_METAR, INPUT_RUNWAY, INPUT_TRACK = "metar", "runway_in_use", "flown_track"
VARIANTS: dict[str, str] = {
    "metar": "METAR only (paper §4.2)",
    "runway": "runway in use only",
    "track": "flown track only",
    "combined": "METAR + runway in use + flown track",
    "no_metar": "runway in use + flown track (no METAR)",
    "prior": "majority cluster (no input)",
}
"""Prediction variants of ``predict_starts`` (columns ``cluster_<name>``) → what each uses."""
TABLE_FRACTIONS = (0.0, 0.2, 0.5, 0.7)
"""Progress fractions M of the held-out accuracy table in the classifier's record (the paper's M, §5.1)."""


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


def has_metar(frame: pd.DataFrame) -> bool:
    """Whether ``frame`` carries the METAR features at all: every column present and not all of them empty (a lake
    without METAR). Holes in a present source are left to ``check_metar_features`` to report."""
    return all(c in frame.columns for c in METAR_FEATURES) and bool(frame[list(METAR_FEATURES)].notna().any().any())


@dataclass(frozen=True)
class Forest:
    """One fitted forest, the feature columns it reads and how it was chosen."""

    model: RandomForestClassifier
    feature_names: tuple[str, ...]
    params: dict
    cv_accuracy: float
    n_grid_candidates: int = 1


@dataclass(frozen=True)
class ClusterClassifier:
    route: str
    model: RandomForestClassifier
    """The strategic forest (``primary``)."""
    cluster_keys: tuple[str, ...]
    """Every cluster of the route (columns of predict_proba), in label order."""
    mean_duration_s: float
    """Mean duration of the training flights: ETA = departure + this (paper §4.2)."""
    feature_names: tuple[str, ...] = METAR_FEATURES
    params: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    forests: Mapping[str, Forest] = field(default_factory=dict)
    """Every forest by name (``METAR``, ``RUNWAY``, ``METAR_RUNWAY``), the strategic one among them."""
    primary: str = METAR
    runway: RunwayInUse | None = None
    track: FlownTrackModel | None = None
    class_prior: Mapping[str, float] = field(default_factory=dict)
    """Training clusters' frequencies (the prior without any input)."""

    @property
    def inputs(self) -> tuple[str, ...]:
        """What the combined prediction uses."""
        strategic = self.forests[self.primary].feature_names if self.forests else self.feature_names
        out = [INPUT_METAR] if set(METAR_FEATURES) <= set(strategic) else []
        if self.runway is not None and set(self.runway.feature_names) & set(strategic):
            out.append(INPUT_RUNWAY)
        if self.track is not None:
            out.append(INPUT_TRACK)
        return tuple(out)

    def predict_proba(self, features: pd.DataFrame) -> pd.DataFrame:
        """The strategic forest's probabilities from a frame holding its ``feature_names``."""
        x = check_metar_features(features, self.feature_names, "features")
        proba = pd.DataFrame(self.model.predict_proba(x), columns=list(self.model.classes_), index=features.index)
        return proba.reindex(columns=list(self.cluster_keys), fill_value=0.0)

    def predict(self, features: pd.DataFrame) -> np.ndarray:
        proba = self.predict_proba(features)
        return np.asarray(proba.columns)[proba.to_numpy().argmax(axis=1)].astype(str)

    def _forest_proba(self, name: str, frame: pd.DataFrame) -> np.ndarray:
        forest = self.forests[name]
        x = check_metar_features(frame, forest.feature_names, f"{name} forest input")
        proba = pd.DataFrame(forest.model.predict_proba(x), columns=list(forest.model.classes_))
        return proba.reindex(columns=list(self.cluster_keys), fill_value=0.0).to_numpy()

    def predict_starts(self, table: pd.DataFrame, flown: list[np.ndarray] | None = None,
                       landings: pd.DataFrame | None = None) -> pd.DataFrame:
        """Every variant's cluster (``cluster_<variant>``, ``probability_<variant>``, see ``VARIANTS``) at each start
        of ``table`` (``flight_id``, ``time_s`` of the start, and the METAR features where there are), with
        ``predicted_cluster`` / ``predicted_probability`` the best-informed one available and ``classifier_inputs``
        what it used. ``flown``: per start its positions (lon_deg, lat_deg, alt_m) from take-off up to the start;
        ``landings``: ``runway_in_use.landings_table`` of the route (only landings strictly before each start
        count, never the start's own flight)."""
        n, k = len(table), len(self.cluster_keys)
        if flown is not None and len(flown) != n:
            raise ClassifierError(f"predict_starts: {n} starts but {len(flown)} flown tracks")
        probs: dict[str, np.ndarray] = {}
        prior = np.array([self.class_prior.get(c, 0.0) for c in self.cluster_keys], dtype=float)
        probs["prior"] = np.tile(prior / prior.sum() if prior.sum() > 0 else np.full(k, 1.0 / k), (n, 1))
        frame = pd.DataFrame(index=range(n))
        metar_ok = METAR in self.forests and has_metar(table)
        if metar_ok:
            frame[list(METAR_FEATURES)] = table[list(METAR_FEATURES)].to_numpy(dtype=float)
            probs["metar"] = self._forest_proba(METAR, frame)
        runway_ok = self.runway is not None and landings is not None and RUNWAY in self.forests
        if runway_ok:
            ids = table["flight_id"].to_numpy() if "flight_id" in table.columns else None
            riu = self.runway.features(landings, table["time_s"].to_numpy(dtype=float), ids)
            frame[list(riu.columns)] = riu.to_numpy()
            probs["runway"] = self._forest_proba(RUNWAY, frame)
        strategic = {METAR: metar_ok, METAR_RUNWAY: metar_ok and runway_ok, RUNWAY: runway_ok}.get(self.primary, False)
        used = [i for i, ok in ((INPUT_METAR, metar_ok and self.primary != RUNWAY),
                                (INPUT_RUNWAY, runway_ok and self.primary != METAR)) if ok]
        best, best_inputs = "prior", []
        if strategic:
            probs["strategic"] = self._forest_proba(self.primary, frame)
        if self.track is not None and flown is not None:
            dist = np.vstack([self.track.ndtw(f) for f in flown]) if n else np.zeros((0, k))
            tr = self.track
            probs["track"] = posterior(probs["prior"], dist, tr.tau[FREQUENCY], tr.eps[FREQUENCY])
            if runway_ok and RUNWAY in tr.tau:
                probs["no_metar"] = posterior(probs["runway"], dist, tr.tau[RUNWAY], tr.eps[RUNWAY])
            if strategic and self.primary in tr.tau and self.primary != RUNWAY:
                probs["combined"] = posterior(probs["strategic"], dist, tr.tau[self.primary], tr.eps[self.primary])
            for name, inputs in (("combined", [*used, INPUT_TRACK]), ("no_metar", [INPUT_RUNWAY, INPUT_TRACK]),
                                 ("track", [INPUT_TRACK])):
                if name in probs:
                    best, best_inputs = name, inputs
                    break
        elif strategic:
            best, best_inputs = "strategic", used
        elif metar_ok:
            best, best_inputs = "metar", [INPUT_METAR]
        elif runway_ok:
            best, best_inputs = "runway", [INPUT_RUNWAY]
        keys = np.asarray(self.cluster_keys)
        out = pd.DataFrame(index=table.index)
        for name in VARIANTS:
            if name in probs:
                out[f"cluster_{name}"] = keys[probs[name].argmax(axis=1)] if n else np.array([], dtype=str)
                out[f"probability_{name}"] = probs[name].max(axis=1) if n else np.array([], dtype=float)
        out["predicted_cluster"] = keys[probs[best].argmax(axis=1)] if n else np.array([], dtype=str)
        out["predicted_probability"] = probs[best].max(axis=1) if n else np.array([], dtype=float)
        for i, c in enumerate(self.cluster_keys):
            out[f"predicted_p {c}"] = probs[best][:, i]
        out["classifier_inputs"] = "+".join(best_inputs) or "none (majority cluster)"
        return out

    def save(self, model_dir: Path) -> None:
        """One ``.skops`` per forest (the strategic one as ``model.skops``) then ``classifier.json`` (their sha256),
        each written atomically: a reader sees the old set, or a new model whose hash the old sidecar refuses,
        never a half-written file."""
        model_dir = Path(model_dir)
        forests = self.forests or {self.primary: Forest(self.model, self.feature_names, self.params, float("nan"))}
        files = {}
        for name, forest in forests.items():
            blob = sio.dumps(forest.model)
            fname = MODEL_FILE if name == self.primary else f"model_{name}.skops"
            write_bytes(model_dir / fname, blob)
            files[name] = {"file": fname, "sha256": hashlib.sha256(blob).hexdigest(),  # the primary's: skops_sha256
                           "feature_names": list(forest.feature_names), "params": forest.params,
                           "cv_accuracy": forest.cv_accuracy, "n_grid_candidates": forest.n_grid_candidates}
        meta = {
            "route": self.route,
            "cluster_keys": list(self.cluster_keys),
            "feature_names": list(self.feature_names),
            "mean_duration_s": self.mean_duration_s,
            "params": self.params,
            "metrics": self.metrics,
            "skops_sha256": files[self.primary].pop("sha256"),
            "sklearn_version": sklearn.__version__,
            "primary": self.primary,
            "forests": files,
            "inputs": list(self.inputs),
            "runway_in_use": None if self.runway is None else self.runway.to_dict(),
            "flown_track": None if self.track is None else self.track.to_dict(),
            "class_prior": dict(self.class_prior),
        }
        write_json(model_dir / META_FILE, meta)


def _load_forest(path: Path, sha256: str | None, meta_name: str) -> RandomForestClassifier:
    if not path.is_file():
        raise ClassifierError(f"{path}: missing (materialise the {CLUSTER_CLASSIFIER} asset first)")
    blob = path.read_bytes()
    if hashlib.sha256(blob).hexdigest() != sha256:
        raise ClassifierError(f"{path}: sha256 does not match {meta_name}; refusing to load")
    untrusted = sio.get_untrusted_types(data=blob)
    unexpected = sorted(set(untrusted) - set(TRUSTED_SKOPS_TYPES))
    if unexpected:
        raise ClassifierError(f"{path}: contains untrusted types {unexpected}; refusing to load")
    model = sio.loads(blob, trusted=list(untrusted))
    if not isinstance(model, RandomForestClassifier):
        raise ClassifierError(f"{path}: holds a {type(model).__name__}, expected RandomForestClassifier")
    return model


def load_classifier(model_dir: str | Path) -> ClusterClassifier:
    """Load ``warehouse/models/cluster_classifier/{route}/`` written by :meth:`ClusterClassifier.save`."""
    model_dir = Path(model_dir).resolve()
    parents = [p.name for p in model_dir.parents[:3]]
    if parents != [CLUSTER_CLASSIFIER, "models", "warehouse"]:
        raise ClassifierError(f"{model_dir}: not a warehouse/models/{CLUSTER_CLASSIFIER}/<route> directory; refusing to load")
    meta_path = model_dir / META_FILE
    for p in (meta_path, model_dir / MODEL_FILE):
        if not p.is_file():
            raise ClassifierError(f"{p}: missing (materialise the {CLUSTER_CLASSIFIER} asset first)")
    meta = json.loads(meta_path.read_text())
    primary = meta.get("primary", METAR)
    files = meta.get("forests") or {primary: {"file": MODEL_FILE, "sha256": meta.get("skops_sha256"),
                                               "feature_names": meta["feature_names"], "params": meta["params"],
                                               "cv_accuracy": meta["metrics"].get("cv_accuracy", float("nan"))}}
    if files.get(primary, {}).get("file") != MODEL_FILE:
        raise ClassifierError(f"{meta_path}: the strategic forest {primary!r} is not {MODEL_FILE}; refusing to load")
    sha = {name: meta.get("skops_sha256") if name == primary else f.get("sha256") for name, f in files.items()}
    forests = {name: Forest(_load_forest(model_dir / f["file"], sha[name], meta_path.name),
                            tuple(f["feature_names"]), f["params"], float(f.get("cv_accuracy", float("nan"))),
                            int(f.get("n_grid_candidates", 1)))
               for name, f in files.items()}
    return ClusterClassifier(
        route=meta["route"],
        model=forests[primary].model,
        cluster_keys=tuple(meta["cluster_keys"]),
        mean_duration_s=float(meta["mean_duration_s"]),
        feature_names=tuple(meta["feature_names"]),
        params=meta["params"],
        metrics=meta["metrics"],
        forests=forests,
        primary=primary,
        runway=None if not meta.get("runway_in_use") else RunwayInUse.from_dict(meta["runway_in_use"]),
        track=None if not meta.get("flown_track") else FlownTrackModel.from_dict(meta["flown_track"]),
        class_prior={k: float(v) for k, v in (meta.get("class_prior") or {}).items()},
    )


def _labelled_flights(flights: pd.DataFrame, clusters: pd.DataFrame, split: pd.DataFrame) -> pd.DataFrame:
    table = flights.merge(clusters[["flight_id", "cluster_key"]], on="flight_id", how="inner", validate="1:1")
    table = table.merge(split[["flight_id", "split"]], on="flight_id", how="inner", validate="1:1")
    if len(table) < len(clusters):
        lost = sorted(set(clusters["flight_id"]) - set(table["flight_id"]))[:5]
        raise ClassifierError(f"{len(clusters) - len(table)} clustered flights lack flight (METAR) or split rows, "
                              f"e.g. {lost}")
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


def _folds(config: ClusterConfig) -> StratifiedKFold:
    return StratifiedKFold(n_splits=config.cv_folds, shuffle=True, random_state=config.seed)


def _grid_forest(x: pd.DataFrame, y: np.ndarray, config: ClusterConfig) -> Forest:
    """The grid-searched forest on ``x`` (its columns are the feature names); the paper's optimum is candidate 0,
    so it wins ties (paper §5.1)."""
    grid = [{k: [v] for k, v in config.rf_default_params.items()}] + ([config.rf_grid] if config.rf_grid else [])
    search = GridSearchCV(RandomForestClassifier(random_state=config.seed), grid, cv=_folds(config),
                          scoring="accuracy", n_jobs=1).fit(x.to_numpy(dtype=np.float64), y)
    return Forest(search.best_estimator_, tuple(x.columns), dict(search.best_params_), float(search.best_score_),
                  int(len(search.cv_results_["params"])))


def choose_runway_in_use(landings: pd.DataFrame, start_time_s: np.ndarray, flight_ids: np.ndarray, y: np.ndarray,
                         keys: tuple[str, ...], directions: Mapping[str, str],
                         config: ClusterConfig) -> tuple[RunwayInUse, list[dict]]:
    """(n_last, window) of the runway-in-use features by cross-validated accuracy of a default forest on the
    training flights, each flight's features from the landings before its own start; ties keep the first
    candidate (fewest landings, shortest window). Returns the choice and every candidate's score."""
    scores, best = [], None
    for n_last in N_LAST_GRID:
        for window in WINDOW_S_GRID:
            spec = RunwayInUse(n_last, window, keys, directions)
            x = spec.features(landings, start_time_s, flight_ids).to_numpy()
            acc = float(cross_val_score(RandomForestClassifier(**config.rf_default_params, random_state=config.seed),
                                        x, y, cv=_folds(config), scoring="accuracy").mean())
            scores.append({"n_last": n_last, "window_h": window / 3600.0, "cv_accuracy": acc})
            if best is None or acc > best[0] + 1e-12:
                best = (acc, spec)
    return best[1], scores


def _strategic_frame(table: pd.DataFrame, metar: bool, runway: RunwayInUse | None, landings: pd.DataFrame | None,
                     time_s: np.ndarray) -> pd.DataFrame:
    """The strategic features of ``table``'s flights at ``time_s`` (one per row)."""
    frame = pd.DataFrame(index=range(len(table)))
    if metar:
        frame[list(METAR_FEATURES)] = table[list(METAR_FEATURES)].to_numpy(dtype=float)
    if runway is not None:
        riu = runway.features(landings, time_s, table["flight_id"].to_numpy())
        frame[list(riu.columns)] = riu.to_numpy()
    return frame


def _flown_track_model(tracks: pd.DataFrame, table: pd.DataFrame, clusters: pd.DataFrame, keys: tuple[str, ...],
                       train: np.ndarray, config: ClusterConfig) -> tuple[FlownTrackModel, dict[str, np.ndarray]]:
    """The medoids and standardisation (training flights' positions) of the flown-track likelihood, constants not
    yet fitted; and every clustered flight's positions by id."""
    missing = [c for c in ("flight_id", "time_s", *POSITION_FEATURES) if c not in tracks.columns]
    if missing:
        raise ClassifierError(f"tracks: missing columns {missing}")
    order = ["flight_id", "step"] if "step" in tracks.columns else ["flight_id", "time_s"]
    pts = tracks[tracks["flight_id"].isin(set(table["flight_id"]))].sort_values(order, kind="stable")
    by_id = {fid: (g[list(POSITION_FEATURES)].to_numpy(dtype=float), g["time_s"].to_numpy(dtype=float))
             for fid, g in pts.groupby("flight_id", sort=True)}
    lost = sorted(set(table["flight_id"]) - set(by_id))
    if lost:
        raise ClassifierError(f"{len(lost)} clustered flights have no track points, e.g. {lost[:5]}")
    med = clusters[clusters["is_medoid"].astype(bool)].set_index("cluster_key")["flight_id"]
    no_medoid = sorted(set(keys) - set(med.index))
    if no_medoid:
        raise ClassifierError(f"clusters {no_medoid} have no medoid flight (trajectory_clusters' is_medoid)")
    stacked = np.concatenate([by_id[f][0] for f in table.loc[train, "flight_id"]])
    std = stacked.std(axis=0)
    model = FlownTrackModel(keys, {k: by_id[med[k]][0] for k in keys}, stacked.mean(axis=0), np.where(std > 0, std, 1.0),
                            config.dtw_stride, {}, {}, {})
    return model, by_id


def _fit_rows(table: pd.DataFrame, rows: np.ndarray, model: FlownTrackModel, by_id: dict, fractions) -> tuple:
    """Per (flight of ``rows``, fraction): its row in ``table``, start time and open-end nDTW to every medoid."""
    t_idx, times, dist = [], [], []
    for r in rows:
        xyz, t = by_id[table["flight_id"].iat[r]]
        if len(xyz) < 3:
            continue
        prefixes = model.prefix_ndtw(xyz)
        for m in fractions:
            k = start_index(len(xyz), m)
            t_idx.append(r)
            times.append(t[k])
            dist.append(prefixes[k // model.stride])
    return np.array(t_idx, dtype=int), np.array(times, dtype=float), np.array(dist).reshape(len(t_idx), len(model.cluster_keys))


def _oof_prior(name: str, forests: dict[str, Forest], table: pd.DataFrame, train_rows: np.ndarray, y: np.ndarray,
               fit_idx: np.ndarray, fit_times: np.ndarray, metar: bool, runway: RunwayInUse | None,
               landings: pd.DataFrame | None, t0: np.ndarray, keys: tuple[str, ...], config: ClusterConfig) -> np.ndarray:
    """Out-of-fold probabilities of forest ``name`` at every fitting start (features at that start's time): each
    fold's forest never saw the flights it scores."""
    forest = forests[name]
    full = _strategic_frame(table.iloc[train_rows].reset_index(drop=True), metar, runway, landings, t0[train_rows])
    x_train = full[list(forest.feature_names)].to_numpy(dtype=float)
    at = _strategic_frame(table.iloc[fit_idx].reset_index(drop=True), metar, runway, landings, fit_times)
    x_at = at[list(forest.feature_names)].to_numpy(dtype=float)
    pos = {r: i for i, r in enumerate(train_rows)}
    fold_of = np.empty(len(train_rows), dtype=int)
    for f, (_, held) in enumerate(_folds(config).split(x_train, y)):
        fold_of[held] = f
    out = np.zeros((len(fit_idx), len(keys)))
    fit_fold = fold_of[[pos[r] for r in fit_idx]]
    for f in range(config.cv_folds):
        model = RandomForestClassifier(**forest.params, random_state=config.seed).fit(x_train[fold_of != f],
                                                                                       y[fold_of != f])
        sel = fit_fold == f
        if sel.any():
            p = pd.DataFrame(model.predict_proba(x_at[sel]), columns=list(model.classes_))
            out[sel] = p.reindex(columns=list(keys), fill_value=0.0).to_numpy()
    return out


def train_cluster_classifier(
    flights: pd.DataFrame, clusters: pd.DataFrame, split: pd.DataFrame, config: ClusterConfig, *,
    landings: pd.DataFrame | None = None, tracks: pd.DataFrame | None = None,
    directions: Mapping[str, str] | None = None,
) -> ClusterClassifier:
    """The classifier of one route, fitted on its ``train`` flights only.

    ``flights``: one row per flight (``flight_id``, ``duration_s`` and, where the lake has METAR, the five METAR
    features at arrival: enriched_flights rows). ``landings`` (``runway_in_use.landings_table`` of the route's
    clustered flights) adds the runway in use; ``tracks`` (trajectory points: flight_id, step, time_s, lon_deg,
    lat_deg, alt_m) the flown-track likelihood; ``directions`` (cluster key → the name of its landing
    direction, ``runway_in_use.cluster_directions``; None: each cluster its own) groups clusters into landing
    directions. With none of them it is the paper's METAR forest.
    ``heldout_test_accuracy`` is the accuracy of ``predicted_cluster`` at M = 0 on the test flights alone and
    ``heldout_calibration_accuracy`` on the calibration flights alone (NaN where a route has none);
    ``accuracy_by_m`` every variant's accuracy on the test flights at ``TABLE_FRACTIONS``."""
    table = _labelled_flights(flights, clusters, split)
    route = str(clusters["route"].iloc[0])
    keys = tuple(sorted(clusters["cluster_key"].unique(), key=lambda k: int(k.rsplit("-c", 1)[1])))
    metar = has_metar(table)
    if metar:
        check_metar_features(table, METAR_FEATURES, f"route {route} enriched_flights")
    if not metar and landings is None:
        raise ClassifierError(f"route {route}: no METAR features and no landing history; the classifier has no input")
    y_all = table["cluster_key"].to_numpy(dtype=str)
    train = (table["split"] == TRAIN).to_numpy()
    train_rows = np.flatnonzero(train)
    y = y_all[train]
    counts = pd.Series(y).value_counts()
    if counts.min() < config.cv_folds or len(counts) < len(keys):
        raise ClassifierError(
            f"route {route}: training flights per cluster {counts.reindex(list(keys), fill_value=0).to_dict()}; "
            f"need ≥ cv_folds={config.cv_folds} flights in each cluster"
        )
    t0 = np.full(len(table), np.nan)
    runway, runway_scores = None, []
    if landings is not None:
        start = landings.drop_duplicates("flight_id").set_index("flight_id")["start_time_s"]
        lost = sorted(set(table["flight_id"]) - set(start.index))
        if lost:
            raise ClassifierError(f"route {route}: {len(lost)} clustered flights missing from the landings, e.g. {lost[:5]}")
        t0 = start.loc[table["flight_id"]].to_numpy(dtype=float)
        directions = {k: k for k in keys} if directions is None else {k: directions[k] for k in keys}
        runway, runway_scores = choose_runway_in_use(landings, t0[train], table.loc[train, "flight_id"].to_numpy(),
                                                     y, keys, directions, config)
    frame = _strategic_frame(table, metar, runway, landings, t0)
    forests: dict[str, Forest] = {}
    if metar:
        forests[METAR] = _grid_forest(frame.loc[train, list(METAR_FEATURES)], y, config)
    if runway is not None:
        forests[RUNWAY] = _grid_forest(frame.loc[train, list(runway.feature_names)], y, config)
        if metar:
            forests[METAR_RUNWAY] = _grid_forest(frame.loc[train], y, config)
    if METAR_RUNWAY in forests:  # the better on the training flights; ties keep the paper's METAR forest
        primary = METAR_RUNWAY if forests[METAR_RUNWAY].cv_accuracy > forests[METAR].cv_accuracy + 1e-12 else METAR
    else:
        primary = METAR if metar else RUNWAY
    best = forests[primary]
    # ACCURACY: repeated random splits of all clustered flights (paper: 0.976 ± 0.0094 over 100).
    scores = repeated_split_accuracy(
        frame[list(best.feature_names)].to_numpy(dtype=float), y_all, best.params, n_repeats=config.n_accuracy_repeats,
        test_fraction=config.accuracy_test_fraction, seed=config.seed,
    )
    freq = counts.reindex(list(keys), fill_value=0) / counts.sum()
    track, by_id, fit_info = None, {}, {}
    if tracks is not None:
        track, by_id = _flown_track_model(tracks, table, clusters, keys, train, config)
        medoid_ids = set(clusters.loc[clusters["is_medoid"].astype(bool), "flight_id"])
        fit_rows = np.array([r for r in train_rows if table["flight_id"].iat[r] not in medoid_ids], dtype=int)
        fit_idx, fit_times, fit_dist = _fit_rows(table, fit_rows, track, by_id, FIT_FRACTIONS)
        y_idx = np.array([keys.index(c) for c in y_all[fit_idx]], dtype=int)
        priors = {FREQUENCY: np.tile(freq.to_numpy(dtype=float), (len(fit_idx), 1))}
        for name in dict.fromkeys((primary, RUNWAY)):
            if name in forests:
                priors[name] = _oof_prior(name, forests, table, train_rows, y, fit_idx, fit_times, metar, runway,
                                          landings, t0, keys, config)
        tau, eps, loss = {}, {}, {}
        for name, p in priors.items():
            tau[name], eps[name], loss[name] = fit_temperature(p, fit_dist, y_idx)
        track = FlownTrackModel(keys, track.medoids, track.mean, track.std, track.stride, tau, eps, loss)
        fit_info = {"n_fit_starts": int(len(fit_idx)), "fit_fractions": list(FIT_FRACTIONS),
                    "tau": tau, "eps": eps, "fit_log_loss": loss}
    clf = ClusterClassifier(
        route=route, model=best.model, cluster_keys=keys,
        mean_duration_s=float(table.loc[train, "duration_s"].mean()),
        feature_names=best.feature_names, params=best.params, forests=forests, primary=primary, runway=runway,
        track=track, class_prior={k: float(v) for k, v in freq.items()},
    )
    # HELD OUT: the test flights and the calibration flights apart; neither was trained on.
    test = (table["split"] == TEST).to_numpy()
    calibration = (table["split"] == CALIBRATION).to_numpy()
    by_m = held_out_accuracy(clf, table[test], y_all[test], by_id, landings, TABLE_FRACTIONS) if tracks is not None \
        else None
    at0_test = _accuracy_at_start(clf, table[test], y_all[test], by_id, landings, tracks is not None)
    at0_cal = _accuracy_at_start(clf, table[calibration], y_all[calibration], by_id, landings, tracks is not None)
    metrics = {
        "cv_accuracy": float(best.cv_accuracy),
        "accuracy_mean": float(scores.mean()),
        "accuracy_std": float(scores.std()),
        "n_accuracy_repeats": int(len(scores)),
        "heldout_test_accuracy": at0_test,
        "heldout_calibration_accuracy": at0_cal,
        "n_train": int(train.sum()),
        "n_test": int(test.sum()),
        "n_calibration": int(calibration.sum()),
        "n_grid_candidates": int(best.n_grid_candidates),
        "inputs": list(clf.inputs),
        "strategic_forest": primary,
        "forest_cv_accuracy": {n: f.cv_accuracy for n, f in forests.items()},
        "runway_in_use": None if runway is None else {"n_last": runway.n_last, "window_h": runway.window_s / 3600.0,
                                                      "directions": dict(runway.directions),
                                                      "candidates": runway_scores},
        "flown_track": fit_info or None,
        "accuracy_by_m": by_m,
        "single_cluster": len(keys) == 1,
    }
    if len(keys) == 1:
        metrics["note"] = (f"one cluster ({keys[0]}): every flight of the route is predicted to fly it with "
                           f"certainty; the forests are fitted for the record only")
    return dataclasses.replace(clf, metrics=metrics)


def _starts_of(table: pd.DataFrame, by_id: dict, fractions) -> tuple[pd.DataFrame, list[np.ndarray], np.ndarray]:
    """(starts table: flight_id, M, time_s and the METAR columns; flown parts; row of ``table`` per start)."""
    rows, flown, src = [], [], []
    for r in range(len(table)):
        fid = table["flight_id"].iat[r]
        xyz, t = by_id[fid]
        for m in fractions:
            k = start_index(len(xyz), m) if len(xyz) >= 2 else 0
            rows.append({"flight_id": fid, "M": float(m), "time_s": float(t[k])})
            flown.append(xyz[:k + 1])
            src.append(r)
    starts = pd.DataFrame(rows, columns=["flight_id", "M", "time_s"])
    src = np.array(src, dtype=int)
    for c in METAR_FEATURES:
        if c in table.columns:
            starts[c] = table[c].to_numpy()[src] if len(src) else np.array([], dtype=float)
    return starts, flown, src


def held_out_accuracy(clf: ClusterClassifier, table: pd.DataFrame, truth: np.ndarray, by_id: dict,
                      landings: pd.DataFrame | None, fractions=TABLE_FRACTIONS) -> dict | None:
    """M → variant → share of ``table``'s flights whose cluster it predicts (``predict_starts``); None for none."""
    if not len(table):
        return None
    starts, flown, src = _starts_of(table, by_id, fractions)
    pred = clf.predict_starts(starts, flown, landings)
    out = {}
    for m in fractions:
        sel = np.isclose(starts["M"].to_numpy(), m)
        out[f"{m:g}"] = _variant_accuracy(pred[sel], truth[src[sel]])
    return out


def _variant_accuracy(pred: pd.DataFrame, truth: np.ndarray) -> dict[str, float]:
    out = {v: float((pred[f"cluster_{v}"].to_numpy() == truth).mean()) for v in VARIANTS if f"cluster_{v}" in pred}
    out["predicted"] = float((pred["predicted_cluster"].to_numpy() == truth).mean())
    return out


def _accuracy_at_start(clf: ClusterClassifier, table: pd.DataFrame, truth: np.ndarray, by_id: dict,
                       landings: pd.DataFrame | None, with_track: bool) -> float:
    """Share of ``table``'s flights whose ``predicted_cluster`` at their start (M = 0) is right (NaN for none)."""
    if not len(table):
        return float("nan")
    if with_track:
        starts, flown, _ = _starts_of(table, by_id, (0.0,))
    else:
        starts = table.reset_index(drop=True).copy()
        if landings is not None:
            start = landings.drop_duplicates("flight_id").set_index("flight_id")["start_time_s"]
            starts["time_s"] = start.loc[starts["flight_id"]].to_numpy(dtype=float)
        flown = None
    pred = clf.predict_starts(starts, flown, landings)
    return float((pred["predicted_cluster"].to_numpy() == truth).mean())


def predict_future_cluster(
    clf: ClusterClassifier, departure_time_s, metar_forecast: pd.DataFrame
) -> pd.DataFrame:
    """Cluster probabilities of future flights departing at ``departure_time_s`` (epoch s, scalar or array), from
    the paper's METAR forest.

    ``metar_forecast`` has ``valid_time_s`` and the five ``metar_*`` columns (forecast reports for the
    destination); the report in force at ETA = departure + ``clf.mean_duration_s`` is used (paper §4.2).
    Returns one row per departure: ``departure_time_s, eta_s, forecast_valid_time_s``, the features,
    one probability column per cluster key and ``cluster_key`` (the most probable).
    """
    if METAR not in clf.forests and set(clf.feature_names) != set(METAR_FEATURES):
        raise ClassifierError(f"route {clf.route}: the classifier was trained without METAR")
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
    proba = (pd.DataFrame(clf._forest_proba(METAR, rows), columns=list(clf.cluster_keys)) if METAR in clf.forests
             else clf.predict_proba(rows))
    out = pd.DataFrame({"departure_time_s": dep, "eta_s": eta, "forecast_valid_time_s": rows["valid_time_s"]})
    out = pd.concat([out, rows[list(METAR_FEATURES)], proba], axis=1)
    out["cluster_key"] = np.asarray(proba.columns)[proba.to_numpy().argmax(axis=1)]
    return out


def route_landings(wh, route: str) -> pd.DataFrame | None:
    """The route's landings in the warehouse (``runway_in_use.landings_table`` of its clustered flights), or None
    where there are no clusters or trajectories yet."""
    clusters = wh.clusters_if_any()
    if clusters is None:
        return None
    rc = clusters[clusters["route"] == route]
    if rc.empty:
        return None
    try:
        points = wh.read_months(TRAJECTORIES, ["flight_id", "time_s"], filters=[("flight_id", "in", sorted(rc["flight_id"]))])
    except MissingTableError:
        return None
    return landings_table(rc, points)


def cluster_of_start(clf: ClusterClassifier, time_s: float, metar: Mapping[str, float] | None = None,
                     flown: np.ndarray | None = None,
                     landings: pd.DataFrame | None = None) -> tuple[str, dict[str, float], str]:
    """(cluster key, probability per cluster, inputs used) of one start at ``time_s`` (epoch s): ``metar`` the
    destination's forecast METAR features (None: none), ``flown`` the positions (lon_deg, lat_deg, alt_m) at the
    route's Δt from take-off up to the start (None: none), ``landings`` the route's (``route_landings``)."""
    row = {"time_s": float(time_s)}
    if metar:
        row.update({c: float(metar[c]) for c in METAR_FEATURES if c in metar})
    pred = clf.predict_starts(pd.DataFrame([row]), None if flown is None else [np.asarray(flown, dtype=float)],
                              landings).iloc[0]
    probs = {c: float(pred[f"predicted_p {c}"]) for c in clf.cluster_keys}
    return str(pred["predicted_cluster"]), probs, str(pred["classifier_inputs"])
