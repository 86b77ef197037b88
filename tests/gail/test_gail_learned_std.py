"""The learned per-component log std of the ``learned_std`` configuration: BC sets it, TRPO moves it inside the
full Gaussian trust region, policies keep it on disk, and the paper's fixed scalar path is untouched."""

import copy

import numpy as np
import pytest
import torch
from torch.nn.utils import parameters_to_vector

from pipeline.gail.bc import behaviour_clone
from pipeline.gail.config import CONFIGURATIONS, GailConfig
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.policy_io import load_policy, save_policy
from pipeline.gail.trpo import fisher_vector_product, gaussian_kl, trpo_step

TRPO_KW = dict(cg_iters=10, cg_damping=0.1, fvp_subsample=0.5, line_search_steps=10, shrink=0.5, accept_ratio=0.1)


def _batch(log_std, seed=0, n=512, noise=(0.2, 0.5, 1.5)):
    """A policy and a batch whose actions are spread by ``noise`` around its mean (normalised units)."""
    g = torch.Generator().manual_seed(seed)
    pol = GaussianPolicy(tuple(f"x{i}" for i in range(4)), (16, 16), log_std=log_std, generator=g)
    obs = torch.randn(n, 4, generator=g)
    act_n = pol.mean_n(obs).detach() + torch.tensor(noise) * torch.randn(n, 3, generator=g)
    adv = obs[:, 0] * 2.0 - obs[:, 1]
    return pol, obs, act_n, (adv - adv.mean()) / adv.std()


def test_learned_std_configuration_learns_the_std_and_paper_keeps_it_fixed():
    assert GailConfig.from_preset("ci").policy_std == "fixed"
    assert GailConfig.from_preset("ci").configuration == "paper"
    fc = GailConfig.from_preset("quick", "learned_std")
    assert fc.policy_std == "learned" and fc.configuration == "learned_std"
    assert fc.n_iterations == GailConfig.from_preset("quick").n_iterations  # the budget stays the preset's
    assert set(CONFIGURATIONS) == {"paper", "learned_std"}
    with pytest.raises(ValueError, match="unknown training configuration 'fast'"):
        GailConfig.from_preset("ci", "fast")
    with pytest.raises(ValueError, match="policy_std"):
        GailConfig(policy_std="adaptive")


