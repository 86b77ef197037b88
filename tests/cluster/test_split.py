"""The held-out test set: exact size at first, stable when months are added, seed-dependent."""

import pandas as pd
import pytest

from pipeline.cluster.split import SplitError, flight_hash_unit, split_train_test, update_split


def _flights(n, route="LEBL-LEMD", start=0):
    return pd.DataFrame({"flight_id": [f"{route}-{i:05d}" for i in range(start, start + n)], "route": route})


def test_first_split_holds_out_exactly_test_size_per_route():
    flights = pd.concat([_flights(120), _flights(80, route="LEBL-LEPA")], ignore_index=True)
    table, thresholds = split_train_test(flights, test_size=50, seed=3)
    counts = table.groupby("route")["split"].value_counts().unstack()
    assert counts.loc["LEBL-LEMD", "test"] == 50 and counts.loc["LEBL-LEPA", "test"] == 50
    assert set(thresholds) == {"LEBL-LEMD", "LEBL-LEPA"}
    assert list(table.columns) == ["flight_id", "route", "split"]


def test_adding_a_month_never_moves_an_old_flight():
    old, thresholds = split_train_test(_flights(300), test_size=50, seed=0)
    grown = pd.concat([_flights(300), _flights(300, start=300)], ignore_index=True)
    new, _ = split_train_test(grown, test_size=50, seed=0, previous=old, thresholds=thresholds)
    merged = old.merge(new, on="flight_id", suffixes=("_old", "_new"))
    assert (merged["split_old"] == merged["split_new"]).all()
    n_new_test = (new["split"] == "test").sum() - 50
    assert 20 <= n_new_test <= 85  # the new month is held out at the same rate (50/300) in expectation


def test_split_is_a_function_of_seed_and_flight_id():
    a, _ = split_train_test(_flights(100), test_size=10, seed=1)
    b, _ = split_train_test(_flights(100).sample(frac=1.0, random_state=4), test_size=10, seed=1)
    c, _ = split_train_test(_flights(100), test_size=10, seed=2)
    assert a.equals(b)
    assert not a.equals(c)
    u = flight_hash_unit(["x", "y"], 0)
    assert ((0 <= u) & (u < 1)).all() and u[0] != u[1]


def test_update_split_restarts_when_seed_or_size_changes():
    first, meta = update_split(_flights(100), test_size=10, seed=0, previous=None, previous_meta=None)
    again, meta2 = update_split(_flights(100), test_size=20, seed=0, previous=first, previous_meta=meta)
    assert meta2["reused_previous"] is False and (again["split"] == "test").sum() == 20


def test_too_few_flights_and_duplicates_are_clear_errors():
    with pytest.raises(SplitError, match=r"route LEBL-LEMD: 50 flights, need more than test_size=50"):
        split_train_test(_flights(50), test_size=50, seed=0)
    dup = pd.concat([_flights(60), _flights(1)], ignore_index=True)
    with pytest.raises(SplitError, match="appears more than once"):
        split_train_test(dup, test_size=5, seed=0)
