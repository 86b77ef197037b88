"""A month without GRIB or without METAR is enriched with the features that exist: an absent source's columns
are absent (nothing stands in for them), the month's record says which source was absent and why, and the
missing-weather gate passes such a month while still failing a present source with holes."""

import shutil

import dagster as dg
import numpy as np
import pandas as pd
from ingest_builders import T_APRIL
from test_grib_enrich import ROUTE, _metar, _traj

from assets import ingest
from assets.landing import landing_inventory
from pipeline.features import METAR_FEATURES, NOAA_FEATURES
from pipeline.ingest.enrich import FLIGHT_BASE_COLUMNS, enrich_trajectories
from pipeline.ingest.quality import check_enriched
from pipeline.inputs import InputSet, common_inputs, read_month_inputs
from pipeline.lake import DataLake
from pipeline.warehouse import Warehouse
from resources.lake import DataLakeResource, SettingsResource

ASSETS = [landing_inventory, ingest.surveillance_points, ingest.flights, ingest.trajectories,
          ingest.metar_observations, ingest.gfs_fields, ingest.enriched_trajectories]


def _materialize(root):
    return dg.materialize(ASSETS, partition_key="2016-04-01", resources={
        "lake": DataLakeResource(root=str(root)), "settings": SettingsResource(preset="ci")})


def test_a_grib_free_month_has_no_noaa_columns():
    traj = _traj("f1", 40, T_APRIL + 3600.0)
    enriched, flights = enrich_trajectories(traj, None, _metar([T_APRIL + 3000.0]), [ROUTE], "2016-04")
    assert not set(NOAA_FEATURES) & set(enriched.columns) and set(METAR_FEATURES) <= set(enriched.columns)
    assert len(enriched) == 40 and np.isfinite(enriched[list(METAR_FEATURES)].to_numpy()).all()
    assert check_enriched(enriched, 0.0, InputSet(noaa=False))[0]
    passed, details = check_enriched(enriched, 0.0)  # a month that should have GRIB: its columns are missing
    assert not passed and "missing columns" in details["problems"][0]


def test_a_metar_free_month_has_no_metar_columns_and_holes_in_a_present_source_still_fail():
    traj = _traj("f1", 40, T_APRIL + 3600.0)
    enriched, flights = enrich_trajectories(traj, None, None, [ROUTE], "2016-04")
    assert list(flights.columns) == list(FLIGHT_BASE_COLUMNS)
    assert list(enriched.columns) == list(traj.columns)
    inputs = InputSet(noaa=False, metar=False)
    passed, details = check_enriched(enriched, 0.0, inputs)
    assert passed and details["sources_absent"] == ["grib", "metar"]
    with_metar, _ = enrich_trajectories(traj, None, _metar([T_APRIL + 3000.0]), [ROUTE], "2016-04")
    with_metar.loc[:4, "metar_gust_kt"] = np.nan
    passed, details = check_enriched(with_metar, 0.01, InputSet(noaa=False))
    assert not passed and details["missing_by_feature"] == {"metar_gust_kt": 5}
    passed, details = check_enriched(with_metar.fillna(0.0), 0.0, inputs)  # columns of a source said absent
    assert not passed and "of a source the month does not have" in details["problems"][0]


def test_a_lake_without_grib_and_metar_ingests_and_records_the_absence(tiny_lake):
    for source in ("gfs", "metar"):
        shutil.rmtree(tiny_lake / "landing" / source)
    result = _materialize(tiny_lake)
    assert result.success
    checks = {e.check_name: e.passed for e in result.get_asset_check_evaluations()}
    assert checks[ingest.ENRICHED_GATE]
    wh = Warehouse(DataLake(tiny_lake))
    enriched = pd.read_parquet(tiny_lake / "warehouse" / "enriched_trajectories" / "2016-04.parquet")
    flights = pd.read_parquet(tiny_lake / "warehouse" / "enriched_flights" / "2016-04.parquet")
    assert not set(NOAA_FEATURES + METAR_FEATURES) & set(enriched.columns) and len(enriched)
    assert list(flights.columns) == list(FLIGHT_BASE_COLUMNS) and len(flights) == 3
    record = read_month_inputs(wh, "2016-04")
    assert record.inputs == InputSet(noaa=False, metar=False)
    assert "no weather files" in record.why_absent["grib"] and "no metar files" in record.why_absent["metar"]
    assert not (tiny_lake / "warehouse" / "gfs_fields" / "2016-04.nc").exists()
    assert not (tiny_lake / "warehouse" / "metar_observations" / "2016-04.parquet").exists()
    md = {e.materialization.asset_key.path[-1]: e.materialization.metadata
          for e in result.get_asset_materialization_events()}
    assert md["enriched_trajectories"]["inputs"].value == "radar; no GRIB; no METAR"
    assert "2016-04" in md["metar_observations"]["months_without_metar"].value
    lake = common_inputs(wh)
    assert lake.inputs == InputSet(False, False) and lake.lacking == {"grib": ("2016-04",), "metar": ("2016-04",)}


def test_metar_archives_without_a_report_of_the_month_leave_it_metar_free(tiny_lake):
    metar = tiny_lake / "landing" / "metar"
    for f in metar.iterdir():  # keep the header only: archives present, no report in April
        f.write_text(f.read_text().splitlines()[0] + "\n")
    result = _materialize(tiny_lake)
    assert result.success
    record = read_month_inputs(Warehouse(DataLake(tiny_lake)), "2016-04")
    assert record.inputs == InputSet(noaa=True, metar=False)
    assert "no report valid in 2016-04" in record.why_absent["metar"]
    enriched = pd.read_parquet(tiny_lake / "warehouse" / "enriched_trajectories" / "2016-04.parquet")
    assert set(NOAA_FEATURES) <= set(enriched.columns) and not set(METAR_FEATURES) & set(enriched.columns)
    assert np.isfinite(enriched[list(NOAA_FEATURES)].to_numpy()).all()
