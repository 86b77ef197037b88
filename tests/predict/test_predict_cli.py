"""The predict command's clear errors (unknown route, start outside the box, missing models, bad weather)."""

import json

import pytest

from pipeline.config import default_routes_yaml
from pipeline.forecast.spec import PRIOR_SPEC
from pipeline.predict.__main__ import main
from pipeline.predict.api import PredictionError, StartState, predict_flight


@pytest.fixture()
def lake(tmp_path):
    (tmp_path / "routes.yaml").write_text(default_routes_yaml())
    return tmp_path


T = 1460455200.0  # 2016-04-12 10:00 UTC


def test_unknown_route(lake):
    with pytest.raises(PredictionError, match="unknown route 'XX'"):
        predict_flight(lake, "XX", StartState(T), [0, 5, 30.0, 6.21, 0])


def test_start_outside_bbox(lake):
    with pytest.raises(PredictionError, match="outside route LEBL-LEMD's bounding box"):
        predict_flight(lake, "LEBL-LEMD", StartState(T, 5.0, 40.0, 9000.0), [0, 5, 30.0, 6.21, 0])


def test_missing_models(lake):
    with pytest.raises(PredictionError, match="missing models: .*cluster_classifier"):
        predict_flight(lake, "LEBL-LEMD", StartState(T), [0, 5, 30.0, 6.21, 0])


def test_cli_reports_errors_with_exit_code_2(lake, capsys):
    rc = main(["--data-root", str(lake), "--route", "LEBL-LEMD", "--takeoff", "2016-04-12T10:00Z", "--metar", "garbage"])
    assert rc == 2 and "cannot parse weather report 'garbage'" in capsys.readouterr().err
    rc = main(["--data-root", str(lake), "--route", "LEBL-LEMD", "--time", "2016-04-12T10:00Z", "--lon", "1.0",
               "--features", "0,5,30,6.21,0"])
    assert rc == 2 and "needs --lon, --lat and --alt-m" in capsys.readouterr().err
    rc = main(["--data-root", str(lake), "--route", "LEBL-LEMD", "--takeoff", "yesterday-ish", "--features", "0,5,30,6,0"])
    assert rc == 2 and "cannot read time" in capsys.readouterr().err


def test_cli_reads_a_forecast_spec_file_and_names_a_bad_one(lake, capsys):
    base = ["--data-root", str(lake), "--route", "LEBL-LEMD", "--takeoff", "2016-04-12T10:00Z",
            "--features", "0,5,30,6.21,0"]
    specs = lake / "specs"
    specs.mkdir()
    good = specs / "good.json"
    good.write_text(PRIOR_SPEC.replace(noise_correlation=0.5).to_json())
    rc = main([*base, "--spec", str(good)])  # read, then the prediction needs the models
    assert rc == 2 and "missing models" in capsys.readouterr().err
    unknown = specs / "unknown.json"
    unknown.write_text(json.dumps({**PRIOR_SPEC.to_dict(), "floor": True}))
    rc = main([*base, "--spec", str(unknown)])
    err = capsys.readouterr().err
    assert rc == 2 and str(unknown) in err and "unknown fields ['floor']" in err
    impossible = specs / "impossible.json"
    impossible.write_text(json.dumps({**PRIOR_SPEC.to_dict(), "smooth_points": 4}))
    rc = main([*base, "--spec", str(impossible)])
    err = capsys.readouterr().err
    assert rc == 2 and str(impossible) in err and "ForecastSpec.smooth_points" in err
    rc = main([*base, "--spec", str(specs / "absent.json")])
    assert rc == 2 and f"--spec {specs / 'absent.json'}" in capsys.readouterr().err
    rc = main([*base, "--spec", str(good), "--noise-correlation", "1.5"])  # a switch is checked like the file
    assert rc == 2 and "ForecastSpec.noise_correlation" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the destination-only floor switch is gone: the ground floor is always on
        main([*base, "--floor"])
