"""Radar readers: layout detection, units, validation with counted reasons, bad files, read-only landing."""

import gzip
import hashlib

import numpy as np
import pandas as pd
import pytest
from ingest_builders import T_APRIL, lebl_lemd_track

from pipeline.ingest.config import IngestConfig
from pipeline.ingest.radar import (
    CANONICAL_COLUMNS,
    NoRadarFilesError,
    RadarFileError,
    read_radar_files,
)


def _traffic_layout(df: pd.DataFrame) -> pd.DataFrame:
    """The same points as traffic writes them: ft, kt, ft/min, datetime timestamps."""
    return pd.DataFrame({
        "timestamp": pd.to_datetime(df["time"], unit="s", utc=True), "icao24": df["icao24"],
        "callsign": df["callsign"].str.strip(), "latitude": df["lat"], "longitude": df["lon"],
        "altitude": df["baroaltitude"] / 0.3048, "groundspeed": df["velocity"] / (1852 / 3600),
        "track": df["heading"], "vertical_rate": df["vertrate"] / (0.3048 / 60), "onground": df["onground"],
    })


def test_opensky_parquet_and_traffic_csv_gz_give_the_same_canonical_points(tmp_path):
    raw = lebl_lemd_track()
    raw.to_parquet(tmp_path / "a.parquet", index=False)
    with gzip.open(tmp_path / "b.csv.gz", "wt") as fh:
        _traffic_layout(raw).to_csv(fh, index=False)
    a = read_radar_files([tmp_path / "a.parquet"])
    b = read_radar_files([tmp_path / "b.csv.gz"])
    assert tuple(a.points.columns) == CANONICAL_COLUMNS
    assert [f["layout"] for f in a.files + b.files] == ["opensky", "traffic"]
    assert len(a.points) == len(b.points) == len(raw)
    for col in ("time_s", "lat_deg", "lon_deg", "alt_baro_m", "gs_mps", "vrate_mps"):
        np.testing.assert_allclose(a.points[col], b.points[col], rtol=1e-9, atol=1e-6)
    assert a.points["callsign"].iloc[0] == "IBE1234"  # stripped of OpenSky's padding
    assert a.points["alt_geo_m"].isna().all()


def test_epoch_milliseconds_are_recognised(tmp_path):
    df = _traffic_layout(lebl_lemd_track())
    df["timestamp"] = df["timestamp"].astype("int64") // 10**6
    df.to_csv(tmp_path / "ms.csv", index=False)
    pts = read_radar_files([tmp_path / "ms.csv"]).points
    assert pts["time_s"].iloc[0] == pytest.approx(T_APRIL + 3600)


def test_rejections_are_counted_by_reason(tmp_path):
    raw = lebl_lemd_track().astype({"lat": object, "baroaltitude": object})
    raw.loc[3, "lat"] = "north"  # text in a numeric column
    raw.loc[5, "lon"] = np.nan
    raw.loc[7, "baroaltitude"] = 40000.0  # 40 km: not an aircraft
    raw.loc[9, "velocity"] = -5.0
    raw.loc[11, "icao24"] = None
    dup = raw.iloc[[20, 21]]
    raw = pd.concat([raw, dup], ignore_index=True)
    raw.to_csv(tmp_path / "bad.csv", index=False)
    read = read_radar_files([tmp_path / "bad.csv"], IngestConfig())
    assert read.rejections == {"unparseable_value": 1, "missing_position": 1, "altitude_out_of_range": 1,
                               "speed_out_of_range": 1, "missing_icao24": 1, "exact_duplicate": 2}
    assert read.rows_in == len(raw)
    assert len(read.points) == len(raw) - 7


def test_conflicting_reports_at_one_instant_keep_the_first(tmp_path):
    raw = lebl_lemd_track()
    clash = raw.iloc[[10]].assign(lat=raw["lat"].iloc[10] + 0.5)
    pd.concat([raw, clash]).to_parquet(tmp_path / "x.parquet", index=False)
    read = read_radar_files([tmp_path / "x.parquet"])
    assert read.rejections["duplicate_time"] == 1
    assert read.points["lat_deg"].iloc[10] == raw["lat"].iloc[10]


@pytest.mark.parametrize("rename", [{"lat": "latitude_deg"}, {"baroaltitude": "alt"}])
def test_misnamed_or_missing_columns_name_the_file_and_column(tmp_path, rename):
    raw = lebl_lemd_track().rename(columns=rename)
    raw.to_parquet(tmp_path / "odd.parquet", index=False)
    with pytest.raises(RadarFileError, match=rf"odd\.parquet.*missing column.*{list(rename)[0]}"):
        read_radar_files([tmp_path / "odd.parquet"])


def test_csv_missing_columns_and_garbage_files(tmp_path):
    (tmp_path / "cols.csv").write_text("time,icao24,lat\n1,abc,40\n")
    with pytest.raises(RadarFileError, match=r"cols\.csv.*missing column\(s\) \['lon', 'baroaltitude'\]"):
        read_radar_files([tmp_path / "cols.csv"])
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(RadarFileError, match=r"empty\.csv: empty"):
        read_radar_files([tmp_path / "empty.csv"])
    (tmp_path / "junk.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(RadarFileError, match=r"junk\.parquet"):
        read_radar_files([tmp_path / "junk.parquet"])


def test_a_month_without_radar_files_is_a_clear_error(tmp_path):
    with pytest.raises(NoRadarFilesError, match="no radar files .* in /some/landing/radar/2016-05"):
        read_radar_files([], where="/some/landing/radar/2016-05")


def test_reading_never_modifies_the_landing_files(tmp_path):
    raw = lebl_lemd_track()
    raw.to_parquet(tmp_path / "a.parquet", index=False)
    raw.to_csv(tmp_path / "b.csv", index=False)
    before = {p.name: (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest()) for p in tmp_path.iterdir()}
    read_radar_files(sorted(tmp_path.iterdir()))
    after = {p.name: (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest()) for p in tmp_path.iterdir()}
    assert before == after
