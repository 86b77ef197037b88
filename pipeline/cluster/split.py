"""Held-out test flights (paper §5.1: 50 of 528 flights), stable under new months.

Each flight gets ``u = sha256(seed:flight_id)`` mapped to [0, 1). At the first split the ``test_size``
flights of lowest ``u`` per route are the test set and the threshold ``u_max`` is remembered; later
splits keep every known flight where it was and put a new flight in test iff ``u ≤ u_max``. Adding a
month therefore never moves an old flight and the test set grows in proportion.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd

SPLIT_COLUMNS = ["flight_id", "route", "split"]


class SplitError(ValueError):
    """The flights cannot be split as configured; the message names the route."""


def flight_hash_unit(flight_ids, seed: int) -> np.ndarray:
    """Deterministic value in [0, 1) per flight id (first 8 bytes of sha256, platform-independent)."""
    out = np.empty(len(flight_ids), dtype=np.float64)
    for i, fid in enumerate(flight_ids):
        digest = hashlib.sha256(f"{seed}:{fid}".encode()).digest()
        out[i] = int.from_bytes(digest[:8], "big") / 2.0**64
    return out


def split_train_test(
    flights: pd.DataFrame,
    *,
    test_size: int,
    seed: int,
    previous: pd.DataFrame | None = None,
    thresholds: dict[str, float] | None = None,
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Split ``flights`` (columns ``flight_id, route``) into train/test per route.

    ``previous`` and ``thresholds`` come from an earlier split with the same seed and test size (both
    or neither). Returns the split table (``flight_id, route, split``, sorted) and the thresholds.
    """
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
    parts = []
    for route, group in flights.groupby("route", sort=True):
        ids = group["flight_id"].to_numpy(dtype=str)
        u = flight_hash_unit(ids, seed)
        if route not in thresholds:
            if len(ids) <= test_size:
                raise SplitError(
                    f"route {route}: {len(ids)} flights, need more than test_size={test_size} to hold out a test set"
                )
            thresholds[route] = float(np.sort(u)[test_size - 1])
        split = np.where(u <= thresholds[route], "test", "train").astype(object)
        for i, fid in enumerate(ids):
            if fid in known:
                split[i] = known[fid]
        parts.append(pd.DataFrame({"flight_id": ids, "route": route, "split": split}))
    table = pd.concat(parts, ignore_index=True).sort_values(["route", "flight_id"], ignore_index=True)
    return table[SPLIT_COLUMNS], thresholds


def update_split(
    flights: pd.DataFrame, *, test_size: int, seed: int, previous: pd.DataFrame | None, previous_meta: dict | None
) -> tuple[pd.DataFrame, dict]:
    """Split again after new months; reuses ``previous`` only if it was made with the same seed and size.

    Returns the table and its metadata ``{seed, test_size, thresholds, reused_previous}``.
    """
    compatible = (
        previous is not None
        and previous_meta is not None
        and previous_meta.get("seed") == seed
        and previous_meta.get("test_size") == test_size
    )
    table, thresholds = split_train_test(
        flights,
        test_size=test_size,
        seed=seed,
        previous=previous if compatible else None,
        thresholds=previous_meta["thresholds"] if compatible else None,
    )
    return table, {"seed": seed, "test_size": test_size, "thresholds": thresholds, "reused_previous": compatible}
