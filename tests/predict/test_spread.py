"""The forecast runs' timing and altitude spread about their median."""

import dataclasses

import numpy as np
import pytest

from pipeline.geo import GEOD
from pipeline.predict.spread import altitude_spread, result_spread, timing_spread


def _run(n_steps, alt_offset_m=0.0, lat_deg=40.0):
    """A run due east from (-3, lat) over 60 km in ``n_steps`` steps, descending 3 km, its start first."""
    d = np.linspace(0.0, 60_000.0, n_steps + 1)
    lon, lat, _ = GEOD.fwd(np.full(n_steps + 1, -3.0), np.full(n_steps + 1, lat_deg), np.full(n_steps + 1, 90.0), d)
    alt = np.linspace(9000.0, 6000.0, n_steps + 1) + alt_offset_m * np.minimum(np.arange(n_steps + 1), 1)
    return np.column_stack([lon, lat, alt])


def test_timing_spread_widens_the_steps_about_their_median_and_keeps_each_path():
    runs = [_run(n) for n in (40, 50, 60)]
    out = timing_spread(runs, 2.0, 5.0)
    assert [len(r) - 1 for r in out] == [30, 50, 70]  # 50 ∓ 2 × 10
    for before, after in zip(runs, out, strict=True):
        np.testing.assert_array_equal(after[0], before[0])  # the start
        np.testing.assert_allclose(after[-1], before[-1], atol=1e-9)  # the arrival point
        lat_on_path = np.interp(after[:, 0], before[:, 0], before[:, 1])
        assert np.abs(after[:, 1] - lat_on_path).max() < 1e-9
    np.testing.assert_array_equal(out[1], runs[1])  # the median run is as it was
    narrow = timing_spread(runs, 0.5, 5.0)
    assert [len(r) - 1 for r in narrow] == [45, 50, 55]
    assert [len(r) - 1 for r in timing_spread([_run(2), _run(50), _run(60)], 3.0, 5.0)] == [1, 50, 80]  # ≥ 1 step
    with pytest.raises(ValueError, match="factor"):
        timing_spread(runs, 0.0, 5.0)
    with pytest.raises(ValueError, match="no runs"):
        timing_spread([], 1.5, 5.0)


def test_altitude_spread_widens_the_altitudes_about_the_median_and_keeps_positions():
    runs = [_run(40, -300.0), _run(40, 0.0), _run(40, 200.0), _run(40, 100.0)[:31]]  # the last one ends at step 30
    out = altitude_spread(runs, 1.5)
    for before, after in zip(runs, out, strict=True):
        np.testing.assert_array_equal(after[:, :2], before[:, :2])
    # up to step 30 the median of the four is halfway between the middle two, (0 + 100) / 2 = 50 m above run 1
    med = runs[1][1:31, 2] + 50.0
    np.testing.assert_allclose(out[0][1:31, 2], med + 1.5 * (-350.0), atol=1e-6)
    np.testing.assert_allclose(out[2][1:31, 2], med + 1.5 * 150.0, atol=1e-6)
    # later the ended run counts, held at its last altitude above the others: the median is between runs 1 and 2
    assert runs[3][-1, 2] > runs[2][35, 2]
    med_late = (runs[1][35, 2] + runs[2][35, 2]) / 2.0
    np.testing.assert_allclose(out[1][35, 2], med_late + 1.5 * (runs[1][35, 2] - med_late), atol=1e-6)
    np.testing.assert_allclose(out[0][0], runs[0][0])  # the common start has no spread
    np.testing.assert_array_equal(altitude_spread(runs, 1.0)[3], runs[3])
    with pytest.raises(ValueError, match="factor"):
        altitude_spread(runs, -1.0)


@dataclasses.dataclass
class _Result:
    positions: np.ndarray
    lengths: np.ndarray


def test_result_spread_spreads_each_start_on_its_own():
    starts = [[_run(40), _run(50), _run(60)], [_run(20, lat_deg=41.0), _run(20, 300.0, 41.0), _run(30, lat_deg=41.0)]]
    runs = [r for s in starts for r in s]
    width = max(len(r) for r in runs)
    pos = np.full((len(runs), width, 3), np.nan)
    for i, r in enumerate(runs):
        pos[i, :len(r)] = r
    res = result_spread(_Result(pos, np.array([len(r) for r in runs])), 3, 2.0, 1.5, 5.0)
    assert (res.lengths - 1).tolist() == [30, 50, 70, 20, 20, 40]  # the second start's median is 20 steps
    for i, want in enumerate(altitude_spread(timing_spread(starts[0], 2.0, 5.0), 1.5)):
        np.testing.assert_allclose(res.positions[i, :res.lengths[i]], want)
    with pytest.raises(ValueError, match="whole starts"):
        result_spread(_Result(pos, np.array([len(r) for r in runs])), 4, 2.0, 1.5, 5.0)
