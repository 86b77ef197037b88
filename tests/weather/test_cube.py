"""WeatherCube: exact on linear fields, persistence, coverage errors; GRIB2 writer read back by cfgrib."""

from datetime import datetime

import numpy as np
import pytest
import xarray as xr

from pipeline.weather import (
    NOAA_FEATURES,
    WeatherCoverageError,
    WeatherCube,
    alt_m_from_pressure_hpa,
    pressure_hpa_from_alt_m,
)
from pipeline.weather.grib_write import gfs_archive_name, write_gfs_grib2


def linear(t_s, p_hpa, lat, lon):
    return 1.0 + 2e-4 * t_s + 0.01 * p_hpa + 0.3 * lat - 0.2 * lon


@pytest.fixture(scope="module")
def cube():
    t = np.array([0.0, 10800.0, 21600.0])
    lev = np.array([200.0, 500.0, 850.0, 1000.0])
    lat = np.arange(35.0, 45.01, 0.5)
    lon = np.arange(-10.0, 5.01, 0.5)
    T, L, Y, X = np.meshgrid(t, lev, lat, lon, indexing="ij")
    iso = {k: (linear(T, L, Y, X) * s).astype(np.float32) for k, s in
           (("r_pct", 1), ("t_k", 2), ("u_mps", 3), ("v_mps", 4))}
    sfc = {k: (linear(T[:, 0], 0.0, Y[:, 0], X[:, 0]) * s).astype(np.float32) for k, s in (("sp_pa", 5), ("gust_mps", 6))}
    return WeatherCube(t, lev, lat, lon, iso, sfc)


def test_isa_round_trip_and_reference_values():
    alt = np.array([0.0, 1000.0, 5000.0, 11000.0, 12500.0])
    p = pressure_hpa_from_alt_m(alt)
    assert p[0] == pytest.approx(1013.25)
    assert p[3] == pytest.approx(226.32, abs=0.01)
    assert p[1] == pytest.approx(898.75, abs=0.05)
    np.testing.assert_allclose(alt_m_from_pressure_hpa(p), alt, atol=1e-6)


def test_linear_field_reproduced(cube):
    rng = np.random.default_rng(0)
    n = 5000
    lon, lat = rng.uniform(-9.5, 4.5, n), rng.uniform(35.5, 44.5, n)
    alt, t = rng.uniform(200.0, 11500.0, n), rng.uniform(0.0, 21600.0, n)
    s = cube.sample(lon, lat, alt, t)
    assert tuple(s) == NOAA_FEATURES
    p = np.clip(pressure_hpa_from_alt_m(alt), 200.0, 1000.0)
    np.testing.assert_allclose(s["t_k"], 2 * linear(t, p, lat, lon), rtol=2e-6)
    np.testing.assert_allclose(s["v_mps"], 4 * linear(t, p, lat, lon), rtol=2e-6)
    np.testing.assert_allclose(s["gust_mps"], 6 * linear(t, 0.0, lat, lon), rtol=2e-6)
    m = cube.sample_matrix(lon, lat, alt, t)
    assert m.shape == (n, 6)
    np.testing.assert_array_equal(m[:, 2], s["t_k"])


def test_pressure_clamped_to_lowest_level(cube):
    s = cube.sample([0.0], [40.0], [0.0], [0.0])  # 1013 hPa, below the 1000 hPa level
    assert s["t_k"][0] == pytest.approx(2 * linear(0.0, 1000.0, 40.0, 0.0), rel=1e-6)


def test_outside_coverage_is_an_error_unless_clamped(cube):
    with pytest.raises(WeatherCoverageError, match="1 of 2 points lie outside") as exc:
        cube.sample([0.0, 20.0], [40.0, 40.0], [1000.0, 1000.0], [0.0, 0.0])
    assert exc.value.bad_mask.tolist() == [False, True]
    with pytest.raises(WeatherCoverageError):
        cube.sample([0.0], [40.0], [1000.0], [99999.0])
    clamped = cube.sample([20.0], [40.0], [1000.0], [0.0], clamp=True)
    edge = cube.sample([5.0], [40.0], [1000.0], [0.0])
    assert clamped["r_pct"][0] == pytest.approx(edge["r_pct"][0])


