"""METAR parsing against hand-checked reports, archive layouts and bad input."""

import math

import numpy as np
import pandas as pd
import pytest
from ingest_builders import metar_iem_csv

from pipeline.ingest.metar_reports import MetarFileError, parse_report, read_metar_archive, read_month_metar

APR_1 = pd.Timestamp("2016-04-01 12:00", tz="UTC").timestamp()


@pytest.mark.parametrize("raw, expected", [
    # VRB: no direction, flagged; no gust group: NaN (0 only in the destination features); CAVOK: 10 km.
    ("LEMD 011200Z VRB02KT CAVOK 15/05 Q1021 NOSIG",
     dict(wind_dir_deg=math.nan, wind_is_vrb=True, wind_speed_kt=2.0, gust_kt=math.nan, visibility_mi=6.21,
          altimeter_inhg=30.15, temp_c=15.0, dewpt_c=5.0, ceiling_ft=math.nan)),
    # Gusts, variable sector, 9999, negative temperatures, BKN ceiling, Ogimet's trailing '='.
    ("METAR LEMD 011230Z 22015G28KT 170V280 9999 FEW040 BKN080 M02/M05 Q0998 NOSIG=",
     dict(wind_dir_deg=220.0, wind_is_vrb=False, wind_speed_kt=15.0, gust_kt=28.0, visibility_mi=6.21,
          altimeter_inhg=29.47, temp_c=-2.0, dewpt_c=-5.0, ceiling_ft=8000.0)),
    # US style: statute miles and an A-group altimeter.
    ("KJFK 011251Z 31012KT 10SM BKN050 OVC250 08/M03 A3012 RMK AO2",
     dict(wind_dir_deg=310.0, wind_is_vrb=False, wind_speed_kt=12.0, gust_kt=math.nan, visibility_mi=10.0,
          altimeter_inhg=30.12, temp_c=8.0, dewpt_c=-3.0, ceiling_ft=5000.0)),
    # Wind in m/s, 4000 m visibility, low overcast; Q1010 hPa → 29.83 inHg.
    ("LEMD 011300Z 36005MPS 4000 -RA BR OVC007 10/09 Q1010",
     dict(wind_dir_deg=360.0, wind_is_vrb=False, wind_speed_kt=pytest.approx(9.72, abs=0.01), gust_kt=math.nan,
          visibility_mi=2.49, altimeter_inhg=29.83, ceiling_ft=700.0)),
    # Calm wind; missing visibility '////' is missing, not 10 km.
    ("LEMD 011330Z 00000KT //// NSC 12/08 Q1015",
     dict(wind_dir_deg=0.0, wind_is_vrb=False, wind_speed_kt=0.0, visibility_mi=math.nan, altimeter_inhg=29.97)),
])
def test_features_match_hand_checked_reports(raw, expected):
    feats, mode = parse_report(raw, APR_1)
    assert mode == "strict"
    for key, value in expected.items():
        got = feats[key]
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(got), key
        else:
            assert got == value, key


def test_month_and_year_come_from_the_archive_valid_time():
    feats, _ = parse_report("LEMD 302330Z 18005KT CAVOK 15/05 Q1015", pd.Timestamp("2016-04-30 23:30", tz="UTC").timestamp())
    assert feats is not None
    # Day 31 does not exist in April: the report is not parsed into a guess.
    feats, reason = parse_report("LEMD 311200Z 18005KT CAVOK 15/05 Q1015", APR_1)
    assert feats is None
    assert reason == "no_time_group" or reason.startswith("parser_error")


def test_strict_then_lenient_and_garbage_is_counted_never_guessed():
    feats, mode = parse_report("LEMD 011300Z 18005KT 9999 Q1010 BADGROUP", APR_1)
    assert mode == "lenient" and feats["wind_speed_kt"] == 5.0
    for junk in ("garbage text here", "", "LEMD 011300Z NIL", "12345"):
        feats, reason = parse_report(junk, APR_1)
        assert feats is None, junk


def test_iem_archive_month_filter_and_unparseable_listing(tmp_path):
    p = metar_iem_csv(tmp_path / "LEMD.csv", hours=4, extra_lines=[
        "LEMD,2016-04-01 05:00,this is not a metar", "LEMD,not-a-date,LEMD 010500Z 18005KT CAVOK 15/05 Q1015",
        "LEMD,2016-05-01 00:00,LEMD 010000Z 18005KT CAVOK 15/05 Q1015"])
    res = read_month_metar([p], "2016-04")
    assert len(res.observations) == 8
    assert res.counts["strict"] == 8 and res.counts["unparseable"] == 1 and res.counts["bad_row"] == 1
    assert {u["source"] for u in res.unparseable} == {"LEMD.csv:10", "LEMD.csv:11"}
    assert res.observations["wind_is_vrb"].sum() == 2
    assert (res.observations["parse_mode"] == "strict").all()
    may = read_month_metar([p], "2016-05")
    assert len(may.observations) == 1 and may.observations["valid_time_s"].iloc[0] == pd.Timestamp("2016-05-01", tz="UTC").timestamp()


def test_full_iem_header_and_ogimet_layouts(tmp_path):
    iem_cols = ("station,valid,tmpf,dwpf,relh,drct,sknt,p01i,alti,mslp,vsby,gust,skyc1,skyc2,skyc3,skyc4,skyl1,skyl2,"
                "skyl3,skyl4,wxcodes,ice_accretion_1hr,ice_accretion_3hr,ice_accretion_6hr,peak_wind_gust,"
                "peak_wind_drct,peak_wind_time,feel,metar,snowdepth")
    row = ["M"] * 30
    row[0], row[1], row[28] = "LEMD", "2016-04-01 12:00", "LEMD 011200Z 22015G28KT 9999 FEW040 15/05 Q1015 NOSIG"
    (tmp_path / "iem.csv").write_text(iem_cols + "\n" + ",".join(row) + "\n")
    (tmp_path / "ogimet.csv").write_text(
        "ESTACION,ANO,MES,DIA,HORA,MINUTO,PARTE\n"
        "LEMD,2016,04,01,12,30,METAR LEMD 011230Z VRB03KT CAVOK 16/05 Q1015 NOSIG=\n")
    (tmp_path / "ogimet_noheader.csv").write_text("LEMD,2016,04,01,13,00,METAR LEMD 011300Z 24010KT CAVOK 16/05 Q1014=\n")
    res = read_month_metar([tmp_path / n for n in ("iem.csv", "ogimet.csv", "ogimet_noheader.csv")], "2016-04")
    obs = res.observations
    assert obs["wind_speed_kt"].tolist() == [15.0, 3.0, 10.0]
    assert obs["gust_kt"].iloc[0] == 28.0 and np.isnan(obs["gust_kt"].iloc[1])
    assert obs["report_type"].tolist() == ["METAR"] * 3
    assert obs["altimeter_inhg"].tolist() == [29.97, 29.97, 29.94]  # 1014 hPa = 29.943 inHg


def test_unknown_archive_layout_names_the_file(tmp_path):
    (tmp_path / "odd.csv").write_text("stn,time,report\nLEMD,2016-04-01 12:00,LEMD 011200Z ...\n")
    with pytest.raises(MetarFileError, match=r"odd\.csv: not a recognised METAR archive"):
        read_metar_archive(tmp_path / "odd.csv")
