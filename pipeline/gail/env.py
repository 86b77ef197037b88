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

import numpy as np
import torch

from pipeline.config import BoundingBox, RouteConfig
from pipeline.features import METAR_FEATURES, NOAA_FEATURES
from pipeline.gail.expert import ExpertSet
from pipeline.gail.weather_torch import TorchWeather
from pipeline.geo import haversine_term_of

RUNNING, REACHED, LEFT_BOX, TRUNCATED = 0, 1, 2, 3
_LOOKUP_CHUNK = 1 << 16  # points per weather look-up when tabulating the start points (bounds the corner indices)
OUTCOME_NAMES = {RUNNING: "running", REACHED: "reached", LEFT_BOX: "left_box", TRUNCATED: "truncated"}


class EndingTest:
    """``outcome_after_step`` for one route, region and episode length, with its constants made once (on
    ``device``, in ``dtype``) instead of at every step."""

    def __init__(self, route: RouteConfig, max_points: int, box: BoundingBox | None = None,
                 device: str | torch.device = "cpu", dtype: torch.dtype = torch.float64):
        dest = route.destination
        box = route.bbox if box is None else box
        opts = dict(dtype=dtype, device=device)
        self.max_points = max_points
        self._dest = torch.tensor([[dest.lon_deg], [dest.lat_deg]], **opts)
        self._lower = torch.tensor([[box.lon_min], [box.lat_min]], **opts)
        self._upper = torch.tensor([[box.lon_max], [box.lat_max]], **opts)
        self._cos_dest_lat = math.cos(math.radians(dest.lat_deg))
        self._h_max = haversine_term_of(route.arrival_radius_m)

    def __call__(self, lon: torch.Tensor, lat: torch.Tensor, n_points: torch.Tensor | int) -> torch.Tensor:
        """Outcome per episode; ``n_points`` one count per episode, or one for all (a rollout's step)."""
        x = torch.stack([lon, lat])
        half_sin2 = torch.sub(self._dest, x).mul_(math.pi / 360).sin_().square_()
        h = torch.addcmul(half_sin2[1], half_sin2[0], torch.mul(x[1], math.pi / 180).cos_(), value=self._cos_dest_lat)
        reached = h <= self._h_max
        left = ((x < self._lower) | (x > self._upper)).any(0)
        if isinstance(n_points, int):
            out = torch.full(lon.shape, TRUNCATED if n_points >= self.max_points else RUNNING, dtype=torch.int8,
                             device=lon.device)
        else:
            out = (n_points >= self.max_points).to(torch.int8).mul_(TRUNCATED)
        return out.masked_fill_(left, LEFT_BOX).masked_fill_(reached, REACHED)


def outcome_after_step(route: RouteConfig, lon: torch.Tensor, lat: torch.Tensor, n_points: torch.Tensor,
                       max_points: int, box: BoundingBox | None = None) -> torch.Tensor:
    """Outcome code of each episode whose newest point is (lon, lat) and which now has ``n_points`` points.

    ``box`` is the region whose exit ends an episode (default: the route's box, paper §5.1; training and
    prediction pass it padded by ``pipeline.config.REGION_MARGIN_DEG``). Priority when several hold at once:
    reached, then left the box, then truncated.

    The arrival test compares the haversine term h = sin²(Δφ/2) + cos φ₁ cos φ₂ sin²(Δλ/2) with
    sin²(r / 2R) instead of the distance 2R·asin(√h) with r: the same test (the map is increasing), without
    the inverse sine and square root, and with the destination's terms computed once. Longitude and latitude
    are stacked into one [2, N] tensor, so both half-angle sines and both box sides take one operation each
    (``EndingTest``, which a caller stepping many times keeps).
    """
    return EndingTest(route, max_points, box, lon.device, lon.dtype)(lon, lat, n_points)


def build_obs(lon, lat, alt, elapsed_s, noaa: torch.Tensor | None, metar: torch.Tensor | None) -> torch.Tensor:
    """Raw observation [N, obs_dim] float32 in ``pipeline.gail.expert.obs_names`` order (``noaa`` None: a layout
    without the NOAA block)."""
    parts = [torch.stack([lon, lat, alt, elapsed_s], dim=1).to(torch.float32)]
    if noaa is not None:
        parts.append(noaa.to(torch.float32))
    if metar is not None:
        parts.append(metar.to(torch.float32))
    return torch.cat(parts, dim=1)


