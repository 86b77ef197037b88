"""Feed profiles of the tiny world: each writes files the ingest reader takes, delivers the default's flights
and injects its defects at the rates ``pipeline/synth/README.md`` states; the default profile is unchanged."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from pipeline.ingest.radar import read_radar_files
from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.__main__ import main
from pipeline.synth.feeds.files import EXPORT_SCHEMA
from pipeline.synth.geo import haversine_m

PROFILES = ("tracking_export", "adsb_noisy", "merged")
FLIGHT_KINDS = ("lebl_lemd", "lemd_arrival", "lebl_other", "other_lemd", "lemd_lebl", "overflight")
DEFAULT_RADAR_DIGEST = "d40d95e1ec13074705ca46eecafb95be779129bfe9cade75dd82ccbf4a7f442a"
"""``radar_digest`` of the tiny world (seed 0) as the generator wrote it before feed profiles existed."""
LEMD = (-3.5668, 40.4936)


def radar_digest(root: Path) -> str:
    """SHA-256 of the radar files' names and decoded columns (independent of the Parquet writer's version)."""
    h = hashlib.sha256()
    for f in sorted((root / "landing" / "radar").rglob("*.parquet")):
        t = pq.read_table(f)
        h.update(f.name.encode())
        for name in t.column_names:
            a = t.column(name).to_pandas().to_numpy()
            h.update(name.encode())
            if a.dtype.kind in "fiub":
                h.update(np.ascontiguousarray(np.nan_to_num(a.astype(np.float64), nan=-1e300)).tobytes())
            else:
                h.update("\x1f".join("\x00" if v is None else str(v) for v in a).encode())
    return h.hexdigest()


@pytest.fixture(scope="module")
def worlds(tiny_root, tmp_path_factory) -> dict[str, Path]:
    out = {"default": tiny_root}
    for feed in PROFILES:
        root = tmp_path_factory.mktemp(f"feed_{feed}")
        if feed == "merged":  # one through the command line
            assert main(["--tiny", "--seed", "0", "--feed", feed, "--out", str(root)]) == 0
        else:
            generate_world(root, WorldSpec.tiny(seed=0, feed=feed))
        out[feed] = root
    return out


def _truth(root: Path) -> pd.DataFrame:
    return pd.read_parquet(root / "truth" / "flights.parquet")


def _files(root: Path) -> list[Path]:
    return sorted((root / "landing" / "radar").rglob("*.parquet"))


# ---- the default profile --------------------------------------------------------------------------------------
def test_explicit_default_profile_writes_the_same_bytes(tiny_root, tmp_path):
    assert main(["--tiny", "--seed", "0", "--feed", "default", "--out", str(tmp_path)]) == 0
    for sub in ("landing/radar", "truth"):
        mine = sorted(p.relative_to(tmp_path) for p in (tmp_path / sub).rglob("*") if p.is_file())
        theirs = sorted(p.relative_to(tiny_root) for p in (tiny_root / sub).rglob("*") if p.is_file())
        assert mine == theirs
        for rel in mine:
            assert (tmp_path / rel).read_bytes() == (tiny_root / rel).read_bytes(), rel


def test_default_radar_files_are_those_written_before_feed_profiles(tiny_root):
    assert radar_digest(tiny_root) == DEFAULT_RADAR_DIGEST


def test_unknown_feed_is_refused():
    with pytest.raises(ValueError, match="feed"):
        WorldSpec(feed="fr24")


# ---- every profile ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("feed", PROFILES)
def test_profile_files_are_read_by_the_ingest_reader(worlds, feed):
    read = read_radar_files(_files(worlds[feed]))
    layouts = {f["layout"] for f in read.files}
    assert layouts == ({"traffic"} if feed == "tracking_export" else {"opensky", "traffic"})
    assert set(read.rejections) <= {"exact_duplicate", "duplicate_time", "altitude_out_of_range"}, read.rejections
    assert read.rejections["altitude_out_of_range"] <= 0.001 * read.rows_in  # the gross altitude spikes only
    truth = _truth(worlds[feed])
    assert set(read.points["icao24"]) <= set(truth["icao24"])
    if feed == "tracking_export":
        for f in _files(worlds[feed]):
            assert pq.read_schema(f).names == EXPORT_SCHEMA.names  # no last_position, no geoaltitude
    if feed == "merged":
        assert len(read.files) == 12  # 3 days × 4 blocks of 6 h


@pytest.mark.parametrize("feed", PROFILES)
def test_profiles_deliver_the_same_flights(worlds, feed):
    base, mine = _truth(worlds["default"]), _truth(worlds[feed])
    ident = ["flight_id", "kind", "is_complete", "icao24", "callsign", "config", "runway", "first_time_s",
             "last_time_s", "departure_time_s", "arrival_time_s", "truncated"]
    fb, fm = base[base["kind"].isin(FLIGHT_KINDS)], mine[mine["kind"].isin(FLIGHT_KINDS)]
    pd.testing.assert_frame_equal(fb[ident].reset_index(drop=True), fm[ident].reset_index(drop=True))
    assert ((fm["n_rows"] > 0) == (fb["n_rows"] > 0).to_numpy()).all()
    assert (fm["feed"] == feed).all()
    # the default's parked and taxi segments are all there (the export adds taxi segments of its own)
    ground = set(base.loc[~base["kind"].isin(FLIGHT_KINDS), "flight_id"])
    assert ground <= set(mine["flight_id"])
    assert set(mine.loc[~mine["flight_id"].isin(set(base["flight_id"])), "taxi_mode"]) <= {"export"}
    traj = "truth/trajectories/2016-04.parquet"
    assert (worlds[feed] / traj).read_bytes() == (worlds["default"] / traj).read_bytes()


# ---- tracking_export -----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def export(worlds):
    root = worlds["tracking_export"]
    x = pd.concat([pd.read_parquet(f) for f in _files(root)], ignore_index=True)
    x["t"] = x["timestamp"].astype("int64") / 1000.0
    return x.sort_values(["icao24", "t"], kind="stable", ignore_index=True), _truth(root)


def _steps(g: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intervals (s), implied speeds (m/s) and the altitude (ft) at the end of each step of one aircraft's rows."""
    dt = np.diff(g["t"].to_numpy())
    d = haversine_m(g["longitude"].to_numpy()[:-1], g["latitude"].to_numpy()[:-1], g["longitude"].to_numpy()[1:],
                    g["latitude"].to_numpy()[1:])
    return dt, d / dt, g["altitude"].to_numpy()[1:]


