"""End-to-end GAIL training throughput: this project's batched torch trainer vs the `imitation` library.

Both train on the same environment (the toy world of ``pipeline.gail.toyworld``: vectorised torch env,
weather look-up after every transition, arrival/box/1000-point endings) with the same sample budget.

* ours: ``train_gail`` with the ``paper`` preset (50,000 state-action pairs per iteration, 2,500 episodes in
  parallel); samples/s counts everything — rollouts, discriminator, rewards, GAE, critic and the TRPO step
  (D warm-up off, so every timed iteration takes a TRPO step). The first iteration is a warm-up.
* imitation: ``imitation.algorithms.adversarial.gail.GAIL`` with an sb3-contrib ``TRPO`` generator, the same
  environment as a gymnasium env (one episode per env, written in numpy because torch at N=1 is slower per
  step; ``DummyVecEnv`` of ``--n-gym-envs``), budget ``--budget`` env steps (default one paper batch, 50,000).

    .venv/bin/python bench/gail_throughput.py [--iterations 6] [--budget 50000] [--threads 1] [--skip-imitation]

Requires the ``bench`` extra (imitation, stable-baselines3, sb3-contrib, gymnasium) for the baseline.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pipeline.gail.bc import fit_bc, new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.env import EARTH_RADIUS_M
from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.trainer import train_gail
from pipeline.gail.weather_torch import TorchWeather


def world(n_flights: int):
    cube = toy_cube()
    expert = expert_from_enriched(toy_flights(cube, n_flights, np.random.default_rng(0)))
    return cube, expert, toy_route()


def bench_ours(expert, weather, route, iterations: int) -> float:
    cfg = GailConfig.from_preset("paper", d_warmup_iterations=0, checkpoint_every=10**9)
    pol = new_policy(expert, False, cfg, seed=0)
    fit_bc(pol, torch.as_tensor(expert.observations(False)), torch.as_tensor(expert.actions()), 3, 1e-3, 2048,
           torch.Generator().manual_seed(0))
    res = train_gail(expert, weather, route, pol, cfg, seed=0, n_iterations=iterations)
    timed = res.history[1:]
    wall = sum(cfg.steps_per_iteration * cfg.n_envs / r["time/samples_per_s"] for r in timed)
    sps = len(timed) * cfg.steps_per_iteration * cfg.n_envs / wall
    parts = {k: float(np.mean([r[k] for r in timed])) for k in timed[0]
             if k.startswith("time/") and k.endswith("_s") and k != "time/samples_per_s"}
    print(f"ours: {sps:,.0f} samples/s over {len(timed)} timed iterations of {cfg.steps_per_iteration * cfg.n_envs:,}"
          f" pairs; mean seconds per phase {({k: round(v, 4) for k, v in parts.items()})}")
    return sps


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
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--budget", type=int, default=50_000)
    ap.add_argument("--n-gym-envs", type=int, default=8)
    ap.add_argument("--flights", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (0 = torch's default). On the 2-core box, idle: 2 threads ~1.6x faster than 1 "
                         "(~178k vs ~107k samples/s); with another process busy on a core, 2 spinning OpenMP threads "
                         "collapse to 5-20k while 1 thread keeps ~100k (OMP_WAIT_POLICY=PASSIVE: 2 threads ~ 1)")
    ap.add_argument("--skip-imitation", action="store_true")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    print(f"device {device}, torch threads {torch.get_num_threads()}")
    cube, expert, route = world(args.flights)
    weather = TorchWeather(cube, device=device)
    ours = bench_ours(expert, weather, route, args.iterations)
    if args.skip_imitation:
        return
    base = bench_imitation(expert, cube, route, args.budget, args.n_gym_envs)
    print(f"ratio ours / imitation: {ours / base:,.1f}x   (targets: >= 40x and >= 150,000 samples/s)")


if __name__ == "__main__":
    main()
