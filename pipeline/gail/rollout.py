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
from pipeline.features import NOAA_FEATURES
from pipeline.gail.env import (
    LEFT_BOX,
    OUTCOME_NAMES,
    REACHED,
    RUNNING,
    TRUNCATED,
    EndingTest,
    build_obs,
)
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.weather_torch import TorchWeather
from pipeline.geo import haversine_term_of, haversine_terms

if TYPE_CHECKING:
    from pipeline.forecast.ground import GroundFloor

__all__ = ["StartBatch", "RolloutResult", "RolloutPart", "rollout", "rollout_parts", "REACHED", "LEFT_BOX",
           "TRUNCATED", "OUTCOME_NAMES", "NOISE_BLOCK_STEPS", "ROW_MULTIPLE"]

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
    part = RolloutPart(policy, start, route, max_steps, box, floor_m, start_generators)
    return rollout_parts([part], weather, n_runs, generator, deterministic=deterministic,
                         compact_below=compact_below, noise_correlation=noise_correlation,
                         floor_radius_m=floor_radius_m, near_noise=near_noise, ground=ground,
                         batch_invariant=batch_invariant, device=device)[0]


@dataclass(frozen=True)
class RolloutPart:
    """One policy's starts in a joint rollout (``rollout_parts``), with the rules its episodes end by: ``route``
    (its destination and arrival radius), ``max_steps`` points, leaving ``box`` (None: the route's box);
    ``floor_m`` and ``start_generators`` as in ``rollout``; ``n_runs`` and ``deterministic`` (None: the call's)
    its own runs per start and whether they take the mean action."""

    policy: GaussianPolicy
    start: StartBatch
    route: RouteConfig
    max_steps: int = 1000
    box: BoundingBox | None = None
    floor_m: np.ndarray | None = None
    start_generators: Sequence[torch.Generator] | None = None
    n_runs: int | None = None
    deterministic: bool | None = None


