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


# ---- gaps in the landing zone, and a month without any kept flight ---------------------------------------------
def _add_month(root, day, n_flights=2, weather=True):
    """Another complete month: LEBL→LEMD flights, analytic GFS and LEMD METARs from ``day`` on."""
    from ingest_builders import lebl_lemd_track, metar_iem_csv, write_analytic_gfs

    month, t = f"{day:%Y-%m}", pd.Timestamp(day, tz="UTC").timestamp()
    radar = root / "landing" / "radar" / month
    radar.mkdir(parents=True)
    pd.concat([lebl_lemd_track(icao24=f"3452{i:02x}", callsign=f"IBE{200 + i}", t_start_s=t + 3600 * (1 + 2 * i))
               for i in range(n_flights)], ignore_index=True).to_parquet(radar / "states.parquet", index=False)
    if weather:
        write_analytic_gfs(root / "landing" / "gfs" / month, hours=(0, 6, 12, 18), day=day)
    metar_iem_csv(root / "landing" / "metar" / f"LEMD_{month}.csv", start=day)


def _materialize_range(root, first, last, instance=None):
    return dg.materialize(ASSETS, raise_on_error=False, instance=instance, tags={
        "dagster/asset_partition_range_start": first, "dagster/asset_partition_range_end": last}, resources={
        "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")})


def _failure_text(result):
    failure = next(e for e in result.all_events if e.is_step_failure)
    err = failure.step_failure_data.error
    return failure.step_key, err.message + (err.cause.message if err.cause else "")


def test_months_without_radar_files_are_gaps_skipped_and_reported(tiny_lake, tmp_path):
    """April and July have files, May has an empty radar folder and June nothing: one run over April…July
    ingests April and July, the inventory lists May and June as absent, nothing is written for them, and the
    headless runner says so."""
    from datetime import datetime

    from assets.run_pipeline import _summary, ensure_dagster_home

    _add_month(tiny_lake, datetime(2016, 7, 1))
    (tiny_lake / "landing" / "radar" / "2016-05").mkdir()
    before = _digests(tiny_lake)
    home = ensure_dagster_home(tmp_path / "home")
    with dg.DagsterInstance.from_config(str(home)) as instance:
        result = _materialize_range(tiny_lake, "2016-04-01", "2016-07-01", instance)
    assert result.success and _digests(tiny_lake) == before
    md = _metadata(result, "landing_inventory")
    assert md["months_ingested"].value == ["2016-04", "2016-07"]
    assert md["months_absent"].value == ["2016-05", "2016-06"]
    assert md["months_absent_summary"].value == "no radar files, skipped: 2016-05…2016-06 (2 months)"
    assert set(md["sources_present"].value) == {"2016-04", "2016-07"}
    for asset in ("surveillance_points", "flights", "trajectories", "metar_observations", "gfs_fields",
                  "enriched_trajectories"):
        assert _metadata(result, asset)["months_without_radar"].value == "2016-05…2016-06 (2 months)", asset
    wh = tiny_lake / "warehouse"
    for asset in ("landing_inventory", "surveillance_points", "flights", "trajectories", "enriched_trajectories"):
        assert sorted(p.name for p in (wh / asset).glob("????-??.parquet")) == ["2016-04.parquet", "2016-07.parquet"]
    assert sorted(p.name for p in (wh / "gfs_fields").glob("*.nc")) == ["2016-04.nc", "2016-07.nc"]
    assert _metadata(result, "flights")["flights_kept"].value == 5
    counts, notes = _summary(home, "ingest_job")
    assert counts.startswith(" — 2 month(s) ingested, 2 skipped without radar files: 2016-05…2016-06 (2 months); "
                             "5 of 7 flights kept")
    assert notes == []


