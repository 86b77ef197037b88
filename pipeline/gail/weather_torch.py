"""Torch twin of ``WeatherCube.sample``: the six NOAA features (§5.1) for thousands of points at once.

Same semantics as ``pipeline.weather.cube`` (docs/architecture.md): ISA pressure level from the pressure
altitude, linear in time, linear in pressure (hPa), bilinear in lat/lon; the level is always clamped and the
environment clamps time, latitude and longitude (``clamp=True`` in the numpy version). The four isobaric
variables are stacked into one feature-major [4, T·L·Y·X] table and the two surface ones into [2, T·Y·X]. One
look-up gathers the 16 (isobaric) and 8 (surface) corners of every point in one ``index_select`` per table,
with the corner offsets precomputed, and reduces them with the corner weights (an outer product of the per-axis
weights) along the corner axis: a fixed, small number of tensor operations whatever the number of points, each
contiguous along the points (the layout in which CPU kernels vectorise).
"""

from __future__ import annotations

import numpy as np
import torch

from pipeline.weather.cube import ISOBARIC_FEATURES, NOAA_FEATURES, SURFACE_FEATURES, WeatherCube
from pipeline.weather.isa import (
    _EXPONENT,
    _SCALE_HEIGHT_STRAT_M,
    LAPSE_K_PER_M,
    P0_HPA,
    P_TROPOPAUSE_HPA,
    T0_K,
    TROPOPAUSE_M,
)


def pressure_hpa_from_alt_m_torch(alt_m: torch.Tensor) -> torch.Tensor:
    """``pipeline.weather.isa.pressure_hpa_from_alt_m`` on tensors."""
    tropo = P0_HPA * torch.clamp(1.0 - LAPSE_K_PER_M * torch.clamp(alt_m, max=TROPOPAUSE_M) / T0_K, min=1e-9) ** _EXPONENT
    strat = P_TROPOPAUSE_HPA * torch.exp(-(alt_m - TROPOPAUSE_M) / _SCALE_HEIGHT_STRAT_M)
    return torch.where(alt_m <= TROPOPAUSE_M, tropo, strat)