@torch.no_grad()
def rollout_parts(parts: Sequence[RolloutPart], weather: TorchWeather | None, n_runs: int,
                  generator: torch.Generator | None = None, *, deterministic: bool = False,
                  compact_below: float = 0.75, noise_correlation: float = 0.0, floor_radius_m: float = 30_000.0,
                  near_noise: tuple[float, float] | None = None, ground: GroundFloor | None = None,
                  batch_invariant: bool | None = None,
                  device: str | torch.device | None = None) -> list[RolloutResult]:
    """``rollout`` of several policies' starts in one batch: one result per part, each the one ``rollout`` gives
    for the part alone when every part has ``start_generators`` (the batch-invariant mode: a run's draws and
    actions do not depend on the rows beside it). The environment steps all parts' episodes together, so a step's
    look-ups and tests are paid once for all of them; each policy acts on its own rows. The parts share the
    destination (its floor and ``near_noise``), the weather and the arguments after ``deterministic`` (the
    default of a part's own); without ``start_generators``, ``generator`` draws every row's noise."""
    if not parts:
        raise ValueError("rollout_parts: no parts")
    first_route = parts[0].route
    dest = first_route.destination
    for p in parts[1:]:
        if (p.route.destination.lon_deg, p.route.destination.lat_deg, p.route.dt_s) != (
                dest.lon_deg, dest.lat_deg, first_route.dt_s):
            raise ValueError("rollout_parts: every part must fly to the same destination at the same Δt")
    if (parts[0].floor_m is None) != any(p.floor_m is None for p in parts) or \
            (parts[0].start_generators is None) != any(p.start_generators is None for p in parts):
        raise ValueError("rollout_parts: give floor_m and start_generators for every part or for none")
    if not 0.0 <= compact_below <= 1.0:
        raise ValueError(f"compact_below must be in [0, 1], got {compact_below}")
    if not 0.0 <= noise_correlation < 1.0:
        raise ValueError(f"noise_correlation must be in [0, 1), got {noise_correlation}")
    for p in parts:
        if p.policy.uses_noaa and weather is None:
            raise ValueError("this policy uses the six NOAA features (trained with GRIB): pass the month's weather "
                             "(TorchWeather)")
        if p.policy.uses_metar and p.start.metar is None:
            raise ValueError("this policy uses the five destination METAR features: pass StartBatch.metar [N, 5]")
        if p.start_generators is not None and len(p.start_generators) != len(p.start):
            raise ValueError(f"start_generators: one generator per start, got {len(p.start_generators)} for "
                             f"{len(p.start)} starts")
    dev = weather.device if weather is not None else torch.device(
        device if device is not None else next(parts[0].policy.parameters()).device)
    weather = weather if any(p.policy.uses_noaa for p in parts) else None
    runs_of = [n_runs if p.n_runs is None else int(p.n_runs) for p in parts]
    mean_of = [deterministic if p.deterministic is None else bool(p.deterministic) for p in parts]
    stochastic = not all(mean_of)
    generators = None if parts[0].start_generators is None else [p.start_generators for p in parts]
    if generators is None and stochastic and generator is None:
        raise ValueError("rollout_parts: pass a generator, or start_generators for every part")
    invariant = generators is not None if batch_invariant is None else bool(batch_invariant)
    policies = [p.policy.to(dev) for p in parts]

    def rep(values, dtype=torch.float64):
        cols = [torch.as_tensor(np.asarray(v), dtype=dtype, device=dev).reshape(len(p.start), -1).repeat_interleave(
            k, 0) for v, p, k in zip(values, parts, runs_of, strict=True)]
        return cols[0] if len(cols) == 1 else torch.cat(cols)

    lon, lat, alt = (rep([getattr(p.start, c) for p in parts])[:, 0] for c in ("lon_deg", "lat_deg", "alt_m"))
    time_s, elapsed = rep([p.start.time_s for p in parts])[:, 0], rep([p.start.elapsed_s for p in parts])[:, 0]
    uses_metar = [p.policy.uses_metar for p in parts]
    metar = rep([p.start.metar if u else np.zeros((len(p.start), 5)) for p, u in zip(parts, uses_metar, strict=True)],
                torch.float32) if any(uses_metar) else None
    bounds = np.cumsum([0] + [len(p.start) * k for p, k in zip(parts, runs_of, strict=True)])  # part i's rows
    m = int(bounds[-1])
    edges = torch.as_tensor(bounds[1:-1], device=dev)
    floor = None if parts[0].floor_m is None else rep([p.floor_m for p in parts])[:, 0]
    block: torch.Tensor | None = None  # [NOISE_BLOCK_STEPS, m, 3] draws of the start generators
    prev_noise = None
    t0 = time_s.clone()
    first = torch.stack([lon, lat, alt], 1)
    outcome = torch.full((m,), RUNNING, dtype=torch.int8, device=dev)
    rows = torch.arange(m, device=dev)  # batch row -> run
    alive = torch.ones(m, dtype=torch.bool, device=dev)  # per batch row
    # per stretch of steps between compactions: (its batch rows, its first step, per step (the rows' new points,
    # which rows were going)); a step's points are gathered once the rollout is over
    segments: list[tuple[torch.Tensor, int, list[tuple[torch.Tensor, torch.Tensor]]]] = [(rows, 1, [])]
    row_outcome = outcome.clone()  # per batch row; written to ``outcome`` at each compaction and at the end
    endings = _endings(parts, dev)
    max_steps = max(p.max_steps for p in parts)
    cut = bounds.tolist()  # part i's batch rows: cut[i]..cut[i + 1] (the batch keeps the runs' order)
    noaa = _noaa(weather, lon, lat, alt, time_s)
    n_steps = 0
    padded: list[_PaddedObs | None] = [None] * len(policies)  # per part, its rows' observation and noise buffers
    # the destination's circle tests (the noise near it, its floor) share one set of haversine terms per position
    dest_radii = [r for r, used in ((near_noise[0] if near_noise else 0.0, near_noise is not None and stochastic),
                                    (ground.radius_m if ground is not None else 0.0, ground is not None),
                                    (floor_radius_m, ground is None and floor is not None)) if used]
    band_m = max(dest_radii, default=0.0)
    dest_h = _dest_terms(lon, lat, dest, band_m) if near_noise is not None and stochastic else None
    for k in range(1, max_steps):
        n_alive = int(alive.sum())
        if n_alive == 0:
            break
        if n_alive < compact_below * rows.numel():
            keep = torch.nonzero(alive).squeeze(1)
            outcome[rows] = row_outcome
            rows, alive, row_outcome = rows[keep], alive[keep], row_outcome[keep]
            segments.append((rows, k, []))
            padded = [None] * len(policies)
            lon, lat, alt, time_s, elapsed = lon[keep], lat[keep], alt[keep], time_s[keep], elapsed[keep]
            noaa = noaa[keep] if noaa is not None else None
            metar = metar[keep] if metar is not None else None
            floor = floor[keep] if floor is not None else None
            dest_h = dest_h[keep] if dest_h is not None else None
            cut = [0, *torch.searchsorted(rows, edges).tolist(), rows.numel()]
        noise = None
        if stochastic:
            if generators is None:
                z = torch.randn((m, 3), generator=generator, device=dev, dtype=torch.float32)
            else:
                if (k - 1) % NOISE_BLOCK_STEPS == 0:
                    block = _noise_block(generators, runs_of, mean_of, dev)
                z = block[(k - 1) % NOISE_BLOCK_STEPS]
            if noise_correlation > 0.0:
                z = z if prev_noise is None else torch.add(z * (1.0 - noise_correlation ** 2) ** 0.5, prev_noise,
                                                           alpha=noise_correlation)
                prev_noise = z
            noise = z[rows]
            if near_noise is not None and dest_h is not None:  # no point near: every factor is 1
                near = torch.le(dest_h, haversine_term_of(near_noise[0]))
                noise = noise * torch.where(near, near_noise[1], 1.0).to(noise.dtype)[:, None]
        acts = []
        for i, policy in enumerate(policies):
            lo, hi = cut[i], cut[i + 1]
            if hi == lo:
                continue
            whole = lo == 0 and hi == rows.numel()
            part_noise = None if noise is None else (noise if whole else noise[lo:hi])
            if invariant:
                buf = padded[i]
                if buf is None or buf.rows != hi - lo:
                    buf = padded[i] = _PaddedObs(policy, hi - lo, None if not policy.uses_metar else
                                                 (metar if whole else metar[lo:hi]), dev)
                acts.append(buf.act(policy, *((v if whole else v[lo:hi]) for v in (lon, lat, alt, elapsed)),
                                    None if not policy.uses_noaa else (noaa if whole else noaa[lo:hi]),
                                    mean_of[i], part_noise))
            else:
                part_obs = build_obs(*((v if whole else v[lo:hi]) for v in (lon, lat, alt, elapsed)),
                                     None if not policy.uses_noaa else (noaa if whole else noaa[lo:hi]),
                                     None if not policy.uses_metar else (metar if whole else metar[lo:hi]))
                acts.append(policy.act(part_obs, generator, mean_of[i], noise=part_noise)[0])
        a = (acts[0] if len(acts) == 1 else torch.cat(acts)).to(torch.float64)
        lon, lat, alt = lon + a[:, 0], lat + a[:, 1], alt + a[:, 2]
        dest_h = _dest_terms(lon, lat, dest, band_m) if dest_radii else None
        if ground is not None:
            near = torch.zeros(lon.shape, dtype=torch.bool, device=dev) if dest_h is None else \
                torch.le(dest_h, haversine_term_of(ground.radius_m))
            alt = torch.maximum(alt, ground.at_torch(lon, lat, floor, near_destination=near))
        elif floor is not None and dest_h is not None:  # no point near: no floor
            alt = torch.where(torch.le(dest_h, haversine_term_of(floor_radius_m)), torch.maximum(alt, floor), alt)
        time_s, elapsed = time_s + first_route.dt_s, elapsed + first_route.dt_s
        noaa = _noaa(weather, lon, lat, alt, time_s)
        segments[-1][2].append((torch.stack([lon, lat, alt], 1), alive))
        n_steps = k
        if len(endings) == 1:
            new = endings[0](lon, lat, k + 1)
        else:
            new = torch.cat([e(lon[cut[i]:cut[i + 1]], lat[cut[i]:cut[i + 1]], k + 1) for i, e in enumerate(endings)])
        row_outcome = torch.where(alive, new, row_outcome)
        alive = alive & (new == RUNNING)
    outcome[rows] = row_outcome
    outcome = torch.where(outcome == RUNNING, torch.tensor(TRUNCATED, dtype=torch.int8, device=dev), outcome)
    positions = np.full((m, n_steps + 1, 3), np.nan)
    positions[:, 0] = first.cpu().numpy()
    lengths = np.ones(m, dtype=np.int64)  # the start, then one point per step a run was going
    for seg_rows, k0, seg in segments:  # step by step, so that no stretch is copied whole
        runs = seg_rows.cpu().numpy()
        for k, (pos, going) in enumerate(seg, start=k0):
            g = going.cpu().numpy()
            positions[runs[g], k] = pos.cpu().numpy()[g]
            lengths[runs[g]] += 1
        seg.clear()
    outcome, t0 = outcome.cpu().numpy(), t0.cpu().numpy()
    out = []
    for i in range(len(parts)):
        a, b = int(bounds[i]), int(bounds[i + 1])
        width = int(lengths[a:b].max()) if b > a else 1
        out.append(RolloutResult(positions=positions[a:b, :width].copy() if len(parts) > 1 else positions,
                                 lengths=lengths[a:b], outcome=outcome[a:b], time_s=t0[a:b]))
    return out