POS_COLUMNS = ("lon", "lat", "alt", "elapsed_s", "time_s")
"""Columns of ``EnvState.pos``: the observation's first four, then the absolute time."""


@dataclass
class EnvState:
    """Per-episode state. ``pos`` [N, 5] float64 (epoch seconds and degrees need it), columns ``POS_COLUMNS``;
    ``obs`` [N, obs_dim] the raw observation there, whose METAR block (OnePolicy) is the episode's METAR."""

    pos: torch.Tensor
    n_points: torch.Tensor
    obs: torch.Tensor
    uses_metar: bool = False

    lon = property(lambda self: self.pos[:, 0])
    lat = property(lambda self: self.pos[:, 1])
    alt = property(lambda self: self.pos[:, 2])
    elapsed_s = property(lambda self: self.pos[:, 3])
    time_s = property(lambda self: self.pos[:, 4])

    @property
    def metar(self) -> torch.Tensor | None:
        return self.obs[:, -len(METAR_FEATURES):] if self.uses_metar else None

    def tensors(self) -> dict[str, torch.Tensor]:
        """Named per-episode tensors (copies): the positions' columns, ``n_points``, ``obs`` and ``metar``."""
        out = {name: self.pos[:, k].clone() for k, name in enumerate(POS_COLUMNS)}
        out |= {"n_points": self.n_points.clone(), "obs": self.obs.clone()}
        if self.uses_metar:
            out["metar"] = self.metar.clone()
        return out


@dataclass
class StepResult:
    outcome: torch.Tensor
    """int8 outcome of each episode after this transition (``RUNNING`` if it goes on)."""
    final_obs: torch.Tensor
    """[N, obs_dim] observation at the new point, before any reset (for bootstrapping)."""
    n_points: torch.Tensor
    """Points of each episode at the new point, before any reset."""
    max_points: int
    done: torch.Tensor
    """Bool mask of the episodes that ended at this transition (outcome not ``RUNNING``)."""

    @property
    def ended(self) -> torch.Tensor:
        """Indices (int64) of the episodes that ended at this transition, ascending."""
        return torch.nonzero(self.done).squeeze(1)

    @property
    def final_progress(self) -> torch.Tensor:
        """Points so far / max_points at the new point, before any reset."""
        return self.n_points.to(torch.float32) / self.max_points


