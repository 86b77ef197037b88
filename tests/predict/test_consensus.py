"""The DTW consensus of single-track forecasts."""

import numpy as np
import pytest

from pipeline.geo import GEOD
from pipeline.predict.consensus import consensus_track
from pipeline.predict.tracks import mean_track


def _line(lat0_deg, speed_mps, n, alt0=9000.0):
    lon, lat, _ = GEOD.fwd(np.full(n, -3.0), np.full(n, lat0_deg), np.full(n, 90.0), speed_mps * 5.0 * np.arange(1, n + 1))
    return np.column_stack([lon, lat, np.linspace(alt0, alt0 - 3000.0, n)])


def test_identical_members_give_the_reference():
    ref = _line(40.0, 200.0, 50)
    assert np.allclose(consensus_track(ref, [ref.copy(), ref.copy()], [0.3, 0.2], 0.5), ref, atol=1e-12)


def test_the_same_path_flown_at_another_speed_is_averaged_across_track_not_along_it():
    ref = _line(40.0, 200.0, 60)  # 60 km east at 200 m/s
    north = _line(40.009, 240.0, 50)  # ~1 km north, the same 60 km flown faster
    cons = consensus_track(ref, [north], [0.5], 0.5)
    assert cons.shape == ref.shape  # the reference's points, so its timing
    _, _, offset_m = GEOD.inv(ref[:, 0], ref[:, 1], cons[:, 0], cons[:, 1])
    assert np.median(offset_m) == pytest.approx(500.0, abs=60.0)  # halfway across the ~1 km
    assert np.allclose(cons[:, 2], ref[:, 2], atol=80.0)  # the same descent profile, aligned
    # the per-step mean at equal times is off along the track instead (the faster member is ahead)
    m = mean_track([ref, north])
    _, _, along = GEOD.inv(ref[30:40, 0], ref[30:40, 1], m[30:40, 0], m[30:40, 1])
    assert np.median(along) > 2000.0


def test_weights_must_be_a_distribution():
    ref = _line(40.0, 200.0, 10)
    with pytest.raises(ValueError, match="sum to 1"):
        consensus_track(ref, [ref], [0.6], 0.6)
    with pytest.raises(ValueError, match="weights"):
        consensus_track(ref, [ref, ref], [0.5], 0.5)
    with pytest.raises(ValueError, match="NaN"):
        consensus_track(ref, [np.full((3, 3), np.nan)], [0.5], 0.5)
