"""Behavioural cloning warm start (paper §4.3, §5.1): MSE between expert and policy actions with Adam,
100 epochs, 10-fold cross-validation.

Folds are grouped by flight, so a validation fold holds whole unseen trajectories. The cross-validation
measures the validation error; the returned policy is then fitted on all training flights with the same
schedule. Errors are reported in normalised action units (1.0 = predicting the expert mean action) and as
RMSE per action component in raw units.

With the held-out rule (``GailConfig.stopping = "held_out"``) and the route's calibration flights given, BC fits
once instead: the calibration flights are its validation, scored every ``bc_eval_every`` epochs by mean-action
rollouts (``pipeline.gail.validation``), and the best-scoring epoch's policy is kept (``pipeline.gail.stopping``).
A warm start (the previous month's policy) is fine-tuned the same way for at most ``warm_bc_epochs``.
``bc_max_pairs_per_epoch`` draws each epoch's pairs by whole flights, so an epoch's cost stops growing with the
number of flights.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from pipeline.gail.config import GailConfig
from pipeline.gail.expert import ExpertSet
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.stopping import Stopper
from pipeline.gail.validation import held_out_score, held_out_starts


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
    validation: str = "cv"
    """``cv``: k-fold CV on the training flights; ``held_out``: the calibration flights (no folds)."""
    stopping: dict = field(default_factory=dict)
    """The stopping rule's summary (``pipeline.gail.stopping.Stopper.summary``); empty for the fixed budget."""
    epochs: int = 0
    """Epochs of the returned policy's fit."""
    started_from: dict | None = None
    """The warm start's provenance (the previous policy's record); None from scratch."""

    def to_dict(self) -> dict:
        return {"fold_val_mse_n": list(self.fold_val_mse_n), "val_mse_n": self.val_mse_n,
                "val_rmse_raw": list(self.val_rmse_raw), "train_mse_n": self.train_mse_n, "n_pairs": self.n_pairs,
                "val_mse_n_per_component": list(self.val_mse_n_per_component), "validation": self.validation,
                "stopping": self.stopping, "epochs": self.epochs, "started_from": self.started_from}


def new_policy(expert: ExpertSet, uses_metar: bool, cfg: GailConfig, seed: int,
               device: str | torch.device = "cpu") -> GaussianPolicy:
    """A fresh policy whose normalisers hold the expert statistics."""
    log_std = cfg.log_std if cfg.policy_std == "fixed" else (cfg.log_std,) * 3
    policy = GaussianPolicy(expert.obs_names(uses_metar), cfg.hidden_sizes, log_std,
                            generator=torch.Generator().manual_seed(seed))
    policy.obs_norm.fit(torch.as_tensor(expert.observations(uses_metar)))
    policy.act_norm.fit(torch.as_tensor(expert.actions()))
    return policy.to(device)


def epoch_pairs(pair_flight: np.ndarray, max_pairs: int, rng: np.random.Generator) -> np.ndarray | None:
    """Rows of one epoch's pairs: whole flights in a random order until ``max_pairs`` rows (None = every pair, when
    ``max_pairs`` is 0 or not below the number of pairs)."""
    n = len(pair_flight)
    if max_pairs <= 0 or max_pairs >= n:
        return None
    flights, starts, counts = np.unique(pair_flight, return_index=True, return_counts=True)
    order = rng.permutation(len(flights))
    take = order[:int(np.searchsorted(np.cumsum(counts[order]), max_pairs)) + 1]
    return np.concatenate([np.arange(starts[f], starts[f] + counts[f]) for f in np.sort(take)])


