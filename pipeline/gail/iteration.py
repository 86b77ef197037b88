"""The phases of one GAIL iteration (paper Algorithm 1, lines 5-9), each a function ``train_gail`` calls
under its banner (``pipeline.gail.trainer``).

Departures from the paper are marked ``Departure from the paper (<name>)`` where they happen: the
discriminator's epochs and the expert action noise (``update_discriminator``), the box-exit reward and the
Pop-Art critic retargeting (``estimate_advantages``), the discriminator warm-up and the BC anchor
(``policy_step``). Their reasons and measured effects are in ``pipeline.gail.config`` and
``pipeline.gail.reward``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from pipeline.gail.config import GailConfig
from pipeline.gail.env import LEFT_BOX, REACHED, RUNNING, TrajectoryEnv
from pipeline.gail.gae import gae_advantages
from pipeline.gail.networks import Discriminator, GaussianPolicy, ValueCritic
from pipeline.gail.precision import matmul_dtype
from pipeline.gail.reward import box_exit_reward, step_reward
from pipeline.gail.trpo import trpo_step


@dataclass
class Segment:
    """One rollout segment: T vectorised steps of N episodes, flattened to T·N rows in (t, n) order."""

    obs: torch.Tensor
    """[T·N, obs_dim] raw observation at each step."""
    act_n: torch.Tensor
    """[T·N, 3] normalised action taken."""
    progress: torch.Tensor
    """[T·N] points so far / max_points at each step (the critic's time input)."""
    outcome: torch.Tensor
    """[T, N] int8 outcome of each transition (``RUNNING`` while the episode goes on)."""
    n_points: torch.Tensor
    """[T, N] points of the episode after each transition (its length where it ended)."""
    policy_acts: list[torch.Tensor]
    """``mlp_activations`` of the policy at each row ([T·N, width] each), reused by the TRPO step."""
    ended_rows: torch.Tensor
    """Flat rows t·N + n of the transitions at which an episode ended."""
    ended_obs: torch.Tensor
    """Final observation of those episodes (the state after the transition, before the reset)."""
    ended_progress: torch.Tensor
    """Their points / max_points at that final state."""
    last_obs: torch.Tensor
    """[N, obs_dim] observation after the segment's last step (the states the segment is bootstrapped from)."""
    last_progress: torch.Tensor
    """[N] points / max_points at those states."""


@torch.no_grad()
def sample_segment(env: TrajectoryEnv, policy: GaussianPolicy, n_steps: int, gen: torch.Generator,
                   dtype: torch.dtype = torch.float32) -> Segment:
    """Step the environment ``n_steps`` times with stochastic actions of ``policy`` (Algorithm 1, line 5).

    The policy writes its activations straight into the segment's buffers, so the TRPO step reuses them
    without a copy or a second forward pass; ``dtype`` is the precision of its matrix products
    (``pipeline.gail.networks.mlp_activations``). The environment writes each step's observations (before any
    reset) and outcomes into the segment's buffers too; the episodes that ended are found once, after the last
    step, and so are the progress columns."""
    n, dev = env.n_envs, env.device
    widths = [policy.obs_dim, *policy.hidden, 3]
    acts = [torch.empty(n_steps, n, w, device=dev) for w in widths]  # obs_n, hidden…, μ
    act_n = torch.empty(n_steps, n, 3, device=dev)
    obs = torch.empty(n_steps, n, policy.obs_dim, device=dev)
    next_obs = torch.empty(n_steps, n, policy.obs_dim, device=dev)  # after each transition, before any reset
    points_before = torch.empty(n_steps, n, dtype=torch.long, device=dev)
    outcome = torch.empty(n_steps, n, dtype=torch.int8, device=dev)
    for t in range(n_steps):
        obs[t] = env.state.obs
        points_before[t] = env.state.n_points
        act_raw, _, _ = policy.act_with_activations(env.state.obs, gen, out=[a[t] for a in acts] + [act_n[t]],
                                                    dtype=dtype)
        env.step(act_raw, out_obs=next_obs[t], out_outcome=outcome[t])
    rows = n_steps * n
    progress = points_before.view(rows).to(torch.float32) / env.max_points
    n_points = (points_before + 1).to(torch.float32)
    ended_rows = torch.nonzero(outcome.view(rows) != RUNNING).squeeze(1)
    return Segment(obs.view(rows, -1), act_n.view(rows, 3), progress, outcome, n_points,
                   [a.view(rows, -1) for a in acts], ended_rows,
                   next_obs.view(rows, -1).index_select(0, ended_rows),
                   n_points.view(rows).index_select(0, ended_rows) / env.max_points,
                   env.state.obs, env.progress)


def update_discriminator(disc: Discriminator, d_opt: torch.optim.Optimizer, seg: Segment, exp_obs: torch.Tensor,
                         exp_act_n: torch.Tensor, policy: GaussianPolicy, cfg: GailConfig,
                         gen: torch.Generator) -> dict[str, float]:
    """Adam steps on D's cross-entropy over policy pairs and as many random expert pairs (lines 6-7).

    Departure from the paper (epochs): ``cfg.d_epochs`` passes over ``cfg.d_samples_per_epoch`` pairs instead
    of the paper's 100 epochs over the batch (``pipeline.gail.config``). Expert and policy pairs of a
    minibatch go through D in one forward pass."""
    dev = seg.obs.device
    dtype = matmul_dtype(cfg.matmul_dtype, dev)
    n_pol, n_exp = seg.obs.shape[0], exp_obs.shape[0]
    per_epoch = n_pol if cfg.d_samples_per_epoch <= 0 else min(cfg.d_samples_per_epoch, n_pol)
    losses, acc_e, acc_p = [], [], []
    for _ in range(cfg.d_epochs):
        perm = torch.randperm(n_pol, generator=gen, device=dev)[:per_epoch]
        for i in range(0, per_epoch, cfg.d_minibatch_size):
            pi = perm[i:i + cfg.d_minibatch_size]
            ei = torch.randint(0, n_exp, (pi.numel(),), generator=gen, device=dev)
            ea = exp_act_n[ei]
            if cfg.d_expert_action_noise:
                # Departure from the paper (expert action noise): D sees expert actions with the policy's own
                # fixed Gaussian noise, so it cannot separate the two by the noise alone
                ea = ea + torch.exp(policy.log_std) * torch.randn(ea.shape, generator=gen, device=dev)
            logits = disc.logit_expert_is_high(torch.cat([exp_obs[ei], seg.obs[pi]]), torch.cat([ea, seg.act_n[pi]]),
                                               dtype)
            le, lp = logits[:pi.numel()], logits[pi.numel():]
            loss = 0.5 * (F.binary_cross_entropy_with_logits(le, torch.ones_like(le))
                          + F.binary_cross_entropy_with_logits(lp, torch.zeros_like(lp)))
            d_opt.zero_grad(set_to_none=True)
            loss.backward()
            d_opt.step()
            with torch.no_grad():  # kept on the device; read once per iteration
                losses.append(loss.detach())
                acc_e.append((le > 0).float().mean())
                acc_p.append((lp < 0).float().mean())
    means = torch.stack([torch.stack(v).mean() for v in (losses, acc_e, acc_p)]).tolist()
    return dict(zip(("disc/loss", "disc/acc_expert", "disc/acc_policy"), means, strict=True))


@torch.no_grad()
def estimate_advantages(disc: Discriminator, critic: ValueCritic, seg: Segment, cfg: GailConfig, *,
                        first_batch: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rewards, GAE advantages and λ-returns ([T, N] each) under the current D and critic (line 8).

    ``first_batch``: the critic's return standardisation is set from these returns instead of followed."""
    n_t, n = seg.outcome.shape
    dtype = matmul_dtype(cfg.matmul_dtype, seg.obs.device)
    rewards = step_reward(disc.logit_expert_is_high(seg.obs, seg.act_n, dtype), cfg.reward_clip).view(n_t, n)
    left = seg.outcome == LEFT_BOX
    # Departure from the paper (box-exit reward): leaving the region is an absorbing, maximally policy-like
    # state worth the worst discounted return the episode could still have had (pipeline.gail.reward)
    rewards = torch.where(left, rewards + box_exit_reward(seg.n_points, cfg.max_points, cfg.gamma,
                                                          cfg.reward_clip), rewards)
    values = critic.value(seg.obs, seg.progress, dtype).view(n_t, n)
    # V after each transition: the next row's value, except after the segment (bootstrapped from the states
    # it stopped in) and where an episode ended (its final state, before the reset); one critic pass for both
    tail = critic.value(torch.cat([seg.last_obs, seg.ended_obs]), torch.cat([seg.last_progress, seg.ended_progress]),
                        dtype)
    next_values = torch.cat([values[1:], tail[:n].unsqueeze(0)])
    next_values.view(-1)[seg.ended_rows] = tail[n:]
    terminated = (seg.outcome == REACHED) | left
    adv, ret = gae_advantages(rewards, values, next_values, terminated, seg.outcome != RUNNING, cfg.gamma,
                              cfg.gae_lambda)
    m_ret, s_ret = ret.mean(), ret.std()
    m_ret, s_ret = float(m_ret), max(float(s_ret), 1.0)
    if first_batch:
        critic.ret_mean.fill_(m_ret)
        critic.ret_std.fill_(s_ret)
    elif cfg.vf_retarget:
        # Departure from the paper (Pop-Art critic retargeting): the critic's return scale follows the
        # λ-returns with its values preserved, because the first batch's scale is unrepresentative
        b = cfg.vf_retarget_momentum
        critic.retarget(b * float(critic.ret_mean) + (1 - b) * m_ret, b * float(critic.ret_std) + (1 - b) * s_ret)
    return rewards, adv, ret


def fit_critic(critic: ValueCritic, v_opt: torch.optim.Optimizer, seg: Segment, ret: torch.Tensor,
               cfg: GailConfig, gen: torch.Generator) -> float:
    """Adam on the MSE between the critic and the standardised λ-returns; returns the mean loss."""
    n_pol = seg.obs.shape[0]
    dtype = matmul_dtype(cfg.matmul_dtype, seg.obs.device)
    ret_f = ret.reshape(-1)
    per_epoch = n_pol if cfg.vf_samples_per_epoch <= 0 else min(cfg.vf_samples_per_epoch, n_pol)
    losses = []
    for _ in range(cfg.vf_epochs):
        perm = torch.randperm(n_pol, generator=gen, device=ret.device)[:per_epoch]
        for i in range(0, per_epoch, cfg.vf_minibatch_size):
            j = perm[i:i + cfg.vf_minibatch_size]
            pred = critic(seg.obs[j], seg.progress[j], dtype)
            loss = ((pred - (ret_f[j] - critic.ret_mean) / critic.ret_std) ** 2).mean()
            v_opt.zero_grad(set_to_none=True)
            loss.backward()
            v_opt.step()
            losses.append(loss.detach())
    return float(torch.stack(losses).mean()) if losses else 0.0


def policy_step(policy: GaussianPolicy, seg: Segment, adv: torch.Tensor, exp_obs: torch.Tensor,
                exp_act_n: torch.Tensor, cfg: GailConfig, gen: torch.Generator, iteration: int,
                warmup_iterations: int | None = None) -> dict[str, float]:
    """The TRPO step of line 9 on the standardised advantages; its stats (``trpo_step``). No step in the first
    ``warmup_iterations`` (default ``cfg.d_warmup_iterations``)."""
    if iteration < (cfg.d_warmup_iterations if warmup_iterations is None else warmup_iterations):
        # Departure from the paper (D warm-up): the first iterations train only D and the critic, so the BC
        # warm start is not moved by a discriminator that has not learnt anything yet
        return {"kl": 0.0, "surrogate_gain": 0.0, "line_search_ok": float("nan")}
    adv_f = adv.reshape(-1)
    adv_f = (adv_f - adv_f.mean()) / (adv_f.std() + 1e-8)
    anchor = None
    if cfg.bc_anchor_weight > 0:
        # Departure from the paper (BC anchor): the expert log-likelihood joins the surrogate (DAPG), a
        # restoring force toward the demonstrations once D's reward is nearly flat
        ai = torch.randint(0, exp_obs.shape[0], (min(cfg.bc_anchor_samples, exp_obs.shape[0]),), generator=gen,
                           device=exp_obs.device)
        anchor = (exp_obs[ai], exp_act_n[ai], cfg.bc_anchor_weight)
    return trpo_step(policy, seg.obs, seg.act_n, adv_f, max_kl=cfg.max_kl, cg_iters=cfg.cg_iters,
                     cg_damping=cfg.cg_damping, fvp_subsample=cfg.fvp_subsample,
                     line_search_steps=cfg.line_search_steps, shrink=cfg.line_search_shrink,
                     accept_ratio=cfg.line_search_accept_ratio, generator=gen, anchor=anchor,
                     acts=seg.policy_acts, log_std_min=cfg.log_std_min,
                     matmul_dtype=matmul_dtype(cfg.matmul_dtype, seg.obs.device))
