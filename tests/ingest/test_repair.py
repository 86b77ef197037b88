"""Point repair before judgement, and landing detection at any sampling interval (1 s to 60 s feeds)."""

import numpy as np
import pandas as pd
import pytest
from ingest_builders import T_APRIL

from pipeline.airports import airport
from pipeline.config import BoundingBox, RouteConfig
from pipeline.ingest.clean import clean_flights
from pipeline.ingest.config import IngestConfig
from pipeline.ingest.flights import select_route_flights
from pipeline.ingest.geo import haversine_m
from pipeline.ingest.radar import OPENSKY, to_canonical
from pipeline.ingest.repair import repair_segments
from pipeline.ingest.resample import resample_flights

LEMD = airport("LEMD")
ROUTE = RouteConfig("ANY-LEMD", None, LEMD, bbox=BoundingBox(-6.0, 1.0, 39.0, 42.5))
CFG = IngestConfig()
M_PER_DEG = 111195.0


def _offset(lon, lat, bearing_deg, dist_m):
    b = np.radians(bearing_deg)
    return (lon + dist_m * np.sin(b) / (M_PER_DEG * np.cos(np.radians(lat))), lat + dist_m * np.cos(b) / M_PER_DEG)


def arrival_truth(course_deg=322.0, *, t0=T_APRIL + 7200, taxi_s=240.0):
    """A 1 s truth of a straight-in arrival on ``course_deg`` into LEMD: 150 km descending from 9,000 m at
    200 m/s, slowing at 0.5 m/s² to 70 m/s on a 25 km 3° final to a threshold 3 km from the reference point,
    then a roll-out and a taxi on the ground for ``taxi_s`` seconds."""
    thr = _offset(LEMD.lon_deg, LEMD.lat_deg, course_deg + 180.0, 3000.0)
    d_list, v_list, d, v = [], [], 175000.0, 200.0
    while d > 0.0:
        d_list.append(d)
        v_list.append(v)
        v = max(70.0, v - 0.5) if d < 50000.0 else v
        d -= v
    d, gs = np.array(d_list), np.array(v_list)
    h_final = np.tan(np.radians(3.0)) * 25000.0
    alt = np.where(d > 25000.0, h_final + (d - 25000.0) / 150000.0 * (9000.0 - h_final),
                   np.tan(np.radians(3.0)) * d) + LEMD.elevation_m
    lon, lat = _offset(*thr, course_deg + 180.0, d)
    n_air = d.size
    roll = 70.0 * np.exp(-np.arange(1.0, taxi_s + 1.0) / 15.0) + 8.0
    lon_g, lat_g = _offset(*thr, course_deg, np.cumsum(roll))
    t = t0 + np.arange(n_air + roll.size, dtype=np.float64)
    return pd.DataFrame({
        "time": t, "lon": np.r_[lon, lon_g], "lat": np.r_[lat, lat_g],
        "baroaltitude": np.r_[alt, np.full(roll.size, np.nan)], "velocity": np.r_[gs, roll], "heading": course_deg,
        "vertrate": np.r_[np.gradient(alt), np.zeros(roll.size)],
        "onground": np.r_[np.zeros(n_air, dtype=bool), np.ones(roll.size, dtype=bool)],
    })


def sample(truth: pd.DataFrame, icao24: str, period_s: float, *, rng=None, jitter_s=0.0, first_s=0.0,
           air_tail_s=0.0, ground_after_s=None) -> pd.DataFrame:
    """Rows every ``period_s`` seconds (± ``jitter_s`` of sampling irregularity); the airborne rows stop
    ``air_tail_s`` before touchdown; ground rows resume ``ground_after_s`` after touchdown (None: all of them)."""
    t = truth["time"].to_numpy()
    ground = truth["onground"].to_numpy()
    t_td = t[np.argmax(ground)]
    rng = rng or np.random.default_rng(0)
    k = np.arange(t[0] + first_s, t[-1], period_s)
    k = np.clip(np.round(k + rng.uniform(-jitter_s, jitter_s, k.size)), t[0], t[-1])
    k = np.unique(k)
    keep = (k <= t_td - air_tail_s - 1) | (k >= t_td if ground_after_s is None else k >= t_td + ground_after_s)
    rows = truth.set_index("time").loc[k[keep]].reset_index()
    return rows.assign(icao24=icao24, callsign="IBE1    ", geoaltitude=np.nan)


