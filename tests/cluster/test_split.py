"""The held-out test and calibration sets: exact size at first, stable when months are added, seed-dependent."""

import numpy as np
import pandas as pd
import pytest

from pipeline.cluster.split import (
    CalibrationHoldOut,
    HoldOut,
    SplitError,
    flight_hash_unit,
    split_train_test,
    update_split,
)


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


# ---- calibration flights: carved from the non-test flights by an independent hash -------------------------------
CAL = CalibrationHoldOut(calibration_fraction=0.1, calibration_min=5, calibration_max=50)


def _labels(table, label):
    return set(table.loc[table["split"] == label, "flight_id"])


def _routes_of_every_size():
    sizes = {"R-009": 9, "R-019": 19, "R-020": 20, "R-046": 46, "R-300": 300}
    return pd.concat([_flights(n, route=r) for r, n in sizes.items()] + [_paper_month_ids()], ignore_index=True)


def test_the_test_set_is_the_same_with_and_without_calibration():
    flights = _routes_of_every_size()
    plain, meta_plain = update_split(flights, holdout=PAPER, seed=0, previous=None, previous_meta=None)
    with_cal, meta = update_split(flights, holdout=PAPER, calibration=CAL, seed=0, previous=None, previous_meta=None)
    assert _labels(with_cal, "test") == _labels(plain, "test")
    assert meta["thresholds"] == meta_plain["thresholds"] and meta["n_test"] == meta_plain["n_test"]
    assert meta["notes"] == meta_plain["notes"]
    assert _labels(with_cal, "calibration") and not _labels(with_cal, "calibration") & _labels(with_cal, "test")
    assert _labels(with_cal, "train") | _labels(with_cal, "calibration") == _labels(plain, "train")
    assert set(with_cal["split"]) == {"train", "calibration", "test"} and set(plain["split"]) == {"train", "test"}
    assert meta_plain["calibration"] is None and meta_plain["n_calibration"] == dict.fromkeys(meta["n_flights"], 0)
    # the paper month: 50 test flights as before, 50 calibration flights from the other 478, 428 to train on
    paper = {k: meta[k]["LEBL-LEMD"] for k in ("n_flights", "n_test", "n_calibration", "n_train")}
    assert paper == {"n_flights": 528, "n_test": 50, "n_calibration": 50, "n_train": 428}
    assert meta["calibration"] == {"calibration_fraction": 0.1, "calibration_min": 5, "calibration_max": 50}


def test_calibration_flights_are_the_lowest_salted_hashes_of_the_non_test_flights():
    flights = _paper_month_ids()
    table, meta = update_split(flights, holdout=PAPER, calibration=CAL, seed=0, previous=None, previous_meta=None)
    ids = flights["flight_id"].to_numpy(dtype=str)
    u, c = flight_hash_unit(ids, 0), flight_hash_unit(ids, 0, salt="calibration")
    assert not (u == c).any()  # an independent draw, not the test hash again
    by_u = ids[u.argsort()]
    assert _labels(table, "test") == set(by_u[:50])
    pool = [i for i in ids[c.argsort()] if i not in set(by_u[:50])]
    assert _labels(table, "calibration") == set(pool[:50])
    assert meta["calibration_thresholds"]["LEBL-LEMD"] == pytest.approx(float(np.sort(c[~np.isin(ids, by_u[:50])])[49]))
    assert meta["calibration_notes"]["LEBL-LEMD"] == (
        "route LEBL-LEMD: 528 flights, 50 of its 478 non-test flights held out as calibration flights (10 % of 528 "
        "= 52.8; floor 5, cap 50); 428 training flights")
    other_seed, _ = update_split(flights, holdout=PAPER, calibration=CAL, seed=1, previous=None, previous_meta=None)
    assert _labels(other_seed, "calibration") != _labels(table, "calibration")


