"""Batched policy rollouts for prediction and evaluation (paper §5.1: "uses G to generate roll-outs").

Every (start, run) pair is one episode; all step together on the weather's device until each has reached
the destination, left the box or has ``max_steps`` points (start included; paper: 1000). Same transition,
weather look-up and termination rules as the training environment (``pipeline.gail.env``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from pipeline.config import BoundingBox, RouteConfig
from pipeline.gail.env import (
    LEFT_BOX,
    OUTCOME_NAMES,
    REACHED,
    RUNNING,
    TRUNCATED,
    build_obs,
    outcome_after_step,
)
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.weather_torch import TorchWeather
from pipeline.geo import haversine_m

if TYPE_CHECKING:
    from pipeline.forecast.ground import GroundFloor

__all__ = ["StartBatch", "RolloutResult", "rollout", "REACHED", "LEFT_BOX", "TRUNCATED", "OUTCOME_NAMES",
           "NOISE_BLOCK_STEPS", "ROW_MULTIPLE"]

NOISE_BLOCK_STEPS = 64
"""With one generator per start, each start's noise is drawn in blocks of this many steps (all its runs at
once), so its draws depend on its generator and run count only, never on the batch it is rolled out in."""
ROW_MULTIPLE = 16
"""Batch-invariant rollouts evaluate the policy on the running rows padded to a multiple of this (at least this
many): torch's CPU matrix product may round a row's last bits differently for a few rows than for many (a
14→256→256→3 float32 MLP, one thread: 1–3 rows differ from a large batch on one CPU, 1–11 rows on another;
padded to 16 rows, none)."""


@dataclass(frozen=True)
class StartBatch:
    """N initial states. ``time_s`` is absolute epoch seconds (for the weather), ``elapsed_s`` the seconds
    since the flight's first point (the state's t, §3); ``metar`` [N, 5] for OnePolicy, else None."""

    lon_deg: np.ndarray
    lat_deg: np.ndarray
    alt_m: np.ndarray
    time_s: np.ndarray
    elapsed_s: np.ndarray
    metar: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.asarray(self.lon_deg).reshape(-1).shape[0])


@dataclass(frozen=True)
class RolloutResult:
    positions: np.ndarray
    """[N·n_runs, T_max+1, 3] (lon_deg, lat_deg, alt_m); NaN after each episode's end. Row i·n_runs + r."""
    lengths: np.ndarray
    """[N·n_runs] number of valid points, start included."""
    outcome: np.ndarray
    """[N·n_runs] int8: ``REACHED`` (1), ``LEFT_BOX`` (2) or ``TRUNCATED`` (3); names in ``OUTCOME_NAMES``."""
    time_s: np.ndarray
    """[N·n_runs] absolute start time of each row (the time of point k is time_s + k·Δt)."""

    @property
    def reached(self) -> np.ndarray:
        return self.outcome == REACHED