def canonical(df):
    pts, reasons = to_canonical(df, OPENSKY, None, CFG)
    assert not reasons
    return pts


def select(*tracks):
    sel = select_route_flights(canonical(pd.concat(tracks, ignore_index=True)), [ROUTE], CFG)
    return sel, sel.summary.set_index("icao24")


def max_rates(sel):
    """Largest horizontal and vertical speed between consecutive 5 s points of the kept trajectories."""
    cleaned, _ = clean_flights(sel.points, CFG)
    traj = resample_flights(cleaned, {ROUTE.name: 5.0})
    same = traj["flight_id"].to_numpy()[1:] == traj["flight_id"].to_numpy()[:-1]
    d = haversine_m(traj["lon_deg"].to_numpy()[:-1], traj["lat_deg"].to_numpy()[:-1],
                    traj["lon_deg"].to_numpy()[1:], traj["lat_deg"].to_numpy()[1:])[same]
    dz = np.abs(np.diff(traj["alt_m"].to_numpy()))[same]
    return d.max() / 5.0, dz.max() / 5.0, traj


def test_clean_feeds_lose_no_point_at_any_sampling_interval():
    truth = arrival_truth()
    for i, period in enumerate((1.0, 4.5, 12.0, 30.0, 60.0)):
        pts = canonical(sample(truth, f"a0000{i}", period, jitter_s=period / 4))
        seg = np.zeros(len(pts), dtype=np.int64)
        rep = repair_segments(seg, *(pts[c].to_numpy(dtype=np.float64) for c in
                                     ("time_s", "lon_deg", "lat_deg", "alt_baro_m", "gs_mps", "track_deg")), CFG)
        assert not rep.drop.any(), (period, rep.counts())


@pytest.mark.parametrize("period_s", [1.0, 5.0, 20.0, 60.0])
def test_a_landing_is_kept_at_any_sampling_interval_in_both_directions(period_s):
    tracks = [sample(arrival_truth(c), f"b{j}{int(period_s):04d}", period_s, jitter_s=period_s / 4,
                     rng=np.random.default_rng(j)) for j, c in enumerate((322.0, 182.0))]
    sel, s = select(*tracks)
    kept = s[s["status"] == "kept"]
    assert len(kept) == 2, s[["status", "last_height_above_field_m", "final_descent_m", "final_turn_deg"]]


def test_a_coarse_feed_whose_last_airborne_point_is_a_minute_before_touchdown_still_landed():
    truth = arrival_truth(182.0)
    # 60 s export: last airborne row 55-115 s before touchdown (≈ 230-450 m up), the ground rows 4 minutes later.
    with_ground = sample(truth, "c00001", 60.0, first_s=3.0, air_tail_s=50.0, ground_after_s=200.0)
    air_only = with_ground[~with_ground["onground"]]
    sel, s = select(with_ground, air_only.assign(icao24="c00002"))
    assert s.loc["c00001", "status"] == "kept"
    assert s.loc["c00001", "last_height_above_field_m"] == pytest.approx(
        air_only["baroaltitude"].iloc[-1] - LEMD.elevation_m, abs=1.0)  # its own last altitude, not one 2 min up
    # Without the ground rows its final descent still says it landed (scaled windows: 4 points on final).
    assert s.loc["c00002", "status"] == "kept"


