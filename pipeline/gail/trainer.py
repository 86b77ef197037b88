"""The GAIL loop (paper Algorithm 1, §4.3, §5.1), reading top to bottom.

Algorithm 1's numbered lines: 3 initialise the policy by BC (done before, ``pipeline.gail.bc``); 4 the loop
over iterations; 5 sample trajectories with the current policy; 6–7 update D's parameters w with the gradient
of the cross-entropy; 8 estimate the GAE advantages under π_θold; 9 take a KL-constrained TRPO step on θ. Each
has one function below, called under its banner in ``train_gail``; the critic fit that GAE needs (Ho & Ermon's
separate value function, not a line of Algorithm 1) sits between 8 and 9.

The environment's episodes persist across iterations (segments are bootstrapped at their end), so an
iteration costs ``steps_per_iteration`` vectorised steps. Checkpoints (all weights, optimiser and RNG states,
the environment's episodes and the history) are written atomically every ``checkpoint_every`` iterations; a
killed run resumes from the last one and continues exactly as the uninterrupted run would have.

Departures from the paper are marked ``Departure from the paper (<name>)`` where they happen: the
discriminator warm-up, the expert action noise, the box-exit reward, the Pop-Art critic retargeting and the
BC anchor (the reasons and measurements are in ``pipeline.gail.config`` and ``pipeline.gail.reward``).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F

from pipeline.config import RouteConfig
from pipeline.gail.allocator import retain_freed_memory
from pipeline.gail.config import GailConfig
from pipeline.gail.env import LEFT_BOX, REACHED, RUNNING, TRUNCATED, TrajectoryEnv
from pipeline.gail.expert import ExpertSet
from pipeline.gail.gae import gae_advantages
from pipeline.gail.networks import Discriminator, GaussianPolicy, ValueCritic
from pipeline.gail.progress import ProgressBar
from pipeline.gail.reward import box_exit_reward, step_reward
from pipeline.gail.trpo import trpo_step
from pipeline.gail.weather_torch import TorchWeather

CHECKPOINT_NAME = "checkpoint.pt"


def default_device() -> torch.device:
    """CUDA when present, CPU otherwise."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@dataclass
class GailResult:
    policy: GaussianPolicy
    discriminator: Discriminator
    critic: ValueCritic
    history: list[dict] = field(default_factory=list)
    """One row of metrics per iteration (namespaced keys, e.g. ``disc/acc_expert``)."""
    resumed_from: int | None = None
    """Iteration the run resumed from (None when it started fresh)."""
    samples_per_s: float = float("nan")
    """State-action pairs per second of this process's iterations, everything included."""


def _fingerprint(cfg: GailConfig, seed: int, expert: ExpertSet) -> str:
    return f"{cfg.to_json()}|seed={seed}|flights={len(expert.flight_ids)}|points={int(expert.offsets[-1])}"


@dataclass
class _Learners:
    """Everything a checkpoint holds besides the history: the three networks, both optimisers, the
    environment's episodes and the random generator."""

    policy: GaussianPolicy
    disc: Discriminator
    critic: ValueCritic
    d_opt: torch.optim.Optimizer
    v_opt: torch.optim.Optimizer
    env: TrajectoryEnv
    gen: torch.Generator

    def state_dict(self) -> dict:
        return {"policy": self.policy.state_dict(), "disc": self.disc.state_dict(),
                "critic": self.critic.state_dict(), "d_opt": self.d_opt.state_dict(),
                "v_opt": self.v_opt.state_dict(), "env": self.env.state_dict(), "gen": self.gen.get_state()}

    def load_state_dict(self, ck: dict) -> None:
        self.policy.load_state_dict(ck["policy"])
        self.disc.load_state_dict(ck["disc"])
        self.critic.load_state_dict(ck["critic"])
        self.d_opt.load_state_dict(ck["d_opt"])
        self.v_opt.load_state_dict(ck["v_opt"])
        self.env.load_state_dict(ck["env"])
        self.gen.set_state(ck["gen"].cpu())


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


