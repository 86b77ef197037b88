"""The GAIL loop (paper Algorithm 1, §4.3, §5.1), reading top to bottom.

Algorithm 1's numbered lines: 3 initialise the policy by BC (done before, ``pipeline.gail.bc``); 4 the loop
over iterations; 5 sample trajectories with the current policy; 6–7 update D's parameters w with the gradient
of the cross-entropy; 8 estimate the GAE advantages under π_θold; 9 take a KL-constrained TRPO step on θ. Each
has one function, called under its banner in ``train_gail``; the critic fit that GAE needs (Ho & Ermon's
separate value function, not a line of Algorithm 1) sits between 8 and 9.

The environment's episodes persist across iterations (segments are bootstrapped at their end), so an
iteration costs ``steps_per_iteration`` vectorised steps. Checkpoints (all weights, optimiser and RNG states,
the environment's episodes and the history) are written atomically every ``checkpoint_every`` iterations; a
killed run resumes from the last one and continues exactly as the uninterrupted run would have.

The phases live in ``pipeline.gail.iteration``, where each departure from the paper is marked where it
happens (``Departure from the paper (<name>)``): the discriminator warm-up and epochs, the expert action noise,
the box-exit reward, the Pop-Art critic retargeting and the BC anchor.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pipeline.config import RouteConfig
from pipeline.gail.allocator import retain_freed_memory
from pipeline.gail.averaging import PolicyAverage
from pipeline.gail.config import GailConfig
from pipeline.gail.env import LEFT_BOX, REACHED, RUNNING, TRUNCATED, TrajectoryEnv
from pipeline.gail.expert import ExpertSet
from pipeline.gail.iteration import (
    Segment,
    estimate_advantages,
    fit_critic,
    policy_step,
    sample_segment,
    update_discriminator,
)
from pipeline.gail.networks import Discriminator, GaussianPolicy, ValueCritic
from pipeline.gail.policy_io import state_digest
from pipeline.gail.precision import matmul_dtype
from pipeline.gail.progress import ProgressBar
from pipeline.gail.stopping import Stopper, StoppingRule
from pipeline.gail.validation import HeldOutStarts, held_out_score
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
    stopping: dict = field(default_factory=dict)
    """The stopping rule's summary (``pipeline.gail.stopping.Stopper.summary``): its curve on the held-out
    flights, the best iteration (whose policy ``policy`` is) and where it stopped; ``rule`` ``fixed`` when the run
    took its whole budget and kept the last policy."""
    wall_s: float = float("nan")
    """Seconds of this process's iterations (held-out scores included)."""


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
    average: PolicyAverage | None = None
    """The averaged policy (``GailConfig.policy_average`` > 0), which is scored and kept."""

    @property
    def kept(self) -> GaussianPolicy:
        """The policy the held-out rule scores and the run keeps: the average, or the iterate."""
        return self.policy if self.average is None else self.average.policy

    def state_dict(self) -> dict:
        return {"policy": self.policy.state_dict(), "disc": self.disc.state_dict(),
                "critic": self.critic.state_dict(), "d_opt": self.d_opt.state_dict(),
                "v_opt": self.v_opt.state_dict(), "env": self.env.state_dict(), "gen": self.gen.get_state(),
                **({} if self.average is None else {"policy_average": self.average.state_dict()})}

    def load_state_dict(self, ck: dict) -> None:
        self.policy.load_state_dict(ck["policy"])
        self.disc.load_state_dict(ck["disc"])
        self.critic.load_state_dict(ck["critic"])
        self.d_opt.load_state_dict(ck["d_opt"])
        self.v_opt.load_state_dict(ck["v_opt"])
        self.env.load_state_dict(ck["env"])
        self.gen.set_state(ck["gen"].cpu())
        if self.average is not None:
            self.average.load_state_dict(ck["policy_average"])