def test_a_gap_month_keeps_a_month_with_radar_but_no_weather_enriched_without_grib(tiny_lake):
    from datetime import datetime

    from pipeline.inputs import read_month_inputs
    from pipeline.lake import DataLake
    from pipeline.warehouse import Warehouse

    _add_month(tiny_lake, datetime(2016, 7, 1), weather=False)
    result = _materialize_range(tiny_lake, "2016-04-01", "2016-07-01")
    assert result.success
    assert "gfs/2016-07" in _metadata(result, "gfs_fields")["months_without_grib"].value["2016-07"]
    wh = Warehouse(DataLake(tiny_lake))
    july, april = read_month_inputs(wh, "2016-07"), read_month_inputs(wh, "2016-04")
    assert (july.inputs.noaa, july.inputs.metar, april.inputs.noaa) == (False, True, True)
    assert "no weather files" in july.why_absent["grib"] and "metar" not in july.why_absent
    enriched = pd.read_parquet(tiny_lake / "warehouse" / "enriched_trajectories" / "2016-07.parquet")
    assert not set(NOAA_FEATURES) & set(enriched.columns) and len(enriched)
    assert not (tiny_lake / "warehouse" / "gfs_fields" / "2016-07.nc").exists()
    checks = {e.check_name: e.passed for e in result.get_asset_check_evaluations()}
    assert checks[ingest.ENRICHED_GATE]
    # the model stages read both months: the feature set present in every one, and the output says so
    from pipeline.inputs import common_inputs

    lake = common_inputs(wh)
    assert (lake.inputs.noaa, lake.inputs.metar, lake.lacking) == (False, True, {"grib": ("2016-07",)})
    assert "1 of 2 months (2016-07)" in lake.notes()[0] and "present in every month read" in lake.notes()[0]


def test_a_run_whose_months_all_lack_radar_files_names_them(tiny_lake):
    result = dg.materialize([landing_inventory], raise_on_error=False, tags={
        "dagster/asset_partition_range_start": "2016-05-01", "dagster/asset_partition_range_end": "2016-06-01"},
        resources={"lake": DataLakeResource(root=str(tiny_lake)), "settings": SettingsResource(preset="ci")})
    assert not result.success
    _, text = _failure_text(result)
    assert "none of the 2 months of the run has radar files: landing month 2016-05 under" in text
    assert "landing/radar/2016-06/*.parquet" in text


def test_the_headless_plan_spans_the_gap_and_lists_it(tmp_path):
    """A landing zone with one month in 2019 and one in 2022 (the real-archive case): one range, the 24 months
    between listed as skipped."""
    from assets.run_pipeline import plan_months
    from pipeline.lake import DataLake

    for month in ("2019-12", "2022-01"):
        for kind, name in (("radar", "s.parquet"), ("gfs", "g.grb2")):
            (tmp_path / "landing" / kind / month).mkdir(parents=True)
            (tmp_path / "landing" / kind / month / name).write_bytes(b"x")
    (tmp_path / "landing" / "metar").mkdir()
    (tmp_path / "landing" / "metar" / "LEMD.csv").write_text("station,valid,metar\n")
    lake = DataLake(tmp_path)
    months, weather_free, notes = plan_months(lake, ["ingest", "clustering"], "gfs")
    assert months == ["2019-12", "2022-01"] and not weather_free
    assert notes == [f"months without radar files under {lake.landing / 'radar'}, skipped: 2020-01…2021-12 "
                     f"(24 months); ingesting 2 month(s): 2019-12, 2022-01"]


def _all_rejected_lake(root):
    """The tiny lake without a single LEBL→LEMD landing: two LEBL departures that never land (one ends 13 km
    short of Madrid) beside the other traffic."""
    from ingest_builders import T_APRIL, build_lake, linear_track

    from pipeline.airports import airport

    build_lake(root, n_flights=0)
    lebl, lemd = airport("LEBL"), airport("LEMD")
    pd.concat([linear_track("34a001", "VLG1", T_APRIL + 4000, lebl.lon_deg + 0.02, lebl.lat_deg, -0.5, 40.9, 1500),
               linear_track("34a002", "VLG2", T_APRIL + 12000, lebl.lon_deg + 0.02, lebl.lat_deg, lemd.lon_deg + 0.15,
                            lemd.lat_deg, 2900, alt1_m=2500.0)],
              ignore_index=True).to_parquet(root / "landing" / "radar" / "2016-04" / "states_more.parquet", index=False)
    return root


ALL_REJECTED_WHY = ("route LEBL-LEMD: no flight kept in 2016-04: 2 candidate segments (started near LEBL or landed "
                    "at LEMD) by status: 1 incomplete_arrival, 1 near_destination; the month's 4 segments by status: "
                    "2 other_traffic, 1 incomplete_arrival, 1 near_destination")


