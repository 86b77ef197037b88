"""Held-out test flights (paper §5.1: 50 of 528 flights) and calibration flights, stable under new months.

Each flight gets ``u = sha256(seed:flight_id)`` mapped to [0, 1). At a route's first split the ``n_test``
flights of lowest ``u`` are its test set and the threshold ``u_max`` is remembered; later splits keep every
known flight where it was and put a new flight in test iff ``u ≤ u_max``. Adding a month therefore never
moves an old flight and the test set grows in proportion.

How many flights a route holds out at its first split is :class:`HoldOut`'s rule: a fraction of the route's
flights with a floor and a cap (the paper month, 528 flights, holds out exactly 50). A route too small for the
floor holds none out: all its flights are training flights, it still clusters and trains, and it gets no
threshold yet, so a later split (with more months) applies the rule again. The stages that need test flights
(the classifier's held-out accuracy, the evaluation) skip such a route and say so.

Calibration flights are a second held-out set, carved from the non-test flights only (the paper has none:
its policies train on every non-test flight). They let a later stage fit the forecast's post-processing
constants on flights the policies were not trained on, without touching the test flights. A second hash,
``c = sha256(seed:calibration:flight_id)``, independent of ``u``, draws them the same way: at a route's first
calibration split the ``n_calibration`` non-test flights of lowest ``c`` (:class:`CalibrationHoldOut`'s rule),
a threshold ``c_max`` remembered, and a new non-test flight is a calibration flight iff ``c ≤ c_max``. The test
set is drawn first and exactly as without calibration, so the same seed and test rule give the same test
flights with or without it. A route too small to calibrate (or with no test set) has no calibration flights
and no calibration threshold yet; the forecast then uses its default (prior) constants on it.

The split's labels are ``"train"``, ``"calibration"`` and ``"test"``; only ``"train"`` flights are training
flights for every stage.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

SPLIT_COLUMNS = ["flight_id", "route", "split"]
TRAIN, CALIBRATION, TEST = "train", "calibration", "test"
SPLIT_LABELS = (TRAIN, CALIBRATION, TEST)
CALIBRATION_SALT = "calibration"
"""Salt of the calibration hash ``sha256(seed:calibration:flight_id)``, independent of the test hash."""


class SplitError(ValueError):
    """The flights cannot be split as configured; the message names the route."""


@dataclass(frozen=True)
class HoldOut:
    """The held-out test set of a route of ``n`` flights at its first split:
    ``min(test_max, max(test_min, round(test_fraction · n)))`` flights (half up), and none when that would
    leave fewer training flights than test flights (``n < 2 · n_test``)."""

    test_fraction: float
    test_min: int
    test_max: int

    def __post_init__(self) -> None:
        if not 0 < self.test_fraction < 0.5:
            raise ValueError(f"test_fraction must be in (0, 0.5), got {self.test_fraction}")
        if int(self.test_min) != self.test_min or self.test_min < 1:
            raise ValueError(f"test_min must be an integer ≥ 1, got {self.test_min}")
        if int(self.test_max) != self.test_max or self.test_max < self.test_min:
            raise ValueError(f"test_max must be an integer ≥ test_min={self.test_min}, got {self.test_max}")

    def by_fraction(self, n_flights: int) -> int:
        return int(math.floor(self.test_fraction * n_flights + 0.5))

    def size(self, n_flights: int) -> int:
        """Test flights of a route of ``n_flights`` at its first split (0: too small to hold any out)."""
        n_test = min(self.test_max, max(self.test_min, self.by_fraction(n_flights)))
        return n_test if 2 * n_test <= n_flights else 0

    def describe(self) -> str:
        return (f"{100 * self.test_fraction:g} % of a route's flights at its first split, at least {self.test_min} "
                f"and at most {self.test_max}; none when fewer than twice the held-out count remain")

    def note(self, route: str, n_flights: int) -> str:
        """What the rule gives ``route`` of ``n_flights`` flights, in words."""
        n_test = self.size(n_flights)
        share = f"{100 * self.test_fraction:g} % of {n_flights} = {self.test_fraction * n_flights:.1f}"
        if n_test:
            return (f"route {route}: {n_flights} flights, {n_test} held out as test flights ({share}; floor "
                    f"{self.test_min}, cap {self.test_max})")
        return (f"route {route}: {n_flights} flights, too few to hold out a test set (the floor of {self.test_min} "
                f"needs at least {2 * self.test_min} flights); all {n_flights} are training flights: it clusters and "
                f"trains, the classifier's held-out accuracy and the evaluation skip it")

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class CalibrationHoldOut:
    """The calibration set of a route of ``n`` flights, ``n_test`` of them test flights, at its first
    calibration split: ``min(calibration_max, max(calibration_min, round(calibration_fraction · n)))`` flights
    (half up) drawn from the non-test flights, and none when that would leave fewer training flights than twice
    the calibration count (``n − n_test − n_cal < 2 · n_cal``) or when the route has no test set."""

    calibration_fraction: float
    calibration_min: int
    calibration_max: int

    def __post_init__(self) -> None:
        if not 0 < self.calibration_fraction < 0.5:
            raise ValueError(f"calibration_fraction must be in (0, 0.5), got {self.calibration_fraction}")
        if int(self.calibration_min) != self.calibration_min or self.calibration_min < 1:
            raise ValueError(f"calibration_min must be an integer ≥ 1, got {self.calibration_min}")
        if int(self.calibration_max) != self.calibration_max or self.calibration_max < self.calibration_min:
            raise ValueError(f"calibration_max must be an integer ≥ calibration_min={self.calibration_min}, "
                             f"got {self.calibration_max}")

    def by_fraction(self, n_flights: int) -> int:
        return int(math.floor(self.calibration_fraction * n_flights + 0.5))

    def wanted(self, n_flights: int) -> int:
        """The count before the small-route test: the fraction of ``n_flights``, within floor and cap."""
        return min(self.calibration_max, max(self.calibration_min, self.by_fraction(n_flights)))

    def size(self, n_flights: int, n_test: int) -> int:
        """Calibration flights of a route of ``n_flights`` with ``n_test`` test flights (0: none held out)."""
        n_cal = self.wanted(n_flights)
        return n_cal if n_test > 0 and n_flights - n_test - n_cal >= 2 * n_cal else 0

    def describe(self) -> str:
        return (f"{100 * self.calibration_fraction:g} % of a route's flights at its first calibration split, "
                f"drawn from its non-test flights, at least {self.calibration_min} and at most "
                f"{self.calibration_max}; none when fewer than twice the calibration count would remain for training "
                f"or when the route has no test set")

    def note(self, route: str, n_flights: int, n_test: int) -> str:
        """What the rule gives ``route`` of ``n_flights`` flights, ``n_test`` of them test flights, in words."""
        n_cal = self.size(n_flights, n_test)
        share = f"{100 * self.calibration_fraction:g} % of {n_flights} = {self.calibration_fraction * n_flights:.1f}"
        if n_cal:
            return (f"route {route}: {n_flights} flights, {n_cal} of its {n_flights - n_test} non-test flights "
                    f"held out as calibration flights ({share}; floor {self.calibration_min}, cap {self.calibration_max}); "
                    f"{n_flights - n_test - n_cal} training flights")
        default = "the forecast uses its default (prior) post-processing constants on it"
        if n_test == 0:
            return (f"route {route}: {n_flights} flights, no test set, so no calibration flights either; all "
                    f"{n_flights} are training flights and {default}")
        n_cal = self.wanted(n_flights)
        return (f"route {route}: {n_flights} flights, {n_test} of them test flights, too few to hold out calibration "
                f"flights ({n_cal} would leave {n_flights - n_test - n_cal} training flights, fewer than twice "
                f"{n_cal}); all {n_flights - n_test} non-test flights are training flights and {default}")

    def to_json(self) -> dict:
        return asdict(self)


def flight_hash_unit(flight_ids, seed: int, salt: str | None = None) -> np.ndarray:
    """Deterministic value in [0, 1) per flight id (first 8 bytes of sha256, platform-independent):
    of ``seed:flight_id``, or of ``seed:salt:flight_id`` with a ``salt`` (an independent draw)."""
    prefix = f"{seed}:" if salt is None else f"{seed}:{salt}:"
    out = np.empty(len(flight_ids), dtype=np.float64)
    for i, fid in enumerate(flight_ids):
        digest = hashlib.sha256(f"{prefix}{fid}".encode()).digest()
        out[i] = int.from_bytes(digest[:8], "big") / 2.0**64
    return out


def _first_split_size(route: str, n_flights: int, holdout: HoldOut | None, test_size: int | None) -> int:
    if holdout is not None:
        return holdout.size(n_flights)
    if n_flights <= test_size:
        raise SplitError(f"route {route}: {n_flights} flights, need more than test_size={test_size} to hold out a test set")
    return test_size


def _check_previous(previous: pd.DataFrame | None, thresholds: dict | None) -> dict[str, str]:
    if (previous is None) != (thresholds is None):
        raise ValueError("pass both previous and thresholds, or neither")
    if previous is None:
        return {}
    unknown = sorted(set(previous["split"]) - set(SPLIT_LABELS))
    if unknown:
        raise SplitError(f"previous split has labels {unknown}, expected some of {list(SPLIT_LABELS)}")
    return dict(zip(previous["flight_id"], previous["split"], strict=True))


def split_train_test(
    flights: pd.DataFrame,
    *,
    seed: int,
    holdout: HoldOut | None = None,
    test_size: int | None = None,
    previous: pd.DataFrame | None = None,
    thresholds: dict[str, float] | None = None,
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Split ``flights`` (columns ``flight_id, route``) into train/test per route.

    The first split's size of a route is ``holdout``'s rule, or exactly ``test_size`` flights (a fixed count:
    a route of ``test_size`` flights or fewer is then an error); pass one of the two. ``previous`` and
    ``thresholds`` come from an earlier split with the same seed and size rule (both or neither); a known
    flight keeps its previous label (``"calibration"`` included). Returns the split table (``flight_id, route,
    split``, sorted; empty for no flights) and the thresholds; a route that holds no flight out has no threshold.
    """
    if (holdout is None) == (test_size is None):
        raise ValueError("pass exactly one of holdout (the rule) and test_size (a fixed count)")
    if test_size is not None and test_size < 1:
        raise ValueError(f"test_size must be ≥ 1, got {test_size}")
    missing = {"flight_id", "route"} - set(flights.columns)
    if missing:
        raise SplitError(f"flights table lacks columns {sorted(missing)}")
    if flights["flight_id"].duplicated().any():
        dup = flights.loc[flights["flight_id"].duplicated(), "flight_id"].iloc[0]
        raise SplitError(f"flight id {dup!r} appears more than once")
    known = _check_previous(previous, thresholds)
    thresholds = dict(thresholds or {})
    parts = [pd.DataFrame({c: pd.Series(dtype=object) for c in SPLIT_COLUMNS})]
    for route, group in flights.groupby("route", sort=True):
        ids = group["flight_id"].to_numpy(dtype=str)
        u = flight_hash_unit(ids, seed)
        if route not in thresholds:
            n_test = _first_split_size(str(route), len(ids), holdout, test_size)
            if n_test:
                thresholds[route] = float(np.sort(u)[n_test - 1])
        split = (np.where(u <= thresholds[route], TEST, TRAIN) if route in thresholds
                 else np.full(len(ids), TRAIN)).astype(object)
        for i, fid in enumerate(ids):
            if fid in known:
                split[i] = known[fid]
        parts.append(pd.DataFrame({"flight_id": ids, "route": route, "split": split}))
    table = pd.concat(parts, ignore_index=True).sort_values(["route", "flight_id"], ignore_index=True)
    return table[SPLIT_COLUMNS], thresholds


