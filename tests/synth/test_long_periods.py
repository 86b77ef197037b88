"""Worlds of many months: the southerly-wind episodes are placed over a whole year as over one month."""

import numpy as np
import pandas as pd
import pytest

from pipeline.synth.atmosphere import design_regimes


def _period(start: str, months: int) -> tuple[float, float]:
    t0 = pd.Timestamp(f"{start}-01", tz="UTC")
    return t0.timestamp(), (t0 + pd.DateOffset(months=months)).timestamp()


@pytest.mark.parametrize("months,seed", [(1, 0), (12, 0), (12, 5), (24, 1)])
def test_southerly_share_and_gaps_over_long_periods(months, seed):
    start_s, end_s = _period("2016-01", months)
    arrivals_s = np.sort(np.random.default_rng(seed).uniform(start_s, end_s, 528 * months))
    regimes = design_regimes(np.random.default_rng(seed + 100), start_s, end_s, arrivals_s)
    south = regimes.south > 0.5
    # 15–25 % of the arrivals fall in southerly episodes, as the paper's month (§5.1: ~20 % South flow)
    share = np.interp(arrivals_s, regimes.knots_s, regimes.south) > 0.5
    assert 0.13 <= share.mean() <= 0.27
    # episodes (runs of southerly hours) are separated by at least ~12 h of northerly regime
    edges = np.flatnonzero(np.diff(south.astype(int)))
    ups, downs = edges[np.diff(south.astype(int))[edges] > 0], edges[np.diff(south.astype(int))[edges] < 0]
    gaps_h = [u - d for d in downs for u in ups[ups > d][:1]]
    assert len(ups) >= months * 3  # about one episode per five days, not one long block
    assert min(gaps_h) >= 10  # hourly knots, 2 h ramps either side of the 12 h minimum gap