def test_tracking_export_samples_every_20_to_60_s_with_irregular_intervals(export):
    x, truth = export
    flights = truth[truth["kind"].isin(FLIGHT_KINDS) & (truth["n_rows"] > 0)]
    assert flights["feed_interval_s"].between(20.0, 60.0).all()
    assert (flights["sensor"] == "tracking").all()
    irregular, total, medians = 0, 0, []
    for _, f in flights[flights["is_complete"]].iterrows():
        g = x[(x["icao24"] == f["icao24"]) & ~x["onground"] & x["t"].between(f["first_time_s"], f["arrival_time_s"])]
        dt = np.diff(g["t"].to_numpy())
        medians.append(np.median(dt) / f["feed_interval_s"])
        irregular += int((dt > 1.15 * f["feed_interval_s"] + 1.0).sum())
        total += dt.size
    assert 0.85 < np.median(medians) < 1.15
    assert 0.08 < irregular / total < 0.3  # 15 % of intervals irregular (30–200 s), some inside the base's spread


def test_tracking_export_jittered_timestamps_imply_450_to_800_mps_at_cruise(export):
    x, truth = export
    comp = truth[truth["is_complete"]]
    assert comp["n_jittered"].between(3, 6).all()
    assert comp["jitter_max_s"].between(5.0, 45.0).all()
    fast = []
    for _, f in comp.iterrows():
        g = x[(x["icao24"] == f["icao24"]) & ~x["onground"] & x["t"].between(f["first_time_s"], f["arrival_time_s"])]
        _, v, alt = _steps(g)
        cruise = v[alt > 20000.0]
        fast.append(cruise.max())
        assert np.sort(cruise)[-1] < 1000.0
        assert np.mean(cruise > 450.0) < 0.25  # a handful of points, not the flight
    assert np.mean(np.array(fast) > 450.0) > 0.8
    assert np.median(fast) < 800.0


