"""Mixed-precision GAIL (``GailConfig.matmul_dtype = "bfloat16"``): the same quantities as float32 within
bfloat16's rounding, the TRPO step still inside its trust region, and runs reproducible bit for bit."""

import pytest
import torch

from pipeline.gail import trpo
from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.expert import obs_names
from pipeline.gail.networks import Discriminator, GaussianPolicy, ValueCritic, mixed_forward, mlp_activations
from pipeline.gail.precision import matmul_dtype, native_bfloat16
from pipeline.gail.trainer import train_gail

BF16 = torch.bfloat16


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach().double(), b.detach().double()
    return float(torch.linalg.vector_norm(a - b) / torch.linalg.vector_norm(b))


def _policy_and_batch(n: int = 4000, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    pol = GaussianPolicy(obs_names(False), generator=g)
    obs = torch.randn(n, pol.obs_dim, generator=g) * 2
    return pol, obs, g


def test_matmul_dtype_names():
    assert matmul_dtype("float32", "cpu") is torch.float32
    assert matmul_dtype("bfloat16", "cpu") is BF16
    assert matmul_dtype("auto", "cpu") is (BF16 if native_bfloat16("cpu") else torch.float32)
    with pytest.raises(ValueError, match="matmul_dtype"):
        matmul_dtype("float16", "cpu")
    with pytest.raises(ValueError, match="matmul_dtype"):
        GailConfig(matmul_dtype="half")


def test_mixed_activations_match_float32_within_bfloat16_rounding():
    pol, obs, _ = _policy_and_batch()
    obs_n = pol.obs_norm(obs)
    from pipeline.gail.networks import layer_dtype, mlp_output

    lins = [m for m in pol.net if isinstance(m, torch.nn.Linear)]
    assert [layer_dtype(lin, BF16) for lin in lins] == [None, BF16, None]  # only the 100 × 100 layer
    full = mlp_activations(pol.net, obs_n)
    mixed = mlp_activations(pol.net, obs_n, dtype=BF16)
    assert all(a.dtype == torch.float32 for a in mixed)
    torch.testing.assert_close(mixed[1], full[1], rtol=0, atol=0)  # the input layer is float32
    assert 0 < _rel(mixed[2], full[2]) < 1e-2 and 0 < _rel(mixed[-1], full[-1]) < 2e-2
    torch.testing.assert_close(mlp_output(pol.net, obs_n, BF16, block_rows=1000), mixed[-1], rtol=1e-6, atol=1e-6)
    # the rollout's buffers receive the same values
    out = [torch.empty(len(obs), 100), torch.empty(len(obs), 100), torch.empty(len(obs), 3)]
    written = mlp_activations(pol.net, obs_n, out=out, dtype=BF16)
    assert written[2].data_ptr() == out[1].data_ptr() and torch.equal(written[-1], mixed[-1])


def test_mixed_forward_gradients_reach_the_float32_parameters():
    pol, obs, g = _policy_and_batch()
    target = torch.randn(len(obs), 3, generator=g)
    grads = {}
    for dtype in (torch.float32, BF16):
        pol.zero_grad(set_to_none=True)
        out = pol.net(pol.obs_norm(obs)) if dtype == torch.float32 else mixed_forward(pol.net, pol.obs_norm(obs), dtype)
        ((out - target) ** 2).mean().backward()
        grads[dtype] = torch.cat([p.grad.reshape(-1) for p in pol.net.parameters()])
        assert all(p.dtype == torch.float32 for p in pol.net.parameters())
    assert _rel(grads[BF16], grads[torch.float32]) < 3e-2
    # D and the critic take the precision as an argument, with and without autograd
    disc, critic = Discriminator(pol.obs_dim, generator=g), ValueCritic(pol.obs_dim, generator=g)
    act = torch.randn(len(obs), 3, generator=g)
    prog = torch.rand(len(obs), generator=g)
    for low, full in ((disc.logit_expert_is_high(obs, act, BF16), disc.logit_expert_is_high(obs, act)),
                      (critic(obs, prog, BF16), critic(obs, prog))):
        assert low.dtype == torch.float32 and _rel(low, full) < 3e-2
    with torch.no_grad():
        assert _rel(critic.value(obs, prog, BF16), critic.value(obs, prog)) < 3e-2


def test_hand_written_vjp_in_bfloat16_matches_float32():
    pol, obs, g = _policy_and_batch()
    lin = trpo._linears(pol.net)
    cot = torch.randn(len(obs), 3, generator=g)
    acts = mlp_activations(pol.net, pol.obs_norm(obs))
    full = trpo._vjp_blocked(lin, acts, cot)
    low = trpo._vjp_blocked(lin, acts, cot, BF16, block_rows=1000)
    assert low.dtype == torch.float32 and 0 < _rel(low, full) < 3e-2


def test_trpo_step_in_bfloat16_stays_in_the_trust_region_and_follows_float32():
    pol, obs, g = _policy_and_batch(8000)
    act = torch.randn(len(obs), 3, generator=g) * 2
    adv = torch.randn(len(obs), generator=g)
    theta0 = trpo.parameters_to_vector(pol.net.parameters()).clone()
    steps, stats = {}, {}
    for dtype in (torch.float32, BF16):
        trpo.vector_to_parameters(theta0, pol.net.parameters())
        acts = mlp_activations(pol.net, pol.obs_norm(obs), dtype=dtype)
        stats[dtype] = trpo.trpo_step(pol, obs, act, adv, max_kl=0.01, cg_iters=10, cg_damping=0.1, fvp_subsample=0.25,
                                      line_search_steps=10, shrink=0.5, accept_ratio=0.1,
                                      generator=torch.Generator().manual_seed(3), acts=acts, matmul_dtype=dtype)
        steps[dtype] = (trpo.parameters_to_vector(pol.net.parameters()) - theta0).detach()
    low = stats[BF16]
    assert low["line_search_ok"] == 1.0 and 0 < low["kl"] <= 0.01 and low["surrogate_gain"] > 0
    with torch.no_grad():  # the KL it reports is the float32 KL of the step it took, to bfloat16's rounding
        mu0 = mlp_activations(pol.net, pol.obs_norm(obs))[-1]
        trpo.vector_to_parameters(theta0, pol.net.parameters())
        mu_old = mlp_activations(pol.net, pol.obs_norm(obs))[-1]
    kl = float(((mu0 - mu_old) ** 2).sum(-1).mean() / (2 * torch.exp(2 * pol.log_std)))
    assert kl == pytest.approx(low["kl"], rel=0.1)
    cos = float(steps[BF16] @ steps[torch.float32] / (steps[BF16].norm() * steps[torch.float32].norm()))
    assert cos > 0.98, cos


def test_bfloat16_training_runs_and_reproduces_bit_for_bit(expert, weather, route):
    cfg = GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, d_warmup_iterations=1,
                                 matmul_dtype="bfloat16")
    pol = new_policy(expert, False, cfg, seed=0)
    runs = [train_gail(expert, weather, route, pol, cfg, seed=s, n_iterations=3) for s in (4, 4)]
    assert all(r["policy/kl"] <= cfg.max_kl * (1 + 1e-6) for r in runs[0].history)
    for net in ("policy", "discriminator", "critic"):
        a, b = (getattr(r, net).state_dict() for r in runs)
        assert all(torch.equal(a[k], b[k]) and a[k].dtype != BF16 for k in a), net
    full = train_gail(expert, weather, route, pol, GailConfig.from_preset(
        "ci", n_envs=32, samples_per_iteration=320, d_warmup_iterations=1), seed=4, n_iterations=3)
    assert any(not torch.equal(a, b) for a, b in zip(full.policy.state_dict().values(),
                                                     runs[0].policy.state_dict().values(), strict=True))


def test_blocked_passes_equal_the_whole_batch_ones():
    """The cache-blocked forward and back-propagation give the whole-batch values (float64: to rounding),
    with a last block shorter than the others."""
    pol, obs, g = _policy_and_batch(1000)
    pol = pol.double()
    obs = obs.double()
    obs_n = pol.obs_norm(obs)
    from pipeline.gail.networks import mlp_output

    with torch.no_grad():
        torch.testing.assert_close(mlp_output(pol.net, obs_n, torch.float64, block_rows=128), pol.net(obs_n),
                                   rtol=1e-12, atol=1e-12)
    acts = mlp_activations(pol.net, obs_n)
    cot = torch.randn(len(obs), 3, generator=g, dtype=torch.float64)
    whole = trpo._vjp_blocked(trpo._linears(pol.net), acts, cot, torch.float64, block_rows=len(obs))
    torch.testing.assert_close(trpo._vjp_blocked(trpo._linears(pol.net), acts, cot, torch.float64, block_rows=300),
                               whole, rtol=1e-10, atol=1e-12)
