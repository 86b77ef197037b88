"""Acceptance: a month of each source fetched from the local services into an empty lake, then the ingest's
own readers run on the landed files, unchanged, and see the same data as on the synthetic world itself."""

from __future__ import annotations

import numpy as np
import pandas as pd
from conftest import MONTH
from fetch_services import WorldEra5

from pipeline.config import load_routes
from pipeline.fetch import fetch_era5_month, fetch_gfs_month, fetch_metar_month, fetch_radar_month, plan_month
from pipeline.ingest.grib import build_weather_cube, check_grib_framing, routes_area
from pipeline.ingest.metar_reports import read_month_metar
from pipeline.ingest.radar import read_radar_files


def test_a_fetched_month_is_ingested_unchanged(services, client, gfs_source, empty_lake, world, opensky):
    routes = load_routes(empty_lake.routes_path)
    plan = plan_month(routes, MONTH)  # the whole month; the world has its first three days
    radar = fetch_radar_month(empty_lake, plan, opensky.connect)
    metar = fetch_metar_month(empty_lake, plan, services.url + "/iem/asos.py", client)
    gfs = fetch_gfs_month(empty_lake, plan, gfs_source, client)
    era5 = fetch_era5_month(empty_lake, plan_month(routes, MONTH, first_days=3), WorldEra5(world.gfs_files(MONTH)))

    assert (len(radar.landed), len(radar.empty)) == (3, 27)
    assert len(metar.landed) == 2
    # every cycle's 0 and 3 h steps of the world's three days; the 6 h step is asked for the month's last cycle only
    assert (len(gfs.landed), len(gfs.empty)) == (24, 241 - 24)
    assert len(era5.landed) == 6 and all(check_grib_framing(empty_lake.landing / p) for p in era5.landed)
    assert empty_lake.is_month_complete(MONTH) and empty_lake.landing_months() == [MONTH]

    # radar: the OpenSky reader takes the landed files, and they hold the world's points inside the box
    got = read_radar_files(empty_lake.radar_files(MONTH), where="fetched")
    ref = read_radar_files(world.radar_files(MONTH), where="world")
    b = plan.radar_box
    p = ref.points
    inside = p[(p.lat_deg >= b.lat_min) & (p.lat_deg <= b.lat_max) & (p.lon_deg >= b.lon_min) & (p.lon_deg <= b.lon_max)]
    assert {f["layout"] for f in got.files} == {"opensky"}
    assert len(got.points) == len(inside) > 1000

    # METAR: the same observations as from the world's own archive
    m_got = read_month_metar(empty_lake.metar_files(), MONTH)
    m_ref = read_month_metar(world.metar_files(), MONTH)
    pd.testing.assert_frame_equal(m_got.observations, m_ref.observations)

    # GFS: the weather cube from the subset files equals the one from the world's full files
    area = routes_area([r.bbox for r in routes])
    c_got = build_weather_cube(empty_lake.gfs_files(MONTH), area, where="fetched").cube
    asked = {p.name for p in empty_lake.gfs_files(MONTH)}
    c_ref = build_weather_cube([p for p in world.gfs_files(MONTH) if p.name in asked], area, where="world").cube
    np.testing.assert_array_equal(c_got.time_s, c_ref.time_s)
    for name in c_ref.isobaric:
        np.testing.assert_array_equal(c_got.isobaric[name], c_ref.isobaric[name])
    for name in c_ref.surface:
        np.testing.assert_array_equal(c_got.surface[name], c_ref.surface[name])
