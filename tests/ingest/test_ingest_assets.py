"""The six ingest assets materialised with Dagster on a temporary lake; landing files stay untouched."""

import hashlib

import dagster as dg
import numpy as np
import pandas as pd
import pytest

from assets import ingest
from assets.landing import landing_inventory
from pipeline.weather.cube import NOAA_FEATURES, WeatherCube
from resources.lake import DataLakeResource, SettingsResource

ASSETS = [landing_inventory, ingest.surveillance_points, ingest.flights, ingest.trajectories,
          ingest.metar_observations, ingest.gfs_fields, ingest.enriched_trajectories]


def _digests(root):
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted((root / "landing").rglob("*")) if p.is_file()}


def _materialize(root, raise_on_error=True):
    return dg.materialize(ASSETS, partition_key="2016-04-01", raise_on_error=raise_on_error, resources={
        "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")})


def _metadata(result, asset):
    mats = result.asset_materializations_for_node(asset)
    return mats[0].metadata


def test_six_assets_materialise_a_month_and_never_touch_the_landing_zone(tiny_lake):
    before = _digests(tiny_lake)
    result = _materialize(tiny_lake)
    assert result.success
    assert _digests(tiny_lake) == before
    wh = tiny_lake / "warehouse"

    pts = pd.read_parquet(wh / "surveillance_points" / "2016-04.parquet")
    assert _metadata(result, "surveillance_points")["rows_out"].value == len(pts)
    summary = pd.read_parquet(wh / "flights" / "2016-04.parquet")
    assert sorted(summary["status"]) == ["kept"] * 3 + ["other_traffic"] * 2

    traj = pd.read_parquet(wh / "trajectories" / "2016-04.parquet")
    assert list(traj.columns) == ["flight_id", "route", "step", "time_s", "lon_deg", "lat_deg", "alt_m"]
    assert traj["flight_id"].nunique() == 3 and (traj["route"] == "LEBL-LEMD").all()
    assert (traj.groupby("flight_id")["time_s"].diff().dropna() == 5.0).all()
    md = _metadata(result, "trajectories")
    assert md["map"].value.startswith("![trajectories 2016-04](data:image/png;base64,iVBOR")

    obs = pd.read_parquet(wh / "metar_observations" / "2016-04.parquet")
    assert len(obs) == 52 and (obs["station"] == "LEMD").all()
    cube = WeatherCube.load(wh / "gfs_fields" / "2016-04.nc")
    assert cube.time_s.size == 4

    enriched = pd.read_parquet(wh / "enriched_trajectories" / "2016-04.parquet")
    flights = pd.read_parquet(wh / "enriched_flights" / "2016-04.parquet")
    assert len(enriched) == len(traj) and np.isfinite(enriched[list(NOAA_FEATURES)].to_numpy()).all()
    assert list(flights.columns) == ["flight_id", "route", "month", "t0_s", "arrival_time_s", "duration_s", "n_points",
                                     "metar_report_time_s", "metar_wind_dir_deg", "metar_wind_speed_kt",
                                     "metar_altimeter_inhg", "metar_visibility_mi", "metar_gust_kt", "metar_wind_is_vrb"]
    assert (flights["month"] == "2016-04").all() and (flights["metar_visibility_mi"] == 6.21).all()

    checks = {e.check_name: e.passed for e in result.get_asset_check_evaluations()}
    assert checks == {ingest.TRAJECTORY_GATE: True, ingest.ENRICHED_GATE: True}


def test_a_month_without_radar_files_fails_with_the_folder_named(tiny_lake):
    for p in (tiny_lake / "landing" / "radar" / "2016-04").iterdir():
        p.unlink()
    with pytest.raises(Exception, match=r"no radar files .*landing/radar/2016-04"):
        dg.materialize([ingest.surveillance_points], partition_key="2016-04-01", resources={
            "lake": DataLakeResource(root=str(tiny_lake)), "settings": SettingsResource(preset="ci")})


def test_weather_that_does_not_cover_the_flights_fails_naming_them(tiny_lake):
    gfs = tiny_lake / "landing" / "gfs" / "2016-04"
    for p in sorted(gfs.iterdir())[1:]:  # keep only 00 UTC: every flight (01–06 UTC) is outside
        p.unlink()
    result = _materialize(tiny_lake, raise_on_error=False)
    assert not result.success
    failure = next(e for e in result.all_events if e.is_step_failure)
    message = failure.step_failure_data.error.message if failure.step_failure_data.error else ""
    cause = failure.step_failure_data.error.cause
    text = message + (cause.message if cause else "")
    assert "weather cube does not cover 3 flight(s)" in text and "3451" in text
    assert failure.step_key == "enriched_trajectories"


def test_a_metar_outage_stops_the_run_at_enrichment_naming_the_flights(tiny_lake):
    """Destination METARs stop at 01:00 UTC (an archive outage): flights arriving more than
    ``metar_max_age_s`` later would have no METAR features. The run fails at enriched_trajectories naming
    those flights, nothing is invented (no enriched table is written), and the landing file is untouched."""
    from ingest_builders import metar_iem_csv

    metar_iem_csv(tiny_lake / "landing" / "metar" / "LEMD.csv", hours=1)
    before = _digests(tiny_lake)
    result = _materialize(tiny_lake, raise_on_error=False)
    assert not result.success and _digests(tiny_lake) == before
    failure = next(e for e in result.all_events if e.is_step_failure)
    assert failure.step_key == "enriched_trajectories"
    err = failure.step_failure_data.error
    text = err.message + (err.cause.message if err.cause else "")
    assert "no complete LEMD METAR within 3.0 h before arrival for 2 flight(s)" in text
    assert "345101-IBE101-20160401T030000" in text and "345102-IBE102-20160401T050000" in text
    assert not (tiny_lake / "warehouse" / "enriched_trajectories" / "2016-04.parquet").exists()
    ok = {e.asset_key.path[-1] for e in result.get_asset_materialization_events()}
    assert {"trajectories", "metar_observations", "gfs_fields"} <= ok and "enriched_trajectories" not in ok