def _epoch(policy: GaussianPolicy, opt: torch.optim.Optimizer, obs: torch.Tensor, act_n: torch.Tensor,
           rows: np.ndarray | None, batch_size: int, generator: torch.Generator) -> float:
    """One epoch of Adam on the MSE of normalised actions over ``rows`` (None = all); its mean loss."""
    n = obs.shape[0] if rows is None else len(rows)
    perm = torch.randperm(n, generator=generator, device=generator.device).to(obs.device)
    if rows is not None:
        perm = torch.as_tensor(rows, device=obs.device)[perm]
    total = 0.0
    for i in range(0, n, batch_size):
        j = perm[i:i + batch_size]
        loss = ((policy.mean_n(obs[j]) - act_n[j]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total += float(loss.detach()) * j.numel()
    return total / max(n, 1)


def fit_bc(policy: GaussianPolicy, obs: torch.Tensor, act: torch.Tensor, epochs: int, lr: float, batch_size: int,
           generator: torch.Generator, pair_flight: np.ndarray | None = None, max_pairs_per_epoch: int = 0,
           rng: np.random.Generator | None = None) -> float:
    """Train ``policy`` in place on raw (obs, act) by MSE on normalised actions; returns the final epoch's MSE.
    With ``pair_flight`` (the flight of each row) and ``max_pairs_per_epoch`` > 0 each epoch sees whole flights
    drawn afresh up to that many rows (``epoch_pairs``)."""
    opt = torch.optim.Adam(policy.net.parameters(), lr=lr)
    act_n = policy.act_norm(act)
    rng = rng or np.random.default_rng(0)
    last = float("nan")
    for _ in range(epochs):
        rows = None if pair_flight is None else epoch_pairs(pair_flight, max_pairs_per_epoch, rng)
        last = _epoch(policy, opt, obs, act_n, rows, batch_size, generator)
    return last


@torch.no_grad()
def mse_n(policy: GaussianPolicy, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """Per-component mean squared error in normalised action units."""
    return ((policy.mean_n(obs) - policy.act_norm(act)) ** 2).mean(0)


def behaviour_clone(expert: ExpertSet, cfg: GailConfig, uses_metar: bool, seed: int,
                    device: str | torch.device = "cpu",
                    on_progress: Callable[[dict], None] | None = None, *, held_out: ExpertSet | None = None,
                    weather=None, route=None, start_policy: GaussianPolicy | None = None,
                    started_from: dict | None = None) -> tuple[GaussianPolicy, BcReport]:
    """k-fold CV (grouped by flight) then a final fit on all flights; returns (policy, report).

    With a learned log std (``cfg.policy_std``) the policy's σ per component is the RMS of the pooled
    cross-validation residuals (normalised units), bounded below by ``cfg.log_std_min``.

    With ``cfg.stopping == "held_out"``, ``held_out`` (the calibration flights, at least ``cfg.eval_min_flights``),
    the en-route ``weather`` (a ``TorchWeather`` or None without GRIB) and the episode ``route``: one fit scored on
    the held-out flights (module doc), from ``start_policy`` (a warm start, recorded as ``started_from``) or from
    scratch."""
    if cfg.held_out and held_out is not None and held_out.n_flights >= cfg.eval_min_flights and route is not None:
        return _held_out_fit(expert, cfg, uses_metar, seed, device, on_progress, held_out, weather, route,
                             start_policy, started_from)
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
        fit_bc(policy, obs[~val], act[~val], cfg.bc_epochs, cfg.bc_lr, cfg.bc_batch_size, gen,
               pair_flight[~val.cpu().numpy()], cfg.bc_max_pairs_per_epoch, rng)
        fold_mse.append(float(mse_n(policy, obs[val], act[val]).mean()))
        with torch.no_grad():
            err = policy.act_norm.inverse(policy.mean_n(obs[val])) - act[val]
        sq_raw += (err.to(torch.float64) ** 2).sum(0).cpu()
        sq_n += mse_n(policy, obs[val], act[val]).to(torch.float64).cpu() * int(val.sum())
        n_val += int(val.sum())
        if on_progress:
            on_progress({"phase": "bc_cv", "fold": k + 1, "folds": cfg.bc_folds, "val_mse_n": fold_mse[-1]})
    policy = new_policy(expert, uses_metar, cfg, seed, device)
    train_mse = fit_bc(policy, obs, act, cfg.bc_epochs, cfg.bc_lr, cfg.bc_batch_size, gen, pair_flight,
                       cfg.bc_max_pairs_per_epoch, rng)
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
        val_mse_n_per_component=tuple(float(x) for x in sq_n / max(n_val, 1)), epochs=cfg.bc_epochs,
    )
    return policy, report


def _held_out_fit(expert: ExpertSet, cfg: GailConfig, uses_metar: bool, seed: int, device, on_progress,
                  held_out: ExpertSet, weather, route, start_policy: GaussianPolicy | None,
                  started_from: dict | None) -> tuple[GaussianPolicy, BcReport]:
    """One fit of at most ``bc_epochs`` (``warm_bc_epochs`` from a warm start) epochs, scored on the held-out
    flights by the BC rule; the best-scoring epoch's policy and the held-out action errors."""
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    obs = torch.as_tensor(expert.observations(uses_metar), device=device)
    act = torch.as_tensor(expert.actions(), device=device)
    pair_flight = expert.flight_of_point()[expert.pair_points()]
    if start_policy is not None:
        policy = copy.deepcopy(start_policy).to(device)
        epochs = cfg.warm_bc_epochs
    else:
        policy = new_policy(expert, uses_metar, cfg, seed, device)
        epochs = cfg.bc_epochs
    starts = held_out_starts(held_out, cfg.eval_fractions, cfg.eval_max_flights, seed)
    if starts is None:  # no held-out flight has a point after its start: the fixed budget
        return behaviour_clone(expert, dataclasses.replace(cfg, stopping="fixed"), uses_metar, seed, device,
                               on_progress)
    stopper = Stopper(cfg.bc_rule(warm=start_policy is not None))

    def score(epoch: int) -> bool:
        s = held_out_score(policy, starts, weather, route, max_steps=cfg.max_points,
                           box_margin_deg=cfg.box_margin_deg, device=device)
        stop = stopper.observe(epoch, s, policy)
        if on_progress:
            on_progress({"phase": "bc_held_out", "epoch": epoch, "epochs": epochs, **s})
        return stop

    opt = torch.optim.Adam(policy.net.parameters(), lr=cfg.bc_lr)
    act_n = policy.act_norm(act)
    done = 0
    if not score(0):
        for epoch in range(1, epochs + 1):
            _epoch(policy, opt, obs, act_n, epoch_pairs(pair_flight, cfg.bc_max_pairs_per_epoch, rng),
                   cfg.bc_batch_size, gen)
            done = epoch
            if stopper.rule.due(epoch, epochs) and score(epoch):
                break
    stopper.restore_best(policy)
    h_obs = torch.as_tensor(held_out.observations(uses_metar), device=device)
    h_act = torch.as_tensor(held_out.actions(), device=device)
    with torch.no_grad():
        err = policy.act_norm.inverse(policy.mean_n(h_obs)) - h_act
    per_component = mse_n(policy, h_obs, h_act).to(torch.float64).cpu()
    if policy.learned_std:
        with torch.no_grad():
            policy.log_std.copy_((0.5 * torch.log(per_component)).clamp_min(cfg.log_std_min).to(policy.log_std))
    report = BcReport(
        fold_val_mse_n=(), val_mse_n=float(per_component.mean()),
        val_rmse_raw=tuple(float(x) for x in torch.sqrt((err.to(torch.float64) ** 2).mean(0)).cpu()),
        train_mse_n=float(mse_n(policy, obs, act).mean()), n_pairs=int(obs.shape[0]),
        val_mse_n_per_component=tuple(float(x) for x in per_component), validation="held_out",
        stopping={**stopper.summary(), "epochs_run": done, "held_out_flights": len(starts.flight_ids)},
        epochs=int(stopper.best_step or 0), started_from=started_from,
    )
    return policy, report
