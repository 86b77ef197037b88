"""The envelope on real ADS-B tracks (tests/data: the traffic quickstart sample, 13 aircraft around Paris): real
airliners fly within it, so their tracks come out as they went in, except across a feed glitch."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.airports import airport
from pipeline.config import BoundingBox, RouteConfig
from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.plausibility import point_violations
from pipeline.geo import GEOD
from pipeline.predict.envelope import KinematicEnvelope, fly_within

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "traffic_quickstart_paris_excerpt.parquet"
FT_M = 0.3048
GLITCHED = {"06a2b1": "a one-row altitude spike to 34,000 ft", "4400ec": "a position jump (1,060 m/s over 1 s)"}


def _airborne_5s(rows: pd.DataFrame) -> np.ndarray:
    """The longest gap-free stretch above 3,000 ft, linearly resampled to 5 s: (n, 3) lon, lat, alt_m."""
    g = rows[rows["latitude"].notna() & rows["longitude"].notna() & rows["altitude"].notna()].copy()
    g["t"] = pd.to_datetime(g["timestamp"]).astype("int64") / 1e9
    g = g.sort_values("t").drop_duplicates("t")
    up = (g["altitude"] > 3000).to_numpy() & ~g["onground"].fillna(False).to_numpy(dtype=bool)
    t = g["t"].to_numpy()
    new = np.r_[True, (np.diff(t) > 10) | (up[1:] != up[:-1])]
    seg = np.cumsum(new)
    longest = pd.Series(seg[up]).value_counts().index[0]
    s = g[up & (seg == longest)]
    grid = np.arange(s["t"].iloc[0], s["t"].iloc[-1], 5.0)
    return np.column_stack([np.interp(grid, s["t"], s[c]) for c in ("longitude", "latitude")]
                           + [np.interp(grid, s["t"], s["altitude"]) * FT_M])


def _flagged(xyz: np.ndarray) -> int:
    route = RouteConfig(name="PARIS", origin=None, destination=airport("LFPG"), bbox=BoundingBox(-10.0, 10.0, 40.0, 55.0))
    first = np.zeros(len(xyz), dtype=bool)
    first[0] = True
    v = point_violations(xyz[:, 0], xyz[:, 1], xyz[:, 2], 5.0 * np.arange(len(xyz)), first, route, EvaluationConfig())
    return int(sum(x.sum() for x in v.values()))


@pytest.fixture(scope="module")
def tracks():
    rows = pd.read_parquet(SAMPLE)
    out = {icao: _airborne_5s(g) for icao, g in rows.groupby("icao24")}
    return {k: v for k, v in out.items() if len(v) >= 100}


def test_real_airliners_fly_within_the_envelope(tracks):
    clean = {k: v for k, v in tracks.items() if k not in GLITCHED}
    assert len(clean) >= 10
    for icao, xyz in clean.items():
        assert _flagged(xyz) == 0, icao
        flown = fly_within(xyz[:1], xyz[None, 1:], 5.0, KinematicEnvelope())[0]
        _, _, dist = GEOD.inv(flown[:, 0], flown[:, 1], xyz[1:, 0], xyz[1:, 1])
        assert dist.max() < 1.0 and np.abs(flown[:, 2] - xyz[1:, 2]).max() < 1e-6, icao


@pytest.mark.parametrize("icao", sorted(GLITCHED))
def test_a_feed_glitch_is_flown_through_within_the_limits(tracks, icao):
    xyz = tracks[icao]
    assert _flagged(xyz) > 0  # the glitch itself breaks the checks
    flown = np.vstack([xyz[:1], fly_within(xyz[:1], xyz[None, 1:], 5.0, KinematicEnvelope())[0]])
    assert _flagged(flown) == 0
    _, _, dist = GEOD.inv(flown[:, 0], flown[:, 1], xyz[:, 0], xyz[:, 1])
    assert np.median(dist) < 1.0  # away from the glitch the track is the one that came in