def test_a_month_without_any_kept_flight_ingests_empty_typed_tables_and_says_why(tmp_path):
    from assets.run_pipeline import _summary, ensure_dagster_home
    from pipeline.ingest.enrich import FLIGHT_COLUMNS
    from pipeline.ingest.resample import TRAJECTORY_COLUMNS

    root = _all_rejected_lake(tmp_path / "lake")
    home = ensure_dagster_home(tmp_path / "home")
    with dg.DagsterInstance.from_config(str(home)) as instance:
        result = dg.materialize(ASSETS, partition_key="2016-04-01", instance=instance, resources={
            "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")})
    assert result.success
    md = _metadata(result, "flights")
    assert md["flights_kept"].value == 0 and md["kept_per_route"].value == {"LEBL-LEMD": 0}
    assert md["routes_without_kept_flights"].value == {"LEBL-LEMD": {"2016-04": ALL_REJECTED_WHY}}
    summary = pd.read_parquet(root / "warehouse" / "flights" / "2016-04.parquet")
    assert sorted(summary["status"]) == ["incomplete_arrival", "near_destination", "other_traffic", "other_traffic"]
    wh = root / "warehouse"
    traj = pd.read_parquet(wh / "trajectories" / "2016-04.parquet")
    assert traj.empty and list(traj.columns) == list(TRAJECTORY_COLUMNS)
    assert traj.dtypes.astype(str).tolist() == ["object", "object", "int32", "float64", "float64", "float64", "float64"]
    enriched = pd.read_parquet(wh / "enriched_trajectories" / "2016-04.parquet")
    assert enriched.empty and set(NOAA_FEATURES) <= set(enriched.columns)
    flights = pd.read_parquet(wh / "enriched_flights" / "2016-04.parquet")
    assert flights.empty and list(flights.columns) == list(FLIGHT_COLUMNS)
    assert flights["metar_wind_speed_kt"].dtype == np.float64 and flights["metar_wind_is_vrb"].dtype == bool
    for asset in ("trajectories", "enriched_trajectories"):
        assert _metadata(result, asset)["months_without_kept_flights"].value == ["2016-04"]
    checks = {e.check_name: e.passed for e in result.get_asset_check_evaluations()}
    assert checks == {ingest.TRAJECTORY_GATE: True, ingest.ENRICHED_GATE: True}
    counts, notes = _summary(home, "ingest_job")
    assert counts == " — 0 of 4 flights kept; 0 trajectory points" and notes == [ALL_REJECTED_WHY]


def test_clustering_a_lake_without_any_kept_flight_stops_saying_why(tmp_path):
    from assets.clustering import train_test_split, trajectory_clusters, trajectory_distances
    from pipeline.ingest.route_status import NoKeptFlightError

    root = _all_rejected_lake(tmp_path / "lake")
    resources = {"lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")}
    assert dg.materialize(ASSETS[:4], partition_key="2016-04-01", resources=resources).success
    where = root.resolve() / "warehouse" / "flights"
    for asset in (train_test_split, trajectory_distances, trajectory_clusters):
        with pytest.raises(NoKeptFlightError) as info:
            dg.materialize([asset], resources=resources)
        assert str(info.value) == (
            f"{asset.key.path[-1]}: no flight of any route was kept, so there is nothing to split, cluster, train or "
            f"evaluate: route LEBL-LEMD: no flight kept in 2016-04 (flights table {where}): "
            + ALL_REJECTED_WHY.removeprefix("route LEBL-LEMD: no flight kept in "))
    assert not (root / "warehouse" / "train_test_split").exists()


def test_the_flights_asset_counts_the_points_it_repairs_and_keeps_the_flight(tiny_lake):
    radar = tiny_lake / "landing" / "radar" / "2016-04" / "states_2016-04-01.parquet"
    rows = pd.read_parquet(radar)
    first = np.flatnonzero(rows["icao24"].to_numpy() == "345100")
    rows.loc[first[[200, 400]], "lat"] += 0.3  # two single points 33 km off: position jumps
    rows.to_parquet(radar, index=False)
    result = dg.materialize([landing_inventory, ingest.surveillance_points, ingest.flights],
                            partition_key="2016-04-01", resources={
                                "lake": DataLakeResource(root=str(tiny_lake)), "settings": SettingsResource(preset="ci")})
    md = _metadata(result, "flights")
    assert md["flights_kept"].value == 3
    assert [(r.data["reason"], r.data["points"]) for r in md["points_repaired"].records] == [("position_jump", 2)]
    summary = pd.read_parquet(tiny_lake / "warehouse" / "flights" / "2016-04.parquet").set_index("icao24")
    assert summary.loc["345100", "repaired_points"] == 2 and summary.loc["345100", "status"] == "kept"