def _dest_terms(lon: torch.Tensor, lat: torch.Tensor, dest, band_m: float) -> torch.Tensor | None:
    """The points' haversine terms from the destination for its circle tests of radii up to ``band_m``
    (``pipeline.geo.haversine_terms``: a test of radius r is h ≤ sin²(r / 2R), as ``within_m``'s); None where none
    is within ``band_m`` of it in latitude, and so none within any of the radii."""
    return haversine_terms(lon, lat, dest.lon_deg, dest.lat_deg, band_m)


def _noise_block(generators: list, runs_of: list[int], mean_of: list[bool], dev) -> torch.Tensor:
    """[NOISE_BLOCK_STEPS, rows, 3] draws: each stochastic part's starts in order, ``NOISE_BLOCK_STEPS`` steps of all
    a start's runs from its own generator; zeros for a part that takes the mean action (it draws nothing)."""
    blocks = []
    for gens, k, mean in zip(generators, runs_of, mean_of, strict=True):
        if mean:
            blocks.append(torch.zeros((NOISE_BLOCK_STEPS, len(gens) * k, 3), device=dev, dtype=torch.float32))
        else:
            blocks.append(torch.stack([torch.randn((NOISE_BLOCK_STEPS, k, 3), generator=g, device=dev,
                                                   dtype=torch.float32) for g in gens], 1).reshape(
                NOISE_BLOCK_STEPS, len(gens) * k, 3))
    return blocks[0] if len(blocks) == 1 else torch.cat(blocks, 1)