def train_gail(expert: ExpertSet, weather: TorchWeather, route: RouteConfig, policy: GaussianPolicy,
               cfg: GailConfig, seed: int, *, checkpoint_dir: str | Path | None = None,
               on_progress: Callable[[dict], None] | None = None, progress_bar: bool = False,
               n_iterations: int | None = None) -> GailResult:
    """Run GAIL from ``policy`` (normally the BC warm start; not modified) and return the trained networks.

    ``on_progress(row)`` is called every ``cfg.log_every`` iterations (and after the last) with the latest
    metrics row plus ``iterations`` (the total). ``progress_bar``: a command-line convenience that also draws a
    terminal bar from those rows (``pipeline.gail.progress.ProgressBar``). ``n_iterations`` overrides
    ``cfg.n_iterations``.
    """
    device = weather.device
    if device.type == "cpu":
        retain_freed_memory()  # reuse freed 20 MB activations instead of page-faulting fresh ones (~13 %)
    total_iters = cfg.n_iterations if n_iterations is None else n_iterations

    # ---- Algorithm 1, lines 1-3: the policy arrives initialised by BC; D and the critic start fresh ----
    gen = torch.Generator(device=device).manual_seed(seed)
    init_gen = torch.Generator().manual_seed(seed + 1)
    policy = copy.deepcopy(policy).to(device)
    disc = Discriminator(policy.obs_dim, cfg.hidden_sizes, generator=init_gen).to(device)
    critic = ValueCritic(policy.obs_dim, cfg.hidden_sizes, generator=init_gen).to(device)
    for norm in (disc.obs_norm, critic.obs_norm):
        norm.load_state_dict(policy.obs_norm.state_dict())
    env = TrajectoryEnv(expert, weather, route, cfg.n_envs, cfg.max_points, policy.uses_metar, gen,
                        box=route.bbox.padded(cfg.box_margin_deg))
    # fused Adam: one kernel per parameter tensor instead of a dozen small operations (the same update)
    learners = _Learners(policy, disc, critic, torch.optim.Adam(disc.parameters(), lr=cfg.d_lr, fused=True),
                         torch.optim.Adam(critic.parameters(), lr=cfg.vf_lr, fused=True), env, gen)
    exp_obs = torch.as_tensor(expert.observations(policy.uses_metar), device=device)
    exp_act_n = policy.act_norm(torch.as_tensor(expert.actions(), device=device))

    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir else None
    fingerprint = _fingerprint(cfg, seed, expert)
    history, resumed_from = _resume(ckpt_path, fingerprint, learners, device)
    start_it = 0 if resumed_from is None else resumed_from
    if progress_bar:
        on_progress = ProgressBar(total_iters, start_it, then=on_progress)

    t_run, samples = time.perf_counter(), 0
    for it in range(start_it, total_iters):  # Algorithm 1, line 4
        t0 = time.perf_counter()
        # ---- line 5: sample trajectories with the current policy ----
        seg = sample_segment(env, policy, cfg.steps_per_iteration, gen)
        t_roll = time.perf_counter()

        # ---- lines 6-7: update D's parameters w (Adam on the cross-entropy, expert labelled high) ----
        d_stats = update_discriminator(learners.disc, learners.d_opt, seg, exp_obs, exp_act_n, policy, cfg, gen)
        t_disc = time.perf_counter()

        # ---- line 8: rewards from D, GAE advantages and λ-returns under π_θold ----
        rewards, adv, ret = estimate_advantages(learners.disc, critic, seg, cfg,
                                                first_batch=it == 0 and resumed_from is None)
        t_gae = time.perf_counter()

        # ---- the critic GAE uses (not a line of Algorithm 1): Adam on the MSE to the λ-returns ----
        v_loss = fit_critic(critic, learners.v_opt, seg, ret, cfg, gen)
        t_vf = time.perf_counter()

        # ---- line 9: KL-constrained natural-gradient (TRPO) step on θ ----
        trpo = policy_step(policy, seg, adv, exp_obs, exp_act_n, cfg, gen, it)
        t_end = time.perf_counter()

        samples += seg.obs.shape[0]
        row = _metrics_row(it, seg, rewards, d_stats, v_loss, trpo,
                           (t0, t_roll, t_disc, t_gae, t_vf, t_end))
        history.append(row)
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == total_iters:
            _save_checkpoint(ckpt_path, fingerprint, it + 1, learners, history)
        if on_progress and ((it + 1) % cfg.log_every == 0 or it + 1 == total_iters):
            on_progress(dict(row, iterations=total_iters))
    wall = time.perf_counter() - t_run
    return GailResult(policy, disc, critic, history, resumed_from, samples / wall if samples else float("nan"))


