import numpy as np
import pytest
import torch

from pipeline.gail.weather_torch import TorchWeather, pressure_hpa_from_alt_m_torch
from pipeline.weather.cube import WeatherCube
from pipeline.weather.isa import pressure_hpa_from_alt_m


def _points(cube, n, rng, margin=0.0):
    lon = rng.uniform(cube.lon_deg[0] - margin, cube.lon_deg[-1] + margin, n)
    lat = rng.uniform(cube.lat_deg[0] - margin, cube.lat_deg[-1] + margin, n)
    alt = rng.uniform(-200, 14000, n)  # spans below 1000 hPa and above the top level: both clamp
    t = rng.uniform(cube.time_s[0], cube.time_s[-1], n)
    return lon, lat, alt, t


def test_isa_matches_numpy():
    alt = np.linspace(-500, 20000, 301)
    np.testing.assert_allclose(pressure_hpa_from_alt_m_torch(torch.tensor(alt)).numpy(),
                               pressure_hpa_from_alt_m(alt), rtol=1e-12)


@pytest.mark.parametrize("dtype, rtol", [(torch.float64, 1e-9), (torch.float32, 2e-5)])
def test_lookup_equals_weather_cube_sample(cube, dtype, rtol):
    rng = np.random.default_rng(3)
    lon, lat, alt, t = _points(cube, 5000, rng)
    ref = cube.sample_matrix(lon, lat, alt, t)
    got = TorchWeather(cube, dtype=dtype).sample(*(torch.tensor(a) for a in (lon, lat, alt, t))).numpy()
    scale = np.abs(ref).max(0)
    assert np.all(np.abs(got - ref) <= rtol * scale), np.abs(got - ref).max(0) / scale


def test_lookup_equals_enriched_features(cube, flights_df):
    """The env's look-up reproduces the enrichment stored on the expert trajectories."""
    from pipeline.weather.cube import NOAA_FEATURES

    w = TorchWeather(cube, dtype=torch.float64)
    got = w.sample(*(torch.tensor(flights_df[c].to_numpy()) for c in ("lon_deg", "lat_deg", "alt_m", "time_s")))
    np.testing.assert_allclose(got.numpy(), flights_df[list(NOAA_FEATURES)].to_numpy(), rtol=1e-9)


def test_outside_coverage_is_clamped_like_numpy(cube):
    rng = np.random.default_rng(4)
    lon, lat, alt, t = _points(cube, 2000, rng, margin=1.0)
    t = t + rng.uniform(-3 * 86400, 3 * 86400, t.size)
    ref = cube.sample_matrix(lon, lat, alt, t, clamp=True)
    got = TorchWeather(cube, dtype=torch.float64).sample(*(torch.tensor(a) for a in (lon, lat, alt, t))).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-9)


def test_linear_field_is_exact():
    """A field linear in lon, lat, pressure and time is reproduced exactly between grid points."""
    time_s = np.array([0.0, 21600.0, 43200.0])
    level = np.array([300.0, 500.0, 850.0])
    lat, lon = np.array([40.0, 40.5, 41.0]), np.array([-1.0, 0.0, 1.0])
    T, L, Y, X = np.meshgrid(time_s, level, lat, lon, indexing="ij")
    f = 1e-4 * T + 0.1 * L + 3 * Y - 2 * X
    cube = WeatherCube(time_s, level, lat, lon, {k: f.astype(np.float32) for k in ("r_pct", "t_k", "u_mps", "v_mps")},
                       {k: (f[:, 0]).astype(np.float32) for k in ("sp_pa", "gust_mps")})
    rng = np.random.default_rng(0)
    n = 100
    lo, la, t = rng.uniform(-1, 1, n), rng.uniform(40, 41, n), rng.uniform(0, 43200, n)
    alt = rng.uniform(1500, 9000, n)
    p = pressure_hpa_from_alt_m(alt)
    got = TorchWeather(cube, dtype=torch.float64).sample(*(torch.tensor(a) for a in (lo, la, alt, t))).numpy()
    expect = 1e-4 * t + 0.1 * p + 3 * la - 2 * lo
    np.testing.assert_allclose(got[:, 2], expect, rtol=1e-5)  # t_k column (float32 storage)


def _cube_on(time_s, level, lat, lon, seed=0):
    """Random float32 fields on the given axes."""
    rng = np.random.default_rng(seed)
    shape4, shape3 = (len(time_s), len(level), len(lat), len(lon)), (len(time_s), len(lat), len(lon))
    iso = {k: rng.normal(10.0 * (i + 1), 3.0, shape4).astype(np.float32)
           for i, k in enumerate(("r_pct", "t_k", "u_mps", "v_mps"))}
    sfc = {"sp_pa": rng.normal(101325.0, 500.0, shape3).astype(np.float32),
           "gust_mps": rng.normal(8.0, 2.0, shape3).astype(np.float32)}
    return WeatherCube(np.asarray(time_s, float), np.asarray(level, float), np.asarray(lat, float),
                       np.asarray(lon, float), iso, sfc)