@torch.no_grad()
def rollout(policy: GaussianPolicy, weather: TorchWeather | None, route: RouteConfig, start: StartBatch, n_runs: int,
            generator: torch.Generator, max_steps: int = 1000, deterministic: bool = False,
            box: BoundingBox | None = None, compact_below: float = 0.75, noise_correlation: float = 0.0,
            floor_m: np.ndarray | None = None, floor_radius_m: float = 30_000.0,
            near_noise: tuple[float, float] | None = None, ground: GroundFloor | None = None,
            start_generators: Sequence[torch.Generator] | None = None,
            batch_invariant: bool | None = None, device: str | torch.device | None = None) -> RolloutResult:
    """Roll ``policy`` out ``n_runs`` times from each start; see ``RolloutResult`` for the layout.

    A run ends on arrival, at ``max_steps`` points, or on leaving ``box`` (default: the route's box;
    training and prediction pass the padded region, ``pipeline.config.REGION_MARGIN_DEG``).

    Finished runs are dropped from the batch once fewer than ``compact_below`` of its rows are still
    running (0 = never), so the policy and the weather look-up only see running episodes. The Gaussian noise
    is drawn for all N·n_runs rows every step, whichever are still in the batch, so every run gets the same
    draws as without dropping, and the same points up to float32 rounding (a matrix product over fewer rows
    may round its last bits differently).

    ``generator`` must live on ``weather.device`` (it draws the policy's Gaussian noise).

    A policy trained without GRIB (``policy.uses_noaa`` False) has no NOAA block: the runs look nothing up, and
    ``weather`` may be None (a cube given is not used, but its device is kept); without one they run on
    ``device`` (default: the policy's).
    A policy with the NOAA block and no ``weather`` is an error.

    ``noise_correlation`` ρ makes each run's noise an AR(1) process, ε_k = ρ ε_{k−1} + √(1 − ρ²) z_k: the same
    N(0, 1) marginal per step as the paper's independent draws (ρ = 0, those very draws), but consecutive steps
    deviate the same way, as an aircraft off its nominal path stays off it, instead of zig-zagging about it.
    ``floor_m`` (one value per start): within ``floor_radius_m`` of the destination no point goes below it (the
    terrain at the aerodrome: its field pressure altitude); None = no floor (the paper's environment).
    ``near_noise`` (radius_m, factor): a run whose position lies within radius_m of the destination draws its
    step's noise × factor (its log std + ln factor there); None = the same noise everywhere.

    ``ground`` (``pipeline.forecast.ground.GroundFloor``): no new point goes below ``ground.at_torch`` anywhere,
    with ``floor_m`` (or, without it, the destination's field elevation) as the destination's floor within
    ``ground.radius_m`` (``floor_radius_m`` is then unused); None = only ``floor_m`` as above.

    ``start_generators`` (one per start, on ``weather.device``): start i's noise comes from its own generator,
    ``NOISE_BLOCK_STEPS`` steps of all its runs per draw, so that a start's runs are the same whichever other
    starts share the batch; ``generator`` is then unused. ``batch_invariant`` (default: whether
    ``start_generators`` is given) evaluates the policy on the running rows padded to a multiple of
    ``ROW_MULTIPLE`` rows, so that a row's action does not depend on how many rows are running (stochastic or
    ``deterministic``). Without either (the default): one draw for all rows per step from ``generator`` and
    the policy on the running rows as they are, as the paper's settings are rolled out.
    """
    if policy.uses_noaa and weather is None:
        raise ValueError("this policy uses the six NOAA features (trained with GRIB): pass the month's weather "
                         "(TorchWeather)")
    dev = weather.device if weather is not None else torch.device(
        device if device is not None else next(policy.parameters()).device)
    weather = weather if policy.uses_noaa else None
    n = len(start)
    if policy.uses_metar and start.metar is None:
        raise ValueError("this policy uses the five destination METAR features: pass StartBatch.metar [N, 5]")
    if not 0.0 <= compact_below <= 1.0:
        raise ValueError(f"compact_below must be in [0, 1], got {compact_below}")
    if not 0.0 <= noise_correlation < 1.0:
        raise ValueError(f"noise_correlation must be in [0, 1), got {noise_correlation}")
    if start_generators is not None and len(start_generators) != n:
        raise ValueError(f"start_generators: one generator per start, got {len(start_generators)} for {n} starts")
    invariant = start_generators is not None if batch_invariant is None else bool(batch_invariant)
    policy = policy.to(dev)

    def rep(a, dtype=torch.float64):
        return torch.as_tensor(np.asarray(a), dtype=dtype, device=dev).reshape(n, -1).repeat_interleave(n_runs, 0)

    lon, lat, alt = rep(start.lon_deg)[:, 0], rep(start.lat_deg)[:, 0], rep(start.alt_m)[:, 0]
    time_s, elapsed = rep(start.time_s)[:, 0], rep(start.elapsed_s)[:, 0]
    metar = rep(start.metar, torch.float32) if policy.uses_metar else None
    m = n * n_runs
    floor = None if floor_m is None else rep(floor_m)[:, 0]
    block: torch.Tensor | None = None  # [NOISE_BLOCK_STEPS, m, 3] draws of start_generators
    dest = route.destination
    prev_noise = None
    t0 = time_s.clone()
    first = torch.stack([lon, lat, alt], 1)
    outcome = torch.full((m,), RUNNING, dtype=torch.int8, device=dev)
    lengths = torch.ones(m, dtype=torch.long, device=dev)
    rows = torch.arange(m, device=dev)  # batch row -> run
    alive = torch.ones(m, dtype=torch.bool, device=dev)  # per batch row
    obs = build_obs(lon, lat, alt, elapsed, _noaa(weather, lon, lat, alt, time_s), metar)
    steps: list[tuple[torch.Tensor, torch.Tensor]] = []  # per step: (runs still going, their new points)
    for k in range(1, max_steps):
        n_alive = int(alive.sum())
        if n_alive == 0:
            break
        if n_alive < compact_below * rows.numel():
            keep = torch.nonzero(alive).squeeze(1)
            rows, alive, obs = rows[keep], alive[keep], obs[keep]
            lon, lat, alt, time_s, elapsed = lon[keep], lat[keep], alt[keep], time_s[keep], elapsed[keep]
            metar = metar[keep] if metar is not None else None
            floor = floor[keep] if floor is not None else None
        noise = None
        if not deterministic:
            if start_generators is None:
                z = torch.randn((m, 3), generator=generator, device=dev, dtype=obs.dtype)
            else:
                if (k - 1) % NOISE_BLOCK_STEPS == 0:
                    block = torch.stack([torch.randn((NOISE_BLOCK_STEPS, n_runs, 3), generator=g, device=dev,
                                                     dtype=obs.dtype) for g in start_generators], 1).reshape(
                        NOISE_BLOCK_STEPS, m, 3)
                z = block[(k - 1) % NOISE_BLOCK_STEPS]
            if noise_correlation > 0.0:
                z = z if prev_noise is None else torch.add(z * (1.0 - noise_correlation ** 2) ** 0.5, prev_noise,
                                                           alpha=noise_correlation)
                prev_noise = z
            noise = z[rows]
            if near_noise is not None:
                near = haversine_m(lon, lat, torch.full_like(lon, dest.lon_deg), torch.full_like(lat, dest.lat_deg))
                noise = noise * torch.where(near <= near_noise[0], near_noise[1], 1.0).to(noise.dtype)[:, None]
        if invariant:
            act_raw = _act_padded(policy, obs, deterministic, noise)
        else:
            act_raw, _ = policy.act(obs, generator, deterministic, noise=noise)
        a = act_raw.to(torch.float64)
        lon, lat, alt = lon + a[:, 0], lat + a[:, 1], alt + a[:, 2]
        if ground is not None:
            alt = torch.maximum(alt, ground.at_torch(lon, lat, floor))
        elif floor is not None:
            near = haversine_m(lon, lat, torch.full_like(lon, dest.lon_deg), torch.full_like(lat, dest.lat_deg))
            alt = torch.where(near <= floor_radius_m, torch.maximum(alt, floor), alt)
        time_s, elapsed = time_s + route.dt_s, elapsed + route.dt_s
        obs = build_obs(lon, lat, alt, elapsed, _noaa(weather, lon, lat, alt, time_s), metar)
        going = rows[alive]
        steps.append((going, torch.stack([lon, lat, alt], 1)[alive]))
        lengths[going] += 1
        new = outcome_after_step(route, lon, lat, torch.full_like(lon, k + 1, dtype=torch.long), max_steps, box)
        outcome[going] = new[alive]
        alive = alive & (new == RUNNING)
    outcome = torch.where(outcome == RUNNING, torch.tensor(TRUNCATED, dtype=torch.int8, device=dev), outcome)
    positions = np.full((m, len(steps) + 1, 3), np.nan)
    positions[:, 0] = first.cpu().numpy()
    for k, (going, pos) in enumerate(steps, start=1):
        positions[going.cpu().numpy(), k] = pos.cpu().numpy()
    return RolloutResult(positions=positions, lengths=lengths.cpu().numpy(), outcome=outcome.cpu().numpy(),
                         time_s=t0.cpu().numpy())


def _noaa(weather: TorchWeather | None, lon, lat, alt, time_s) -> torch.Tensor | None:
    """The NOAA block at the points (None for a policy without it: no look-up)."""
    return None if weather is None else weather.sample(lon, lat, alt, time_s)


def _act_padded(policy: GaussianPolicy, obs: torch.Tensor, deterministic: bool,
                noise: torch.Tensor | None) -> torch.Tensor:
    """``policy.act`` (raw action) for the rows of ``obs``, evaluated on them padded with zero rows to a multiple
    of ``ROW_MULTIPLE`` (at least that many), so that each row's result is the one it has in any larger batch."""
    rows = obs.shape[0]
    padded = max(ROW_MULTIPLE, -(-rows // ROW_MULTIPLE) * ROW_MULTIPLE)
    if padded > rows:
        obs = torch.cat([obs, obs.new_zeros((padded - rows, obs.shape[1]))])
        if noise is not None:
            noise = torch.cat([noise, noise.new_zeros((padded - rows, noise.shape[1]))])
    act_raw, _ = policy.act(obs, None, deterministic, noise=noise)
    return act_raw[:rows]
