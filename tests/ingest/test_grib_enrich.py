"""GFS GRIB2 → WeatherCube → enrichment: an analytic field is reproduced; bad GRIB and coverage errors."""

import hashlib

import numpy as np
import pandas as pd
import pytest
from ingest_builders import (
    ISOBARIC_OFFSETS,
    LEVELS_HPA,
    T_APRIL,
    analytic,
    analytic_gust,
    analytic_surface,
    write_analytic_gfs,
)

from pipeline.airports import airport
from pipeline.config import BoundingBox, RouteConfig
from pipeline.ingest.enrich import EnrichmentError, FlightWeatherCoverageError, enrich_trajectories
from pipeline.ingest.grib import GribFileError, build_weather_cube, check_grib_framing, grib_message_spans
from pipeline.weather.cube import WeatherCoverageError, WeatherCube
from pipeline.weather.isa import pressure_hpa_from_alt_m

AREA = BoundingBox(-3.7038, 2.9504, 39.9864, 41.4)
ROUTE = RouteConfig("LEBL-LEMD", airport("LEBL"), airport("LEMD"))


def _traj(fid, n, t0, lon0=2.0, lat0=41.2, alt0=1000.0):
    step = np.arange(n)
    return pd.DataFrame({"flight_id": fid, "route": "LEBL-LEMD", "step": step.astype(np.int32),
                         "time_s": t0 + 5.0 * step, "lon_deg": lon0 - 0.004 * step, "lat_deg": lat0 - 0.001 * step,
                         "alt_m": alt0 + 9.0 * step})


def _metar(times_s, vrb=False, gust=np.nan):
    n = len(times_s)
    return pd.DataFrame({"station": "LEMD", "valid_time_s": times_s, "report_type": "METAR",
                         "wind_dir_deg": np.nan if vrb else 220.0, "wind_is_vrb": vrb, "wind_speed_kt": 7.0,
                         "gust_kt": gust, "altimeter_inhg": 29.97, "visibility_mi": 6.21, "temp_c": 15.0,
                         "dewpt_c": 5.0, "ceiling_ft": np.nan, "raw": "x", "parse_mode": "strict"}, index=range(n))


_PATHS = []


def gfs_cube_paths():
    return _PATHS