def draw_calibration(
    table: pd.DataFrame,
    *,
    seed: int,
    rule: CalibrationHoldOut,
    test_thresholds: dict[str, float],
    previous: pd.DataFrame | None = None,
    thresholds: dict[str, float] | None = None,
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Carve calibration flights out of the non-test flights of a split ``table`` (from :func:`split_train_test`).

    A route of ``test_thresholds`` (one with a test set) without a calibration threshold gets ``rule``'s count
    of its non-test flights of lowest calibration hash, and that hash's threshold; a route with a threshold puts
    a non-test flight in calibration iff its calibration hash ≤ the threshold. A flight of ``previous`` (an
    earlier split with the same seed and both rules, given with its calibration ``thresholds``) keeps its label.
    Test flights are never touched. Returns the table and the calibration thresholds.
    """
    known = _check_previous(previous, thresholds)
    thresholds = dict(thresholds or {})
    parts = [table.iloc[:0]]
    for route, group in table.groupby("route", sort=True):
        group = group.copy()
        pool = (group["split"] != TEST).to_numpy()
        c = flight_hash_unit(group["flight_id"].to_numpy(dtype=str), seed, CALIBRATION_SALT)
        if route not in thresholds and route in test_thresholds:
            n_cal = rule.size(len(group), int((~pool).sum()))
            if n_cal:
                thresholds[route] = float(np.sort(c[pool])[n_cal - 1])
        if route in thresholds:
            split = np.where(pool, np.where(c <= thresholds[route], CALIBRATION, TRAIN), TEST).astype(object)
            for i, fid in enumerate(group["flight_id"]):
                if fid in known:
                    split[i] = known[fid]
            group["split"] = split
        parts.append(group)
    out = pd.concat(parts, ignore_index=True).sort_values(["route", "flight_id"], ignore_index=True)
    return out[SPLIT_COLUMNS], thresholds


def _counts(table: pd.DataFrame, label: str, routes) -> dict[str, int]:
    return {r: int(((table["route"] == r) & (table["split"] == label)).sum()) for r in routes}


def update_split(
    flights: pd.DataFrame, *, seed: int, previous: pd.DataFrame | None, previous_meta: dict | None,
    holdout: HoldOut | None = None, test_size: int | None = None, calibration: CalibrationHoldOut | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Split again after new months; reuses ``previous`` only if it was made with the same seed and size rule.

    The test set reuses ``previous`` when the seed and the test rule match; the calibration set when, in
    addition, ``calibration`` (None: no calibration set) matches the sidecar's. A previous split whose test set
    is reused but whose calibration set is not (a split from before calibration existed, or of another
    calibration rule) keeps its test flights and draws the calibration set again from all its non-test flights
    as at a first split: flights that split trained on may become calibration flights (and its calibration
    flights training flights), and ``calibration_redrawn`` says so.

    Returns the table and its metadata ``{seed, holdout | test_size, thresholds, reused_previous, n_flights,
    n_test, notes, calibration, calibration_thresholds, calibration_reused_previous, calibration_redrawn,
    n_calibration, n_train, calibration_notes}``: ``n_flights``, ``n_test``, ``n_calibration`` and ``n_train``
    per route now, ``notes`` and ``calibration_notes`` per route what each rule gave it at its first split (or
    that it is too small to hold any out yet).
    """
    rule = {"holdout": holdout.to_json()} if holdout is not None else {"test_size": test_size}
    cal_rule = calibration.to_json() if calibration is not None else None
    compatible = (
        previous is not None
        and previous_meta is not None
        and previous_meta.get("seed") == seed
        and all(previous_meta.get(k) == v for k, v in rule.items())
    )
    cal_compatible = compatible and previous_meta.get("calibration") == cal_rule
    prev_thresholds = dict(previous_meta["thresholds"]) if compatible else {}
    prev_cal_thresholds = dict(previous_meta.get("calibration_thresholds", {})) if cal_compatible else {}
    base = None
    if compatible:  # the test set is reused; a calibration set that is not goes back to training before a redraw
        base = previous if cal_compatible else previous.assign(
            split=previous["split"].where(previous["split"] != CALIBRATION, TRAIN))
    table, thresholds = split_train_test(
        flights,
        seed=seed,
        holdout=holdout,
        test_size=test_size,
        previous=base,
        thresholds=prev_thresholds if compatible else None,
    )
    cal_thresholds: dict[str, float] = {}
    if calibration is not None:
        table, cal_thresholds = draw_calibration(
            table, seed=seed, rule=calibration, test_thresholds=thresholds,
            previous=previous if cal_compatible else None, thresholds=prev_cal_thresholds if cal_compatible else None)
    n_flights = {str(r): int(n) for r, n in table.groupby("route").size().items()}
    n_test, n_cal, n_train = (_counts(table, label, n_flights) for label in (TEST, CALIBRATION, TRAIN))
    notes = dict(previous_meta.get("notes", {})) if compatible else {}
    for route in n_flights:
        if holdout is not None and (route not in prev_thresholds or route not in notes):
            notes[route] = holdout.note(route, n_flights[route])
    cal_notes = dict(previous_meta.get("calibration_notes", {})) if cal_compatible else {}
    for route in n_flights:
        if calibration is not None and (route not in prev_cal_thresholds or route not in cal_notes):
            cal_notes[route] = calibration.note(route, n_flights[route], n_test[route])
    redrawn = None
    if compatible and not cal_compatible:
        before = previous_meta.get("calibration")
        had = "no calibration set" if before is None else f"the calibration rule {before}"
        if calibration is None:
            redrawn = (f"the previous split (same seed and test rule) had {had}: its test flights are kept and its "
                       f"calibration flights are training flights again; models trained on it must be trained again")
        else:
            redrawn = (f"the previous split (same seed and test rule) had {had}: its test flights are kept and the "
                       f"calibration set is drawn again from all non-test flights, so flights it trained on may now be "
                       f"calibration flights (or the reverse); models trained on it must be trained again")
    return table, {"seed": seed, **rule, "thresholds": thresholds, "reused_previous": compatible,
                   "n_flights": n_flights, "n_test": n_test, "notes": {r: notes[r] for r in n_flights if r in notes},
                   "calibration": cal_rule, "calibration_thresholds": cal_thresholds,
                   "calibration_reused_previous": cal_compatible, "calibration_redrawn": redrawn,
                   "n_calibration": n_cal, "n_train": n_train,
                   "calibration_notes": {r: cal_notes[r] for r in n_flights if r in cal_notes}}
