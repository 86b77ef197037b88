"""Forecast summary, GeoJSON/KML/CSV writers and weather parsing of the predict command."""

import dataclasses
import json
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod

from pipeline.predict.export import KML_NS, to_csv, to_geojson, to_kml, write_outputs
from pipeline.predict.forecast import summarise_runs
from pipeline.predict.weather import WeatherInputError, features_from_report, features_from_values

G = Geod(ellps="WGS84")


def fan_of_runs(n_runs=9, n_steps=40, seed=0):
    """Runs flying west from one start, each with its own lateral offset and length."""
    rng = np.random.default_rng(seed)
    lengths = n_steps + rng.integers(-5, 6, size=n_runs)
    pos = np.full((n_runs, lengths.max() + 1, 3), np.nan)
    offsets = np.linspace(-2000.0, 2000.0, n_runs)
    for r in range(n_runs):
        d = np.arange(lengths[r] + 1) * 1000.0
        lo, la, _ = G.fwd(np.full_like(d, 1.0), np.full_like(d, 41.0), np.full_like(d, 270.0), d)
        lo, la, _ = G.fwd(lo, la, np.full_like(d, 0.0), offsets[r] * d / d.max())
        pos[r, : lengths[r] + 1] = np.column_stack([lo, la, 9000.0 - 50.0 * np.arange(lengths[r] + 1) + offsets[r] / 10])
    return pos, lengths


def make_forecast():
    pos, lengths = fan_of_runs()
    return summarise_runs(pos, lengths, np.ones(len(lengths), bool), start_time_s=1.46e9, dt_s=5.0, route="LEBL-LEMD",
                          setting="MultPolicies", cluster_key="LEBL-LEMD-c0",
                          cluster_probabilities={"LEBL-LEMD-c0": 0.8, "LEBL-LEMD-c1": 0.2}), lengths


def test_summary_median_band_and_eta():
    fc, lengths = make_forecast()
    s = fc.steps
    assert len(s) == int(np.median(lengths)) + 1
    assert (s["alt_p10_m"] <= s["alt_m"] + 1e-9).all() and (s["alt_m"] <= s["alt_p90_m"] + 1e-9).all()
    # the fan opens to ±2 km: the 10–90 % corridor at the end spans well over a kilometre, centred
    assert s["cross_p90_m"].iloc[-1] > 800 and s["cross_p10_m"].iloc[-1] < -800
    assert s["cross_p90_m"].iloc[0] == pytest.approx(0.0, abs=1e-6)
    assert fc.eta_s["median"] == pytest.approx(1.46e9 + 5.0 * np.median(lengths))
    assert fc.eta_s["p10"] <= fc.eta_s["median"] <= fc.eta_s["p90"]
    assert fc.cluster_probability == 0.8


def test_a_handed_out_line_keeps_the_runs_own_corridor_and_band():
    """With a line (another estimator's track) the table follows the line and the ETA is its arrival, while the
    corridor's edges and the altitude band are the runs' own, about their median: where the runs are."""
    pos, lengths = fan_of_runs()
    kw = dict(start_time_s=1.46e9, dt_s=5.0, route="LEBL-LEMD", setting="MultPolicies")
    plain = summarise_runs(pos, lengths, np.ones(len(lengths), bool), **kw).steps
    n = len(plain) - 1
    lo, la, _ = G.fwd(plain["lon_deg"].to_numpy()[1:], plain["lat_deg"].to_numpy()[1:], np.full(n, 0.0),
                      np.full(n, 3000.0))
    line = np.column_stack([lo, la, plain["alt_m"].to_numpy()[1:] + 400.0])
    fc = summarise_runs(pos, lengths, np.ones(len(lengths), bool), line=line, estimator="Consensus", **kw)
    s = fc.steps
    np.testing.assert_allclose(s[["lon_deg", "lat_deg", "alt_m"]].to_numpy()[1:], line)
    edges = ["left_lon_deg", "left_lat_deg", "right_lon_deg", "right_lat_deg", "alt_p10_m", "alt_p90_m",
             "cross_p10_m", "cross_p90_m"]
    np.testing.assert_allclose(s[edges].to_numpy(), plain[edges].to_numpy())
    assert fc.eta_s["median"] == pytest.approx(1.46e9 + 5.0 * n) and fc.estimator == "Consensus"


def _check_position(c):
    assert isinstance(c, list) and len(c) in (2, 3) and all(isinstance(v, float) for v in c)
    assert -180 <= c[0] <= 180 and -90 <= c[1] <= 90


def test_geojson_follows_rfc7946_structure():
    fc, _ = make_forecast()
    doc = json.loads(json.dumps(to_geojson(fc)))
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    kinds = {}
    for f in doc["features"]:
        assert f["type"] == "Feature" and isinstance(f["properties"], dict)
        g = f["geometry"]
        kinds[f["properties"]["kind"]] = g["type"]
        if g["type"] == "Point":
            _check_position(g["coordinates"])
        elif g["type"] == "LineString":
            assert len(g["coordinates"]) >= 2
            for c in g["coordinates"]:
                _check_position(c)
        elif g["type"] == "Polygon":
            ring = g["coordinates"][0]
            assert len(ring) >= 4 and ring[0] == ring[-1]
            for c in ring:
                _check_position(c)
            x, y = np.array(ring).T
            assert 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0  # exterior ring counter-clockwise
        elif g["type"] == "MultiLineString":
            for line in g["coordinates"]:
                assert len(line) >= 2
                for c in line:
                    _check_position(c)
        else:
            pytest.fail(f"unexpected geometry {g['type']}")
    assert kinds == {"track": "LineString", "lateral_corridor_p10_p90": "Polygon",
                     "start": "Point", "predicted_arrival": "Point", "runs": "MultiLineString"}
    # the track says how the forecast was made: the runs' spread factors, its timing, what it could not do
    made = dataclasses.replace(fc, approach=True, time_spread=1.5, alt_spread=1.3, track_runs_weight=0.75,
                               notes=("the runs keep their own timing within 0–5 km of LEMD",))
    track = next(f for f in to_geojson(made)["features"] if f["properties"]["kind"] == "track")["properties"]
    assert (track["approach"], track["time_spread"], track["alt_spread"], track["track_runs_weight"]) == (
        True, 1.5, 1.3, 0.75)
    assert track["notes"] == ["the runs keep their own timing within 0–5 km of LEMD"]