def test_adding_a_month_never_moves_an_old_flight_in_or_out_of_calibration():
    first, meta = update_split(_flights(300), holdout=PAPER, calibration=CAL, seed=0, previous=None,
                               previous_meta=None)
    assert meta["n_test"] == {"LEBL-LEMD": 30} and meta["n_calibration"] == {"LEBL-LEMD": 30}
    grown = pd.concat([_flights(300), _flights(300, start=300)], ignore_index=True)
    table, meta2 = update_split(grown, holdout=PAPER, calibration=CAL, seed=0, previous=first, previous_meta=meta)
    assert meta2["reused_previous"] and meta2["calibration_reused_previous"] and meta2["calibration_redrawn"] is None
    merged = first.merge(table, on="flight_id", suffixes=("_old", "_new"))
    assert len(merged) == 300 and (merged["split_old"] == merged["split_new"]).all()
    assert meta2["thresholds"] == meta["thresholds"]
    assert meta2["calibration_thresholds"] == meta["calibration_thresholds"]
    new = table[~table["flight_id"].isin(first["flight_id"])]
    ids = new["flight_id"].to_numpy(dtype=str)
    u, c = flight_hash_unit(ids, 0), flight_hash_unit(ids, 0, salt="calibration")
    expected = np.where(u <= meta["thresholds"]["LEBL-LEMD"], "test",
                        np.where(c <= meta["calibration_thresholds"]["LEBL-LEMD"], "calibration", "train"))
    assert (new["split"].to_numpy() == expected).all()
    n_new_cal = int((new["split"] == "calibration").sum())
    assert 12 <= n_new_cal <= 50  # the new month is held out at about the same rate (30 of 270 non-test flights)
    assert meta2["calibration_notes"] == meta["calibration_notes"]  # what the rule gave at the first split
    again, meta3 = update_split(grown, holdout=PAPER, calibration=CAL, seed=0, previous=table, previous_meta=meta2)
    assert again.equals(table) and meta3["calibration_thresholds"] == meta2["calibration_thresholds"]


def test_the_calibration_count_scales_with_the_route_and_small_routes_hold_none_out():
    sizes = {n: (PAPER.size(n), CAL.size(n, PAPER.size(n))) for n in (9, 10, 19, 20, 46, 100, 528, 6000)}
    assert sizes == {9: (0, 0), 10: (5, 0), 19: (5, 0), 20: (5, 5), 46: (5, 5), 100: (10, 10), 528: (50, 50),
                     6000: (50, 50)}
    table, meta = update_split(_routes_of_every_size(), holdout=PAPER, calibration=CAL, seed=0, previous=None,
                               previous_meta=None)
    assert meta["n_calibration"] == {"LEBL-LEMD": 50, "R-009": 0, "R-019": 0, "R-020": 5, "R-046": 5, "R-300": 30}
    assert meta["n_train"]["R-019"] == 14 and meta["n_train"]["R-009"] == 9 and meta["n_train"]["R-020"] == 10
    assert set(meta["calibration_thresholds"]) == {"LEBL-LEMD", "R-020", "R-046", "R-300"}
    assert meta["calibration_notes"]["R-019"] == (
        "route R-019: 19 flights, 5 of them test flights, too few to hold out calibration flights (5 would leave 9 "
        "training flights, fewer than twice 5); all 14 non-test flights are training flights and the forecast uses "
        "its default (prior) post-processing constants on it")
    assert meta["calibration_notes"]["R-009"] == (
        "route R-009: 9 flights, no test set, so no calibration flights either; all 9 are training flights and the "
        "forecast uses its default (prior) post-processing constants on it")
    assert not _labels(table[table["route"].isin(["R-009", "R-019"])], "calibration")


def test_a_route_too_small_to_calibrate_gets_calibration_flights_from_its_new_months_only():
    small, meta = update_split(_flights(19), holdout=PAPER, calibration=CAL, seed=0, previous=None, previous_meta=None)
    assert meta["n_test"] == {"LEBL-LEMD": 5} and meta["n_calibration"] == {"LEBL-LEMD": 0}
    grown = pd.concat([_flights(19), _flights(81, start=19)], ignore_index=True)
    table, meta2 = update_split(grown, holdout=PAPER, calibration=CAL, seed=0, previous=small, previous_meta=meta)
    assert meta2["calibration_reused_previous"] and "LEBL-LEMD" in meta2["calibration_thresholds"]
    old = table.merge(small, on="flight_id", suffixes=("", "_old"))
    assert (old["split"] == old["split_old"]).all()  # the 14 training flights stay training flights
    assert 1 <= meta2["n_calibration"]["LEBL-LEMD"] <= 10
    assert _labels(table, "calibration") <= set(grown["flight_id"]) - set(small["flight_id"])
    n_test = meta2["n_test"]["LEBL-LEMD"]  # the test threshold of the 19 flights holds out 5/19 of the new ones
    assert meta2["calibration_notes"]["LEBL-LEMD"].startswith(
        f"route LEBL-LEMD: 100 flights, 10 of its {100 - n_test} non-test flights held out as calibration flights")


