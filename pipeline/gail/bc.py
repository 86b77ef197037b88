"""Behavioural cloning warm start (paper §4.3, §5.1): MSE between expert and policy actions with Adam,
100 epochs, 10-fold cross-validation.

Folds are grouped by flight, so a validation fold holds whole unseen trajectories. The cross-validation
measures the validation error; the returned policy is then fitted on all training flights with the same
schedule. Errors are reported in normalised action units (1.0 = predicting the expert mean action) and as
RMSE per action component in raw units.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.gail.config import GailConfig
from pipeline.gail.expert import ExpertSet
from pipeline.gail.networks import GaussianPolicy


@dataclass(frozen=True)
class BcReport:
    fold_val_mse_n: tuple[float, ...]
    """Validation MSE (normalised action units) of each fold."""
    val_mse_n: float
    """Mean validation MSE over folds."""
    val_rmse_raw: tuple[float, float, float]
    """Validation RMSE of (Δlon_deg, Δlat_deg, Δalt_m) per Δt, pooled over folds."""
    train_mse_n: float
    """Final policy's MSE on all training pairs."""
    n_pairs: int
    val_mse_n_per_component: tuple[float, float, float] = (float("nan"),) * 3
    """Validation MSE of each action component (normalised units), pooled over folds."""

    def to_dict(self) -> dict:
        return {"fold_val_mse_n": list(self.fold_val_mse_n), "val_mse_n": self.val_mse_n,
                "val_rmse_raw": list(self.val_rmse_raw), "train_mse_n": self.train_mse_n, "n_pairs": self.n_pairs,
                "val_mse_n_per_component": list(self.val_mse_n_per_component)}


def new_policy(expert: ExpertSet, uses_metar: bool, cfg: GailConfig, seed: int,
               device: str | torch.device = "cpu") -> GaussianPolicy:
    """A fresh policy whose normalisers hold the expert statistics."""
    log_std = cfg.log_std if cfg.policy_std == "fixed" else (cfg.log_std,) * 3
    policy = GaussianPolicy(expert.obs_names(uses_metar), cfg.hidden_sizes, log_std,
                            generator=torch.Generator().manual_seed(seed))
    policy.obs_norm.fit(torch.as_tensor(expert.observations(uses_metar)))
    policy.act_norm.fit(torch.as_tensor(expert.actions()))
    return policy.to(device)


def fit_bc(policy: GaussianPolicy, obs: torch.Tensor, act: torch.Tensor, epochs: int, lr: float, batch_size: int,
           generator: torch.Generator) -> float:
    """Train ``policy`` in place on raw (obs, act) by MSE on normalised actions; returns the final epoch's MSE."""
    opt = torch.optim.Adam(policy.net.parameters(), lr=lr)
    act_n = policy.act_norm(act)
    n = obs.shape[0]
    last = float("nan")
    for _ in range(epochs):
        perm = torch.randperm(n, generator=generator, device=generator.device).to(obs.device)
        total = 0.0
        for i in range(0, n, batch_size):
            j = perm[i:i + batch_size]
            loss = ((policy.mean_n(obs[j]) - act_n[j]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * j.numel()
        last = total / n
    return last


@torch.no_grad()
def mse_n(policy: GaussianPolicy, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """Per-component mean squared error in normalised action units."""
    return ((policy.mean_n(obs) - policy.act_norm(act)) ** 2).mean(0)


def behaviour_clone(expert: ExpertSet, cfg: GailConfig, uses_metar: bool, seed: int,
                    device: str | torch.device = "cpu",
                    on_progress: Callable[[dict], None] | None = None) -> tuple[GaussianPolicy, BcReport]:
    """k-fold CV (grouped by flight) then a final fit on all flights; returns (policy, report).

    With a learned log std (``cfg.policy_std``) the policy's σ per component is the RMS of the pooled
    cross-validation residuals (normalised units), bounded below by ``cfg.log_std_min``."""
    if expert.n_flights < cfg.bc_folds:
        raise ValueError(f"BC needs at least {cfg.bc_folds} flights for {cfg.bc_folds}-fold CV, got {expert.n_flights}")
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    folds = np.array_split(rng.permutation(expert.n_flights), cfg.bc_folds)
    pair_flight = expert.flight_of_point()[expert.pair_points()]
    obs = torch.as_tensor(expert.observations(uses_metar), device=device)
    act = torch.as_tensor(expert.actions(), device=device)
    fold_mse, sq_raw, sq_n, n_val = [], torch.zeros(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64), 0
    for k, val_flights in enumerate(folds):
        val = torch.as_tensor(np.isin(pair_flight, val_flights), device=device)
        policy = new_policy(expert, uses_metar, cfg, seed + 1 + k, device)
        fit_bc(policy, obs[~val], act[~val], cfg.bc_epochs, cfg.bc_lr, cfg.bc_batch_size, gen)
        fold_mse.append(float(mse_n(policy, obs[val], act[val]).mean()))
        with torch.no_grad():
            err = policy.act_norm.inverse(policy.mean_n(obs[val])) - act[val]
        sq_raw += (err.to(torch.float64) ** 2).sum(0).cpu()
        sq_n += mse_n(policy, obs[val], act[val]).to(torch.float64).cpu() * int(val.sum())
        n_val += int(val.sum())
        if on_progress:
            on_progress({"phase": "bc_cv", "fold": k + 1, "folds": cfg.bc_folds, "val_mse_n": fold_mse[-1]})
    policy = new_policy(expert, uses_metar, cfg, seed, device)
    train_mse = fit_bc(policy, obs, act, cfg.bc_epochs, cfg.bc_lr, cfg.bc_batch_size, gen)
    if policy.learned_std:
        # the maximum-likelihood σ of a Gaussian around BC's mean is the RMS of its residuals; the pooled
        # cross-validation residuals, not the training ones, so the noise is that of unseen flights
        with torch.no_grad():
            policy.log_std.copy_((0.5 * torch.log(sq_n / max(n_val, 1))).clamp_min(cfg.log_std_min)
                                 .to(policy.log_std))
    report = BcReport(
        fold_val_mse_n=tuple(fold_mse), val_mse_n=float(np.mean(fold_mse)),
        val_rmse_raw=tuple(float(x) for x in torch.sqrt(sq_raw / max(n_val, 1))),
        train_mse_n=float(mse_n(policy, obs, act).mean()) if train_mse == train_mse else float("nan"),
        n_pairs=int(obs.shape[0]),
        val_mse_n_per_component=tuple(float(x) for x in sq_n / max(n_val, 1)),
    )
    return policy, report