def test_tracking_export_landing_ends_before_touchdown_and_ground_rows_follow_minutes_later(export):
    x, truth = export
    comp = truth[truth["is_complete"]]
    lead = comp["last_airborne_to_touchdown_s"]
    assert lead.between(0.0, 65.0).all() and lead.median() < 40.0  # one sample (≤ 60 s), a sample on the runway aside
    followed = 0
    for _, f in comp.iterrows():
        g = x[x["icao24"] == f["icao24"]]
        air = g[~g["onground"] & g["t"].between(f["first_time_s"], f["arrival_time_s"] + 60.0)]
        assert f["arrival_time_s"] - 66.0 <= air["t"].max() <= f["arrival_time_s"] + 1.0
        after = g[g["t"].between(f["arrival_time_s"], f["arrival_time_s"] + 1800.0)]
        assert after["onground"].all()  # nothing airborne after touchdown
        if len(after):
            assert after["t"].min() >= f["arrival_time_s"] + 119.0  # minutes later
            dist = haversine_m(after["longitude"], after["latitude"], *LEMD)
            assert (dist < 6000.0).all()
            followed += 1
    assert 0.5 <= followed / len(comp) <= 0.9  # 70 % of the landings


# ---- adsb_noisy ------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def adsb(worlds):
    root = worlds["adsb_noisy"]
    read = read_radar_files(_files(root))
    tracks = pd.read_parquet(root / "truth" / "trajectories" / "2016-04.parquet")
    return read.points, _truth(root), tracks


def test_adsb_noisy_is_1hz_adsb_for_every_flight(adsb):
    pts, truth, _ = adsb
    flights = truth[truth["kind"].isin(FLIGHT_KINDS) & (truth["n_rows"] > 0)]
    assert (flights["sensor"] == "adsb").all()
    dt = np.concatenate([np.diff(np.unique(np.round(g["time_s"].to_numpy()))) for _, g in pts.groupby("icao24")])
    dt = dt[dt < 60]
    assert np.mean(dt <= 2) > 0.98


def _off_truth(pts, truth, tracks, flight) -> tuple[np.ndarray, int]:
    """Distances (m) of a flight's airborne points to the truth at their time, and how many points are isolated
    jumps (more than 1.5 km from both neighbours, which lie within 1 km of each other)."""
    tr = tracks[tracks["flight_id"] == flight["flight_id"]]
    g = pts[(pts["icao24"] == flight["icao24"]) & ~pts["on_ground"]
            & pts["time_s"].between(flight["first_time_s"], flight["last_time_s"])]
    t = g["time_s"].to_numpy()
    off = haversine_m(g["lon_deg"], g["lat_deg"], np.interp(t, tr["time_s"], tr["lon_deg"]),
                      np.interp(t, tr["time_s"], tr["lat_deg"]))
    lon, lat = g["lon_deg"].to_numpy(), g["lat_deg"].to_numpy()
    step = np.asarray(haversine_m(lon[:-1], lat[:-1], lon[1:], lat[1:]))
    across = np.asarray(haversine_m(lon[:-2], lat[:-2], lon[2:], lat[2:]))
    return np.asarray(off), int(((step[:-1] > 1500.0) & (step[1:] > 1500.0) & (across < 1000.0)).sum())


def test_adsb_noisy_position_jumps_and_time_shifted_stretches(adsb):
    pts, truth, tracks = adsb
    flights = truth[truth["kind"].isin(FLIGHT_KINDS) & (truth["n_rows"] > 0)]
    assert 1.0 < flights["n_jumps"].mean() < 2.1  # 1.5 per flight (Poisson)
    shifted = flights[flights["shifted_s"] > 0]
    assert 0.12 < len(shifted) / len(flights) < 0.4  # 25 % of the flights
    assert shifted["shifted_s"].between(20.0, 240.0).all() and shifted["shift_s"].abs().between(5.0, 60.0).all()
    seen_jumps = 0
    for _, f in flights.iterrows():
        off, jumps = _off_truth(pts, truth, tracks, f)
        seen_jumps += jumps
        far = int((off > 250.0).sum())
        if f["shifted_s"] > 0:
            assert far >= 0.5 * f["shifted_s"], f["flight_id"]  # the stretch's rows are off their own time
        else:
            assert far <= f["n_jumps"] + 5, f["flight_id"]
    assert 0.8 * flights["n_jumps"].sum() <= seen_jumps <= flights["n_jumps"].sum()


def test_adsb_noisy_altitude_spikes(adsb):
    _, truth, _ = adsb
    flights = truth[truth["kind"].isin(FLIGHT_KINDS) & (truth["n_rows"] > 0)]
    assert 1.4 < flights["n_spikes"].mean() < 2.7  # 0.5 of the default + 1.5 more per flight