def train_gail(expert: ExpertSet, weather: TorchWeather | None, route: RouteConfig, policy: GaussianPolicy,
               cfg: GailConfig, seed: int, *, checkpoint_dir: str | Path | None = None,
               on_progress: Callable[[dict], None] | None = None, progress_bar: bool = False,
               n_iterations: int | None = None, device: str | torch.device | None = None,
               held_out: HeldOutStarts | None = None, rule: StoppingRule | None = None,
               warm_learners: dict | None = None,
               on_score: Callable[[int, GaussianPolicy, dict], None] | None = None) -> GailResult:
    """Run GAIL from ``policy`` (normally the BC warm start; not modified) and return the trained networks.

    ``on_progress(row)`` is called every ``cfg.log_every`` iterations (and after the last) with the latest
    metrics row plus ``iterations`` (the total). ``progress_bar``: a command-line convenience that also draws a
    terminal bar from those rows (``pipeline.gail.progress.ProgressBar``). ``n_iterations`` overrides
    ``cfg.n_iterations``. ``weather`` None: demonstrations and policy without the NOAA block (a lake without
    GRIB); the environment looks nothing up and runs on ``device`` (default CPU; with a cube, the cube's device).

    ``held_out`` (the calibration flights' starts) with ``rule`` (default ``cfg.gail_rule()``): the policy is scored
    on them before the first iteration and every ``rule.every`` iterations, the run stops by the rule
    (``pipeline.gail.stopping``) and the best-scoring policy is returned; ``n_iterations`` is then a cap. The rule's
    state is in the checkpoint, so a resumed run stops where the uninterrupted one would have.

    ``cfg.policy_average`` > 0: the moving average of the iterates' weights (``pipeline.gail.averaging``) is what
    the rule scores and what is returned; training goes on with the iterate.

    ``on_score(iteration, policy, score)`` is called after each held-out score with the policy scored (the
    training's own module: copy it to keep it) and its ``held_out_score`` dict.

    ``warm_learners`` (``{"disc": state_dict, "critic": state_dict}``, a warm start's: ``pipeline.gail.warm``): D and the
    critic carry on from them, their normalisers and the critic's return scale included, instead of starting
    fresh, and the policy takes TRPO steps from the first iteration (no D warm-up).
    """
    if policy.uses_noaa != expert.has_noaa:
        raise ValueError(f"train_gail: the policy's layout {list(policy.obs_names)} and the demonstrations "
                         f"(NOAA block: {expert.has_noaa}) disagree")
    device = weather.device if weather is not None else torch.device(device or "cpu")
    if device.type == "cpu":
        retain_freed_memory()  # reuse freed 20 MB activations instead of page-faulting fresh ones (~13 %)
    total_iters = cfg.n_iterations if n_iterations is None else n_iterations

    # ---- Algorithm 1, lines 1-3: the policy arrives initialised by BC; D and the critic start fresh (or, warm
    # started, from the previous policy's) ----
    gen = torch.Generator(device=device).manual_seed(seed)
    init_gen = torch.Generator().manual_seed(seed + 1)
    policy = copy.deepcopy(policy).to(device)
    disc = Discriminator(policy.obs_dim, cfg.hidden_sizes, generator=init_gen).to(device)
    critic = ValueCritic(policy.obs_dim, cfg.hidden_sizes, generator=init_gen).to(device)
    for norm in (disc.obs_norm, critic.obs_norm):
        norm.load_state_dict(policy.obs_norm.state_dict())
    carried = warm_learners is not None
    # D's warm-up keeps a random D from moving the BC policy; a warm start's carried D has learnt already
    warmup = 0 if carried else cfg.d_warmup_iterations
    if carried:  # a warm start's D and critic, in place of the fresh ones
        try:
            disc.load_state_dict(warm_learners["disc"])
            critic.load_state_dict(warm_learners["critic"])
        except (KeyError, RuntimeError) as exc:
            raise ValueError(f"train_gail: the warm start's discriminator and critic do not fit this policy's "
                             f"networks ({exc})") from None
    env = TrajectoryEnv(expert, weather, route, cfg.n_envs, cfg.max_points, policy.uses_metar, gen,
                        box=route.bbox.padded(cfg.box_margin_deg), device=device)
    # fused Adam: one kernel per parameter tensor instead of a dozen small operations (the same update)
    learners = _Learners(policy, disc, critic, torch.optim.Adam(disc.parameters(), lr=cfg.d_lr, fused=True),
                         torch.optim.Adam(critic.parameters(), lr=cfg.vf_lr, fused=True), env, gen,
                         PolicyAverage(policy, cfg.policy_average) if cfg.policy_average > 0 else None)
    exp_obs = torch.as_tensor(expert.observations(policy.uses_metar), device=device)
    exp_act_n = policy.act_norm(torch.as_tensor(expert.actions(), device=device))

    rule = (cfg.gail_rule() if rule is None else rule) if held_out is not None else StoppingRule.fixed()
    stopper = Stopper(rule)

    def score(it: int) -> bool:
        s = held_out_score(learners.kept, held_out, weather, route, max_steps=cfg.max_points,
                           box_margin_deg=cfg.box_margin_deg, device=device)
        stop = stopper.observe(it, s, learners.kept)
        if on_score:
            on_score(it, learners.kept, s)
        if on_progress:
            on_progress({"phase": "held_out", "iteration": it, **s, "best_iteration": stopper.best_step})
        return stop

    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir else None
    fingerprint = _fingerprint(cfg, seed, expert) + f"|rule={rule}" + (
        "" if warm_learners is None else "|learners=" + state_digest(
            {f"{net}.{name}": t for net, state in warm_learners.items() for name, t in state.items()})[:16])
    history, resumed_from = _resume(ckpt_path, fingerprint, learners, device, stopper)
    start_it = 0 if resumed_from is None else resumed_from
    if progress_bar:
        on_progress = ProgressBar(total_iters, start_it, then=on_progress)
    stopped = stopper.stopped_at is not None
    if resumed_from is None and rule.due(0):
        stopped = score(0)

    compute = matmul_dtype(cfg.matmul_dtype, device)  # the precision of every matrix product below
    t_run, samples = time.perf_counter(), 0
    for it in range(start_it, total_iters if not stopped else start_it):  # Algorithm 1, line 4
        t0 = time.perf_counter()
        # ---- line 5: sample trajectories with the current policy ----
        seg = sample_segment(env, policy, cfg.steps_per_iteration, gen, compute)
        t_roll = time.perf_counter()

        # ---- lines 6-7: update D's parameters w (Adam on the cross-entropy, expert labelled high) ----
        d_stats = update_discriminator(learners.disc, learners.d_opt, seg, exp_obs, exp_act_n, policy, cfg, gen)
        t_disc = time.perf_counter()

        # ---- line 8: rewards from D, GAE advantages and λ-returns under π_θold ----
        rewards, adv, ret = estimate_advantages(learners.disc, critic, seg, cfg,
                                                first_batch=it == 0 and resumed_from is None and not carried)
        t_gae = time.perf_counter()

        # ---- the critic GAE uses (not a line of Algorithm 1): Adam on the MSE to the λ-returns ----
        v_loss = fit_critic(critic, learners.v_opt, seg, ret, cfg, gen)
        t_vf = time.perf_counter()

        # ---- line 9: KL-constrained natural-gradient (TRPO) step on θ ----
        trpo = policy_step(policy, seg, adv, exp_obs, exp_act_n, cfg, gen, it, warmup)
        if learners.average is not None:
            learners.average.update(policy)
        t_end = time.perf_counter()

        samples += seg.obs.shape[0]
        row = _metrics_row(it, seg, rewards, d_stats, v_loss, trpo,
                           (t0, t_roll, t_disc, t_gae, t_vf, t_end))
        history.append(row)
        stopped = rule.due(it + 1, total_iters) and score(it + 1)
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == total_iters or stopped:
            _save_checkpoint(ckpt_path, fingerprint, it + 1, learners, history, stopper)
        if on_progress and ((it + 1) % cfg.log_every == 0 or it + 1 == total_iters or stopped):
            on_progress(dict(row, iterations=total_iters))
        if stopped:
            break
    wall = time.perf_counter() - t_run
    if learners.average is not None:
        policy.load_state_dict(learners.average.state_dict())
    if rule.enabled:
        stopper.restore_best(policy)
    return GailResult(policy, disc, critic, history, resumed_from, samples / wall if samples else float("nan"),
                      stopper.summary() | {"iterations_run": len(history)}, wall)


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
        "policy/log_std_mean": trpo.get("log_std_mean", float("nan")),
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


def _resume(ckpt_path: Path | None, fingerprint: str, learners: _Learners, device: torch.device,
            stopper: Stopper) -> tuple[list[dict], int | None]:
    """Load the checkpoint when it belongs to this run (same config, seed, data and rule); (history, iteration)."""
    if ckpt_path is None or not ckpt_path.is_file():
        return [], None
    ck = torch.load(ckpt_path, map_location=device, weights_only=True)
    if ck.get("fingerprint") != fingerprint:
        return [], None
    learners.load_state_dict(ck)
    if ck.get("stopper") is not None:
        stopper.load_state_dict(ck["stopper"])
    return list(ck["history"]), int(ck["iteration"])


def _save_checkpoint(ckpt_path: Path | None, fingerprint: str, iteration: int, learners: _Learners,
                     history: list[dict], stopper: Stopper) -> None:
    """Write the checkpoint atomically (a temporary file renamed over the old one)."""
    if ckpt_path is None:
        return
    ckpt_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = ckpt_path.with_suffix(".tmp")
    torch.save({"fingerprint": fingerprint, "iteration": iteration, "history": history,
                "stopper": stopper.state_dict(), **learners.state_dict()}, tmp)
    tmp.replace(ckpt_path)
