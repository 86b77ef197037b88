import copy

import pytest
import torch
from torch.nn.utils import parameters_to_vector

from pipeline.gail.gae import gae_advantages
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.trpo import conjugate_gradient, mean_kl, trpo_step


def test_conjugate_gradient_solves_spd():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(30, 30, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(30, dtype=torch.float64)
    b = torch.randn(30, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=60, residual_tol=1e-20)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-8, atol=1e-8)


def test_conjugate_gradient_residual_is_b_minus_a_x():
    """The TRPO step takes F x = g − r from CG's residual instead of another Fisher-vector product."""
    from pipeline.gail.trpo import _conjugate_gradient

    g = torch.Generator().manual_seed(1)
    m = torch.randn(40, 40, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.1 * torch.eye(40, dtype=torch.float64)
    b = torch.randn(40, generator=g, dtype=torch.float64)
    x, r = _conjugate_gradient(lambda v: a @ v, b, iters=7)  # stopped early: r is far from 0
    assert float(r.norm()) > 1e-3 * float(b.norm())
    torch.testing.assert_close(r, b - a @ x, rtol=1e-9, atol=1e-9)


def _policy_and_batch(seed=0, n=512):
    g = torch.Generator().manual_seed(seed)
    pol = GaussianPolicy(tuple(f"x{i}" for i in range(4)), (16, 16), log_std=-0.5, generator=g)
    obs = torch.randn(n, 4, generator=g)
    act_n, _ = pol.mean_n(obs).detach(), None
    act_n = act_n + torch.exp(pol.log_std) * torch.randn(n, 3, generator=g)
    adv = obs[:, 0] * 2.0 - obs[:, 1]  # a direction the policy can follow
    adv = (adv - adv.mean()) / adv.std()
    return pol, obs, act_n, adv


TRPO_KW = dict(cg_iters=10, cg_damping=0.1, fvp_subsample=0.5, line_search_steps=10, shrink=0.5, accept_ratio=0.1)


@pytest.mark.parametrize("max_kl", [1e-3, 1e-2, 5e-2])
def test_trpo_step_stays_within_kl_bound_and_improves(max_kl):
    pol, obs, act_n, adv = _policy_and_batch()
    old = copy.deepcopy(pol)
    stats = trpo_step(pol, obs, act_n, adv, max_kl=max_kl, generator=torch.Generator().manual_seed(1), **TRPO_KW)
    assert stats["line_search_ok"] == 1.0
    assert stats["surrogate_gain"] > 0
    with torch.no_grad():
        kl = float(mean_kl(pol, pol.obs_norm(obs), old.mean_n(obs)))
    assert 0 < kl <= max_kl * (1 + 1e-6)
    assert kl == pytest.approx(stats["kl"], rel=1e-5)


def test_failed_line_search_leaves_parameters_unchanged():
    pol, obs, act_n, adv = _policy_and_batch()
    before = parameters_to_vector(pol.parameters()).detach().clone()
    # An improvement ratio no step can meet forces every backtracking step to fail.
    kw = dict(TRPO_KW, accept_ratio=1e9)
    stats = trpo_step(pol, obs, act_n, adv, max_kl=0.01, generator=torch.Generator().manual_seed(1), **kw)
    assert stats["line_search_ok"] == 0.0 and stats["step_fraction"] == 0.0
    assert torch.equal(parameters_to_vector(pol.parameters()).detach(), before)


def test_gae_hand_computed_with_truncated_and_terminated_episodes():
    """Two envs, 3 steps. Env 0: runs, is truncated at t=1 (bootstrap), a new episode runs at t=2.
    Env 1: terminates at t=0 (no bootstrap), then runs to the segment end (bootstrap)."""
    g, lam = 0.9, 0.5
    r = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    v = torch.tensor([[10.0, 20.0], [11.0, 21.0], [12.0, 22.0]])
    nv = torch.tensor([[11.0, 99.0], [7.0, 22.0], [13.0, 23.0]])  # env1 t=0: value of its terminal state (unused)
    term = torch.tensor([[0, 1], [0, 0], [0, 0]], dtype=torch.bool)
    done = torch.tensor([[0, 1], [1, 0], [0, 0]], dtype=torch.bool)
    adv, ret = gae_advantages(r, v, nv, term, done, g, lam)
    # env 0
    d02 = 5 + g * 13 - 12
    d01 = 3 + g * 7 - 11          # truncated: bootstrapped with V(final state) = 7, trace cut
    d00 = 1 + g * 11 - 10
    a0 = [d00 + g * lam * d01, d01, d02]
    # env 1
    d10 = 2 - 20                  # terminated: no bootstrap
    d12 = 6 + g * 23 - 22
    d11 = 4 + g * 22 - 21
    a1 = [d10, d11 + g * lam * d12, d12]
    expect = torch.tensor([a0, a1]).T
    torch.testing.assert_close(adv, expect)
    torch.testing.assert_close(ret, expect + v)


def test_fisher_vector_product_equals_autograd_hessian_of_kl():
    from pipeline.gail.trpo import fisher_vector_product

    pol, obs, _, _ = _policy_and_batch(n=64)
    obs_n = pol.obs_norm(obs)
    with torch.no_grad():
        old = pol.net(obs_n)
    params = list(pol.net.parameters())
    v = torch.randn(sum(p.numel() for p in params), generator=torch.Generator().manual_seed(2))
    kl = mean_kl(pol, obs_n, old)
    grads = torch.autograd.grad(kl, params, create_graph=True)
    hv = torch.autograd.grad(torch.cat([g.reshape(-1) for g in grads]) @ v, params)
    expect = torch.cat([h.reshape(-1) for h in hv]) + 0.1 * v
    torch.testing.assert_close(fisher_vector_product(pol, obs_n, 0.1)(v), expect, rtol=1e-4, atol=1e-6)


def test_analytic_surrogate_gradient_equals_autograd_and_rollout_activations_change_nothing():
    from pipeline.gail.networks import mlp_activations
    from pipeline.gail.trpo import _linears, _vjp_blocked

    pol, obs, act_n, adv = _policy_and_batch(seed=3)
    pol = pol.double()
    obs, act_n, adv = obs.double(), act_n.double(), adv.double()
    var = torch.exp(2 * pol.log_std)
    mu = pol.mean_n(obs)
    old_logp = (-0.5 * (act_n - mu.detach()) ** 2 / var).sum(-1)
    surr = (torch.exp((-0.5 * (act_n - mu) ** 2 / var).sum(-1) - old_logp) * adv).mean()
    g_auto = torch.cat([p.reshape(-1) for p in torch.autograd.grad(surr, list(pol.net.parameters()))])
    acts = mlp_activations(pol.net, pol.obs_norm(obs))
    torch.testing.assert_close(acts[-1], mu.detach(), rtol=0, atol=1e-12)
    g_hand = _vjp_blocked(_linears(pol.net), acts, adv.unsqueeze(-1) * (act_n - acts[-1]) / (var * obs.shape[0]),
                          torch.float64, block_rows=7)
    torch.testing.assert_close(g_hand, g_auto, rtol=1e-9, atol=1e-12)

    twin = copy.deepcopy(pol)
    s1 = trpo_step(pol, obs, act_n, adv, max_kl=1e-2, generator=torch.Generator().manual_seed(1), **TRPO_KW)
    s2 = trpo_step(twin, obs, act_n, adv, max_kl=1e-2, generator=torch.Generator().manual_seed(1), acts=acts,
                   **TRPO_KW)
    assert s1 == s2 and s1["line_search_ok"] == 1.0
    torch.testing.assert_close(parameters_to_vector(pol.parameters()), parameters_to_vector(twin.parameters()))


def _gae_by_recursion(r, v, nv, term, done, g, lam):
    """The backward recursion A_t = δ_t + γλ (1 − done_t) A_{t+1}, one step at a time, in float64."""
    r, v, nv = r.double(), v.double(), nv.double()
    delta = r + g * (~term).double() * nv - v
    adv, running = torch.empty_like(r), torch.zeros_like(r[0])
    for t in range(r.shape[0] - 1, -1, -1):
        running = delta[t] + g * lam * (~done[t]).double() * running
        adv[t] = running
    return adv


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
@pytest.mark.parametrize("n_t,n_envs,block", [(20, 300, 32), (150, 17, 16), (7, 5, 3), (1, 4, 32), (64, 9, 64)])
def test_gae_scan_equals_the_backward_recursion(dtype, tol, n_t, n_envs, block):
    gen = torch.Generator().manual_seed(n_t * 1000 + n_envs)
    r, v, nv = (torch.randn(n_t, n_envs, generator=gen, dtype=dtype) for _ in range(3))
    done = torch.rand(n_t, n_envs, generator=gen) < 0.15
    term = done & (torch.rand(n_t, n_envs, generator=gen) < 0.5)
    adv, ret = gae_advantages(r, v, nv, term, done, 0.995, 0.97, block=block)
    expect = _gae_by_recursion(r, v, nv, term, done, 0.995, 0.97)
    assert adv.dtype == dtype
    torch.testing.assert_close(adv.double(), expect, rtol=tol, atol=tol)
    torch.testing.assert_close(ret, adv + v)


def test_networks_without_autograd_give_the_autograd_values_exactly():
    """Inference (no autograd) runs the tanh in place; the values must be those of the plain module call."""
    from pipeline.gail.networks import Discriminator, ValueCritic

    pol, obs, act_n, _ = _policy_and_batch(n=300)
    gen = torch.Generator().manual_seed(2)
    disc, critic = Discriminator(4, (16, 16), generator=gen), ValueCritic(4, (16, 16), generator=gen)
    progress = torch.rand(300, generator=gen)
    with_grad = (pol.mean_n(obs), disc.logit_expert_is_high(obs, act_n), critic(obs, progress))
    assert all(t.requires_grad for t in with_grad)
    with torch.no_grad():
        without = (pol.mean_n(obs), disc.logit_expert_is_high(obs, act_n), critic(obs, progress))
    for a, b in zip(with_grad, without, strict=True):
        assert torch.equal(a.detach(), b)