# ---- merged ---------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def merged(worlds):
    root = worlds["merged"]
    parts = []
    for k, f in enumerate(_files(root)):
        t = pd.read_parquet(f)
        if "timestamp" in t:  # the traffic-layout day
            t = pd.DataFrame({"time": t["timestamp"].astype("int64") // 1000, "icao24": t["icao24"],
                              "lat": t["latitude"], "lon": t["longitude"],
                              "lastposupdate": t["last_position"].astype("int64") / 1000.0})
        parts.append(t[["time", "icao24", "lat", "lon", "lastposupdate"]].assign(file=k, row=np.arange(len(t))))
    return pd.concat(parts, ignore_index=True), _truth(root)


def test_merged_second_receiver_copies(merged, worlds):
    rows, truth = merged
    flights = truth[truth["kind"].isin(FLIGHT_KINDS) & (truth["n_rows"] > 0)]
    copied = flights["n_copies"] + flights["n_near_copies"]
    assert 0.65 < (copied > 0).mean() < 0.92  # 80 % of the flights heard by the second receiver
    assert 0.4 < flights["n_copies"].sum() / copied.sum() < 0.6  # half identical, half near-identical
    default_rows = sum(pq.read_metadata(f).num_rows for f in _files(worlds["default"]))
    assert abs(len(rows) - default_rows - copied.sum()) <= 0.01 * copied.sum()
    exact = rows.duplicated(["time", "icao24", "lat", "lon", "lastposupdate"]).sum()
    assert exact >= 0.97 * flights["n_copies"].sum()
    # near-identical copies: the same aircraft within 2 s (position time) and 200 m of another row
    r = rows.drop_duplicates(["time", "icao24", "lat", "lon", "lastposupdate"]).sort_values(["icao24", "lastposupdate"])
    close = (r["icao24"].to_numpy()[1:] == r["icao24"].to_numpy()[:-1]) & (np.diff(r["lastposupdate"].to_numpy()) < 0.5)
    assert close.sum() >= 0.3 * flights["n_near_copies"].sum()


def test_merged_rows_out_of_order_and_flights_split_across_files(merged):
    rows, truth = merged
    flights = truth[truth["kind"].isin(FLIGHT_KINDS) & (truth["n_rows"] > 0)]
    back = rows.sort_values(["file", "row"]).groupby(["file", "icao24"])["time"].apply(
        lambda s: bool((np.diff(s.to_numpy()) < 0).any()))
    assert back.groupby("icao24").any().mean() > 0.5  # most aircraft have rows out of time order in a file
    split = flights[flights["n_files"] >= 2]
    assert len(split) >= 3
    for _, f in split.iterrows():
        mine = rows[(rows["icao24"] == f["icao24"]) & rows["time"].between(f["first_time_s"], f["last_time_s"] + 60)]
        assert mine["file"].nunique() >= 2, f["flight_id"]


# ---- the cross-profile measures --------------------------------------------------------------------------------
def test_lateral_distance_is_to_the_other_polyline_not_its_nearest_point():
    from pipeline.synth.feed_score import lateral_distance_m

    t_a = np.arange(0.0, 600.0, 5.0)
    lon_a = -3.0 + 200.0 * t_a / (111195.0 * np.cos(np.radians(40.0)))  # 200 m/s eastbound
    t_b = np.arange(-20.0, 640.0, 40.0)  # sampled 8× more sparsely, 100 m further north
    lon_b = -3.0 + 200.0 * t_b / (111195.0 * np.cos(np.radians(40.0)))
    d = lateral_distance_m(lon_a, np.full(t_a.size, 40.0), t_a, lon_b, np.full(t_b.size, 40.0 + 100.0 / 111195.0), t_b)
    assert d.size == t_a.size and np.allclose(d, 100.0, atol=1.0)
    # only the points inside the other's time span count
    assert lateral_distance_m(lon_a, np.full(t_a.size, 40.0), t_a, lon_b[:3], np.full(3, 40.0), t_b[:3]).size == 13


def test_step_rates_are_speed_and_climb_between_consecutive_points():
    from pipeline.synth.feed_score import step_rates

    t = np.arange(0.0, 100.0, 5.0)
    traj = pd.DataFrame({"flight_id": "f", "time_s": t, "lat_deg": 40.0 + 150.0 * t / 111195.0, "lon_deg": -3.0,
                         "alt_m": 1000.0 + 10.0 * t})
    r = step_rates(traj).set_index("flight_id")
    assert abs(r.loc["f", "max_step_mps"] - 150.0) < 1.0 and abs(r.loc["f", "max_vrate_mps"] - 10.0) < 1e-9
