"""The per-month GFS weather cube and its interpolation (the paper's six NOAA features, §5.1).

Layout (docs/architecture.md): coordinates ``time`` (UTC), ``level_hpa``, ``lat_deg``, ``lon_deg`` all
ascending; isobaric variables ``t_k, r_pct, u_mps, v_mps`` on (time, level, lat, lon) and surface variables
``sp_pa, gust_mps`` on (time, lat, lon).

Interpolation semantics (shared with the torch twin in ``pipeline.gail.weather_torch``):
pressure level from pressure altitude with the ISA, then linear in time, linear in pressure (hPa) and bilinear
in latitude/longitude. A field that is linear in lon, lat, level and time is therefore reproduced exactly.
Pressure outside the cube's level range is clamped to the nearest level (GFS stops at 1000 hPa, below which
an airliner near a sea-level airport can be); time, latitude or longitude outside the cube raise
``WeatherCoverageError`` unless ``clamp=True`` (the GAIL environment clamps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.weather.isa import pressure_hpa_from_alt_m

NOAA_FEATURES = ("sp_pa", "r_pct", "t_k", "gust_mps", "u_mps", "v_mps")
"""Paper §5.1 order: pressure surface, RH isobaric, temperature isobaric, gust surface, u and v isobaric."""
ISOBARIC_FEATURES = ("r_pct", "t_k", "u_mps", "v_mps")
SURFACE_FEATURES = ("sp_pa", "gust_mps")


class WeatherCoverageError(ValueError):
    """Points that fall outside the cube's time or horizontal coverage."""

    def __init__(self, message: str, bad_mask: np.ndarray | None = None):
        super().__init__(message)
        self.bad_mask = bad_mask


def _axis_weights(coord: np.ndarray, x: np.ndarray, name: str, clamp: bool):
    """Index of the left neighbour and linear weight of the right one along one ascending axis."""
    n = coord.shape[0]
    if n == 1:  # a single coordinate covers exactly that value
        return np.zeros(x.shape, dtype=np.int64), np.zeros(x.shape), ~np.isfinite(x) | (x != coord[0])
    outside = (x < coord[0]) | (x > coord[-1]) | ~np.isfinite(x)
    xc = np.clip(np.where(np.isfinite(x), x, coord[0]), coord[0], coord[-1])
    i0 = np.clip(np.searchsorted(coord, xc, side="right") - 1, 0, n - 2)
    w = (xc - coord[i0]) / (coord[i0 + 1] - coord[i0])
    return i0, w, outside


