"""The GAIL loop (paper Algorithm 1, §4.3, §5.1), reading top to bottom.

Each iteration: ROLLOUT a batch of state-action pairs with the current policy in the vectorised environment,
update the DISCRIMINATOR with Adam on the cross-entropy, compute REWARDS and GAE ADVANTAGES (with the
separate critic), fit the CRITIC, take a TRPO step. The environment's episodes persist across iterations
(segments are bootstrapped at their end), so an iteration costs ``steps_per_iteration`` vectorised steps.
Checkpoints (all weights, optimiser and RNG states, the environment's episodes and the history) are written
atomically every ``checkpoint_every`` iterations; a killed run resumes from the last one and continues
exactly as the uninterrupted run would have.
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


def train_gail(expert: ExpertSet, weather: TorchWeather, route: RouteConfig, policy: GaussianPolicy,
               cfg: GailConfig, seed: int, *, checkpoint_dir: str | Path | None = None,
               on_progress: Callable[[dict], None] | None = None, progress_bar: bool = False,
               n_iterations: int | None = None) -> GailResult:
    """Run GAIL from ``policy`` (normally the BC warm start; not modified) and return the trained networks.

    ``on_progress(row)`` is called every ``cfg.log_every`` iterations with the latest metrics row;
    ``progress_bar`` shows a tqdm bar (command line). ``n_iterations`` overrides ``cfg.n_iterations``.
    """
    from tqdm.auto import tqdm

    device = weather.device
    if device.type == "cpu":
        retain_freed_memory()  # reuse freed 20 MB activations instead of page-faulting fresh ones (~13 %)
    total_iters = cfg.n_iterations if n_iterations is None else n_iterations
    gen = torch.Generator(device=device).manual_seed(seed)
    init_gen = torch.Generator().manual_seed(seed + 1)
    policy = copy.deepcopy(policy).to(device)
    obs_dim = policy.obs_dim
    disc = Discriminator(obs_dim, cfg.hidden_sizes, generator=init_gen).to(device)
    critic_net = ValueCritic(obs_dim, cfg.hidden_sizes, generator=init_gen).to(device)
    critic = critic_net.value
    for norm in (disc.obs_norm, critic_net.obs_norm):
        norm.load_state_dict(policy.obs_norm.state_dict())
    d_opt = torch.optim.Adam(disc.parameters(), lr=cfg.d_lr)
    v_opt = torch.optim.Adam(critic_net.parameters(), lr=cfg.vf_lr)
    env = TrajectoryEnv(expert, weather, route, cfg.n_envs, cfg.max_points, policy.uses_metar, gen,
                        box=route.bbox.padded(cfg.box_margin_deg))

    exp_obs = torch.as_tensor(expert.observations(policy.uses_metar), device=device)
    exp_act_n = policy.act_norm(torch.as_tensor(expert.actions(), device=device))
    n_exp = exp_obs.shape[0]

    history: list[dict] = []
    start_it, resumed_from = 0, None
    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir else None
    fingerprint = _fingerprint(cfg, seed, expert)
    if ckpt_path is not None and ckpt_path.is_file():
        ck = torch.load(ckpt_path, map_location=device, weights_only=True)
        if ck.get("fingerprint") == fingerprint:
            policy.load_state_dict(ck["policy"])
            disc.load_state_dict(ck["disc"])
            critic_net.load_state_dict(ck["critic"])
            d_opt.load_state_dict(ck["d_opt"])
            v_opt.load_state_dict(ck["v_opt"])
            env.load_state_dict(ck["env"])
            gen.set_state(ck["gen"].cpu())
            history = list(ck["history"])
            start_it = resumed_from = int(ck["iteration"])

    def save_checkpoint(iteration: int) -> None:
        if ckpt_path is None:
            return
        ckpt_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save({"fingerprint": fingerprint, "iteration": iteration, "policy": policy.state_dict(),
                    "disc": disc.state_dict(), "critic": critic_net.state_dict(), "d_opt": d_opt.state_dict(),
                    "v_opt": v_opt.state_dict(), "env": env.state_dict(), "gen": gen.get_state(),
                    "history": history}, tmp)
        tmp.replace(ckpt_path)

    T, N = cfg.steps_per_iteration, cfg.n_envs
    bar = tqdm(total=total_iters, initial=start_it, disable=not progress_bar, desc="GAIL", unit="it")
    t_run, samples = time.perf_counter(), 0
    for it in range(start_it, total_iters):
        t0 = time.perf_counter()
        # ---- ROLLOUT (Algorithm 1, line 5) ----
        obs_buf = torch.empty(T, N, obs_dim, device=device)
        act_buf = torch.empty(T, N, 3, device=device)
        prog_buf = torch.empty(T, N, device=device)
        out_buf = torch.empty(T, N, dtype=torch.int8, device=device)
        npts_buf = torch.empty(T, N, device=device)
        finals = []
        pol_acts: list[torch.Tensor] = []  # the policy's layer activations, reused by the TRPO step
        for t in range(T):
            obs_buf[t] = env.state.obs
            prog_buf[t] = env.progress
            act_raw, act_n, acts_t = policy.act_with_activations(env.state.obs, gen)
            if not pol_acts:
                pol_acts = [torch.empty(T, N, a.shape[-1], device=device) for a in acts_t]
            for buf, a in zip(pol_acts, acts_t, strict=True):
                buf[t] = a
            act_buf[t] = act_n
            res = env.step(act_raw)
            out_buf[t] = res.outcome
            npts_buf[t] = res.final_progress * cfg.max_points
            done_idx = torch.nonzero(res.outcome != RUNNING).squeeze(1)
            if done_idx.numel():
                finals.append((t, done_idx, res.final_obs[done_idx], res.final_progress[done_idx]))
        last_obs, last_prog = env.state.obs, env.progress
        obs_f, act_f = obs_buf.reshape(T * N, obs_dim), act_buf.reshape(T * N, 3)
        t_roll = time.perf_counter()

        # ---- DISCRIMINATOR: Adam on the cross-entropy, expert labelled high (line 6) ----
        n_pol = T * N
        per_epoch = n_pol if cfg.d_samples_per_epoch <= 0 else min(cfg.d_samples_per_epoch, n_pol)
        acc_e, acc_p, d_losses = [], [], []
        for _ in range(cfg.d_epochs):
            perm = torch.randperm(n_pol, generator=gen, device=device)[:per_epoch]
            for i in range(0, per_epoch, cfg.d_minibatch_size):
                pi = perm[i:i + cfg.d_minibatch_size]
                ei = torch.randint(0, n_exp, (pi.numel(),), generator=gen, device=device)
                ea = exp_act_n[ei]
                if cfg.d_expert_action_noise:
                    ea = ea + torch.exp(policy.log_std) * torch.randn(ea.shape, generator=gen, device=device)
                le = disc.logit_expert_is_high(exp_obs[ei], ea)
                lp = disc.logit_expert_is_high(obs_f[pi], act_f[pi])
                loss = 0.5 * (F.binary_cross_entropy_with_logits(le, torch.ones_like(le))
                              + F.binary_cross_entropy_with_logits(lp, torch.zeros_like(lp)))
                d_opt.zero_grad(set_to_none=True)
                loss.backward()
                d_opt.step()
                d_losses.append(float(loss.detach()))
                acc_e.append(float((le > 0).float().mean()))
                acc_p.append(float((lp < 0).float().mean()))
        t_disc = time.perf_counter()

        # ---- REWARDS (see pipeline.gail.reward for the form) and GAE ----
        with torch.no_grad():
            rewards = step_reward(disc.logit_expert_is_high(obs_f, act_f), cfg.reward_clip).reshape(T, N)
            left = out_buf == LEFT_BOX
            rewards = rewards + torch.where(left, box_exit_reward(npts_buf, cfg.max_points, cfg.gamma,
                                                                  cfg.reward_clip), torch.zeros_like(rewards))
            values = critic(obs_f, prog_buf.reshape(-1)).reshape(T, N)
            next_values = torch.cat([values[1:], critic(last_obs, last_prog).unsqueeze(0)], dim=0)
            for t, idx, fo, fp in finals:
                next_values[t, idx] = critic(fo, fp)
            terminated = (out_buf == REACHED) | left
            done = out_buf != RUNNING
            adv, ret = gae_advantages(rewards, values, next_values, terminated, done, cfg.gamma, cfg.gae_lambda)
            # the critic's return scale follows the λ-returns, its values preserved (Pop-Art)
            m_ret, s_ret = float(ret.mean()), max(float(ret.std()), 1.0)
            if it == 0 and resumed_from is None:
                critic_net.ret_mean.fill_(m_ret)
                critic_net.ret_std.fill_(s_ret)
            elif cfg.vf_retarget:
                b = cfg.vf_retarget_momentum
                critic_net.retarget(b * float(critic_net.ret_mean) + (1 - b) * m_ret,
                                    b * float(critic_net.ret_std) + (1 - b) * s_ret)
        t_gae = time.perf_counter()

        # ---- CRITIC: Adam on the MSE to the λ-returns ----
        ret_f, prog_f = ret.reshape(-1), prog_buf.reshape(-1)
        per_epoch = n_pol if cfg.vf_samples_per_epoch <= 0 else min(cfg.vf_samples_per_epoch, n_pol)
        v_losses = []
        for _ in range(cfg.vf_epochs):
            perm = torch.randperm(n_pol, generator=gen, device=device)[:per_epoch]
            for i in range(0, per_epoch, cfg.vf_minibatch_size):
                j = perm[i:i + cfg.vf_minibatch_size]
                pred = critic_net(obs_f[j], prog_f[j])
                loss = ((pred - (ret_f[j] - critic_net.ret_mean) / critic_net.ret_std) ** 2).mean()
                v_opt.zero_grad(set_to_none=True)
                loss.backward()
                v_opt.step()
                v_losses.append(float(loss.detach()))
        t_vf = time.perf_counter()

        # ---- TRPO policy step (lines 8-9) ----
        adv_f = adv.reshape(-1)
        adv_f = (adv_f - adv_f.mean()) / (adv_f.std() + 1e-8)
        if it < cfg.d_warmup_iterations:
            trpo = {"kl": 0.0, "surrogate_gain": 0.0, "line_search_ok": float("nan")}
        else:
            anchor = None
            if cfg.bc_anchor_weight > 0:
                ai = torch.randint(0, n_exp, (min(cfg.bc_anchor_samples, n_exp),), generator=gen, device=device)
                anchor = (exp_obs[ai], exp_act_n[ai], cfg.bc_anchor_weight)
            trpo = trpo_step(policy, obs_f, act_f, adv_f, max_kl=cfg.max_kl, cg_iters=cfg.cg_iters,
                             cg_damping=cfg.cg_damping, fvp_subsample=cfg.fvp_subsample,
                             line_search_steps=cfg.line_search_steps, shrink=cfg.line_search_shrink,
                             accept_ratio=cfg.line_search_accept_ratio, generator=gen, anchor=anchor,
                             acts=[a.reshape(T * N, -1) for a in pol_acts])
        t_end = time.perf_counter()

        # ---- METRICS ----
        n_done = int(done.sum())
        n_reached = int((out_buf == REACHED).sum())
        ep_len = float(npts_buf[done].mean()) if n_done else float("nan")
        dt = t_end - t0
        samples += n_pol
        row = {
            "iteration": it + 1,
            "disc/acc_expert": sum(acc_e) / len(acc_e),
            "disc/acc_policy": sum(acc_p) / len(acc_p),
            "disc/loss": sum(d_losses) / len(d_losses),
            "policy/kl": trpo["kl"],
            "policy/surrogate_gain": trpo["surrogate_gain"],
            "policy/line_search_ok": trpo["line_search_ok"],
            "policy/step_fraction": trpo.get("step_fraction", 0.0),
            "policy/cg_rel_residual": trpo.get("cg_rel_residual", float("nan")),
            "critic/loss": sum(v_losses) / max(len(v_losses), 1),
            "reward/mean": float(rewards.mean()),
            "episodes/finished": n_done,
            "episodes/mean_length": ep_len,
            "episodes/reached_fraction": n_reached / n_done if n_done else float("nan"),
            "episodes/left_box_fraction": int(left.sum()) / n_done if n_done else float("nan"),
            "episodes/truncated_fraction": int((out_buf == TRUNCATED).sum()) / n_done if n_done else float("nan"),
            "time/samples_per_s": n_pol / dt,
            "time/rollout_s": t_roll - t0, "time/disc_s": t_disc - t_roll, "time/gae_s": t_gae - t_disc,
            "time/critic_s": t_vf - t_gae, "time/trpo_s": t_end - t_vf,
        }
        history.append(row)
        bar.update(1)
        bar.set_postfix(acc_e=f"{row['disc/acc_expert']:.2f}", acc_p=f"{row['disc/acc_policy']:.2f}",
                        reach=f"{row['episodes/reached_fraction']:.2f}", sps=f"{row['time/samples_per_s']:.0f}")
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == total_iters:
            save_checkpoint(it + 1)
        if on_progress and ((it + 1) % cfg.log_every == 0 or it + 1 == total_iters):
            on_progress(dict(row, iterations=total_iters))
    bar.close()
    wall = time.perf_counter() - t_run
    return GailResult(policy, disc, critic_net, history, resumed_from, samples / wall if samples else float("nan"))
