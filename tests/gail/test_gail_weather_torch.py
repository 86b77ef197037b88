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