def _endings(parts: Sequence[RolloutPart], dev) -> list[EndingTest]:
    """One ending test for all rows where the parts end their episodes alike, else one per part."""
    def rule(p: RolloutPart):
        box = p.route.bbox if p.box is None else p.box
        return (p.route.arrival_radius_m, p.max_steps, box.lon_min, box.lon_max, box.lat_min, box.lat_max)

    alike = all(rule(p) == rule(parts[0]) for p in parts[1:])
    return [EndingTest(p.route, p.max_steps, p.box, dev, torch.float64) for p in (parts[:1] if alike else parts)]


def _noaa(weather: TorchWeather | None, lon, lat, alt, time_s) -> torch.Tensor | None:
    """The NOAA block at the points (None for a policy without it: no look-up)."""
    return None if weather is None else weather.sample(lon, lat, alt, time_s)


class _PaddedObs:
    """One part's observations and noise in batch-invariant rollouts: ``policy.act`` evaluated on its ``rows``
    running rows padded with zero rows to a multiple of ``ROW_MULTIPLE`` (at least that many), so that each row's
    result is the one it has in any larger batch. The buffers are made once per row count (the METAR block, the
    same for a row all along, written then); each step writes the position, the elapsed time and the NOAA block
    into the running rows, as ``build_obs`` lays them out."""

    def __init__(self, policy: GaussianPolicy, rows: int, metar: torch.Tensor | None, dev):
        self.rows = rows
        padded = max(ROW_MULTIPLE, -(-rows // ROW_MULTIPLE) * ROW_MULTIPLE)
        self.obs = torch.zeros((padded, policy.obs_dim), dtype=torch.float32, device=dev)
        self.noise = torch.zeros((padded, 3), dtype=torch.float32, device=dev)
        if metar is not None:
            self.obs[:rows, -metar.shape[1]:] = metar
        self._noaa_cols = slice(4, 4 + len(NOAA_FEATURES)) if policy.uses_noaa else None

    def act(self, policy: GaussianPolicy, lon, lat, alt, elapsed, noaa, deterministic: bool,
            noise: torch.Tensor | None) -> torch.Tensor:
        """``policy.act`` (raw action) for the running rows at these positions."""
        n = self.rows
        self.obs[:n, :4] = torch.stack([lon, lat, alt, elapsed], dim=1)
        if noaa is not None:
            self.obs[:n, self._noaa_cols] = noaa
        if noise is not None and not deterministic:
            self.noise[:n] = noise
        act_raw, _ = policy.act(self.obs, None, deterministic, noise=self.noise if noise is not None else None)
        return act_raw[:n]
