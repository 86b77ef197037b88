"""Torch twin of ``WeatherCube.sample``: the six NOAA features (§5.1) for thousands of points at once.

Same semantics as ``pipeline.weather.cube`` (docs/architecture.md): ISA pressure level from the pressure
altitude, linear in time, linear in pressure (hPa), bilinear in lat/lon; the level is always clamped and the
environment clamps time, latitude and longitude (``clamp=True`` in the numpy version); a non-finite coordinate
counts as the axis' first value, a non-finite altitude as 0 m, as there.

A look-up is a fixed, small number of tensor operations whatever the number of points:

* every axis maps a coordinate to its fractional grid index u (``AxisMap``): on a regular axis (GFS time,
  latitude and longitude) one affine map for all of them, ``u = (x − x0) / dx``, with no search; on an irregular
  one (the pressure levels) a ``searchsorted`` over its interior values and that segment's affine map; then u is
  clamped to [0, n − 1], its floor is the lower corner and its fraction the weight;
* the six features live in one [T·L·Y·X, 6] table in ``NOAA_FEATURES`` order, the surface ones repeated on every
  level, so the 16 corners of every point come from one ``index_select`` of whole rows;
* the corners are reduced by four ``lerp``s, longitude, latitude, level then time: elementwise operations, so a
  point's result does not depend on how many points are sampled with it.

Coordinates are mapped in float64 (epoch seconds need it); the weights, the table and the result are in
``dtype``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.weather.cube import ISOBARIC_FEATURES, NOAA_FEATURES, WeatherCube
from pipeline.weather.isa import (
    _EXPONENT,
    _SCALE_HEIGHT_STRAT_M,
    LAPSE_K_PER_M,
    P0_HPA,
    P_TROPOPAUSE_HPA,
    T0_K,
    TROPOPAUSE_M,
)

REGULAR_RTOL = 1e-9
"""An axis is regular when every value lies within this fraction of the spacing from x0 + i·dx."""
AXES = ("time_s", "level_hpa", "lat_deg", "lon_deg")
_LN_P0 = float(np.log(P0_HPA))


def pressure_hpa_from_alt_m_torch(alt_m: torch.Tensor) -> torch.Tensor:
    """``pipeline.weather.isa.pressure_hpa_from_alt_m`` on tensors."""
    tropo = P0_HPA * torch.clamp(1.0 - LAPSE_K_PER_M * torch.clamp(alt_m, max=TROPOPAUSE_M) / T0_K, min=1e-9) ** _EXPONENT
    strat = P_TROPOPAUSE_HPA * torch.exp(-(alt_m - TROPOPAUSE_M) / _SCALE_HEIGHT_STRAT_M)
    return torch.where(alt_m <= TROPOPAUSE_M, tropo, strat)


def _pressure_hpa_fused(alt_m: torch.Tensor) -> torch.Tensor:
    """The same ISA pressure in fewer operations, as one exponential of both layers' log-pressure terms:
    ln p = ln P0 + e·ln(1 − λ·min(h, h_T)/T0) − max(h − h_T, 0)/H. Equal to ``pressure_hpa_from_alt_m_torch``
    to rounding (the two layers meet at ``P_TROPOPAUSE_HPA``)."""
    low = torch.clamp(alt_m, max=TROPOPAUSE_M).mul_(-LAPSE_K_PER_M / T0_K).log1p_()
    high = torch.sub(alt_m, TROPOPAUSE_M).clamp_(min=0.0)
    ln_p = torch.add(low, high, alpha=-1.0 / (_EXPONENT * _SCALE_HEIGHT_STRAT_M))
    return ln_p.mul_(_EXPONENT).add_(_LN_P0).exp_()


@dataclass(frozen=True)
class AxisMap:
    """Coordinate → fractional grid index along one ascending axis of n values, from the offset d = x − x0 to the
    first value (exact for epoch seconds, which a single affine map of x would round to ~1e-11 of a step).

    Regular (or n ≤ 2): ``u = d · scale``. Irregular: ``interior`` holds the offsets c₁ − x0 … c_{n−2} − x0 and
    ``segments`` [n − 1, 2] each segment j's (shift, scale), so that u = shift_j + scale_j · d with j the number of
    interior values ≤ x. One value: u = 0 (scale 0)."""

    n: int
    origin: float
    scale: float
    interior: np.ndarray | None = None
    segments: np.ndarray | None = None

    @classmethod
    def of(cls, coord: np.ndarray) -> AxisMap:
        c = np.asarray(coord, dtype=np.float64)
        n = c.size
        if n == 1:
            return cls(1, float(c[0]), 0.0)
        dx = (c[-1] - c[0]) / (n - 1)
        if np.all(np.abs(c - (c[0] + dx * np.arange(n))) <= REGULAR_RTOL * dx):
            return cls(n, float(c[0]), 1.0 / dx)
        d = c - c[0]
        scale = 1.0 / np.diff(d)
        shift = np.arange(n - 1) - d[:-1] * scale
        return cls(n, float(c[0]), 1.0, d[1:-1].copy(), np.stack([shift, scale], axis=1))

    @property
    def regular(self) -> bool:
        return self.segments is None


class TorchWeather:
    """A ``WeatherCube`` (one month, or several joined with ``WeatherCube.concat``) on a torch device."""

    def __init__(self, cube: WeatherCube, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
        self.device = torch.device(device)
        self.dtype = dtype
        self.shape = (cube.time_s.size, cube.level_hpa.size, cube.lat_deg.size, cube.lon_deg.size)
        self.time_range_s = (float(cube.time_s[0]), float(cube.time_s[-1]))
        nt, nl, ny, nx = self.shape
        f64 = dict(dtype=torch.float64, device=self.device)
        maps = [AxisMap.of(getattr(cube, a)) for a in AXES]
        # All axes are offset and the regular ones scaled together, on the [4, N] coordinates (an irregular axis
        # has scale 1 there); an irregular axis' row is then replaced by its segment's map.
        self._origin = torch.tensor([[m.origin] for m in maps], **f64)
        self._scale = torch.tensor([[m.scale] for m in maps], **f64)
        self._irregular = [(k, torch.as_tensor(m.interior, **f64), torch.as_tensor(m.segments, **f64))
                           for k, m in enumerate(maps) if not m.regular]
        self._u_max = torch.tensor([[float(n - 1)] for n in self.shape], **f64)
        self._i_max = torch.tensor([[float(max(n - 2, 0))] for n in self.shape], **f64)
        self._row_stride = torch.tensor([[nl * ny * nx], [ny * nx], [nx], [1]], dtype=torch.long, device=self.device)
        # Rows of the 16 corners from a point's lower corner, in (time, level, lat, lon) order, lon fastest; an
        # axis with one value has no upper neighbour (offset 0; its weight is 0).
        step = [int(n > 1) * s for n, s in zip(self.shape, (nl * ny * nx, ny * nx, nx, 1), strict=True)]
        corners = np.stack(np.meshgrid(*([0, 1] for _ in range(4)), indexing="ij"), axis=-1).reshape(16, 4)
        self._corner_rows = torch.as_tensor(corners @ np.array(step), dtype=torch.long, device=self.device)
        features = []
        for k in NOAA_FEATURES:
            v = cube.isobaric[k] if k in ISOBARIC_FEATURES else np.broadcast_to(cube.surface[k][:, None],
                                                                                (nt, nl, ny, nx))
            features.append(np.asarray(v, dtype=np.float32).reshape(-1))
        # float32 values (the cube's), held in ``dtype`` so that gathered values need no cast; feature-major, so
        # that every operation after the gather runs along the points
        self._table = torch.as_tensor(np.stack(features), device=self.device).to(dtype)

    @classmethod
    def from_cubes(cls, cubes: list[WeatherCube], device="cpu", dtype=torch.float32) -> TorchWeather:
        return cls(WeatherCube.concat(cubes), device=device, dtype=dtype)

    def to(self, device) -> TorchWeather:
        out = object.__new__(TorchWeather)
        out.__dict__ = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in self.__dict__.items()}
        out._irregular = [(k, a.to(device), s.to(device)) for k, a, s in self._irregular]
        out.device = torch.device(device)
        return out

    def sample(self, lon_deg: torch.Tensor, lat_deg: torch.Tensor, alt_m: torch.Tensor,
               time_s: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """[N, 6] features in ``NOAA_FEATURES`` order at N points (1-D tensors), clamped to the cube.

        Coordinates are mapped in float64 (epoch seconds need it); the result has ``self.dtype``. ``out``: an
        [N, 6] tensor (a view of a wider one may do) to write the features into."""
        lon, lat, alt, t = (a if torch.is_tensor(a) and a.dtype == torch.float64 and a.dim() == 1
                            and a.device == self.device
                            else torch.as_tensor(a, device=self.device).to(torch.float64).reshape(-1)
                            for a in (lon_deg, lat_deg, alt_m, time_s))
        p_hpa = _pressure_hpa_fused(torch.nan_to_num(alt, nan=0.0, posinf=0.0, neginf=0.0))
        return self.sample_grid_coords(torch.stack([t, p_hpa, lat, lon]), out)

    def sample_grid_coords(self, coords: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """[N, 6] features at the points of ``coords`` [4, N] float64: rows time (s), pressure (hPa), lat, lon
        (``out`` as in ``sample``)."""
        n = coords.shape[1]
        u = torch.sub(coords, self._origin).mul_(self._scale)
        for k, interior, segments in self._irregular:
            seg = segments.index_select(0, torch.searchsorted(interior, u[k], right=True))
            u[k] = torch.addcmul(seg[:, 0], seg[:, 1], u[k])
        # a non-finite coordinate counts as the axis' first value (u = 0), as in ``WeatherCube.sample``
        u = torch.nan_to_num_(u, nan=0.0, posinf=0.0, neginf=0.0).clamp_(min=0.0).clamp_(max=self._u_max)
        lower = torch.minimum(torch.floor(u), self._i_max)
        w = torch.sub(u, lower).to(self.dtype)
        base = (lower.long().mul_(self._row_stride)).sum(0)
        rows = torch.add(self._corner_rows[:, None], base).view(-1)
        v = self._table.index_select(1, rows).view(-1, 16, n)  # [feature, corner (time, level, lat, lon), point]
        for k in range(4):  # halves of the corners: the upper time corners, then level, lat and lon
            half = v.shape[1] // 2
            v = torch.lerp(v[:, :half], v[:, half:], w[k])
        v = v[:, 0].T
        return v if out is None else out.copy_(v)
