"""TRPO policy step (paper §4.3; Schulman et al. 2015, Appendix C) for the fixed-std Gaussian policy.

Natural gradient by conjugate gradient on damped Fisher-vector products, step scaled to the KL bound δ, then a
backtracking line search that accepts only when the mean KL is within δ *and* the surrogate improves by at
least a fraction of its linear prediction; otherwise the parameters are restored (the pitfalls of
modular_rl #29 and tianshou #1287 in the notes). With a fixed log std σ the KL between two policies is
Σ (μ_old − μ)² / 2σ², so the Fisher matrix is Jᵀ J / σ² with J = ∂μ/∂θ: one tangent pass and one
back-propagation per product, on a random subsample of the batch (Ho & Ermon use 10 %).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from pipeline.gail.networks import GaussianPolicy


def conjugate_gradient(avp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int,
                       residual_tol: float = 1e-10) -> torch.Tensor:
    """Approximately solve A x = b for symmetric positive-definite A given only x ↦ A x."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        if rr <= residual_tol:
            break
        ap = avp(p)
        alpha = rr / (p @ ap + 1e-12)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def mean_kl(policy: GaussianPolicy, obs_n: torch.Tensor, old_mean_n: torch.Tensor) -> torch.Tensor:
    """Mean KL(π_old ‖ π) over states, from normalised inputs (fixed, shared std)."""
    mu = policy.net(obs_n)
    return ((old_mean_n - mu) ** 2).sum(-1).mean() / (2 * torch.exp(2 * policy.log_std))