def test_an_old_split_without_calibration_keeps_its_test_set_and_draws_calibration_from_its_training_flights():
    april = _flights(200)
    old, meta = update_split(april, holdout=PAPER, seed=0, previous=None, previous_meta=None)
    legacy = {k: v for k, v in meta.items()  # a sidecar written before calibration existed
              if not k.startswith("calibration") and k not in ("n_calibration", "n_train")}
    grown = pd.concat([april, _flights(400, start=200)], ignore_index=True)
    table, meta2 = update_split(grown, holdout=PAPER, calibration=CAL, seed=0, previous=old, previous_meta=legacy)
    assert meta2["reused_previous"] and not meta2["calibration_reused_previous"]
    assert "had no calibration set" in meta2["calibration_redrawn"] and "trained again" in meta2["calibration_redrawn"]
    old_test = _labels(old, "test")
    assert _labels(table, "test") & set(april["flight_id"]) == old_test  # no old flight enters or leaves test
    assert meta2["thresholds"] == meta["thresholds"]
    fresh, _ = update_split(grown, holdout=PAPER, seed=0, previous=None, previous_meta=None)
    assert _labels(fresh, "test") != _labels(table, "test")  # a fresh split of all months would move the test set
    # calibration as at a first split: the 50 lowest salted hashes of every non-test flight, old months included
    pool = table.loc[table["split"] != "test", "flight_id"].to_numpy(dtype=str)
    c = flight_hash_unit(pool, 0, salt="calibration")
    assert _labels(table, "calibration") == set(pool[c.argsort()[:50]])
    assert _labels(table, "calibration") & set(april["flight_id"])  # old training flights moved, as it says
    # a sidecar made with another calibration rule: the test set is kept, the calibration set drawn again
    other = CalibrationHoldOut(calibration_fraction=0.2, calibration_min=5, calibration_max=100)
    again, meta3 = update_split(grown, holdout=PAPER, calibration=other, seed=0, previous=table, previous_meta=meta2)
    assert meta3["reused_previous"] and not meta3["calibration_reused_previous"]
    assert _labels(again, "test") == _labels(table, "test") and meta3["n_calibration"] == {"LEBL-LEMD": 100}
    assert "calibration_fraction" in meta3["calibration_redrawn"]
    # calibration turned off: the calibration flights train again, the test set is kept
    off, meta4 = update_split(grown, holdout=PAPER, seed=0, previous=table, previous_meta=meta2)
    assert _labels(off, "test") == _labels(table, "test") and not _labels(off, "calibration")
    assert meta4["calibration"] is None and "training flights again" in meta4["calibration_redrawn"]


def test_the_calibration_rule_in_the_presets():
    from pipeline.cluster.config import ClusterConfig

    assert ClusterConfig.from_preset("paper").calibration() == CAL
    ci = ClusterConfig.from_preset("ci")
    rule, test = ci.calibration(), ci.holdout()
    assert [rule.size(n, test.size(n)) for n in (7, 8, 15, 16, 40, 528)] == [0, 0, 0, 4, 4, 4]
    assert ClusterConfig(calibration_fraction=0).calibration() is None
    assert CAL.describe() == (
        "10 % of a route's flights at its first calibration split, drawn from its non-test flights, at least 5 and "
        "at most 50; none when fewer than twice the calibration count would remain for training or when the route "
        "has no test set")


def test_a_previous_split_with_an_unknown_label_is_refused():
    first, meta = update_split(_flights(40), holdout=PAPER, seed=0, previous=None, previous_meta=None)
    with pytest.raises(SplitError, match=r"previous split has labels \['validation'\]"):
        update_split(_flights(40), holdout=PAPER, seed=0, previous=first.assign(split="validation"),
                     previous_meta=meta)
