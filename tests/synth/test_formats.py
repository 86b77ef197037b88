"""The landing files read back with the real readers: pyarrow, python-metar, cfgrib/xarray."""

from __future__ import annotations

import csv
import warnings

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import xarray as xr
from metar import Metar

from pipeline.synth.metar_synth import IEM_COLUMNS
from pipeline.synth.writers import OPENSKY_SCHEMA

OPENSKY_TYPES = {"time": "int64", "icao24": "string", "lat": "double", "lon": "double", "velocity": "double",
                 "heading": "double", "vertrate": "double", "callsign": "string", "onground": "bool", "alert": "bool",
                 "spi": "bool", "squawk": "string", "baroaltitude": "double", "geoaltitude": "double",
                 "lastposupdate": "double", "lastcontact": "double", "hour": "int64"}


def test_radar_files_opensky_columns_dtypes_and_si_units(tiny_root, radar):
    files = sorted((tiny_root / "landing" / "radar" / "2016-04").glob("states_*.parquet"))
    assert len(files) == 2  # days 1 and 3; day 2 is in the traffic layout
    for f in files:
        schema = pq.read_schema(f)
        assert {n: str(schema.field(n).type) for n in schema.names} == OPENSKY_TYPES
        assert schema.names == OPENSKY_SCHEMA.names
    air = radar[~radar["onground"]]
    assert radar["callsign"].dropna().str.len().eq(8).all()  # 8 characters, right-padded
    assert radar["icao24"].str.fullmatch(r"[0-9a-f]{6}").all()
    assert 150.0 < air["velocity"].quantile(0.5) < 260.0  # m/s, not kt
    assert air["baroaltitude"].quantile(0.9) < 12500.0  # m, not ft
    assert (radar["hour"] == radar["time"] // 3600 * 3600).all()
    assert (radar["lastcontact"] >= radar["lastposupdate"]).all()
    assert (radar["lastposupdate"] <= radar["time"] + 1e-9).all()
    assert radar["lat"].between(39.0, 42.6).all() and radar["lon"].between(-5.5, 4.5).all()


def test_one_day_in_traffic_layout_ft_kt_fpm_tz_aware(tiny_root, radar):
    f = tiny_root / "landing" / "radar" / "2016-04" / "traffic_2016-04-02.parquet"
    t = pd.read_parquet(f)
    assert str(t["timestamp"].dtype) == "datetime64[ms, UTC]"
    assert {"latitude", "longitude", "groundspeed", "track", "vertical_rate", "altitude", "callsign"} <= set(t.columns)
    assert t["timestamp"].dt.strftime("%Y-%m-%d").eq("2016-04-02").all()
    air = t[~t["onground"]]
    assert 300.0 < air["groundspeed"].quantile(0.5) < 500.0  # kt
    assert 20000.0 < air["altitude"].quantile(0.9) < 41000.0  # ft
    assert (air["altitude"].dropna() % 1 == 0).all()  # rounded like traffic's format_history


def _iem_rows(tiny_root, station):
    with open(tiny_root / "landing" / "metar" / f"{station}_2016-04.csv", newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


@pytest.mark.parametrize("station", ["LEMD", "LEBL"])
def test_metar_iem_csv_header_and_parse_rates(tiny_root, station):
    from pipeline.synth.spec import WorldSpec

    header, rows = _iem_rows(tiny_root, station)
    assert header == list(IEM_COLUMNS)
    truth = pd.read_parquet(tiny_root / "truth" / "metar_reports.parquet")
    truth = truth[truth["station"] == station]
    defect = {pd.Timestamp(t, unit="s").strftime("%Y-%m-%d %H:%M"): d for t, d in zip(truth["valid_time_s"], truth["defect"], strict=False)}
    n_routine = n_ok = 0
    malformed_rejected = malformed = 0
    for r in rows:
        rec = dict(zip(header, r, strict=False))
        assert "," not in rec["metar"]
        v = pd.Timestamp(rec["valid"])
        kind = defect[rec["valid"]]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                m = Metar.Metar(rec["metar"], month=v.month, year=v.year, strict=True)
                parsed = m.time is not None and m.wind_speed is not None and m.press is not None
            except Metar.ParserError:
                parsed = False
        if kind == "malformed":
            malformed += 1
            malformed_rejected += not parsed
            continue
        if rec["metar"].startswith("SPECI"):
            continue
        n_routine += 1
        n_ok += parsed
        if parsed:
            assert abs(m.press.value("IN") - float(rec["alti"])) < 0.01
            if rec["gust"] == "M":
                assert m.wind_gust is None
    spec = WorldSpec.tiny()
    assert n_routine >= 0.98 * spec.n_days * 48 - 2  # half-hourly, minus the few missing reports
    assert n_ok / n_routine >= 0.99
    assert malformed >= 1 and malformed_rejected == malformed


def test_grib_files_open_with_cfgrib_per_level_type(tiny_root):
    from pipeline.synth.spec import WorldSpec

    files = sorted((tiny_root / "landing" / "gfs" / "2016-04").glob("gfs_4_*_*_*.grb2"))
    spec = WorldSpec.tiny()
    assert len(files) == spec.n_days * 8 + 1
    valid = []
    for f in files[:: max(1, len(files) // 6)] + [files[-1]]:
        pl = xr.open_dataset(f, engine="cfgrib", backend_kwargs={"filter_by_keys": {"typeOfLevel": "isobaricInhPa"},
                                                                   "indexpath": ""})
        sf = xr.open_dataset(f, engine="cfgrib", backend_kwargs={"filter_by_keys": {"typeOfLevel": "surface",
                                                                                     "stepType": "instant"},
                                                                   "indexpath": ""})
        assert {"t", "r", "u", "v"} <= set(pl.data_vars) and {"sp", "gust"} <= set(sf.data_vars)
        units = {k: pl[k].attrs["units"] for k in ("t", "r", "u", "v")} | {k: sf[k].attrs["units"] for k in ("sp", "gust")}
        assert units == {"t": "K", "r": "%", "u": "m s**-1", "v": "m s**-1", "sp": "Pa", "gust": "m s**-1"}
        lev = pl["isobaricInhPa"].values
        assert lev.max() >= 1000 and lev.min() <= 200
        lon = ((pl["longitude"].values + 180) % 360) - 180
        assert lon.min() <= -10 and lon.max() >= 5 and pl["latitude"].min() <= 35 and pl["latitude"].max() >= 45
        assert 180 < float(pl["t"].min()) and float(pl["t"].max()) < 320
        assert 85000 < float(sf["sp"].sel(latitude=40.5, longitude=-3.5, method="nearest")) < 97000  # Madrid ~610 m
        assert 0 <= float(pl["r"].min()) and float(pl["r"].max()) <= 100.5
        valid.append(pd.Timestamp(pl["valid_time"].values))
    names = [f.name for f in files]
    steps = sorted({n.split("_")[-1].split(".")[0] for n in names})
    assert steps == ["000", "003", "006"]
    # data every 3 h from the first day 00Z to the end of the window
    all_valid = sorted(pd.Timestamp(n[6:14] + n[15:19]) + pd.Timedelta(hours=int(n[20:23])) for n in names)
    gaps = np.diff([v.value for v in all_valid]) / 3.6e12
    assert gaps.max() <= 3.0 and all_valid[0] == pd.Timestamp("2016-04-01 00:00")
    assert all_valid[-1] == pd.Timestamp("2016-04-04 00:00")
    assert set(valid) <= set(all_valid)


def test_gfs_cycles_cover_every_month_to_the_next_00z():
    from pipeline.synth.spec import WorldSpec
    from pipeline.synth.writers import gfs_cycles

    spec = WorldSpec(start="2016-03", months=2)
    cyc = gfs_cycles(spec.start_s, spec.end_s)
    valid = sorted(r + 3600.0 * s for r, s in cyc)
    assert np.all(np.diff(valid) <= 3 * 3600.0) and valid[0] == spec.start_s and valid[-1] == spec.end_s
    six = [pd.Timestamp(r + 3600 * s, unit="s") for r, s in cyc if s == 6]
    assert six == [pd.Timestamp("2016-04-01"), pd.Timestamp("2016-05-01")]
    assert {s for _, s in cyc} == {0, 3, 6}
