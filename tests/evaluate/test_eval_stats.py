"""Paired bootstrap over test flights behind the report's "lower / indistinguishable" verdicts."""

import numpy as np
import pandas as pd

from pipeline.evaluate.stats import HIGHER, LOWER, TIE, comparison_table, paired_difference


def metrics_frame(diff_m: float, flight_sd_m: float = 2000.0, noise_sd_m: float = 50.0, n_flights: int = 40,
                  n_runs: int = 5, seed: int = 0) -> pd.DataFrame:
    """Two settings on the same flights: flights differ a lot (flight_sd), B = A + diff + small noise."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(2000, 2000 + flight_sd_m, n_flights)
    rows = []
    for f in range(n_flights):
        for r in range(n_runs):
            a = base[f] + rng.normal(0, noise_sd_m)
            rows.append({"setting": "A", "route": "R", "flight_id": f"f{f}", "M": 0.2, "run": r, "rmse_3d_m": a})
            rows.append({"setting": "B", "route": "R", "flight_id": f"f{f}", "M": 0.2, "run": r,
                         "rmse_3d_m": base[f] + diff_m + rng.normal(0, noise_sd_m)})
    return pd.DataFrame(rows)


def test_a_consistent_small_gain_is_detected_despite_large_flight_spread():
    m = metrics_frame(diff_m=100.0)
    r = paired_difference(m, "A", "B", 0.2)
    assert r.n_flights == 40 and r.verdict == LOWER
    assert r.ci_low < -100 * 0.8 and r.ci_high < 0 and abs(r.diff + 100) < 20
    assert paired_difference(m, "B", "A", 0.2).verdict == HIGHER


def test_no_difference_is_indistinguishable_and_the_result_is_seeded():
    m = metrics_frame(diff_m=0.0, noise_sd_m=300.0)
    r = paired_difference(m, "A", "B", 0.2)
    assert r.verdict == TIE and r.ci_low < 0 < r.ci_high
    assert paired_difference(m, "A", "B", 0.2) == r


def test_only_shared_flights_are_paired_and_missing_settings_are_skipped():
    m = metrics_frame(diff_m=100.0)
    m = m[~((m["setting"] == "B") & m["flight_id"].isin(["f0", "f1"]))]
    assert paired_difference(m, "A", "B", 0.2).n_flights == 38
    assert paired_difference(m, "A", "B", 0.5) is None
    t = comparison_table(m, [("A", "B"), ("A", "Z")])
    assert list(t["a"]) == ["A"] and t["verdict"].iloc[0] == LOWER