def test_save_load_concat(tmp_path, cube):
    path = cube.save(tmp_path / "2016-04.nc")
    back = WeatherCube.load(path)
    np.testing.assert_array_equal(back.time_s, cube.time_s)
    np.testing.assert_array_equal(back.isobaric["t_k"], cube.isobaric["t_k"])
    later = WeatherCube(cube.time_s + 21600.0, cube.level_hpa, cube.lat_deg, cube.lon_deg, cube.isobaric, cube.surface)
    joined = WeatherCube.concat([cube, later])
    assert joined.time_s.tolist() == [0.0, 10800.0, 21600.0, 32400.0, 43200.0]
    with pytest.raises(FileNotFoundError, match="materialise gfs_fields"):
        WeatherCube.load(tmp_path / "missing.nc")


def test_bad_cube_shape_rejected(cube):
    with pytest.raises(ValueError, match="expected"):
        WeatherCube(cube.time_s, cube.level_hpa, cube.lat_deg, cube.lon_deg,
                    {**cube.isobaric, "t_k": cube.isobaric["t_k"][:, :2]}, cube.surface)


def test_grib2_writer_uses_ncep_codes(tmp_path):
    lats = np.arange(45.0, 34.99, -0.5)
    lons = np.arange(-10.0, 5.01, 0.5)
    levs = np.array([1000.0, 850.0, 500.0, 200.0])
    L, Y, X = np.meshgrid(levs, lats, lons, indexing="ij")
    iso = {"t": 200 + 0.1 * L + 0.5 * Y + 0.2 * X, "r": 50 + 0 * L, "u": X + Y, "v": L / 100}
    sfc = {"sp": 90000 + 100 * Y[0] + 10 * X[0], "gust": 5 + 0 * X[0]}
    ref = datetime(2016, 4, 1, 6)
    path = write_gfs_grib2(tmp_path / gfs_archive_name(ref, 3), reference_time=ref, step_h=3, lats_deg=lats,
                           lons_deg=lons, levels_hpa=levs, isobaric=iso, surface=sfc)
    assert path.name == "gfs_4_20160401_0600_003.grb2"
    kw = {"indexpath": ""}
    with xr.open_dataset(path, engine="cfgrib",
                         backend_kwargs={"filter_by_keys": {"typeOfLevel": "isobaricInhPa"}, **kw}) as pl:
        assert set(pl.data_vars) == {"t", "r", "u", "v"}
        assert pl["t"].attrs["GRIB_units"] == "K" and pl.attrs["GRIB_centre"] == "kwbc"
        assert pl["u"].attrs["GRIB_paramId"] == 131
        assert str(pl["valid_time"].values)[:16] == "2016-04-01T09:00"
        assert float(pl["t"].sel(isobaricInhPa=850, latitude=40.0, longitude=-3.5)) == pytest.approx(304.3, abs=0.01)
    with xr.open_dataset(path, engine="cfgrib", backend_kwargs={"filter_by_keys": {"typeOfLevel": "surface"}, **kw}) as sf:
        assert set(sf.data_vars) == {"sp", "gust"}
        assert sf["sp"].attrs["GRIB_paramId"] == 134 and sf["gust"].attrs["GRIB_paramId"] == 260065
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no index file written


def test_single_valid_time_covers_only_that_time(cube):
    one = WeatherCube(cube.time_s[:1], cube.level_hpa, cube.lat_deg, cube.lon_deg,
                      {k: v[:1] for k, v in cube.isobaric.items()}, {k: v[:1] for k, v in cube.surface.items()})
    assert one.sample([0.0], [40.0], [1000.0], [0.0])["t_k"].shape == (1,)
    with pytest.raises(WeatherCoverageError):
        one.sample([0.0], [40.0], [1000.0], [60.0])