def _axis(coord: torch.Tensor, bounds: tuple[float, float], x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Left index and right weight along one ascending axis with end values ``bounds``, always clamped."""
    n = coord.shape[0]
    if n == 1:
        return torch.zeros(x.shape, dtype=torch.long, device=x.device), torch.zeros_like(x)
    xc = torch.clamp(torch.nan_to_num(x, nan=bounds[0]), bounds[0], bounds[1])
    i0 = torch.clamp(torch.searchsorted(coord, xc, right=True) - 1, 0, n - 2)
    left = coord[i0]
    w = (xc - left) / (coord[i0 + 1] - left)
    return i0, w


class TorchWeather:
    """A ``WeatherCube`` (one month, or several joined with ``WeatherCube.concat``) on a torch device."""

    def __init__(self, cube: WeatherCube, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
        self.device = torch.device(device)
        self.dtype = dtype
        f64 = dict(dtype=torch.float64, device=self.device)
        self.time_s = torch.as_tensor(cube.time_s, **f64)
        self.level_hpa = torch.as_tensor(cube.level_hpa, **f64)
        self.lat_deg = torch.as_tensor(cube.lat_deg, **f64)
        self.lon_deg = torch.as_tensor(cube.lon_deg, **f64)
        self.shape = (cube.time_s.size, cube.level_hpa.size, cube.lat_deg.size, cube.lon_deg.size)
        # axis end values as Python floats: reading them from the tensors at every look-up would synchronise
        # with the device
        self._bounds = tuple((float(a[0]), float(a[-1])) for a in (cube.time_s, cube.level_hpa, cube.lat_deg,
                                                                    cube.lon_deg))
        iso = np.stack([np.asarray(cube.isobaric[k], dtype=np.float32) for k in ISOBARIC_FEATURES], axis=-1)
        sfc = np.stack([np.asarray(cube.surface[k], dtype=np.float32) for k in SURFACE_FEATURES], axis=-1)
        # Stored as float32 like the cube; gathered rows are cast to ``dtype`` before weighting.
        self._iso = torch.as_tensor(iso.reshape(-1, len(ISOBARIC_FEATURES)).T.copy(), device=self.device)
        self._sfc = torch.as_tensor(sfc.reshape(-1, len(SURFACE_FEATURES)).T.copy(), device=self.device)
        self._order = [(ISOBARIC_FEATURES + SURFACE_FEATURES).index(k) for k in NOAA_FEATURES]
        self.time_range_s = (float(cube.time_s[0]), float(cube.time_s[-1]))
        # Row offsets of the corners from a point's lower corner, in the order of ``_corner_weights``; an axis
        # with one grid value has no upper neighbour (offset 0, weight 0).
        nt, nl, ny, nx = self.shape
        step = [int(n > 1) for n in self.shape]
        t_off, l_off = np.array([0, step[0]]), np.array([0, step[1]])
        y_off, x_off = np.array([0, step[2]]), np.array([0, step[3]])
        iso_off = (((t_off[:, None, None, None] * nl + l_off[None, :, None, None]) * ny + y_off[None, None, :, None])
                   * nx + x_off[None, None, None, :])
        sfc_off = (t_off[:, None, None] * ny + y_off[None, :, None]) * nx + x_off[None, None, :]
        self._iso_offsets = torch.as_tensor(iso_off.reshape(-1), dtype=torch.long, device=self.device)
        self._sfc_offsets = torch.as_tensor(sfc_off.reshape(-1), dtype=torch.long, device=self.device)

    @classmethod
    def from_cubes(cls, cubes: list[WeatherCube], device="cpu", dtype=torch.float32) -> TorchWeather:
        return cls(WeatherCube.concat(cubes), device=device, dtype=dtype)

    def to(self, device) -> TorchWeather:
        out = object.__new__(TorchWeather)
        out.__dict__ = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in self.__dict__.items()}
        out.device = torch.device(device)
        return out

    def sample(self, lon_deg: torch.Tensor, lat_deg: torch.Tensor, alt_m: torch.Tensor,
               time_s: torch.Tensor) -> torch.Tensor:
        """[N, 6] features in ``NOAA_FEATURES`` order at N points (1-D tensors), clamped to the cube.

        Coordinates are computed in float64 (epoch seconds need it); the result has ``self.dtype``.
        """
        lon, lat, alt, t = (torch.as_tensor(a, device=self.device).to(torch.float64).reshape(-1)
                            for a in (lon_deg, lat_deg, alt_m, time_s))
        p_hpa = pressure_hpa_from_alt_m_torch(torch.nan_to_num(alt, nan=0.0))
        it, wt = _axis(self.time_s, self._bounds[0], t)
        il, wl = _axis(self.level_hpa, self._bounds[1], p_hpa)
        iy, wy = _axis(self.lat_deg, self._bounds[2], lat)
        ix, wx = _axis(self.lon_deg, self._bounds[3], lon)
        nt, nl, ny, nx = self.shape
        n = lon.shape[0]
        pair = [torch.stack([1 - w, w]).to(self.dtype) for w in (wt, wl, wy, wx)]  # [2, N] per axis
        w_tyx = pair[0][:, None, None] * pair[2][None, :, None] * pair[3][None, None, :]  # [2, 2, 2, N]
        w_iso = (w_tyx[:, None] * pair[1][None, :, None, None]).reshape(16, n)  # corners (t, level, y, x)
        base_sfc = (it * ny + iy) * nx + ix
        base_iso = ((it * nl + il) * ny + iy) * nx + ix
        sfc = self._sfc.index_select(1, (self._sfc_offsets[:, None] + base_sfc).reshape(-1)).view(-1, 8, n)
        iso = self._iso.index_select(1, (self._iso_offsets[:, None] + base_iso).reshape(-1)).view(-1, 16, n)
        both = torch.cat([_corner_sum(iso.to(self.dtype), w_iso), _corner_sum(sfc.to(self.dtype), w_tyx.reshape(8, n))])
        return both[self._order].T


def _corner_sum(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Σ_c values[:, c] · weights[c] over the corners c of ``values`` [F, C, N] (C a power of two), added pairwise
    in a fixed order (halves, then quarters, …) by elementwise operations: a tensor ``sum`` may vectorise the
    reduction differently for different N and so round a point's result differently depending on how many points
    are sampled with it; this does not."""
    out = values * weights
    while out.shape[1] > 1:
        half = out.shape[1] // 2
        out = out[:, :half] + out[:, half:]
    return out[:, 0]
