"""The held-out test set: exact size at first, stable when months are added, seed-dependent."""

import pandas as pd
import pytest

from pipeline.cluster.split import HoldOut, SplitError, flight_hash_unit, split_train_test, update_split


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


# ---- the held-out rule: a fraction of the route with a floor and a cap ------------------------------------------
PAPER = HoldOut(test_fraction=0.1, test_min=5, test_max=50)


def _paper_month_ids(n=528):
    """Flight ids shaped like the pipeline's (icao24-callsign-start time), one month of one route."""
    t0 = pd.Timestamp("2016-04-01", tz="UTC")
    ids = [f"3451{i:02x}-IBE{1000 + i}-{(t0 + pd.Timedelta(minutes=80 * i)):%Y%m%dT%H%M%S}" for i in range(n)]
    return pd.DataFrame({"flight_id": ids, "route": "LEBL-LEMD"})


def test_the_paper_month_keeps_exactly_its_50_test_flights_and_the_same_ones():
    from pipeline.cluster.config import ClusterConfig

    flights = _paper_month_ids()
    rule = ClusterConfig.from_preset("paper").holdout()
    assert rule == PAPER and rule.size(528) == 50
    by_rule, t_rule = split_train_test(flights, holdout=rule, seed=0)
    fixed, t_fixed = split_train_test(flights, test_size=50, seed=0)
    assert (by_rule["split"] == "test").sum() == 50
    assert by_rule.equals(fixed) and t_rule == t_fixed


def test_the_ci_preset_holds_out_its_4_flights_as_before():
    from pipeline.cluster.config import ClusterConfig

    rule = ClusterConfig.from_preset("ci").holdout()
    assert [rule.size(n) for n in (7, 8, 40, 60, 528)] == [0, 4, 4, 4, 4]
    tiny = _flights(40)  # the tiny world's 40 flights
    assert split_train_test(tiny, holdout=rule, seed=0)[0].equals(split_train_test(tiny, test_size=4, seed=0)[0])


def test_the_held_out_count_scales_with_the_route():
    sizes = {n: PAPER.size(n) for n in (9, 10, 46, 100, 104, 105, 499, 528, 6000)}
    assert sizes == {9: 0, 10: 5, 46: 5, 100: 10, 104: 10, 105: 11, 499: 50, 528: 50, 6000: 50}


def test_a_46_flight_route_holds_out_five_and_says_how():
    table, meta = update_split(_flights(46, route="ANY-LFPG"), holdout=PAPER, seed=0, previous=None,
                               previous_meta=None)
    assert (table["split"] == "test").sum() == 5 and meta["n_test"] == {"ANY-LFPG": 5}
    assert meta["notes"]["ANY-LFPG"] == ("route ANY-LFPG: 46 flights, 5 held out as test flights (10 % of 46 = 4.6; "
                                         "floor 5, cap 50)")
    assert meta["holdout"] == {"test_fraction": 0.1, "test_min": 5, "test_max": 50}


def test_a_route_too_small_to_hold_any_out_trains_on_all_and_gets_a_test_set_once_it_grows():
    small, meta = update_split(_flights(9), holdout=PAPER, seed=0, previous=None, previous_meta=None)
    assert (small["split"] == "train").all() and len(small) == 9
    assert meta["n_test"] == {"LEBL-LEMD": 0} and "LEBL-LEMD" not in meta["thresholds"]
    assert meta["notes"]["LEBL-LEMD"] == (
        "route LEBL-LEMD: 9 flights, too few to hold out a test set (the floor of 5 needs at least 10 flights); "
        "all 9 are training flights: it clusters and trains, the classifier's held-out accuracy and the "
        "evaluation skip it")
    grown = pd.concat([_flights(9), _flights(91, start=9)], ignore_index=True)
    table, meta2 = update_split(grown, holdout=PAPER, seed=0, previous=small, previous_meta=meta)
    assert meta2["reused_previous"] and "LEBL-LEMD" in meta2["thresholds"]
    old = table[table["flight_id"].isin(small["flight_id"])]
    assert (old["split"] == "train").all()  # an old flight never moves
    new_test = int((table["split"] == "test").sum())
    lowest = set(pd.Series(grown["flight_id"]).iloc[flight_hash_unit(grown["flight_id"], 0).argsort()[:10]])
    assert new_test == len(lowest - set(small["flight_id"])) and 1 <= new_test <= 10
    assert meta2["notes"]["LEBL-LEMD"].startswith("route LEBL-LEMD: 100 flights, 10 held out")
    again, meta3 = update_split(grown, holdout=PAPER, seed=0, previous=table, previous_meta=meta2)
    assert again.equals(table) and meta3["thresholds"] == meta2["thresholds"]


def test_a_split_made_by_another_rule_or_a_fixed_size_is_made_again():
    first, meta = update_split(_paper_month_ids(), holdout=PAPER, seed=0, previous=None, previous_meta=None)
    same, meta_same = update_split(_paper_month_ids(), holdout=PAPER, seed=0, previous=first, previous_meta=meta)
    assert meta_same["reused_previous"] and same.equals(first)
    other = HoldOut(test_fraction=0.2, test_min=5, test_max=200)
    again, meta_other = update_split(_paper_month_ids(), holdout=other, seed=0, previous=first, previous_meta=meta)
    assert not meta_other["reused_previous"] and (again["split"] == "test").sum() == 106
    legacy = {"seed": 0, "test_size": 50, "thresholds": meta["thresholds"]}  # a sidecar of the fixed 50
    redone, meta_legacy = update_split(_paper_month_ids(), holdout=PAPER, seed=0, previous=first, previous_meta=legacy)
    assert not meta_legacy["reused_previous"] and redone.equals(first)  # made again: the same 50 flights


def test_no_flight_gives_an_empty_typed_split():
    empty = pd.DataFrame({"flight_id": pd.Series(dtype=object), "route": pd.Series(dtype=object)})
    table, thresholds = split_train_test(empty, holdout=PAPER, seed=0)
    assert table.empty and list(table.columns) == ["flight_id", "route", "split"] and thresholds == {}
    _, meta = update_split(empty, holdout=PAPER, seed=0, previous=None, previous_meta=None)
    assert meta["n_flights"] == {} and meta["notes"] == {}


def test_exactly_one_size_rule():
    with pytest.raises(ValueError, match="exactly one of holdout"):
        split_train_test(_flights(10), seed=0)
    with pytest.raises(ValueError, match="exactly one of holdout"):
        split_train_test(_flights(10), seed=0, holdout=PAPER, test_size=3)