def fisher_vector_product(policy: GaussianPolicy, obs_n: torch.Tensor, damping: float):
    """v ↦ (Jᵀ J / σ² n + damping·I) v for the tanh MLP ``policy.net`` at its current parameters.

    Forward-mode tangent then back-propagation by hand through the cached activations: four
    hidden-width GEMMs per product (about four forward passes), no autograd graph.
    """
    linears = [m for m in policy.net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        acts = [obs_n]
        for lin in linears[:-1]:
            acts.append(torch.tanh(F.linear(acts[-1], lin.weight, lin.bias)))
        slopes = [1 - a * a for a in acts[1:]]
    scale = float(torch.exp(-2 * policy.log_std)) / obs_n.shape[0]
    sizes = [n for lin in linears for n in (lin.weight.numel(), lin.bias.numel())]

    @torch.no_grad()
    def fvp(v: torch.Tensor) -> torch.Tensor:
        parts = torch.split(v, sizes)
        dws = [parts[2 * i].view_as(lin.weight) for i, lin in enumerate(linears)]
        dbs = [parts[2 * i + 1] for i in range(len(linears))]
        dh = None
        for i, lin in enumerate(linears):  # tangent of the pre-activations
            dz = torch.addmm(dbs[i], acts[i], dws[i].T)
            if dh is not None:
                dz = dz.addmm_(dh, lin.weight.T)
            if i < len(linears) - 1:
                dh = dz * slopes[i]
        g = dz * scale
        out: list[torch.Tensor] = []
        for i in range(len(linears) - 1, -1, -1):  # Jᵀ of the output tangent
            out = [(g.T @ acts[i]).reshape(-1), g.sum(0)] + out
            if i > 0:
                g = (g @ linears[i].weight) * slopes[i - 1]
        return torch.cat(out) + damping * v

    return fvp


def trpo_step(policy: GaussianPolicy, obs: torch.Tensor, act_n: torch.Tensor, advantages: torch.Tensor, *,
              max_kl: float, cg_iters: int, cg_damping: float, fvp_subsample: float,
              line_search_steps: int, shrink: float, accept_ratio: float,
              generator: torch.Generator | None = None,
              anchor: tuple[torch.Tensor, torch.Tensor, float] | None = None) -> dict[str, float]:
    """One KL-constrained natural-gradient step on the surrogate E[π/π_old · A] (maximised).

    ``anchor = (expert_obs, expert_act_n, w)`` adds w · E_expert[log π(a_E | s_E)] to the surrogate: the
    demonstration-augmented policy gradient of DAPG (Rajeswaran et al. 2018) and of GAIL+BC (Jena et al.
    2020). With advantages standardised, w is the weight of one expert pair's log-likelihood relative to a
    one-standard-deviation advantage. Its gradient vanishes at the BC optimum, so it does not hold GAIL back
    where the expert's own actions are already reproduced; it pulls back when the adversarial signal moves
    the policy away from them on the expert's states — the slow drift of a long run, where D's reward is
    nearly flat and the standardised advantages are mostly noise that TRPO would follow with full δ steps.
    Returns stats: ``kl``, ``surrogate_gain``, ``expected_gain``, ``step_fraction`` (0 when reverted),
    ``line_search_ok`` (1/0).
    """
    params = list(policy.net.parameters())
    obs_n = policy.obs_norm(obs).detach()
    mu0 = policy.net(obs_n)  # one forward serves as π_old and as the graph of the surrogate's gradient
    old_mean = mu0.detach()
    var = torch.exp(2 * policy.log_std).detach()
    old_logp = (-0.5 * (act_n - old_mean) ** 2 / var).sum(-1)

    if anchor is not None:
        a_obs_n, a_act_n, a_w = policy.obs_norm(anchor[0]).detach(), anchor[1], float(anchor[2])

    def surrogate(mu: torch.Tensor, mu_anchor: torch.Tensor | None = None) -> torch.Tensor:
        logp = (-0.5 * (act_n - mu) ** 2 / var).sum(-1)
        surr = (torch.exp(logp - old_logp) * advantages).mean()
        if mu_anchor is not None:
            surr = surr + a_w * (-0.5 * (a_act_n - mu_anchor) ** 2 / var).sum(-1).mean()
        return surr

    # ---- gradient of the surrogate ----
    surr0 = surrogate(mu0, policy.net(a_obs_n) if anchor is not None else None)
    g = torch.cat([x.reshape(-1) for x in torch.autograd.grad(surr0, params)])
    surr0 = float(surr0.detach())
    theta0 = parameters_to_vector(params).detach().clone()
    reverted = {"kl": 0.0, "surrogate_gain": 0.0, "expected_gain": 0.0, "step_fraction": 0.0, "line_search_ok": 0.0}
    if not torch.isfinite(g).all() or float(g.abs().max()) < 1e-10:
        return reverted

    # ---- natural gradient direction by CG on the Fisher matrix ----
    n = obs_n.shape[0]
    m = max(1, int(round(fvp_subsample * n)))
    if m < n:
        sub = torch.randperm(n, generator=generator, device=generator.device if generator else "cpu")[:m]
        obs_sub = obs_n[sub.to(obs_n.device)]
    else:
        obs_sub = obs_n
    fvp = fisher_vector_product(policy, obs_sub, cg_damping)
    step_dir = conjugate_gradient(fvp, g, cg_iters)
    shs = float(step_dir @ fvp(step_dir))
    if not (shs > 0 and torch.isfinite(step_dir).all()):
        return reverted
    full_step = step_dir * (2 * max_kl / shs) ** 0.5
    expected = float(g @ full_step)

    # ---- backtracking line search; revert on failure ----
    frac = 1.0
    with torch.no_grad():
        for _ in range(line_search_steps):
            vector_to_parameters(theta0 + frac * full_step, params)
            mu = policy.net(obs_n)  # one forward gives both the KL and the surrogate
            kl = float(((old_mean - mu) ** 2).sum(-1).mean() / (2 * var))
            gain = float(surrogate(mu, policy.net(a_obs_n) if anchor is not None else None)) - surr0
            if kl <= max_kl and gain > 0 and gain > accept_ratio * frac * expected:
                return {"kl": kl, "surrogate_gain": gain, "expected_gain": expected, "step_fraction": frac,
                        "line_search_ok": 1.0}
            frac *= shrink
        vector_to_parameters(theta0, params)
    return reverted | {"expected_gain": expected}