def _awkward_points(cube, n, rng):
    """Points inside and outside every axis (clamped), with NaN and infinite coordinates and altitudes."""
    lon, lat, alt, t = _points(cube, n, rng, margin=0.5)
    t = t + rng.uniform(-2, 2, n) * max(cube.time_s[-1] - cube.time_s[0], 3600.0)
    for a in (lon, lat, alt, t):
        bad = rng.choice(n, n // 20, replace=False)
        a[bad[: len(bad) // 2]] = np.nan
        a[bad[len(bad) // 2:]] = rng.choice([np.inf, -np.inf], len(bad) - len(bad) // 2)
    return lon, lat, alt, t


T0 = 1_459_468_800.0
CUBES = {
    "regular": dict(time_s=T0 + 21600.0 * np.arange(9), level=[150, 250, 400, 700, 850, 1000],
                    lat=39.0 + 0.25 * np.arange(13), lon=-2.0 + 0.25 * np.arange(17)),
    "irregular_lat_time": dict(time_s=T0 + np.array([0, 10800, 21600, 64800, 86400.0]), level=[200, 500, 850],
                               lat=[39.0, 39.2, 39.7, 40.5, 41.0], lon=[-2.0, -1.0, 0.0]),
    "one_level": dict(time_s=T0 + 21600.0 * np.arange(4), level=[500], lat=[40.0, 40.5, 41.0], lon=[-1.0, 0.0]),
    "one_time": dict(time_s=[T0], level=[300, 700, 1000], lat=[40.0, 40.5], lon=[-1.0, -0.5, 0.0]),
    "one_of_each": dict(time_s=[T0], level=[850], lat=[40.0], lon=[-1.0]),
    "two_levels": dict(time_s=T0 + 3600.0 * np.arange(3), level=[500, 850], lat=[40.0, 41.0], lon=[-1.0, 0.0]),
}


@pytest.mark.parametrize("name", sorted(CUBES))
@pytest.mark.parametrize("dtype, rtol", [(torch.float64, 1e-9), (torch.float32, 2e-6)])
def test_clamped_awkward_points_agree_with_numpy(name, dtype, rtol):
    """Regular and irregular axes, axes of one value, points outside every axis, NaN and ±inf coordinates:
    the torch look-up is ``WeatherCube.sample(clamp=True)`` to the precision of ``dtype``."""
    cube = _cube_on(**CUBES[name])
    lon, lat, alt, t = _awkward_points(cube, 4000, np.random.default_rng(11))
    ref = cube.sample_matrix(lon, lat, alt, t, clamp=True)
    got = TorchWeather(cube, dtype=dtype).sample(*(torch.tensor(a) for a in (lon, lat, alt, t)))
    assert got.dtype == dtype and got.shape == ref.shape
    scale = np.abs(ref).max(0)
    err = np.abs(got.numpy() - ref).max(0) / scale
    assert np.all(err <= rtol), err


def test_regular_axes_are_mapped_by_arithmetic_and_irregular_ones_searched():
    from pipeline.gail.weather_torch import AxisMap

    assert AxisMap.of(T0 + 21600.0 * np.arange(120)).regular
    assert AxisMap.of(39.0 + 0.25 * np.arange(13)).regular  # sums of 0.25 steps: regular to rounding
    assert AxisMap.of(np.array([5.0])).regular and AxisMap.of(np.array([5.0])).scale == 0.0
    levels = AxisMap.of(np.array([150.0, 200, 250, 300, 400, 500, 700, 850, 925, 1000]))
    assert not levels.regular and levels.segments.shape == (9, 2)
    u = levels.segments[:, 0] + levels.segments[:, 1] * (np.array([150.0, 200, 250, 300, 400, 500, 700, 850, 925])
                                                         - 150.0)
    np.testing.assert_allclose(u, np.arange(9), atol=1e-12)  # each segment starts at its own index


def test_fused_isa_pressure_matches_numpy():
    from pipeline.gail.weather_torch import _pressure_hpa_fused

    alt = np.linspace(-1000, 25000, 2601)
    np.testing.assert_allclose(_pressure_hpa_fused(torch.tensor(alt)).numpy(), pressure_hpa_from_alt_m(alt),
                               rtol=1e-12)


def test_a_points_features_do_not_depend_on_the_batch(cube):
    """Every operation after the gather is elementwise along the points: a point sampled alone, in a small
    batch or in a large one gets the same bits."""
    rng = np.random.default_rng(5)
    pts = [torch.tensor(a) for a in _points(cube, 3001, rng, margin=0.2)]
    w = TorchWeather(cube)
    whole = w.sample(*pts)
    for sl in (slice(0, 1), slice(17, 30), slice(1000, 3001)):
        torch.testing.assert_close(w.sample(*(p[sl] for p in pts)), whole[sl], rtol=0, atol=0)


def test_out_receives_the_features_in_a_wider_tensor(cube):
    rng = np.random.default_rng(6)
    pts = [torch.tensor(a) for a in _points(cube, 50, rng)]
    for dtype in (torch.float32, torch.float64):
        w = TorchWeather(cube, dtype=dtype)
        wide = torch.full((50, 10), -1.0)
        got = w.sample(*pts, out=wide[:, 3:9])
        assert got.data_ptr() == wide[:, 3:9].data_ptr()
        torch.testing.assert_close(wide[:, 3:9], w.sample(*pts).float())
        assert (wide[:, :3] == -1).all() and (wide[:, 9:] == -1).all()


def test_a_copy_moved_with_to_samples_the_same():
    cube = _cube_on(**CUBES["irregular_lat_time"])
    w = TorchWeather(cube)
    pts = [torch.tensor(a) for a in _awkward_points(cube, 300, np.random.default_rng(2))]
    moved = w.to("cpu")
    assert moved.device == torch.device("cpu") and moved._irregular and moved is not w
    torch.testing.assert_close(moved.sample(*pts), w.sample(*pts), rtol=0, atol=0)