def test_fvp_with_learned_std_equals_autograd_hessian_of_the_gaussian_kl():
    pol, obs, _, _ = _batch((-1.0, -0.3, 0.4), n=64)
    obs_n = pol.obs_norm(obs)
    with torch.no_grad():
        old_mu = pol.net(obs_n)
    params = list(pol.net.parameters())
    s = pol.log_std.clone().requires_grad_(True)
    s0 = pol.log_std.clone()
    kl = gaussian_kl(old_mu, s0, pol.net(obs_n), s)
    flat = params + [s]
    grads = torch.autograd.grad(kl, flat, create_graph=True)
    v = torch.randn(sum(p.numel() for p in flat), generator=torch.Generator().manual_seed(2))
    hv = torch.autograd.grad(torch.cat([g.reshape(-1) for g in grads]) @ v, flat)
    expect = torch.cat([h.reshape(-1) for h in hv])
    n_net = sum(p.numel() for p in params)
    got_net = fisher_vector_product(pol, obs_n, 0.0)(v[:n_net])
    torch.testing.assert_close(got_net, expect[:n_net], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(2.0 * v[n_net:], expect[n_net:], rtol=1e-5, atol=1e-6)  # the s block is 2·I


@pytest.mark.parametrize("max_kl", [1e-3, 1e-2])
def test_trpo_step_with_learned_std_moves_sigma_toward_the_data_within_the_kl_bound(max_kl):
    # the actions' spread is (0.2, 0.5, 1.5) and the policy starts at σ = 1: the anchor's likelihood pulls each
    # component's σ toward its own spread, so components 0 and 1 shrink and component 2 grows
    pol, obs, act_n, adv = _batch((0.0, 0.0, 0.0))
    old = copy.deepcopy(pol)
    anchor = (obs, act_n, 1.0)
    s_before = pol.log_std.clone()
    stats = trpo_step(pol, obs, act_n, adv, max_kl=max_kl, generator=torch.Generator().manual_seed(1),
                      anchor=anchor, **TRPO_KW)
    assert stats["line_search_ok"] == 1.0 and stats["surrogate_gain"] > 0
    with torch.no_grad():
        kl = float(gaussian_kl(old.mean_n(obs), s_before, pol.mean_n(obs), pol.log_std))
    assert 0 < kl <= max_kl * (1 + 1e-6)
    assert kl == pytest.approx(stats["kl"], rel=1e-5)
    d = (pol.log_std - s_before).tolist()
    assert d[0] < 0 and d[1] < 0 and d[2] > 0, d
    assert stats["log_std_mean"] == pytest.approx(float(pol.log_std.mean()))


def test_trpo_step_with_learned_std_respects_the_floor_and_reverts_fully():
    pol, obs, act_n, adv = _batch((-2.45, -2.45, -2.45), noise=(0.01, 0.01, 0.01))
    trpo_step(pol, obs, act_n, adv, max_kl=0.05, generator=torch.Generator().manual_seed(1),
              anchor=(obs, act_n, 1.0), log_std_min=-2.5, **TRPO_KW)
    assert float(pol.log_std.min()) >= -2.5 - 1e-7
    pol, obs, act_n, adv = _batch((0.1, 0.2, 0.3))
    before = (parameters_to_vector(pol.parameters()).clone(), pol.log_std.clone())
    stats = trpo_step(pol, obs, act_n, adv, max_kl=0.01, generator=torch.Generator().manual_seed(1),
                      **dict(TRPO_KW, accept_ratio=1e9))
    assert stats["line_search_ok"] == 0.0
    assert torch.equal(parameters_to_vector(pol.parameters()), before[0]) and torch.equal(pol.log_std, before[1])


def test_bc_sets_each_sigma_to_its_cross_validated_residual_and_the_policy_round_trips(expert, tmp_path):
    cfg = GailConfig.from_preset("ci", "learned_std")
    pol, report = behaviour_clone(expert, cfg, False, seed=0)
    assert pol.learned_std and pol.log_std.shape == (3,)
    expect = np.maximum(0.5 * np.log(report.val_mse_n_per_component), cfg.log_std_min)
    np.testing.assert_allclose(pol.log_std.numpy(), expect, rtol=1e-5)
    assert np.mean(report.val_mse_n_per_component) == pytest.approx(report.val_mse_n, rel=0.2)
    loaded = load_policy(save_policy(pol, tmp_path / "p"))
    assert loaded.learned_std and torch.equal(loaded.log_std, pol.log_std)
    obs = torch.as_tensor(expert.observations(False))[:50]
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    torch.testing.assert_close(pol.act(obs, g1)[0], loaded.act(obs, g2)[0])
    fixed, _ = behaviour_clone(expert, GailConfig.from_preset("ci"), False, seed=0)
    assert not fixed.learned_std and float(fixed.log_std) == pytest.approx(0.9)
    assert isinstance(load_policy(save_policy(fixed, tmp_path / "f")).log_std.tolist(), float)


def test_rollout_noise_follows_each_component_sigma():
    pol = GaussianPolicy(("a", "b"), (8,), log_std=(-2.0, 0.0, 1.0), generator=torch.Generator().manual_seed(0))
    obs = torch.zeros(20000, 2)
    out = [torch.empty(20000, 2), torch.empty(20000, 8), torch.empty(20000, 3), torch.empty(20000, 3)]
    _, a_n, acts = pol.act_with_activations(obs, torch.Generator().manual_seed(1), out=out)
    spread = (a_n - acts[-1]).std(0)
    torch.testing.assert_close(spread, torch.exp(pol.log_std), rtol=0.03, atol=0)