@dataclass
class WeatherCube:
    time_s: np.ndarray
    """Valid times, epoch seconds UTC, ascending."""
    level_hpa: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    isobaric: dict[str, np.ndarray] = field(default_factory=dict)
    """``r_pct, t_k, u_mps, v_mps`` → array [time, level, lat, lon]."""
    surface: dict[str, np.ndarray] = field(default_factory=dict)
    """``sp_pa, gust_mps`` → array [time, lat, lon]."""

    def __post_init__(self) -> None:
        for name in ("time_s", "level_hpa", "lat_deg", "lon_deg"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 1 or arr.size == 0 or np.any(np.diff(arr) <= 0):
                raise ValueError(f"WeatherCube.{name} must be a non-empty strictly ascending 1-D array")
            setattr(self, name, arr)
        shape4 = (self.time_s.size, self.level_hpa.size, self.lat_deg.size, self.lon_deg.size)
        shape3 = (shape4[0], shape4[2], shape4[3])
        for key in ISOBARIC_FEATURES:
            if key not in self.isobaric:
                raise ValueError(f"WeatherCube is missing isobaric variable {key!r}")
            if self.isobaric[key].shape != shape4:
                raise ValueError(f"WeatherCube.{key} has shape {self.isobaric[key].shape}, expected {shape4}")
        for key in SURFACE_FEATURES:
            if key not in self.surface:
                raise ValueError(f"WeatherCube is missing surface variable {key!r}")
            if self.surface[key].shape != shape3:
                raise ValueError(f"WeatherCube.{key} has shape {self.surface[key].shape}, expected {shape3}")

    # ---- persistence ---------------------------------------------------------------------------
    def to_xarray(self):
        import xarray as xr

        coords = {
            "time": ("time", (self.time_s * 1e9).astype("int64").astype("datetime64[ns]")),
            "level_hpa": ("level_hpa", self.level_hpa),
            "lat_deg": ("lat_deg", self.lat_deg),
            "lon_deg": ("lon_deg", self.lon_deg),
        }
        data = {k: (("time", "level_hpa", "lat_deg", "lon_deg"), v.astype(np.float32)) for k, v in self.isobaric.items()}
        data |= {k: (("time", "lat_deg", "lon_deg"), v.astype(np.float32)) for k, v in self.surface.items()}
        return xr.Dataset(data, coords=coords)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        ds = self.to_xarray()
        encoding = {"time": {"units": "seconds since 1970-01-01", "dtype": "float64"}}
        ds.to_netcdf(tmp, engine="scipy", encoding=encoding)
        tmp.replace(path)
        return path

    @classmethod
    def from_xarray(cls, ds) -> WeatherCube:
        t = ds["time"].values.astype("datetime64[ns]").astype("int64") / 1e9
        return cls(
            time_s=t,
            level_hpa=ds["level_hpa"].values,
            lat_deg=ds["lat_deg"].values,
            lon_deg=ds["lon_deg"].values,
            isobaric={k: np.asarray(ds[k].values, dtype=np.float32) for k in ISOBARIC_FEATURES},
            surface={k: np.asarray(ds[k].values, dtype=np.float32) for k in SURFACE_FEATURES},
        )

    @classmethod
    def load(cls, path: str | Path) -> WeatherCube:
        import xarray as xr

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"weather cube {path} not found (materialise gfs_fields first)")
        with xr.open_dataset(path, engine="scipy") as ds:
            return cls.from_xarray(ds.load())

    @classmethod
    def concat(cls, cubes: list[WeatherCube]) -> WeatherCube:
        """Join consecutive months along time (same grid); duplicate valid times keep the first."""
        if not cubes:
            raise ValueError("no weather cubes to concatenate")
        if len(cubes) == 1:
            return cubes[0]
        ref = cubes[0]
        for c in cubes[1:]:
            if not (np.array_equal(c.level_hpa, ref.level_hpa) and np.array_equal(c.lat_deg, ref.lat_deg)
                    and np.array_equal(c.lon_deg, ref.lon_deg)):
                raise ValueError("cannot concatenate weather cubes on different grids")
        t = np.concatenate([c.time_s for c in cubes])
        order = np.argsort(t, kind="stable")
        _, first = np.unique(t[order], return_index=True)
        keep = order[first]
        return cls(
            time_s=t[keep],
            level_hpa=ref.level_hpa,
            lat_deg=ref.lat_deg,
            lon_deg=ref.lon_deg,
            isobaric={k: np.concatenate([c.isobaric[k] for c in cubes])[keep] for k in ISOBARIC_FEATURES},
            surface={k: np.concatenate([c.surface[k] for c in cubes])[keep] for k in SURFACE_FEATURES},
        )

    # ---- interpolation -------------------------------------------------------------------------
    def sample(self, lon_deg, lat_deg, alt_m, time_s, clamp: bool = False) -> dict[str, np.ndarray]:
        """The six NOAA features at each point (arrays broadcast to one shape)."""
        lon, lat, alt, t = np.broadcast_arrays(
            *(np.asarray(a, dtype=np.float64) for a in (lon_deg, lat_deg, alt_m, time_s))
        )
        shape = lon.shape
        lon, lat, alt, t = (a.ravel() for a in (lon, lat, alt, t))
        p_hpa = pressure_hpa_from_alt_m(np.where(np.isfinite(alt), alt, 0.0))

        it, wt, out_t = _axis_weights(self.time_s, t, "time", clamp)
        il, wl, _ = _axis_weights(self.level_hpa, p_hpa, "level", True)  # vertical: always clamp
        iy, wy, out_y = _axis_weights(self.lat_deg, lat, "lat", clamp)
        ix, wx, out_x = _axis_weights(self.lon_deg, lon, "lon", clamp)
        bad = out_t | out_y | out_x | ~np.isfinite(alt)
        if not clamp and bad.any():
            n_bad = int(bad.sum())
            j = int(np.flatnonzero(bad)[0])
            raise WeatherCoverageError(
                f"{n_bad} of {bad.size} points lie outside the weather cube "
                f"(time {self.time_s[0]:.0f}…{self.time_s[-1]:.0f} s, lat {self.lat_deg[0]}…{self.lat_deg[-1]}, "
                f"lon {self.lon_deg[0]}…{self.lon_deg[-1]}); first: lon={lon[j]}, lat={lat[j]}, alt_m={alt[j]}, "
                f"time_s={t[j]}",
                bad_mask=bad.reshape(shape),
            )

        nt, nl, ny, nx = self.time_s.size, self.level_hpa.size, self.lat_deg.size, self.lon_deg.size
        st = 1 if nt > 1 else 0
        sl = 1 if nl > 1 else 0
        sy = 1 if ny > 1 else 0
        sx = 1 if nx > 1 else 0
        out: dict[str, np.ndarray] = {}

        corners3 = []
        for dt_, wt_ in ((0, 1 - wt), (st, wt)):
            for dy, wy_ in ((0, 1 - wy), (sy, wy)):
                for dx, wx_ in ((0, 1 - wx), (sx, wx)):
                    flat = ((it + dt_) * ny + (iy + dy)) * nx + (ix + dx)
                    corners3.append((flat, wt_ * wy_ * wx_))
        for key in SURFACE_FEATURES:
            arr = self.surface[key].reshape(-1)
            out[key] = sum(w * arr[flat].astype(np.float64) for flat, w in corners3).reshape(shape)

        corners4 = []
        for dt_, wt_ in ((0, 1 - wt), (st, wt)):
            for dl, wl_ in ((0, 1 - wl), (sl, wl)):
                for dy, wy_ in ((0, 1 - wy), (sy, wy)):
                    for dx, wx_ in ((0, 1 - wx), (sx, wx)):
                        flat = (((it + dt_) * nl + (il + dl)) * ny + (iy + dy)) * nx + (ix + dx)
                        corners4.append((flat, wt_ * wl_ * wy_ * wx_))
        for key in ISOBARIC_FEATURES:
            arr = self.isobaric[key].reshape(-1)
            out[key] = sum(w * arr[flat].astype(np.float64) for flat, w in corners4).reshape(shape)
        return {k: out[k] for k in NOAA_FEATURES}

    def sample_matrix(self, lon_deg, lat_deg, alt_m, time_s, clamp: bool = False) -> np.ndarray:
        """Like :meth:`sample` but stacked as [N, 6] in ``NOAA_FEATURES`` order."""
        s = self.sample(lon_deg, lat_deg, alt_m, time_s, clamp=clamp)
        return np.stack([np.ravel(s[k]) for k in NOAA_FEATURES], axis=-1)