def test_kml_and_csv_parse_back(tmp_path):
    fc, _ = make_forecast()
    root = ET.fromstring(to_kml(fc).split("\n", 1)[1])
    assert root.tag == f"{{{KML_NS}}}kml"
    coords = root.find(f".//{{{KML_NS}}}LineString/{{{KML_NS}}}coordinates").text.split()
    assert len(coords) == len(fc.steps) and len(coords[0].split(",")) == 3
    table = pd.read_csv(pd.io.common.StringIO(to_csv(fc)))
    assert list(table["step"]) == list(fc.steps["step"]) and table["cluster"].iloc[0] == "LEBL-LEMD-c0"
    paths = write_outputs(fc, tmp_path / "out" / "pred", plot=True)
    assert set(paths) == {"geojson", "kml", "csv", "png"}
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_weather_from_reports_and_values():
    f = features_from_report("LEMD 121200Z 19012G25KT 9999 FEW030 15/05 Q1015", 1.46e9)
    assert f == {"metar_wind_dir_deg": 190.0, "metar_wind_speed_kt": 12.0, "metar_altimeter_inhg": 29.97,
                 "metar_visibility_mi": 6.21, "metar_gust_kt": 25.0}
    vrb = features_from_report("LEMD 121200Z VRB02KT CAVOK 15/05 Q1015", 1.46e9)
    assert vrb["metar_wind_dir_deg"] == 0.0 and vrb["metar_gust_kt"] == 0.0 and vrb["metar_visibility_mi"] == 6.21
    taf = features_from_report("TAF LEMD 121100Z 1212/1318 18008KT 9999 SCT040 QNH1013 BECMG 1214/1216 27015KT", 1.46e9)
    assert taf["metar_wind_dir_deg"] == 180.0 and taf["metar_wind_speed_kt"] == 8.0
    assert features_from_values([350, 10, 30.01, 6.21, 0])["metar_altimeter_inhg"] == 30.01
    assert features_from_values({"wind_dir_deg": 1, "wind_speed_kt": 2, "altimeter_inhg": 30, "visibility_mi": 5,
                                 "gust_kt": 0})["metar_wind_dir_deg"] == 1.0


@pytest.mark.parametrize("bad", ["hello world", "LEMD 121200Z 9999 Q1015", "LEMD 121200Z 36010KT 9999"])
def test_unparseable_weather_is_a_clear_error(bad):
    with pytest.raises(WeatherInputError, match="weather report|cannot parse"):
        features_from_report(bad, 1.46e9)


def test_bad_feature_values_are_rejected():
    with pytest.raises(WeatherInputError, match="expected 5"):
        features_from_values([1, 2, 3])
    with pytest.raises(WeatherInputError, match="out of range"):
        features_from_values([400, 10, 30.0, 6, 0])


def test_geojson_runs_are_every_run_from_the_start_in_run_order():
    fc, lengths = make_forecast()
    pos, _ = fan_of_runs()
    runs = next(f for f in to_geojson(fc)["features"] if f["properties"]["kind"] == "runs")
    lines = runs["geometry"]["coordinates"]
    assert len(lines) == len(lengths) == runs["properties"]["n_runs"]
    for r, line in enumerate(lines):
        assert len(line) == lengths[r] + 1
        np.testing.assert_allclose(np.array(line), pos[r, : lengths[r] + 1], rtol=0, atol=0.05)
        np.testing.assert_allclose(np.array(line)[:, :2], pos[r, : lengths[r] + 1, :2], rtol=0, atol=5e-7)
        assert line[0][:2] == lines[0][0][:2]  # every run starts at the start
    assert runs["properties"]["reached"] == [True] * len(lengths)


def test_the_service_writes_the_same_geojson_text_from_arrays_as_from_lists():
    """``to_geojson(arrays=True)`` (the service's: orjson writes the arrays) gives the same bytes as the lists, NaN
    altitudes (written as null) and a forecast whose runs table is shuffled and has no ``reached`` included."""
    import dataclasses

    import orjson

    fc, _ = make_forecast()
    runs = fc.runs.copy()
    runs.loc[runs.index[5], "alt_m"] = np.nan
    for made in (dataclasses.replace(fc, runs=runs),
                 dataclasses.replace(fc, runs=runs.drop(columns=["reached"]).sample(frac=1.0, random_state=0))):
        lists, arrays = to_geojson(made), to_geojson(made, arrays=True)
        assert isinstance(arrays["features"][-1]["geometry"]["coordinates"][0], np.ndarray)
        opt = orjson.OPT_SERIALIZE_NUMPY
        assert orjson.dumps(arrays, option=opt) == orjson.dumps(lists, option=opt)
        assert b"null" in orjson.dumps(lists, option=opt)
