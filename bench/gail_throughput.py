"""End-to-end GAIL training throughput: this project's trainer against a naive loop run in the same process,
and against the `imitation` library.

* ours: ``train_gail`` with the ``paper`` preset (50,000 state-action pairs per iteration, 2,500 episodes in
  parallel) on the toy world of ``pipeline.gail.toyworld`` (vectorised torch env, weather look-up after every
  transition, arrival/box/1000-point endings); samples/s counts everything: rollouts, discriminator, rewards,
  GAE, critic and the TRPO step (D warm-up off, so every timed iteration takes a TRPO step). The first
  iteration is a warm-up and is not timed.
* reference: ``ReferenceGail`` below, a plain batched torch GAIL iteration of the same size written without
  any optimisation (see its docstring for what it does and leaves out). It runs in this process, with the
  same torch thread count, in alternating blocks with ours (``--layout blocks``, ``--rounds`` × ``--iterations``
  of each, the first of every block a warm-up), so both are timed in their steady state and see the same machine
  over the run; ``--layout interleaved`` runs one of its iterations after each of ours instead. It always runs
  on the CPU; on a CUDA machine the ratio compares the card with the CPU.
* imitation: ``imitation.algorithms.adversarial.gail.GAIL`` with an sb3-contrib ``TRPO`` generator, the same
  environment as a gymnasium env (one episode per env, written in numpy because torch at N=1 is slower per
  step; ``DummyVecEnv`` of ``--n-gym-envs``), budget ``--budget`` env steps (default one paper batch).
  Needs the ``bench`` extra (imitation, stable-baselines3, sb3-contrib, gymnasium); skipped when absent.

Prints samples/s, the median seconds of each phase of ours and of the reference (samples/s = batch / the sum
of the medians), ours / reference, ours / imitation and the peak resident memory of the process; then, for
each loop, the matrix products of one iteration counted from the operators it runs (GFLOP) and replayed alone
on this machine (``products_floor``), in every round right after that round's iterations: the seconds the
iteration would take if it did nothing else, and how many times that the iteration takes (per round, and their
median).

    .venv/bin/python bench/gail_throughput.py [--iterations 6] [--threads 2] [--layout blocks] [--skip-imitation]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch
from products_floor import ProductRecording, product_flops, record_products, replay_seconds
from torch import nn

from pipeline.gail.bc import fit_bc, new_policy
from pipeline.gail.config import MATMUL_DTYPES, GailConfig
from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.precision import matmul_dtype
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.trainer import train_gail
from pipeline.gail.weather_torch import TorchWeather
from pipeline.geo import EARTH_RADIUS_M

N_ENVS = 2048
SAMPLES = 50_000
CUBE_SHAPE = (240, 20, 21, 31)  # time, level, lat, lon
N_WEATHER = 6
MINIBATCH = 5000


def _mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, 100), nn.Tanh(), nn.Linear(100, 100), nn.Tanh(), nn.Linear(100, n_out))


class ReferenceGail:
    """The naive same-run baseline. Its shape: 2,048 environments stepped until 50,000 state-action pairs are
    collected, a 4-D (time, level, latitude, longitude) linear look-up of six weather variables after every step
    written as a loop over the 16 corners, policy, discriminator and critic 2×100 tanh MLPs, two discriminator
    and three critic epochs in minibatches of 5,000 with Adam, and a TRPO direction from 10 conjugate-gradient
    iterations on Fisher-vector products by double back-propagation over a 10 % subsample (damping 0.1). It has
    no GAE, no line search and no episode endings, so it does less work than the trainer.

    State of the naive loop; ``iteration()`` runs one and returns its phase seconds."""

    def __init__(self, seed: int = 0):
        self.gen = torch.Generator().manual_seed(seed)
        self.cube = torch.randn((N_WEATHER, *CUBE_SHAPE), generator=self.gen)
        self.pos_dim = len(CUBE_SHAPE)
        obs_dim = self.pos_dim + N_WEATHER
        with torch.random.fork_rng():  # nn.Linear's default initialisation draws from the global generator
            torch.manual_seed(seed)
            self.policy, self.disc, self.critic = _mlp(obs_dim, 3), _mlp(obs_dim + 3, 1), _mlp(obs_dim, 1)
        self.log_std = torch.full((3,), -1.0)
        self.d_opt = torch.optim.Adam(self.disc.parameters(), 1e-3)
        self.v_opt = torch.optim.Adam(self.critic.parameters(), 1e-3)

    def weather(self, pos: torch.Tensor) -> torch.Tensor:
        """Multilinear interpolation of the cube at positions in [0, 1]^4, one corner at a time."""
        size = torch.tensor(CUBE_SHAPE, dtype=pos.dtype)
        x = pos * (size - 1)
        lo = torch.minimum(x.floor(), size - 2).long()
        frac = x - lo
        total = torch.zeros(pos.shape[0], N_WEATHER)
        for corner in range(2 ** self.pos_dim):
            weight = torch.ones(pos.shape[0])
            index = []
            for axis in range(self.pos_dim):
                upper = (corner >> axis) & 1
                weight = weight * (frac[:, axis] if upper else 1 - frac[:, axis])
                index.append(lo[:, axis] + upper)
            total = total + weight[:, None] * self.cube[:, index[0], index[1], index[2], index[3]].T
        return total

    def rollout(self) -> tuple[torch.Tensor, torch.Tensor]:
        pos = torch.rand(N_ENVS, self.pos_dim, generator=self.gen)
        observations, actions = [], []
        with torch.no_grad():
            for _ in range(SAMPLES // N_ENVS + 1):
                obs = torch.cat([pos, self.weather(pos)], dim=1)
                act = self.policy(obs) + self.log_std.exp() * torch.randn(N_ENVS, 3, generator=self.gen)
                step = torch.cat([torch.full((N_ENVS, 1), 1e-3), 1e-3 * act], dim=1)
                pos = (pos + step).clamp(0.0, 1.0)
                observations.append(obs)
                actions.append(act)
        return torch.cat(observations)[:SAMPLES], torch.cat(actions)[:SAMPLES]

    def train_disc(self, pairs: torch.Tensor) -> None:
        for _ in range(2):
            for batch in torch.randperm(SAMPLES, generator=self.gen).split(MINIBATCH):
                logit = self.disc(pairs[batch]).squeeze(1)
                loss = nn.functional.binary_cross_entropy_with_logits(logit, torch.ones(len(batch)))
                self.d_opt.zero_grad()
                loss.backward()
                self.d_opt.step()

    def train_critic(self, obs: torch.Tensor, target: torch.Tensor) -> None:
        for _ in range(3):
            for batch in torch.randperm(SAMPLES, generator=self.gen).split(MINIBATCH):
                loss = ((self.critic(obs[batch]).squeeze(1) - target[batch]) ** 2).mean()
                self.v_opt.zero_grad()
                loss.backward()
                self.v_opt.step()

    def trpo_direction(self, obs: torch.Tensor, act: torch.Tensor, adv: torch.Tensor) -> torch.Tensor:
        params = list(self.policy.parameters())
        var = self.log_std.exp() ** 2

        def flat_grad(y, **kw):
            return torch.cat([g.reshape(-1) for g in torch.autograd.grad(y, params, **kw)])

        mu_old = self.policy(obs).detach()

        def log_prob(mu):
            return (-((act - mu) ** 2) / (2 * var)).sum(1)

        surrogate = (torch.exp(log_prob(self.policy(obs)) - log_prob(mu_old)) * adv).mean()
        g = flat_grad(surrogate)
        sub = torch.randperm(len(obs), generator=self.gen)[: len(obs) // 10]

        def fvp(v):
            kl = (((self.policy(obs[sub]) - mu_old[sub]) ** 2) / (2 * var)).sum(1).mean()
            grad_kl = flat_grad(kl, create_graph=True)
            return flat_grad((grad_kl * v).sum()) + 0.1 * v

        x, r, p = torch.zeros_like(g), g.clone(), g.clone()
        rr = r @ r
        for _ in range(10):
            fp = fvp(p)
            alpha = rr / (p @ fp)
            x += alpha * p
            r -= alpha * fp
            rr_new = r @ r
            p = r + rr_new / rr * p
            rr = rr_new
        return x

    def iteration(self) -> dict[str, float]:
        t0 = time.perf_counter()
        obs, act = self.rollout()
        t1 = time.perf_counter()
        pairs = torch.cat([obs, act], dim=1)
        self.train_disc(pairs)
        t2 = time.perf_counter()
        with torch.no_grad():
            reward = -nn.functional.logsigmoid(-self.disc(pairs)).squeeze(1)
        t3 = time.perf_counter()
        self.train_critic(obs, reward)
        t4 = time.perf_counter()
        self.trpo_direction(obs, act, reward - reward.mean())
        t5 = time.perf_counter()
        return {"rollout": t1 - t0, "discriminator": t2 - t1, "rewards/GAE": t3 - t2, "critic": t4 - t3,
                "TRPO": t5 - t4}


def world(n_flights: int):
    cube = toy_cube()
    expert = expert_from_enriched(toy_flights(cube, n_flights, np.random.default_rng(0)))
    return cube, expert, toy_route()


PHASES = ("rollout", "discriminator", "rewards/GAE", "critic", "TRPO")
_OURS_KEYS = dict(zip(PHASES, ("time/rollout_s", "time/disc_s", "time/gae_s", "time/critic_s", "time/trpo_s"),
                      strict=True))


LAYOUTS = ("blocks", "interleaved")


def _ours_setup(expert, matmul_dtype: str) -> tuple[GailConfig, GaussianPolicy]:
    """The paper preset with the D warm-up off (every timed iteration takes a TRPO step) and a short BC fit."""
    cfg = GailConfig.from_preset("paper", d_warmup_iterations=0, checkpoint_every=10**9, log_every=1,
                                 matmul_dtype=matmul_dtype)
    pol = new_policy(expert, False, cfg, seed=0)
    fit_bc(pol, torch.as_tensor(expert.observations(False)), torch.as_tensor(expert.actions()), 3, 1e-3, 2048,
           torch.Generator().manual_seed(0))
    return cfg, pol


def record_floors(expert, weather, route, matmul_dtype: str = "float32") -> dict[str, list]:
    """Every matrix product of one steady iteration of ours and of the reference (``products_floor``), counted
    from the operators themselves, to be replayed alone in the same order on tensors of the same layouts.
    Recorded in untimed runs of their own (the recording slows every operator): the third iteration of ours and
    the second of the reference."""
    cfg, pol = _ours_setup(expert, matmul_dtype)
    rec, done = ProductRecording(), []

    def on_progress(row: dict) -> None:
        done.append(row)
        if len(done) == 2:
            rec.start()
        elif len(done) == 3:
            rec.stop()

    train_gail(expert, weather, route, pol, cfg, seed=0, n_iterations=3, on_progress=on_progress)
    ref = ReferenceGail(seed=0)
    ref.iteration()
    return {"ours": rec.calls, "reference": record_products(ref.iteration)}


def bench_ours_and_reference(expert, weather, route, floors: dict[str, list], iterations: int,
                             matmul_dtype: str = "float32", layout: str = "blocks", rounds: int = 2
                             ) -> tuple[dict[str, float], dict[str, float], int, list[dict[str, float]]]:
    """Median phase seconds of ``train_gail`` (paper preset) and of ``ReferenceGail`` in one process, the batch, and
    per round the median seconds of each loop's iteration and of its products replayed alone (``floors``, from
    ``record_floors``).

    ``blocks``: ``rounds`` × (``iterations`` of ours, ours' products replayed ``iterations − 1`` times, then the
    same for the reference), the first iteration of each block a warm-up: each loop is timed in its steady state,
    back to back as it runs when it trains, and the alternation lets both see the same machine over the run; each
    round's replay runs right after its iterations, so the iteration / products-alone ratio of a round compares
    the same moment of a shared machine. ``interleaved``: one reference iteration after each of ours (from the
    progress callback, outside ours' timed phases), then both replays; every iteration of either then starts
    with the other's data in the caches and the allocator. Medians, because a shared machine adds spikes."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    cfg, pol = _ours_setup(expert, matmul_dtype)
    ref = ReferenceGail(seed=0)
    ours_rows: list[dict[str, float]] = []
    ref_rows: list[dict[str, float]] = []
    per_round: list[dict[str, float]] = []

    def iteration_s(rows: list[dict[str, float]], keys) -> float:
        return float(sum(np.median([r[k] for r in rows]) for k in keys))

    def replay(name: str) -> float:
        return replay_seconds(floors[name], repeats=max(1, iterations - 1))

    if layout == "interleaved":
        block: list[dict[str, float]] = []
        res = train_gail(expert, weather, route, pol, cfg, seed=0, n_iterations=iterations,
                         on_progress=lambda row: block.append(ref.iteration()))
        ours_rows, ref_rows = res.history[1:], block[1:]
        per_round.append({"ours": iteration_s(ours_rows, _OURS_KEYS.values()), "ours_alone": replay("ours"),
                          "reference": iteration_s(ref_rows, PHASES), "reference_alone": replay("reference")})
    else:
        for r in range(rounds):
            res = train_gail(expert, weather, route, pol, cfg, seed=r, n_iterations=iterations)
            row = {"ours": iteration_s(res.history[1:], _OURS_KEYS.values()), "ours_alone": replay("ours")}
            block = [ref.iteration() for _ in range(iterations)][1:]
            row |= {"reference": iteration_s(block, PHASES), "reference_alone": replay("reference")}
            ours_rows += res.history[1:]
            ref_rows += block
            per_round.append(row)
    ours = {p: float(np.median([r[k] for r in ours_rows])) for p, k in _OURS_KEYS.items()}
    theirs = {p: float(np.median([r[p] for r in ref_rows])) for p in PHASES}
    return ours, theirs, cfg.steps_per_iteration * cfg.n_envs, per_round


def _phases(parts: dict[str, float]) -> str:
    return "  ".join(f"{p} {parts[p]:.4f}" for p in PHASES) + f"  (sum {sum(parts.values()):.4f} s)"


def bench_imitation(expert, weather_cube, route, budget: int, n_envs: int) -> float:
    import gymnasium as gym
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data import types
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util.networks import RunningNorm
    from sb3_contrib import TRPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = GailConfig.from_preset("paper")
    pol = new_policy(expert, False, cfg, seed=0)
    obs_mean, obs_std = pol.obs_norm.mean.numpy(), pol.obs_norm.std.numpy()
    act_mean, act_std = pol.act_norm.mean.numpy(), pol.act_norm.std.numpy()

    cube = weather_cube
    dest = route.destination
    ends = expert.offsets[1:] - 1

    class GymTrajectoryEnv(gym.Env):
        """The same environment for one episode, in numpy (cheaper per step than torch at N=1): same
        random starts, transition, ``WeatherCube.sample(clamp=True)`` look-up and endings."""

        def __init__(self, seed):
            self.rng = np.random.default_rng(seed)
            d = expert.observations(False).shape[1]
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float32)
            self.action_space = gym.spaces.Box(-10.0, 10.0, (3,), np.float32)

        def _obs(self):
            w = cube.sample_matrix(self.lon, self.lat, self.alt, self.t, clamp=True)[0]
            raw = np.r_[self.lon, self.lat, self.alt, self.elapsed, w]
            return ((raw - obs_mean) / obs_std).astype(np.float32)

        def reset(self, *, seed=None, options=None):
            f = self.rng.integers(expert.n_flights)
            i = expert.offsets[f] + self.rng.integers(ends[f] - expert.offsets[f])
            self.lon, self.lat, self.alt = expert.lon_deg[i], expert.lat_deg[i], expert.alt_m[i]
            self.t, self.elapsed, self.n = expert.time_s[i], expert.elapsed_s[i], 1
            return self._obs(), {}

        def step(self, action):
            a = np.asarray(action, np.float64) * act_std + act_mean
            self.lon, self.lat, self.alt = self.lon + a[0], self.lat + a[1], self.alt + a[2]
            self.t, self.elapsed, self.n = self.t + route.dt_s, self.elapsed + route.dt_s, self.n + 1
            p1, p2 = np.deg2rad(self.lat), np.deg2rad(dest.lat_deg)
            h = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(np.deg2rad(dest.lon_deg - self.lon) / 2) ** 2
            reached = 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(min(h, 1.0))) <= route.arrival_radius_m
            left = not route.bbox.contains(self.lon, self.lat)
            return self._obs(), 0.0, bool(reached or left), self.n >= cfg.max_points, {}

    venv = DummyVecEnv([lambda s=s: GymTrajectoryEnv(s) for s in range(n_envs)])
    obs = (expert.observations(False) - obs_mean) / obs_std
    act = (expert.actions() - act_mean) / act_std
    pts = expert.pair_points()
    nxt = (expert.observations(False, pts + 1) - obs_mean) / obs_std
    dones = np.isin(pts + 1, expert.offsets[1:] - 1)
    demos = types.Transitions(obs=obs.astype(np.float32), acts=act.astype(np.float32), infos=np.array([{}] * len(obs)),
                              next_obs=nxt.astype(np.float32), dones=dones)
    n_steps = max(64, 2048 // n_envs)
    gen = TRPO("MlpPolicy", venv, n_steps=n_steps, batch_size=128, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
               cg_max_steps=cfg.cg_iters, cg_damping=cfg.cg_damping, target_kl=cfg.max_kl, seed=0,
               policy_kwargs={"net_arch": [100, 100], "activation_fn": torch.nn.Tanh}, device="cpu")
    reward_net = BasicRewardNet(venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm,
                                hid_sizes=(100, 100))
    trainer = GAIL(demonstrations=demos, demo_batch_size=1024, gen_replay_buffer_capacity=n_steps * n_envs,
                   n_disc_updates_per_round=4, venv=venv, gen_algo=gen, reward_net=reward_net,
                   allow_variable_horizon=True)
    t0 = time.perf_counter()
    trainer.train(total_timesteps=budget)
    wall = time.perf_counter() - t0
    sps = budget / wall
    print(f"imitation GAIL + sb3-contrib TRPO: {sps:,.0f} env-steps/s ({budget:,} steps in {wall:.1f} s, "
          f"{n_envs} gym envs)")
    return sps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, default=8, help="iterations of each loop, the first one untimed")
    ap.add_argument("--budget", type=int, default=50_000)
    ap.add_argument("--n-gym-envs", type=int, default=8)
    ap.add_argument("--flights", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2,
                    help="torch threads (0 = torch's default); ours and the reference use the same. With another "
                         "process busy on a core, 2 spinning OpenMP threads can collapse (OMP_WAIT_POLICY=PASSIVE "
                         "helps); 1 thread is steadier on a shared machine")
    ap.add_argument("--matmul-dtype", choices=MATMUL_DTYPES, default=GailConfig().matmul_dtype,
                    help="GailConfig.matmul_dtype of ours (the reference is float32 whatever this is)")
    ap.add_argument("--layout", choices=LAYOUTS, default="blocks",
                    help="blocks (default): --rounds × (--iterations of ours, then of the reference), each timed in "
                         "its steady state; interleaved: one reference iteration after each of ours")
    ap.add_argument("--rounds", type=int, default=2, help="alternations of the blocks layout (default 2)")
    ap.add_argument("--skip-imitation", action="store_true")
    args = ap.parse_args()
    if args.iterations < 2:
        ap.error("--iterations must be >= 2 (the first one is a warm-up)")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    timed = (args.iterations - 1) * (args.rounds if args.layout == "blocks" else 1)
    print(f"device {device}, torch threads {torch.get_num_threads()}, layout {args.layout}, {timed} timed iterations "
          "each")
    cube, expert, route = world(args.flights)
    weather = TorchWeather(cube, device=device)
    rss_start_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    floors = record_floors(expert, weather, route, args.matmul_dtype)
    parts, ref_parts, batch, per_round = bench_ours_and_reference(expert, weather, route, floors, args.iterations,
                                                                  args.matmul_dtype, args.layout, args.rounds)
    peak_rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    ours, ref = batch / sum(parts.values()), SAMPLES / sum(ref_parts.values())
    print(f"ours (matmul_dtype {args.matmul_dtype} = {matmul_dtype(args.matmul_dtype, device)}): "
          f"{ours:,.0f} samples/s")
    print(f"ours:      {ours:>9,.0f} samples/s; median seconds per iteration: {_phases(parts)}")
    print(f"reference: {ref:>9,.0f} samples/s; median seconds per iteration: {_phases(ref_parts)}")
    print(f"ratio ours / reference: {ours / ref:.2f}x   (target >= 4x)")
    for name in ("ours", "reference"):
        gflop = product_flops(floors[name]) / 1e9
        ratios = [r[name] / r[f"{name}_alone"] for r in per_round]
        alone = float(np.median([r[f"{name}_alone"] for r in per_round]))
        print(f"{name + ':':<10} matrix products {gflop:.1f} GFLOP per iteration, {alone:.4f} s replayed alone "
              f"({gflop / alone:.0f} GFLOP/s, median of the rounds); the iteration takes "
              f"{float(np.median(ratios)):.2f}x its products alone (each round, replayed right after its "
              f"iterations: {', '.join(f'{x:.2f}x' for x in ratios)})")
    print(f"4x the reference is {sum(ref_parts.values()) / 4:.4f} s per iteration: "
          f"{sum(ref_parts.values()) / 4 / float(np.median([r['ours_alone'] for r in per_round])):.2f}x ours' "
          "products alone")
    print(f"peak RSS of the process (ours and the reference) at the paper batch (50,000 samples/iteration): "
          f"{peak_rss_mib:,.0f} MiB ({rss_start_mib:,.0f} MiB before training: interpreter, torch, the toy world)")
    if args.skip_imitation:
        return
    try:
        base = bench_imitation(expert, cube, route, args.budget, args.n_gym_envs)
    except ImportError as e:
        print(f"imitation baseline skipped: {e} (install the `bench` extra)")
        return
    print(f"ratio ours / imitation: {ours / base:,.1f}x")


if __name__ == "__main__":
    main()