def test_timestamp_jitter_drops_the_jittered_points_not_the_flight():
    truth = arrival_truth(322.0)
    rows = sample(truth, "d00001", 60.0)
    rng = np.random.default_rng(3)
    bad = rng.choice(np.arange(3, len(rows) - 8), size=3, replace=False)
    rows.loc[bad, "time"] += rng.choice([-1.0, 1.0], bad.size) * rng.uniform(25.0, 40.0, bad.size)
    rows = rows.sort_values("time", ignore_index=True)
    sel, s = select(rows)
    assert s.loc["d00001", "status"] == "kept"
    assert sel.repaired_points["time_shift"] == bad.size
    assert s.loc["d00001", "repaired_points"] == bad.size
    v, vz, _ = max_rates(sel)
    assert v < 260.0 and vz < 60.0


def test_position_jumps_and_a_time_shifted_stretch_are_dropped_and_the_rest_kept():
    truth = arrival_truth(182.0)
    rows = sample(truth, "e00001", 1.0)
    air = np.flatnonzero(~rows["onground"].to_numpy())
    rng = np.random.default_rng(5)
    jumps = rng.choice(air[10:-60], size=6, replace=False)
    rows.loc[jumps, "lat"] += rng.choice([-1.0, 1.0], jumps.size) * rng.uniform(0.05, 0.5, jumps.size)
    # 90 s whose positions are those of 30 s earlier (a time-shifted stretch of the feed).
    a = air[300]
    stretch = np.arange(a, a + 90)
    rows.loc[stretch, ["lon", "lat"]] = rows.loc[stretch - 30, ["lon", "lat"]].to_numpy()
    sel, s = select(rows)
    assert s.loc["e00001", "status"] == "kept"
    assert sel.repaired_points["position_jump"] == jumps.size
    # Its first and last few seconds are close enough to the truth to stay.
    assert 80 <= sel.repaired_points["time_shift"] <= 90
    v, vz, _ = max_rates(sel)
    assert v < 260.0 and vz < 60.0


def test_merged_feed_rows_and_altitude_spikes():
    truth = arrival_truth(322.0)
    rows = sample(truth, "f00001", 5.0)
    # A second receiver's copy of a third of the rows, 0.4 s later and 30 m off; two altitude spikes.
    copy = rows.iloc[::3].copy()
    copy["time"] += 0.4
    copy["lat"] += 30.0 / M_PER_DEG
    rows.loc[[40, 120], "baroaltitude"] += [1500.0, -1200.0]
    merged = pd.concat([rows, copy]).sample(frac=1.0, random_state=0)  # out of order
    sel, s = select(merged)
    assert s.loc["f00001", "status"] == "kept"
    assert sel.repaired_points == {"altitude_spike": 2}
    v, vz, _ = max_rates(sel)
    assert v < 260.0 and vz < 60.0


def test_interleaved_copies_of_one_arrival_keep_one_consistent_chain():
    truth = arrival_truth(322.0)
    rows = sample(truth, "g00001", 5.0)
    # A second record of the same arrival, 2.5 s later and 3 km to the side, interleaved under one address.
    other = rows[~rows["onground"]].copy()
    other["time"] += 2.5
    other["lon"] += 3000.0 / (M_PER_DEG * np.cos(np.radians(other["lat"])))
    sel, s = select(pd.concat([rows, other]))
    assert s.loc["g00001", "status"] == "kept"
    assert s.loc["g00001", "repaired_points"] == len(other)
    v, vz, _ = max_rates(sel)
    assert v < 260.0 and vz < 60.0


def test_a_track_that_is_mostly_inconsistent_is_not_a_flight():
    truth = arrival_truth(322.0)
    rows = sample(truth, "h00001", 5.0)
    # Two rows in three belong to two other positions 40 km either side: no chain holds 40 % of the track.
    rows.loc[1::3, "lon"] += 0.5
    rows.loc[2::3, "lon"] -= 0.5
    sel, s = select(rows)
    assert s.loc["h00001", "status"] == "inconsistent_speed"
    n_in = s.loc["h00001", "n_points"] + s.loc["h00001", "repaired_points"]
    assert s.loc["h00001", "repaired_points"] > 0.6 * n_in
