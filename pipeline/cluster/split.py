"""Held-out test flights (paper §5.1: 50 of 528 flights), stable under new months.

Each flight gets ``u = sha256(seed:flight_id)`` mapped to [0, 1). At a route's first split the ``n_test``
flights of lowest ``u`` are its test set and the threshold ``u_max`` is remembered; later splits keep every
known flight where it was and put a new flight in test iff ``u ≤ u_max``. Adding a month therefore never
moves an old flight and the test set grows in proportion.

How many flights a route holds out at its first split is :class:`HoldOut`'s rule: a fraction of the route's
flights with a floor and a cap (the paper month, 528 flights, holds out exactly 50). A route too small for the
floor holds none out: all its flights are training flights, it still clusters and trains, and it gets no
threshold yet, so a later split (with more months) applies the rule again. The stages that need test flights
(the classifier's held-out accuracy, the evaluation) skip such a route and say so.

Every partition of a route's flights lives here: a further held-out set (e.g. for calibration) is one more
rule and threshold per route in :func:`split_train_test`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

SPLIT_COLUMNS = ["flight_id", "route", "split"]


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


def flight_hash_unit(flight_ids, seed: int) -> np.ndarray:
    """Deterministic value in [0, 1) per flight id (first 8 bytes of sha256, platform-independent)."""
    out = np.empty(len(flight_ids), dtype=np.float64)
    for i, fid in enumerate(flight_ids):
        digest = hashlib.sha256(f"{seed}:{fid}".encode()).digest()
        out[i] = int.from_bytes(digest[:8], "big") / 2.0**64
    return out


def _first_split_size(route: str, n_flights: int, holdout: HoldOut | None, test_size: int | None) -> int:
    if holdout is not None:
        return holdout.size(n_flights)
    if n_flights <= test_size:
        raise SplitError(f"route {route}: {n_flights} flights, need more than test_size={test_size} to hold out a test set")
    return test_size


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
    ``thresholds`` come from an earlier split with the same seed and size rule (both or neither). Returns the
    split table (``flight_id, route, split``, sorted; empty for no flights) and the thresholds; a route that
    holds no flight out has no threshold.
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
    if (previous is None) != (thresholds is None):
        raise ValueError("pass both previous and thresholds, or neither")
    known = {} if previous is None else dict(zip(previous["flight_id"], previous["split"], strict=True))
    thresholds = dict(thresholds or {})
    parts = [pd.DataFrame({c: pd.Series(dtype=object) for c in SPLIT_COLUMNS})]
    for route, group in flights.groupby("route", sort=True):
        ids = group["flight_id"].to_numpy(dtype=str)
        u = flight_hash_unit(ids, seed)
        if route not in thresholds:
            n_test = _first_split_size(str(route), len(ids), holdout, test_size)
            if n_test:
                thresholds[route] = float(np.sort(u)[n_test - 1])
        split = (np.where(u <= thresholds[route], "test", "train") if route in thresholds
                 else np.full(len(ids), "train")).astype(object)
        for i, fid in enumerate(ids):
            if fid in known:
                split[i] = known[fid]
        parts.append(pd.DataFrame({"flight_id": ids, "route": route, "split": split}))
    table = pd.concat(parts, ignore_index=True).sort_values(["route", "flight_id"], ignore_index=True)
    return table[SPLIT_COLUMNS], thresholds


def update_split(
    flights: pd.DataFrame, *, seed: int, previous: pd.DataFrame | None, previous_meta: dict | None,
    holdout: HoldOut | None = None, test_size: int | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Split again after new months; reuses ``previous`` only if it was made with the same seed and size rule.

    Returns the table and its metadata ``{seed, holdout | test_size, thresholds, reused_previous, n_flights,
    n_test, notes}``: ``n_flights`` and ``n_test`` per route now, ``notes`` per route what the rule gave it at
    its first split (or that it is too small to hold any out yet).
    """
    rule = {"holdout": holdout.to_json()} if holdout is not None else {"test_size": test_size}
    compatible = (
        previous is not None
        and previous_meta is not None
        and previous_meta.get("seed") == seed
        and all(previous_meta.get(k) == v for k, v in rule.items())
    )
    prev_thresholds = dict(previous_meta["thresholds"]) if compatible else {}
    table, thresholds = split_train_test(
        flights,
        seed=seed,
        holdout=holdout,
        test_size=test_size,
        previous=previous if compatible else None,
        thresholds=prev_thresholds if compatible else None,
    )
    n_flights = {str(r): int(n) for r, n in table.groupby("route").size().items()}
    n_test = {r: int(((table["route"] == r) & (table["split"] == "test")).sum()) for r in n_flights}
    notes = dict(previous_meta.get("notes", {})) if compatible else {}
    for route in n_flights:
        if holdout is not None and (route not in prev_thresholds or route not in notes):
            notes[route] = holdout.note(route, n_flights[route])
    return table, {"seed": seed, **rule, "thresholds": thresholds, "reused_previous": compatible,
                   "n_flights": n_flights, "n_test": n_test, "notes": {r: notes[r] for r in n_flights if r in notes}}
