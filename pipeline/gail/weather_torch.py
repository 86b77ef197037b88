"""Torch twin of ``WeatherCube.sample``: the six NOAA features (§5.1) for thousands of points at once.

Same semantics as ``pipeline.weather.cube`` (docs/architecture.md): ISA pressure level from the pressure
altitude, linear in time, linear in pressure (hPa), bilinear in lat/lon; the level is always clamped and the
environment clamps time, latitude and longitude (``clamp=True`` in the numpy version). The four isobaric
variables are stacked into one [T·L·Y·X, 4] table and the two surface ones into [T·Y·X, 2], so one look-up is
16 + 8 row gathers and a weighted sum, with no Python loop over points.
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


def _axis(coord: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Left index, right weight and right-neighbour stride along one ascending axis, always clamped."""
    n = coord.shape[0]
    if n == 1:
        return torch.zeros(x.shape, dtype=torch.long, device=x.device), torch.zeros_like(x), 0
    xc = torch.clamp(torch.nan_to_num(x, nan=float(coord[0])), float(coord[0]), float(coord[-1]))
    i0 = torch.clamp(torch.searchsorted(coord, xc, right=True) - 1, 0, n - 2)
    w = (xc - coord[i0]) / (coord[i0 + 1] - coord[i0])
    return i0, w, 1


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
        iso = np.stack([np.asarray(cube.isobaric[k], dtype=np.float32) for k in ISOBARIC_FEATURES], axis=-1)
        sfc = np.stack([np.asarray(cube.surface[k], dtype=np.float32) for k in SURFACE_FEATURES], axis=-1)
        # Stored as float32 like the cube; gathered rows are cast to ``dtype`` before weighting.
        self._iso = torch.as_tensor(iso.reshape(-1, len(ISOBARIC_FEATURES)), device=self.device)
        self._sfc = torch.as_tensor(sfc.reshape(-1, len(SURFACE_FEATURES)), device=self.device)
        self._order = [(ISOBARIC_FEATURES + SURFACE_FEATURES).index(k) for k in NOAA_FEATURES]
        self.time_range_s = (float(cube.time_s[0]), float(cube.time_s[-1]))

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
        it, wt, st = _axis(self.time_s, t)
        il, wl, sl = _axis(self.level_hpa, p_hpa)
        iy, wy, sy = _axis(self.lat_deg, lat)
        ix, wx, sx = _axis(self.lon_deg, lon)
        nt, nl, ny, nx = self.shape
        wt, wl, wy, wx = (w.to(self.dtype) for w in (wt, wl, wy, wx))

        # Horizontal + time corner weights shared by both tables.
        base_t = (it, it + st)
        w_t = (1 - wt, wt)
        base_y = (iy, iy + sy)
        w_y = (1 - wy, wy)
        base_x = (ix, ix + sx)
        w_x = (1 - wx, wx)

        sfc = torch.zeros(lon.shape[0], self._sfc.shape[1], dtype=self.dtype, device=self.device)
        iso = torch.zeros(lon.shape[0], self._iso.shape[1], dtype=self.dtype, device=self.device)
        for a in range(2):
            for b in range(2):
                row_ty = base_t[a] * ny + base_y[b]
                w_ty = w_t[a] * w_y[b]
                for c in range(2):
                    w3 = (w_ty * w_x[c]).unsqueeze(1)
                    sfc += w3 * self._sfc[row_ty * nx + base_x[c]].to(self.dtype)
                for lev, w_l in ((il, 1 - wl), (il + sl, wl)):
                    row_tl = (base_t[a] * nl + lev) * ny + base_y[b]
                    w_tly = w_t[a] * w_l * w_y[b]
                    for c in range(2):
                        w4 = (w_tly * w_x[c]).unsqueeze(1)
                        iso += w4 * self._iso[row_tl * nx + base_x[c]].to(self.dtype)
        both = torch.cat([iso, sfc], dim=1)
        return both[:, self._order]

