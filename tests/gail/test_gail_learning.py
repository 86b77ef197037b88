"""GAIL from BC on a small generated expert (paper Algorithm 1): rollouts get closer to held-out expert
trajectories (DTW) than BC's, and a fresh discriminator separates the policy from the expert less well."""

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from dtaidistance import dtw_ndim

from pipeline.gail.bc import behaviour_clone
from pipeline.gail.config import GailConfig
from pipeline.gail.env import TrajectoryEnv
from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.networks import Discriminator
from pipeline.gail.rollout import StartBatch, rollout
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.trainer import train_gail
from pipeline.gail.weather_torch import TorchWeather

CFG = GailConfig.from_preset(
    "ci", hidden_sizes=(64, 64), log_std=-1.5, bc_epochs=3, bc_folds=2, max_points=400, n_envs=256,
    samples_per_iteration=2560, n_iterations=90, d_warmup_iterations=10, d_epochs=3, d_samples_per_epoch=0,
    d_minibatch_size=1280, vf_epochs=2, vf_samples_per_epoch=0, vf_minibatch_size=1280, cg_iters=10,
    fvp_subsample=0.25, gamma=0.99, gae_lambda=0.95, max_kl=0.01,
)


def mean_dtw(policy, test, weather, route) -> float:
    """Mean normalised DTW between deterministic rollouts from each held-out flight's first point and it."""
    o = test.offsets[:-1]
    start = StartBatch(test.lon_deg[o], test.lat_deg[o], test.alt_m[o], test.time_s[o], test.elapsed_s[o])
    res = rollout(policy, weather, route, start, 1, torch.Generator().manual_seed(0), max_steps=CFG.max_points,
                  deterministic=True)
    scale = np.array([1.0, 1.0, 1e-4])  # degrees, and altitude in units of 10 km
    d = [dtw_ndim.distance(res.positions[i, : res.lengths[i]] * scale, test.positions(i) * scale)
         / (res.lengths[i] + len(test.positions(i))) for i in range(len(o))]
    return float(np.mean(d))


def fresh_discriminator_accuracy(policy, expert, weather, route, seed=0) -> float:
    """Held-out accuracy of a new D trained to tell the policy's pairs from the expert's (0.5 = chance)."""
    gen = torch.Generator().manual_seed(seed)
    env = TrajectoryEnv(expert, weather, route, 512, CFG.max_points, False, gen)
    obs, act = [], []
    for _ in range(8):
        o = env.state.obs
        raw, a_n = policy.act(o, gen)
        obs.append(o)
        act.append(a_n)
        env.step(raw)
    p_obs, p_act = torch.cat(obs), torch.cat(act)
    e_obs = torch.as_tensor(expert.observations(False))
    e_act = policy.act_norm(torch.as_tensor(expert.actions()))
    e_act = e_act + torch.exp(policy.log_std) * torch.randn(e_act.shape, generator=gen)
    ei = torch.randint(0, e_obs.shape[0], (p_obs.shape[0],), generator=gen)
    x_obs, x_act = torch.cat([p_obs, e_obs[ei]]), torch.cat([p_act, e_act[ei]])
    y = torch.cat([torch.zeros(p_obs.shape[0]), torch.ones(p_obs.shape[0])])
    perm = torch.randperm(y.numel(), generator=gen)
    tr, te = perm[: y.numel() // 2], perm[y.numel() // 2:]
    d = Discriminator(policy.obs_dim, CFG.hidden_sizes, generator=gen)
    d.obs_norm.load_state_dict(policy.obs_norm.state_dict())
    opt = torch.optim.Adam(d.parameters(), lr=3e-3)
    for _ in range(300):
        loss = F.binary_cross_entropy_with_logits(d.logit_expert_is_high(x_obs[tr], x_act[tr]), y[tr])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float(((d.logit_expert_is_high(x_obs[te], x_act[te]) > 0).float() == y[te]).float().mean())


@pytest.mark.slow
@pytest.mark.parametrize("matmul_dtype", ["float32", "bfloat16"])
def test_gail_from_bc_beats_bc_and_fools_the_discriminator_more(tmp_path, matmul_dtype):
    """Beats BC at a third, two thirds and the end of the run, and the end is not worse than the middle
    (the drift of a long plain-GAIL run fails this: it beat BC early, then got worse); in float32 and in
    mixed precision (``GailConfig.matmul_dtype``)."""
    cfg = dataclasses.replace(CFG, matmul_dtype=matmul_dtype)
    cube = toy_cube()
    ex = expert_from_enriched(toy_flights(cube, 50, np.random.default_rng(1)))
    train, test = ex.subset(np.arange(35)), ex.subset(np.arange(35, 50))
    weather, route = TorchWeather(cube), toy_route()
    bc, report = behaviour_clone(train, CFG, False, seed=0)
    dtw_bc = mean_dtw(bc, test, weather, route)
    curve = []
    for stop in (CFG.n_iterations // 3, 2 * CFG.n_iterations // 3, CFG.n_iterations):  # one run, resumed
        res = train_gail(train, weather, route, bc, cfg, seed=0, checkpoint_dir=tmp_path, n_iterations=stop)
        curve.append(mean_dtw(res.policy, test, weather, route))
    print(f"{matmul_dtype}: DTW bc {dtw_bc:.6f} gail at 1/3, 2/3, end: {curve}")
    assert all(d < 0.95 * dtw_bc for d in curve), (dtw_bc, curve)
    assert curve[-1] <= 1.05 * curve[1], (dtw_bc, curve)
    dtw_gail = curve[-1]
    acc_bc = fresh_discriminator_accuracy(bc, train, weather, route)
    acc_gail = fresh_discriminator_accuracy(res.policy, train, weather, route)
    print(f"{matmul_dtype}: DTW bc {dtw_bc:.6f} gail {dtw_gail:.6f}; fresh-D accuracy bc {acc_bc:.3f} gail {acc_gail:.3f}")
    assert 0.5 <= acc_gail < acc_bc, (acc_bc, acc_gail)