@torch.no_grad()
def sample_segment(env: TrajectoryEnv, policy: GaussianPolicy, n_steps: int, gen: torch.Generator) -> Segment:
    """Step the environment ``n_steps`` times with stochastic actions of ``policy`` (Algorithm 1, line 5).

    The policy writes its activations straight into the segment's buffers, so the TRPO step reuses them
    without a copy or a second forward pass."""
    n, dev = env.n_envs, env.device
    widths = [policy.obs_dim, *policy.hidden, 3]
    acts = [torch.empty(n_steps, n, w, device=dev) for w in widths]  # obs_n, hidden…, μ
    act_n = torch.empty(n_steps, n, 3, device=dev)
    obs = torch.empty(n_steps, n, policy.obs_dim, device=dev)
    progress = torch.empty(n_steps, n, device=dev)
    outcome = torch.empty(n_steps, n, dtype=torch.int8, device=dev)
    n_points = torch.empty(n_steps, n, device=dev)
    ended_rows, ended_obs, ended_progress = [], [], []
    for t in range(n_steps):
        obs[t] = env.state.obs
        progress[t] = env.progress
        act_raw, _, _ = policy.act_with_activations(env.state.obs, gen, out=[a[t] for a in acts] + [act_n[t]])
        res = env.step(act_raw)
        outcome[t] = res.outcome
        n_points[t] = res.final_progress * env.max_points
        if res.ended.numel():
            ended_rows.append(res.ended + t * n)
            ended_obs.append(res.final_obs[res.ended])
            ended_progress.append(res.final_progress[res.ended])
    rows = n_steps * n
    empty = torch.empty(0, device=dev)
    return Segment(obs.view(rows, -1), act_n.view(rows, 3), progress.view(rows), outcome, n_points,
                   [a.view(rows, -1) for a in acts],
                   torch.cat(ended_rows) if ended_rows else empty.long(),
                   torch.cat(ended_obs) if ended_obs else empty.view(0, policy.obs_dim),
                   torch.cat(ended_progress) if ended_progress else empty,
                   env.state.obs, env.progress)


def update_discriminator(disc: Discriminator, d_opt: torch.optim.Optimizer, seg: Segment, exp_obs: torch.Tensor,
                         exp_act_n: torch.Tensor, policy: GaussianPolicy, cfg: GailConfig,
                         gen: torch.Generator) -> dict[str, float]:
    """Adam steps on D's cross-entropy over policy pairs and as many random expert pairs (lines 6-7).

    Departure from the paper (epochs): ``cfg.d_epochs`` passes over ``cfg.d_samples_per_epoch`` pairs instead
    of the paper's 100 epochs over the batch (``pipeline.gail.config``). Expert and policy pairs of a
    minibatch go through D in one forward pass."""
    dev = seg.obs.device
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
            logits = disc.logit_expert_is_high(torch.cat([exp_obs[ei], seg.obs[pi]]), torch.cat([ea, seg.act_n[pi]]))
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
    rewards = step_reward(disc.logit_expert_is_high(seg.obs, seg.act_n), cfg.reward_clip).view(n_t, n)
    left = seg.outcome == LEFT_BOX
    # Departure from the paper (box-exit reward): leaving the region is an absorbing, maximally policy-like
    # state worth the worst discounted return the episode could still have had (pipeline.gail.reward)
    rewards = torch.where(left, rewards + box_exit_reward(seg.n_points, cfg.max_points, cfg.gamma,
                                                          cfg.reward_clip), rewards)
    values = critic.value(seg.obs, seg.progress).view(n_t, n)
    # V after each transition: the next row's value, except after the segment (bootstrapped from the states
    # it stopped in) and where an episode ended (its final state, before the reset); one critic pass for both
    tail = critic.value(torch.cat([seg.last_obs, seg.ended_obs]), torch.cat([seg.last_progress, seg.ended_progress]))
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
    ret_f = ret.reshape(-1)
    per_epoch = n_pol if cfg.vf_samples_per_epoch <= 0 else min(cfg.vf_samples_per_epoch, n_pol)
    losses = []
    for _ in range(cfg.vf_epochs):
        perm = torch.randperm(n_pol, generator=gen, device=ret.device)[:per_epoch]
        for i in range(0, per_epoch, cfg.vf_minibatch_size):
            j = perm[i:i + cfg.vf_minibatch_size]
            pred = critic(seg.obs[j], seg.progress[j])
            loss = ((pred - (ret_f[j] - critic.ret_mean) / critic.ret_std) ** 2).mean()
            v_opt.zero_grad(set_to_none=True)
            loss.backward()
            v_opt.step()
            losses.append(loss.detach())
    return float(torch.stack(losses).mean()) if losses else 0.0


