"""One call per asset: BC warm start, GAIL from it, and the post-training checks (paper §4.3, §5.1)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from pipeline.gail.bc import BcReport, behaviour_clone
from pipeline.gail.config import GailConfig
from pipeline.gail.data import TrainingData, first_points
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.rollout import StartBatch, rollout
from pipeline.gail.trainer import GailResult, train_gail
from pipeline.gail.validation import held_out_starts
from pipeline.gail.warm import WarmStart
from pipeline.gail.weather_torch import TorchWeather


def bc_uses_metar(data: TrainingData, uses_metar: bool) -> bool:
    """Whether the policy takes the METAR block: asked for (OnePolicy) and present in every month read."""
    return bool(uses_metar and data.inputs.inputs.metar and data.expert.has_metar)


def train_bc_policy(data: TrainingData, cfg: GailConfig, uses_metar: bool, seed: int, device="cpu",
                    on_progress: Callable[[dict], None] | None = None,
                    warm: WarmStart | None = None) -> tuple[GaussianPolicy, BcReport]:
    """BC, the warm start of GAIL: k-fold CV on the training flights for the fixed budget, one fit scored on the
    calibration flights (``data.held_out``) with the held-out rule (``pipeline.gail.bc``), from ``warm``'s policy
    where there is one. ``uses_metar`` (OnePolicy) adds the METAR block where the lake has METAR in every month read
    (``data.inputs``), else the policy goes without."""
    metar = bc_uses_metar(data, uses_metar)
    start = warm.policy if warm is not None and warm.warm and cfg.held_out else None
    return behaviour_clone(data.expert, cfg, metar, seed, device, on_progress, held_out=data.held_out,
                           weather=_weather(data, device), route=data.route, start_policy=start,
                           started_from=None if warm is None else warm.record)


def train_gail_policy(data: TrainingData, bc_policy: GaussianPolicy, cfg: GailConfig, seed: int, device="cpu", *,
                      checkpoint_dir: str | Path | None = None, on_progress: Callable[[dict], None] | None = None,
                      progress_bar: bool = False, warm: bool = False,
                      warm_learners: dict | None = None,
                      on_score: Callable[[int, GaussianPolicy, dict], None] | None = None) -> GailResult:
    """GAIL (Algorithm 1) from the BC policy, resumable from ``checkpoint_dir``; without GRIB (``data.cube``
    None) no weather cube at all. With the held-out rule and at least ``cfg.eval_min_flights`` calibration flights
    it stops by ``cfg.gail_rule(warm)`` (``warm``: the BC policy is a warm start) and returns the best policy.
    ``warm_learners``: the warm start's discriminator and critic to carry on from (``WarmStart.learners``);
    ``on_score``: ``train_gail``'s."""
    if warm and cfg.warm_max_kl is not None:
        cfg = dataclasses.replace(cfg, max_kl=float(cfg.warm_max_kl))
    held = None
    if cfg.held_out and data.held_out is not None and data.held_out.n_flights >= cfg.eval_min_flights:
        held = held_out_starts(data.held_out, cfg.eval_fractions, cfg.eval_max_flights, seed)
    return train_gail(data.expert, _weather(data, device), data.route, bc_policy, cfg, seed,
                      checkpoint_dir=checkpoint_dir, on_progress=on_progress, progress_bar=progress_bar, device=device,
                      held_out=held, rule=cfg.gail_rule(warm), warm_learners=warm_learners if warm else None,
                      on_score=on_score)


def stopping_note(cfg: GailConfig, data: TrainingData) -> str:
    """Why a policy trained the fixed budget or by the held-out rule, in one line for its record and the log."""
    if not cfg.held_out:
        return "fixed budget (stopping=fixed)"
    n = 0 if data.held_out is None else data.held_out.n_flights
    if n < cfg.eval_min_flights:
        return (f"fixed budget: {n} calibration flights in this cluster, fewer than the {cfg.eval_min_flights} the "
                "held-out rule needs")
    return f"held-out rule on {min(n, cfg.eval_max_flights)} of {n} calibration flights"


def _weather(data: TrainingData, device) -> TorchWeather | None:
    return None if data.cube is None else TorchWeather(data.cube, device=device)


def policy_metadata(data: TrainingData, cfg: GailConfig, *, key: str, seed: int, **extra) -> dict:
    """What a saved policy records about its training, read back by the prediction core
    (``pipeline.predict.policies``): the region (``box_margin_deg``) and arrival radius its episodes ended at,
    plus the route, key, seeds, the inputs the lake had (``inputs``: which weather blocks, and the months that
    lacked one) and the caller's ``extra`` (preset, weather source, BC or GAIL summary)."""
    return {"route": data.route.name, "lake_inputs": data.inputs.inputs.to_dict(),
            "months_lacking": {k: list(v) for k, v in data.inputs.lacking.items()}, "key": key, "seed": seed, "box_margin_deg": float(cfg.box_margin_deg),
            "arrival_radius_m": float(data.route.arrival_radius_m), "n_flights": int(data.expert.n_flights),
            "configuration": cfg.configuration, "policy_std": cfg.policy_std, "matmul_dtype": cfg.matmul_dtype,
            "policy_average": float(cfg.policy_average), "months": list(data.months), **extra}


def policy_health(policy: GaussianPolicy, data: TrainingData, cfg: GailConfig, seed: int, device="cpu") -> dict:
    """Finite parameters, and the fraction of deterministic rollouts from flights' first points that reach
    the destination. ``passed`` compares it with ``cfg.min_reach_fraction``; ``blocking`` says whether a failure
    is an error (non-finite, or below ``cfg.block_reach_fraction``) rather than a weak policy."""
    finite = all(bool(torch.isfinite(t).all()) for t in policy.state_dict().values())
    ex = data.expert
    idx = first_points(ex, cfg.check_rollouts, np.random.default_rng(seed))
    f = np.searchsorted(ex.offsets, idx, side="right") - 1
    start = StartBatch(ex.lon_deg[idx], ex.lat_deg[idx], ex.alt_m[idx], ex.time_s[idx], ex.elapsed_s[idx],
                       ex.metar[f] if policy.uses_metar else None)
    res = rollout(policy, _weather(data, device), data.route, start, 1,
                  torch.Generator(device=device).manual_seed(seed), max_steps=cfg.max_points, deterministic=True,
                  box=data.route.bbox.padded(cfg.box_margin_deg), device=device)
    reach = float(res.reached.mean())
    ok = finite and bool(np.isfinite(res.positions[:, 0]).all())
    return {"finite": ok, "reach_fraction": reach,
            "threshold": cfg.min_reach_fraction, "block_threshold": cfg.block_reach_fraction,
            "n_rollouts": int(len(idx)), "mean_length": float(res.lengths.mean()),
            "passed": bool(ok and reach >= cfg.min_reach_fraction),
            "blocking": bool(not ok or reach < cfg.block_reach_fraction)}