@pytest.fixture(scope="module")
def gfs_cube(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gfs")
    paths = write_analytic_gfs(folder, hours=(0, 6, 12))
    _PATHS[:] = paths
    before = sorted(p.name for p in folder.iterdir())
    built = build_weather_cube(paths, AREA)
    assert sorted(p.name for p in folder.iterdir()) == before  # no cfgrib index files next to the data
    return built


def test_cube_layout_is_ascending_and_cut_to_the_area(gfs_cube):
    c = gfs_cube.cube
    assert np.all(np.diff(c.lat_deg) > 0) and np.all(np.diff(c.lon_deg) > 0) and np.all(np.diff(c.level_hpa) > 0)
    assert c.lat_deg[0] <= AREA.lat_min and c.lat_deg[-1] >= AREA.lat_max
    assert (c.lon_deg[0], c.lon_deg[-1]) == (-5.0, 4.0)  # the 1° margin, as far as the file reaches
    big = build_weather_cube(gfs_cube_paths(), AREA, margin_deg=0.0).cube
    assert (big.lon_deg[0], big.lon_deg[-1], big.lat_deg[0], big.lat_deg[-1]) == (-4.0, 3.0, 39.5, 41.5)
    assert gfs_cube.counts["valid_times"] == 3


def test_enrichment_reproduces_an_analytic_field_to_float_precision(gfs_cube, tmp_path):
    path = gfs_cube.cube.save(tmp_path / "2016-04.nc")
    cube = WeatherCube.load(path)
    traj = pd.concat([_traj("f1", 400, T_APRIL + 3600.0), _traj("f2", 300, T_APRIL + 5 * 3600.0, 1.0, 40.5, 9000.0)],
                     ignore_index=True)
    arrival = traj.groupby("flight_id")["time_s"].max()
    obs = _metar([T_APRIL + 1800.0 * k for k in range(30)])
    enriched, per_flight = enrich_trajectories(traj, cube, obs, [ROUTE], "2016-04")
    hours = (traj["time_s"] - T_APRIL) / 3600.0
    p = np.clip(pressure_hpa_from_alt_m(traj["alt_m"]), LEVELS_HPA.min(), LEVELS_HPA.max())
    lon, lat = traj["lon_deg"], traj["lat_deg"]
    np.testing.assert_allclose(enriched["t_k"], analytic(lon, lat, p, hours), rtol=2e-7)
    for name, col in (("r", "r_pct"), ("u", "u_mps"), ("v", "v_mps")):
        np.testing.assert_allclose(enriched[col], analytic(lon, lat, p, hours, ISOBARIC_OFFSETS[name]), rtol=0, atol=2e-5)
    np.testing.assert_allclose(enriched["sp_pa"], analytic_surface(lon, lat, hours), rtol=2e-7)
    np.testing.assert_allclose(enriched["gust_mps"], analytic_gust(lon, lat, hours), rtol=0, atol=2e-6)
    # METAR at arrival: the last report at or before arrival; no gust group → 0 kt.
    expected_report = np.floor((arrival - T_APRIL) / 1800.0) * 1800.0 + T_APRIL
    assert per_flight.set_index("flight_id")["metar_report_time_s"].to_dict() == expected_report.to_dict()
    assert (enriched["metar_gust_kt"] == 0.0).all() and (enriched["metar_wind_dir_deg"] == 220.0).all()
    assert per_flight["n_points"].tolist() == [400, 300]
    assert per_flight["duration_s"].tolist() == [399 * 5.0, 299 * 5.0]


def test_parallel_decoding_gives_the_same_cube(gfs_cube):
    par = build_weather_cube(gfs_cube_paths(), AREA, workers=2).cube
    for k, v in gfs_cube.cube.isobaric.items():
        assert np.array_equal(v, par.isobaric[k]), k
    for k, v in gfs_cube.cube.surface.items():
        assert np.array_equal(v, par.surface[k]), k
    assert np.array_equal(par.time_s, gfs_cube.cube.time_s)


@pytest.mark.parametrize("workers", [1, 2])
def test_the_eccodes_reader_gives_the_same_cube_as_cfgrib(gfs_cube, tmp_path, workers):
    fast = build_weather_cube(gfs_cube_paths(), AREA, workers=workers, reader="eccodes").cube
    for k, v in gfs_cube.cube.isobaric.items():
        assert np.array_equal(v, fast.isobaric[k]), k
    for k, v in gfs_cube.cube.surface.items():
        assert np.array_equal(v, fast.surface[k]), k
    for c in ("time_s", "level_hpa", "lat_deg", "lon_deg"):
        assert np.array_equal(getattr(fast, c), getattr(gfs_cube.cube, c)), c
    # Projected grids fall back to cfgrib; broken files give the same errors.
    lam = _write_lambert(tmp_path / "nam.grib2")
    assert build_weather_cube([lam], BoundingBox(-2.0, 2.0, 39.5, 41.5), reader="eccodes").files[0]["grid"] == "projected"
    trunc = tmp_path / "truncated.grb2"
    trunc.write_bytes(gfs_cube_paths()[0].read_bytes()[:-500])
    with pytest.raises(GribFileError, match=r"truncated\.grb2: truncated"):
        build_weather_cube([trunc], AREA, reader="eccodes")


def test_vrb_wind_is_zero_degrees_with_a_flag(gfs_cube):
    traj = _traj("f1", 100, T_APRIL + 3600.0)
    _, per_flight = enrich_trajectories(traj, gfs_cube.cube, _metar([T_APRIL + 3600.0], vrb=True, gust=12.0),
                                        [ROUTE], "2016-04")
    row = per_flight.iloc[0]
    assert row["metar_wind_dir_deg"] == 0.0 and bool(row["metar_wind_is_vrb"]) and row["metar_gust_kt"] == 12.0


def test_weather_not_covering_a_flight_names_the_flight(gfs_cube):
    late = _traj("IBE99-late", 50, T_APRIL + 13 * 3600.0)  # after the last valid time (12 UTC)
    west = _traj("VLG1-west", 50, T_APRIL + 3600.0, lon0=-6.5)
    ok = _traj("ok", 50, T_APRIL + 3600.0)
    traj = pd.concat([ok, late, west], ignore_index=True)
    with pytest.raises(FlightWeatherCoverageError, match=r"2 flight\(s\): IBE99-late .*VLG1-west") as err:
        enrich_trajectories(traj, gfs_cube.cube, _metar([T_APRIL]), [ROUTE], "2016-04")
    assert err.value.flight_ids == ["IBE99-late", "VLG1-west"]
    assert isinstance(err.value, WeatherCoverageError)


def test_missing_destination_metar_names_the_flight(gfs_cube):
    traj = _traj("IBE7", 50, T_APRIL + 3600.0)
    with pytest.raises(EnrichmentError, match=r"no complete LEMD METAR .* IBE7"):
        enrich_trajectories(traj, gfs_cube.cube, _metar([T_APRIL + 7200.0]), [ROUTE], "2016-04")


def test_truncated_and_corrupt_grib_files_name_the_file(tmp_path):
    (good,) = write_analytic_gfs(tmp_path, hours=(0,))
    assert check_grib_framing(good) == 2 + 4 * LEVELS_HPA.size  # sp, gust + t r u v per level
    data = good.read_bytes()
    trunc = tmp_path / "truncated.grb2"
    trunc.write_bytes(data[: len(data) - 1000])
    with pytest.raises(GribFileError, match=r"truncated\.grb2: truncated GRIB message #\d+"):
        build_weather_cube([trunc], AREA)
    with pytest.raises(GribFileError, match=r"truncated\.grb2: truncated"):  # also from a worker process
        build_weather_cube([good, trunc], AREA, workers=2)
    junk = tmp_path / "junk.grb2"
    junk.write_bytes(b"<html>404 not found</html>" * 10)
    with pytest.raises(GribFileError, match=r"junk\.grb2: not a GRIB file"):
        build_weather_cube([junk], AREA)
    broken = tmp_path / "broken.grb2"
    broken.write_bytes(data[:16] + b"\xff\xff\xff\xff" + data[20:])  # framing intact, section 1 damaged
    digest = hashlib.sha256(broken.read_bytes()).hexdigest()
    with pytest.raises(GribFileError, match=r"broken\.grb2"):
        build_weather_cube([broken], AREA)
    assert hashlib.sha256(broken.read_bytes()).hexdigest() == digest
    with pytest.raises(GribFileError, match="no GRIB files"):
        build_weather_cube([], AREA, where="landing/gfs/2016-05")


def test_grid_not_covering_the_area_and_missing_fields_are_errors(tmp_path):
    (small,) = write_analytic_gfs(tmp_path, hours=(0,), lats=np.arange(41.0, 39.9, -0.5), lons=np.arange(0.0, 2.1, 0.5))
    with pytest.raises(GribFileError, match="does not cover the routes' area"):
        build_weather_cube([small], AREA)
    (full,) = write_analytic_gfs(tmp_path / "full", hours=(0,))
    data = full.read_bytes()
    no_gust = tmp_path / "no-gust.grb2"
    gust = grib_message_spans(full)[1]  # messages: sp, gust, then t r u v per level
    no_gust.write_bytes(data[:gust.offset] + data[gust.offset + gust.length:])
    with pytest.raises(GribFileError, match=r"no-gust\.grb2: missing surface field\(s\) \['gust'\] \(present: \['sp'\]\)"):
        build_weather_cube([no_gust], AREA)
    with pytest.raises(GribFileError, match=r"no-gust\.grb2: missing field\(s\) \['gust'\]"):
        build_weather_cube([no_gust], AREA, reader="eccodes")


def test_global_0_360_grid_is_normalised(tmp_path):
    lats = np.arange(50.0, 29.9, -2.0)
    lons = np.arange(0.0, 360.0, 2.0)
    (path,) = write_analytic_gfs(tmp_path, hours=(0,), lats=lats, lons=lons)
    cube = build_weather_cube([path], AREA).cube
    fast = build_weather_cube([path], AREA, reader="eccodes").cube
    assert np.array_equal(fast.lon_deg, cube.lon_deg) and np.array_equal(fast.isobaric["t_k"], cube.isobaric["t_k"])
    assert cube.lon_deg[0] < 0 < cube.lon_deg[-1] and np.all(np.diff(cube.lon_deg) == 2.0)
    # The analytic field was written against the 0…360 longitudes: west of Greenwich it is lon + 360.
    lon_written = np.where(cube.lon_deg < 0, cube.lon_deg + 360.0, cube.lon_deg)
    t = cube.isobaric["t_k"][0, -1]
    exp = analytic(lon_written[None, :], cube.lat_deg[:, None], cube.level_hpa[-1], 0.0)
    np.testing.assert_allclose(t, exp, rtol=1e-6)


def _write_lambert(path, lats2d_first=38.0, lon_first=355.0, nx=40, ny=30):
    """A Lambert-conformal GRIB2 (NAM-like, 2-D lat/lon) with fields linear in lon/lat of its own grid."""
    import eccodes as ec
    import xarray as xr

    def grid_handle():
        h = ec.codes_grib_new_from_samples("GRIB2")
        ec.codes_set(h, "gridType", "lambert")
        for k, v in dict(Nx=nx, Ny=ny, latitudeOfFirstGridPointInDegrees=lats2d_first,
                         longitudeOfFirstGridPointInDegrees=lon_first, LaDInDegrees=40.0, LoVInDegrees=0.0,
                         Latin1InDegrees=40.0, Latin2InDegrees=40.0, DxInMetres=30000, DyInMetres=30000).items():
            ec.codes_set(h, k, v)
        return h

    h = grid_handle()
    ec.codes_set_values(h, np.zeros(nx * ny))
    lat = ec.codes_get_array(h, "latitudes").reshape(ny, nx)
    lon = ((ec.codes_get_array(h, "longitudes") + 180.0) % 360.0 - 180.0).reshape(ny, nx)
    ec.codes_release(h)
    with open(path, "wb") as f:
        msgs = [("sp", (0, 3, 0), "surface", None), ("gust", (0, 2, 22), "surface", None)]
        msgs += [(n, c, "isobaricInhPa", lev) for n, c in (("t", (0, 0, 0)), ("r", (0, 1, 1)), ("u", (0, 2, 2)),
                                                            ("v", (0, 2, 3))) for lev in (850, 500)]
        for name, (d, c, n), lt, lev in msgs:
            h = grid_handle()
            ec.codes_set(h, "centre", "kwbc")
            ec.codes_set(h, "dataDate", 20160401)
            ec.codes_set(h, "dataTime", 0)
            ec.codes_set(h, "discipline", d)
            ec.codes_set(h, "parameterCategory", c)
            ec.codes_set(h, "parameterNumber", n)
            ec.codes_set(h, "typeOfLevel", lt)
            if lev:
                ec.codes_set(h, "level", lev)
            ec.codes_set(h, "packingType", "grid_simple")
            ec.codes_set(h, "bitsPerValue", 24)
            values = {"sp": analytic_surface(lon, lat, 0.0), "gust": analytic_gust(lon, lat, 0.0)}.get(name)
            if values is None:
                values = analytic(lon, lat, lev, 0.0, ISOBARIC_OFFSETS[name])
            ec.codes_set_values(h, values.ravel())
            ec.codes_write(h, f)
            ec.codes_release(h)
    with xr.open_dataset(path, engine="cfgrib", backend_kwargs={"indexpath": "", "filter_by_keys": {
            "typeOfLevel": "surface"}}) as ds:
        assert ds["latitude"].ndim == 2
    return path


def test_projected_lambert_grid_is_regridded_onto_regular_lat_lon(tmp_path):
    path = _write_lambert(tmp_path / "nam.t00z.awphys00.tm00.grib2")
    area = BoundingBox(-2.0, 2.0, 39.5, 41.5)
    built = build_weather_cube([path], area, step_deg=0.25)
    c = built.cube
    assert built.files[0]["grid"] == "projected"
    assert c.lat_deg[0] <= 39.5 and c.lat_deg[-1] >= 41.5 and np.allclose(np.diff(c.lon_deg), 0.25)
    lon2, lat2 = np.meshgrid(c.lon_deg, c.lat_deg)
    # Linear interpolation on the source triangulation reproduces a field linear in lon/lat.
    np.testing.assert_allclose(c.isobaric["t_k"][0, 0], analytic(lon2, lat2, 500.0, 0.0), rtol=1e-6)
    np.testing.assert_allclose(c.surface["sp_pa"][0], analytic_surface(lon2, lat2, 0.0), rtol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nam.t00z.awphys00.tm00.grib2"]
    with pytest.raises(GribFileError, match="projected grid does not cover"):
        build_weather_cube([path], BoundingBox(-2.0, 12.0, 39.5, 41.5))


def test_a_month_without_route_flights_gives_empty_enriched_tables(gfs_cube):
    from pipeline.ingest.resample import resample_flights

    empty = resample_flights(pd.DataFrame(columns=["flight_id", "route", "time_s", "lon_deg", "lat_deg", "alt_m"]), {})
    enriched, per_flight = enrich_trajectories(empty, gfs_cube.cube, _metar([T_APRIL]), [ROUTE], "2016-04")
    assert enriched.empty and per_flight.empty
    assert "t_k" in enriched and "metar_gust_kt" in enriched and "metar_wind_is_vrb" in per_flight