def policy_step(policy: GaussianPolicy, seg: Segment, adv: torch.Tensor, exp_obs: torch.Tensor,
                exp_act_n: torch.Tensor, cfg: GailConfig, gen: torch.Generator, iteration: int) -> dict[str, float]:
    """The TRPO step of line 9 on the standardised advantages; its stats (``trpo_step``)."""
    if iteration < cfg.d_warmup_iterations:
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
                     acts=seg.policy_acts)


def _metrics_row(it: int, seg: Segment, rewards: torch.Tensor, d_stats: dict[str, float], v_loss: float,
                 trpo: dict[str, float], times: tuple[float, ...]) -> dict:
    t0, t_roll, t_disc, t_gae, t_vf, t_end = times
    out = seg.outcome
    done = out != RUNNING
    counts = torch.stack([done.sum(), (out == REACHED).sum(), (out == LEFT_BOX).sum(), (out == TRUNCATED).sum()])
    n_done, n_reached, n_left, n_trunc = counts.tolist()
    ep_len = float(seg.n_points[done].mean()) if n_done else float("nan")

    def frac(k: int) -> float:
        return k / n_done if n_done else float("nan")

    return {
        "iteration": it + 1,
        **d_stats,
        "policy/kl": trpo["kl"],
        "policy/surrogate_gain": trpo["surrogate_gain"],
        "policy/line_search_ok": trpo["line_search_ok"],
        "policy/step_fraction": trpo.get("step_fraction", 0.0),
        "policy/cg_rel_residual": trpo.get("cg_rel_residual", float("nan")),
        "critic/loss": v_loss,
        "reward/mean": float(rewards.mean()),
        "episodes/finished": n_done,
        "episodes/mean_length": ep_len,
        "episodes/reached_fraction": frac(n_reached),
        "episodes/left_box_fraction": frac(n_left),
        "episodes/truncated_fraction": frac(n_trunc),
        "time/samples_per_s": seg.obs.shape[0] / (t_end - t0),
        "time/rollout_s": t_roll - t0, "time/disc_s": t_disc - t_roll, "time/gae_s": t_gae - t_disc,
        "time/critic_s": t_vf - t_gae, "time/trpo_s": t_end - t_vf,
    }


def _resume(ckpt_path: Path | None, fingerprint: str, learners: _Learners, device: torch.device
            ) -> tuple[list[dict], int | None]:
    """Load the checkpoint when it belongs to this run (same config, seed and data); (history, iteration)."""
    if ckpt_path is None or not ckpt_path.is_file():
        return [], None
    ck = torch.load(ckpt_path, map_location=device, weights_only=True)
    if ck.get("fingerprint") != fingerprint:
        return [], None
    learners.load_state_dict(ck)
    return list(ck["history"]), int(ck["iteration"])


def _save_checkpoint(ckpt_path: Path | None, fingerprint: str, iteration: int, learners: _Learners,
                     history: list[dict]) -> None:
    """Write the checkpoint atomically (a temporary file renamed over the old one)."""
    if ckpt_path is None:
        return
    ckpt_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = ckpt_path.with_suffix(".tmp")
    torch.save({"fingerprint": fingerprint, "iteration": iteration, "history": history, **learners.state_dict()},
               tmp)
    tmp.replace(ckpt_path)