class TrajectoryEnv:
    """``n_envs`` episodes stepped together on ``weather.device``; finished ones restart in place."""

    def __init__(self, expert: ExpertSet, weather: TorchWeather | None, route: RouteConfig, n_envs: int,
                 max_points: int, uses_metar: bool, generator: torch.Generator, box: BoundingBox | None = None,
                 device: str | torch.device | None = None, masked_restarts: bool | None = None):
        """``box``: the region whose exit ends an episode (default: the route's box). ``weather`` None: the
        demonstrations have no NOAA block (a lake without GRIB), so neither has the state and nothing is looked
        up (a cube given for such demonstrations is not used); the episodes then run on ``device`` (default CPU);
        with a cube they run on its device.

        ``masked_restarts`` (default: on a CUDA device): every step draws a fresh start for every episode and
        keeps it where one ended, a fixed amount of work that never waits for the device; otherwise only the
        ended episodes draw one (on the CPU, where finding them costs nothing). Either is reproducible; they
        use the generator differently."""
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
        self.masked_restarts = self.device.type == "cuda" if masked_restarts is None else bool(masked_restarts)
        dev = dict(device=self.device)
        self._offsets = torch.as_tensor(expert.offsets, dtype=torch.long, **dev)
        self._n_pairs = self._offsets[1:] - self._offsets[:-1] - 1
        # Starts are expert points: their positions and whole observations (weather looked up once here, the
        # flight's METAR) are tabulated, so a restart is one gather from each table.
        self._start_pos = torch.as_tensor(np.column_stack([expert.lon_deg, expert.lat_deg, expert.alt_m,
                                                           expert.elapsed_s, expert.time_s]), dtype=torch.float64,
                                          **dev)
        p = self._start_pos
        noaa = None if weather is None else torch.cat([
            weather.sample(p[i:i + _LOOKUP_CHUNK, 0], p[i:i + _LOOKUP_CHUNK, 1], p[i:i + _LOOKUP_CHUNK, 2],
                           p[i:i + _LOOKUP_CHUNK, 4]) for i in range(0, p.shape[0], _LOOKUP_CHUNK)])
        metar = None
        if uses_metar:
            metar = torch.as_tensor(expert.metar, dtype=torch.float32, **dev)[
                torch.as_tensor(expert.flight_of_point(), dtype=torch.long, **dev)]
        self._start_obs = build_obs(p[:, 0], p[:, 1], p[:, 2], p[:, 3], noaa, metar)
        self._n_pos = 4 + (0 if weather is None else len(NOAA_FEATURES))  # columns of obs made at every step
        self._endings = EndingTest(route, max_points, self.box, self.device)
        self.state = self._starts(n_envs)

    # ---- starts --------------------------------------------------------------------------------
    def _start_points(self, n: int) -> torch.Tensor:
        """Expert points of ``n`` fresh episodes: a random non-final point of a random training trajectory (§5.1)."""
        gen_dev = self.generator.device
        f = torch.randint(0, self._offsets.numel() - 1, (n,), generator=self.generator, device=gen_dev).to(self.device)
        n_pairs = self._n_pairs[f]
        u = torch.rand(n, generator=self.generator, device=gen_dev, dtype=torch.float64).to(self.device)
        return torch.minimum(u.mul_(n_pairs).long(), n_pairs - 1).add_(self._offsets[f])

    def _starts(self, n: int) -> EnvState:
        idx = self._start_points(n)
        return EnvState(self._start_pos[idx], torch.ones(n, dtype=torch.long, device=self.device),
                        self._start_obs[idx], self.uses_metar)

    @property
    def progress(self) -> torch.Tensor:
        return self.state.n_points.to(torch.float32) / self.max_points

    # ---- transition ----------------------------------------------------------------------------
    def step(self, act_raw: torch.Tensor, out_obs: torch.Tensor | None = None,
             out_outcome: torch.Tensor | None = None) -> StepResult:
        """Apply raw actions [N, 3]; finished episodes are replaced by fresh starts.

        ``out_obs`` [N, obs_dim], ``out_outcome`` [N] int8: where to write the observation at the new points
        (before any reset) and the outcomes, instead of new tensors (the rollout segment's buffers)."""
        s = self.state
        pos = torch.empty_like(s.pos)
        torch.add(s.pos[:, :3], act_raw, out=pos[:, :3])
        torch.add(s.pos[:, 3:], self.route.dt_s, out=pos[:, 3:])
        n_points = s.n_points + 1
        obs = torch.empty_like(s.obs) if out_obs is None else out_obs
        obs[:, :4] = pos[:, :4]
        if self.weather is not None:
            self.weather.sample(pos[:, 0], pos[:, 1], pos[:, 2], pos[:, 4], out=obs[:, 4:self._n_pos])
        if self.uses_metar:
            obs[:, self._n_pos:] = s.obs[:, self._n_pos:]
        outcome = self._endings(pos[:, 0], pos[:, 1], n_points)
        if out_outcome is not None:
            outcome = out_outcome.copy_(outcome)
        done = outcome != RUNNING
        result = StepResult(outcome, obs, n_points, self.max_points, done)
        if self.masked_restarts:  # a fresh start drawn for every episode, kept where one ended: no device sync
            idx = self._start_points(self.n_envs)
            pos = torch.where(done[:, None], self._start_pos[idx], pos)
            n_points = n_points.masked_fill(done, 1)  # the result keeps the points before the reset
            new_obs = torch.where(done[:, None], self._start_obs[idx], obs)  # ``obs`` is the result's
        else:  # fresh starts drawn for the ended episodes only
            ended = torch.nonzero(done).squeeze(1)
            new_obs = obs
            if ended.numel():
                idx = self._start_points(ended.numel())
                pos.index_copy_(0, ended, self._start_pos[idx])
                n_points = n_points.index_fill(0, ended, 1)
                new_obs = obs.index_copy(0, ended, self._start_obs[idx])
        self.state = EnvState(pos, n_points, new_obs, self.uses_metar)
        return result

    # ---- checkpointing -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.cpu() for k, v in self.state.tensors().items()}

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        if d["lon"].shape[0] != self.n_envs:
            raise ValueError(f"checkpointed env has {d['lon'].shape[0]} episodes, config has {self.n_envs}")
        kw = {k: v.to(self.device) for k, v in d.items()}
        pos = torch.stack([kw[k].to(torch.float64) for k in POS_COLUMNS], dim=1)
        self.state = EnvState(pos, kw["n_points"], kw["obs"], self.uses_metar)
