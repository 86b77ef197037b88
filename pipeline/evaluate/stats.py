"""Uncertainty of the setting comparisons: paired bootstrap over test flights.

The paper compares mean errors; with 50 test flights a difference of a few per cent can be noise. A
flight is the independent unit (its 20 runs share the start state and the actual future), so each
comparison pairs the two settings on the same flights, takes each flight's mean over runs, and resamples
flights with replacement. The verdict is "lower"/"higher" only when the 95 % interval of the mean
difference excludes zero, otherwise "indistinguishable".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

LOWER, HIGHER, TIE = "lower", "higher", "indistinguishable"


@dataclass(frozen=True)
class PairedDifference:
    """Mean over flights of (a − b), each flight's value being its mean over runs, with a bootstrap CI."""

    a: str
    b: str
    M: float
    column: str
    n_flights: int
    mean_a: float
    mean_b: float
    diff: float
    ci_low: float
    ci_high: float

    @property
    def verdict(self) -> str:
        """``lower`` (a below b, CI excludes 0), ``higher``, or ``indistinguishable``."""
        if self.ci_high < 0:
            return LOWER
        if self.ci_low > 0:
            return HIGHER
        return TIE

    def describe(self, unit: str = "m") -> str:
        return (f"M={self.M:g}: {self.diff:+.0f} {unit} [95 % CI {self.ci_low:+.0f}, {self.ci_high:+.0f}], "
                f"{self.n_flights} flights")


def per_flight_means(metrics: pd.DataFrame, setting: str, m: float, column: str) -> pd.Series:
    """Each (route, flight)'s mean of ``column`` over its runs, for one setting and M."""
    hit = metrics[(metrics["setting"] == setting) & np.isclose(metrics["M"], m)]
    return hit.groupby(["route", "flight_id"], observed=True)[column].mean()


def paired_difference(metrics: pd.DataFrame, a: str, b: str, m: float, column: str = "rmse_3d_m",
                      n_boot: int = 2000, seed: int = 0) -> PairedDifference | None:
    """Paired bootstrap of mean(a − b) over the flights both settings were run on; None if none are shared."""
    xa, xb = per_flight_means(metrics, a, m, column), per_flight_means(metrics, b, m, column)
    both = xa.index.intersection(xb.index)
    if len(both) == 0:
        return None
    d = (xa.loc[both] - xb.loc[both]).to_numpy(dtype=float)
    ok = np.isfinite(d)
    d = d[ok]
    if len(d) == 0:
        return None
    rng = np.random.default_rng(seed)
    boot = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return PairedDifference(a, b, float(m), column, int(len(d)), float(xa.loc[both][ok].mean()),
                            float(xb.loc[both][ok].mean()), float(d.mean()), float(lo), float(hi))


def comparison_table(metrics: pd.DataFrame, pairs: list[tuple[str, str]], column: str = "rmse_3d_m",
                     n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """One row per (a, b, M) with both means, the paired difference, its 95 % CI and the verdict."""
    rows = []
    present = set(metrics["setting"])
    for a, b in pairs:
        if a not in present or b not in present:
            continue
        for m in sorted(metrics["M"].unique()):
            r = paired_difference(metrics, a, b, m, column, n_boot, seed)
            if r is None:
                continue
            rows.append({"a": a, "b": b, "M": r.M, "n_flights": r.n_flights, "mean_a": r.mean_a,
                         "mean_b": r.mean_b, "diff_a_minus_b": r.diff, "ci95_low": r.ci_low,
                         "ci95_high": r.ci_high, "verdict": r.verdict})
    return pd.DataFrame(rows, columns=["a", "b", "M", "n_flights", "mean_a", "mean_b", "diff_a_minus_b",
                                       "ci95_low", "ci95_high", "verdict"])
