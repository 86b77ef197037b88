"""The vectorised trajectory environment (paper §3, §5.1), all on tensors.

Transition: position += action (Δlon, Δlat, Δalt) per Δt, deterministic (§3 (c)); then the six NOAA
features are looked up again in the month's weather cube (``TorchWeather``; none without GRIB, whose state has
no NOAA block). Episodes end, checked after
every transition, when the new point is within the arrival radius of the destination (``REACHED``), outside
the region (the route's box padded by ``GailConfig.box_margin_deg``; ``LEFT_BOX``), or the trajectory has ``max_points`` points (``TRUNCATED``, paper: 1000).
``TrajectoryEnv`` steps thousands of episodes together and replaces finished ones in place with a fresh
start: a random point (not the last) of a random training trajectory (§5.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from pipeline.config import BoundingBox, RouteConfig
from pipeline.gail.expert import ExpertSet
from pipeline.gail.weather_torch import TorchWeather
from pipeline.geo import EARTH_RADIUS_M

RUNNING, REACHED, LEFT_BOX, TRUNCATED = 0, 1, 2, 3
_LOOKUP_CHUNK = 1 << 16  # points per weather look-up when tabulating the start points (bounds the corner indices)
OUTCOME_NAMES = {RUNNING: "running", REACHED: "reached", LEFT_BOX: "left_box", TRUNCATED: "truncated"}


def outcome_after_step(route: RouteConfig, lon: torch.Tensor, lat: torch.Tensor, n_points: torch.Tensor,
                       max_points: int, box: BoundingBox | None = None) -> torch.Tensor:
    """Outcome code of each episode whose newest point is (lon, lat) and which now has ``n_points`` points.

    ``box`` is the region whose exit ends an episode (default: the route's box, paper §5.1; training and
    prediction pass it padded by ``pipeline.config.REGION_MARGIN_DEG``). Priority when several hold at once:
    reached, then left the box, then truncated.

    The arrival test compares the haversine term h = sin²(Δφ/2) + cos φ₁ cos φ₂ sin²(Δλ/2) with
    sin²(r / 2R) instead of the distance 2R·asin(√h) with r: the same test (the map is increasing), without
    the inverse sine and square root, and with the destination's terms computed once.
    """
    dest = route.destination
    lat_dest_rad = math.radians(dest.lat_deg)
    p1 = torch.deg2rad(lat)
    h = torch.sin((lat_dest_rad - p1) * 0.5) ** 2 + (math.cos(lat_dest_rad) * torch.cos(p1)) * torch.sin(
        torch.deg2rad(dest.lon_deg - lon) * 0.5) ** 2
    reached = h <= math.sin(route.arrival_radius_m / (2 * EARTH_RADIUS_M)) ** 2
    left = ~(route.bbox if box is None else box).contains(lon, lat)
    out = (n_points >= max_points).to(torch.int8) * TRUNCATED
    out = torch.where(left, LEFT_BOX, out)
    return torch.where(reached, REACHED, out)


def build_obs(lon, lat, alt, elapsed_s, noaa: torch.Tensor | None, metar: torch.Tensor | None) -> torch.Tensor:
    """Raw observation [N, obs_dim] float32 in ``pipeline.gail.expert.obs_names`` order (``noaa`` None: a layout
    without the NOAA block)."""
    parts = [torch.stack([lon, lat, alt, elapsed_s], dim=1).to(torch.float32)]
    if noaa is not None:
        parts.append(noaa.to(torch.float32))
    if metar is not None:
        parts.append(metar.to(torch.float32))
    return torch.cat(parts, dim=1)


@dataclass
class EnvState:
    """Per-episode state; positions and times are float64 (epoch seconds and degrees need it)."""

    lon: torch.Tensor
    lat: torch.Tensor
    alt: torch.Tensor
    time_s: torch.Tensor
    elapsed_s: torch.Tensor
    n_points: torch.Tensor
    metar: torch.Tensor | None
    obs: torch.Tensor

    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.__dict__.items() if v is not None}


@dataclass
class StepResult:
    outcome: torch.Tensor
    """int8 outcome of each episode after this transition (``RUNNING`` if it goes on)."""
    final_obs: torch.Tensor
    """[N, obs_dim] observation at the new point, before any reset (for bootstrapping)."""
    final_progress: torch.Tensor
    """Points so far / max_points at the new point, before any reset."""
    ended: torch.Tensor
    """Indices (int64) of the episodes that ended at this transition (outcome not ``RUNNING``), ascending."""


class TrajectoryEnv:
    """``n_envs`` episodes stepped together on ``weather.device``; finished ones restart in place."""

    def __init__(self, expert: ExpertSet, weather: TorchWeather | None, route: RouteConfig, n_envs: int,
                 max_points: int, uses_metar: bool, generator: torch.Generator, box: BoundingBox | None = None,
                 device: str | torch.device | None = None):
        """``box``: the region whose exit ends an episode (default: the route's box). ``weather`` None: the
        demonstrations have no NOAA block (a lake without GRIB), so neither has the state and nothing is looked
        up (a cube given for such demonstrations is not used); the episodes then run on ``device`` (default CPU);
        with a cube they run on its device."""
        if weather is None and expert.has_noaa:
            raise ValueError("TrajectoryEnv: the demonstrations have the NOAA block, so the state needs a weather cube")
        weather = weather if expert.has_noaa else None
        if uses_metar and not expert.has_metar:
            raise ValueError("TrajectoryEnv: uses_metar, but the demonstrations have no METAR features")
        self.device = weather.device if weather is not None else torch.device(device or "cpu")
        self.weather, self.route = weather, route
        self.box = route.bbox if box is None else box
        self.n_envs, self.max_points, self.uses_metar = n_envs, max_points, uses_metar
        self.generator = generator
        dev = dict(device=self.device)
        f64 = dict(dtype=torch.float64, **dev)
        self._offsets = torch.as_tensor(expert.offsets, dtype=torch.long, **dev)
        self._pts = {k: torch.as_tensor(getattr(expert, k), **f64)
                     for k in ("lon_deg", "lat_deg", "alt_m", "time_s", "elapsed_s")}
        self._metar = torch.as_tensor(expert.metar, dtype=torch.float32, **dev) if uses_metar else None
        # Starts are expert points: their weather is looked up once here, not at every reset.
        self._noaa = None if weather is None else torch.cat([
            weather.sample(*(self._pts[k][i:i + _LOOKUP_CHUNK] for k in ("lon_deg", "lat_deg", "alt_m", "time_s")))
            for i in range(0, self._pts["lon_deg"].shape[0], _LOOKUP_CHUNK)])
        self.state = self._starts(n_envs)

    # ---- starts --------------------------------------------------------------------------------
    def _starts(self, n: int) -> EnvState:
        """``n`` fresh episodes: a random non-final point of a random training trajectory (§5.1)."""
        gen_dev = self.generator.device
        f = torch.randint(0, self._offsets.numel() - 1, (n,), generator=self.generator, device=gen_dev).to(self.device)
        n_pairs = self._offsets[f + 1] - self._offsets[f] - 1
        u = torch.rand(n, generator=self.generator, device=gen_dev, dtype=torch.float64).to(self.device)
        k = torch.clamp((u * n_pairs).long(), max=n_pairs - 1)
        idx = self._offsets[f] + k
        p = {name: v[idx] for name, v in self._pts.items()}
        metar = self._metar[f] if self.uses_metar else None
        obs = build_obs(p["lon_deg"], p["lat_deg"], p["alt_m"], p["elapsed_s"],
                        None if self._noaa is None else self._noaa[idx], metar)
        return EnvState(p["lon_deg"], p["lat_deg"], p["alt_m"], p["time_s"], p["elapsed_s"],
                        torch.ones(n, dtype=torch.long, device=self.device), metar, obs)

    @property
    def progress(self) -> torch.Tensor:
        return self.state.n_points.to(torch.float32) / self.max_points

    # ---- transition ----------------------------------------------------------------------------
    def step(self, act_raw: torch.Tensor) -> StepResult:
        """Apply raw actions [N, 3]; finished episodes are replaced by fresh starts."""
        s = self.state
        a = act_raw.to(torch.float64)
        lon, lat, alt = s.lon + a[:, 0], s.lat + a[:, 1], s.alt + a[:, 2]
        time_s, elapsed_s = s.time_s + self.route.dt_s, s.elapsed_s + self.route.dt_s
        n_points = s.n_points + 1
        noaa = None if self.weather is None else self.weather.sample(lon, lat, alt, time_s)
        obs = build_obs(lon, lat, alt, elapsed_s, noaa, s.metar)
        outcome = outcome_after_step(self.route, lon, lat, n_points, self.max_points, self.box)
        ended = torch.nonzero(outcome != RUNNING).squeeze(1)
        result = StepResult(outcome, obs, n_points.to(torch.float32) / self.max_points, ended)
        new = EnvState(lon, lat, alt, time_s, elapsed_s, n_points, s.metar, obs)
        if ended.numel():
            fresh = self._starts(ended.numel())
            for name, t in new.tensors().items():
                if name in ("obs", "metar"):  # shared with the result or the previous state: a new tensor
                    setattr(new, name, t.index_put((ended,), getattr(fresh, name)))
                else:  # made by this step, owned by the new state alone
                    t.index_put_((ended,), getattr(fresh, name))
        self.state = new
        return result

    # ---- checkpointing -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.cpu() for k, v in self.state.tensors().items()}

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        if d["lon"].shape[0] != self.n_envs:
            raise ValueError(f"checkpointed env has {d['lon'].shape[0]} episodes, config has {self.n_envs}")
        kw = {k: v.to(self.device) for k, v in d.items()}
        kw.setdefault("metar", None)
        self.state = EnvState(**kw)
