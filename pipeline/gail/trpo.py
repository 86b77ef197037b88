"""TRPO policy step (paper §4.3; Schulman et al. 2015, Appendix C) for the Gaussian policy.

Natural gradient by conjugate gradient on damped Fisher-vector products, step scaled to the KL bound δ, then a
backtracking line search that accepts only when the mean KL is within δ *and* the surrogate improves by at
least a fraction of its linear prediction; otherwise the parameters are restored (accepting a step on the
KL test alone, or keeping a rejected one, are known pitfalls of public TRPO implementations). With a fixed log std σ the KL between two policies is
Σ (μ_old − μ)² / 2σ², so the Fisher matrix is Jᵀ J / σ² with J = ∂μ/∂θ: one tangent pass and one
back-propagation per product, on a random subsample of the batch (Ho & Ermon use 10 %).

With a learned per-component log std s (``GaussianPolicy.learned_std``) the parameters are (θ, s), the KL is
Σ_d [s_d − s_old,d + (σ_old,d² + Δμ_d²) / 2σ_d² − ½], and at θ_old the Fisher matrix is block diagonal:
Jᵀ diag(1/σ²) J for θ and 2·I for s (``trpo_step_learned_std``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from pipeline.gail.networks import BLOCK_ROWS, GaussianPolicy, layer_dtype, mlp_activations, mlp_output


def conjugate_gradient(avp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int,
                       residual_tol: float = 1e-10) -> torch.Tensor:
    """Approximately solve A x = b for symmetric positive-definite A given only x ↦ A x."""
    return _conjugate_gradient(avp, b, iters, residual_tol)[0]


def _conjugate_gradient(avp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int,
                        residual_tol: float = 1e-10) -> tuple[torch.Tensor, torch.Tensor]:
    """``conjugate_gradient`` that also returns its residual r = b − A x (kept by the iteration itself, so
    A x = b − r costs no further product)."""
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
    return x, r


def mean_kl(policy: GaussianPolicy, obs_n: torch.Tensor, old_mean_n: torch.Tensor,
            old_log_std: torch.Tensor | None = None) -> torch.Tensor:
    """Mean KL(π_old ‖ π) over states, from normalised inputs; ``old_log_std`` None = π_old has π's std."""
    mu = policy.net(obs_n)
    if old_log_std is None and not policy.learned_std:
        return ((old_mean_n - mu) ** 2).sum(-1).mean() / (2 * torch.exp(2 * policy.log_std))
    return gaussian_kl(old_mean_n, policy.log_std if old_log_std is None else old_log_std, mu, policy.log_std)


def gaussian_kl(mu0: torch.Tensor, s0: torch.Tensor, mu: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Mean over rows of KL(N(μ0, e^{2 s0}) ‖ N(μ, e^{2 s})) for diagonal Gaussians (log stds s0, s)."""
    return (s - s0 + (torch.exp(2 * s0) + (mu0 - mu) ** 2) / (2 * torch.exp(2 * s)) - 0.5).sum(-1).mean()


def _mean(policy: GaussianPolicy, obs_n: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """μ(obs_n) without autograd, the hidden layers' tanh in place (``policy.net(obs_n)``'s values), the matrix
    products in ``dtype``."""
    return mlp_output(policy.net, obs_n, dtype)


def _linears(net: nn.Sequential) -> list[nn.Linear]:
    return [m for m in net if isinstance(m, nn.Linear)]


def _tanh_slope(h: torch.Tensor) -> torch.Tensor:
    """1 − h² (the derivative of tanh at its output h), in one pass over h."""
    return torch.addcmul(torch.ones((), dtype=h.dtype, device=h.device), h, h, value=-1.0)


@torch.no_grad()
def _vjp_blocked(linears: list[nn.Linear], acts: list[torch.Tensor], g: torch.Tensor,
                 dtype: torch.dtype = torch.float32, block_rows: int = BLOCK_ROWS) -> torch.Tensor:
    """Jᵀ g: back-propagation by hand of the output cotangent ``g`` [n, out] to the flat parameter vector (the
    order of ``net.parameters()``), through the cached layer inputs ``acts``, one block of rows at a time: the tanh
    slopes and the cotangents of a block are made and used while they are in cache, and the parameter gradients
    are summed over the blocks. A bias gradient, a column sum of the block's cotangent, is the matrix-vector
    product gᵀ·1: one streaming pass instead of a reduction along the strided axis.
    ``dtype`` bfloat16: the wide layers' two products in bfloat16 (``layer_dtype``), summed in float32."""
    lows = [layer_dtype(lin, dtype) for lin in linears]
    weights = [lin.weight if low is None else lin.weight.to(low) for lin, low in zip(linears, lows, strict=True)]
    grads_w = [torch.zeros_like(lin.weight) for lin in linears]
    grads_b = [torch.zeros_like(lin.bias) for lin in linears]
    n = g.shape[0]
    ones = g.new_ones(min(n, block_rows))
    for r0 in range(0, n, block_rows):
        rows = slice(r0, min(n, r0 + block_rows))
        gb = g[rows]
        for i in range(len(linears) - 1, -1, -1):
            low, a = lows[i], acts[i][rows]
            g_mm = gb if low is None else gb.to(low)
            if low is None:
                grads_w[i].addmm_(gb.T, a)
            else:
                grads_w[i] += (g_mm.T @ a.to(low)).float()
            grads_b[i].addmv_(gb.T, ones[:gb.shape[0]])
            if i > 0:
                back = g_mm @ weights[i]
                gb = (back if low is None else back.float()).mul_(_tanh_slope(acts[i][rows]))
    return torch.cat([t for w, b in zip(grads_w, grads_b, strict=True) for t in (w.reshape(-1), b)])


def fisher_vector_product(policy: GaussianPolicy, obs_n: torch.Tensor, damping: float,
                          acts: list[torch.Tensor] | None = None):
    """v ↦ (Jᵀ J / σ² n + damping·I) v for the tanh MLP ``policy.net`` at its current parameters.

    Forward-mode tangent then back-propagation by hand through the cached activations: four
    hidden-width GEMMs per product (about four forward passes), no autograd graph. ``acts`` (from
    ``mlp_activations`` at these parameters and inputs) saves the forward pass. The layer inputs get a
    column of ones once, so a layer's weight and bias tangents enter in one product and its weight and bias
    gradients come out of one (no bias broadcast and no column sum per product).
    """
    linears = _linears(policy.net)
    if acts is None:
        acts = mlp_activations(policy.net, obs_n)
    acts = acts[:len(linears)]
    with torch.no_grad():
        slopes = [_tanh_slope(a) for a in acts[1:]]
        ones = acts[0].new_ones(acts[0].shape[0], 1)
        inputs = [torch.cat([a, ones], dim=1) for a in acts]  # [rows, in + 1]
    # 1/σ² per output component: a float for the fixed scalar, a [3] row (broadcast over the batch) when learned
    scale = (torch.exp(-2 * policy.log_std) / obs_n.shape[0] if policy.learned_std
             else float(torch.exp(-2 * policy.log_std)) / obs_n.shape[0])
    sizes = [n for lin in linears for n in (lin.weight.numel(), lin.bias.numel())]
    last = len(linears) - 1

    @torch.no_grad()
    def fvp(v: torch.Tensor) -> torch.Tensor:
        parts = torch.split(v, sizes)
        dh = None
        for i, lin in enumerate(linears):  # tangent of the pre-activations
            d_wb = torch.cat([parts[2 * i].view_as(lin.weight), parts[2 * i + 1].unsqueeze(1)], dim=1)
            dz = inputs[i] @ d_wb.T
            if dh is not None:
                dz = dz.addmm_(dh, lin.weight.T)
            if i < last:
                dh = dz.mul_(slopes[i])  # dz itself is not needed again
        g = dz * scale
        out: list[torch.Tensor] = []
        for i in range(last, -1, -1):  # back-propagation: [∂W | ∂b] of a layer in one product
            grad = g.T @ inputs[i]
            out = [grad[:, :-1].reshape(-1), grad[:, -1]] + out
            if i > 0:
                g = (g @ linears[i].weight).mul_(slopes[i - 1])
        return torch.cat(out).add_(v, alpha=damping)

    return fvp


def trpo_step(policy: GaussianPolicy, obs: torch.Tensor, act_n: torch.Tensor, advantages: torch.Tensor, *,
              max_kl: float, cg_iters: int, cg_damping: float, fvp_subsample: float,
              line_search_steps: int, shrink: float, accept_ratio: float,
              generator: torch.Generator | None = None,
              anchor: tuple[torch.Tensor, torch.Tensor, float] | None = None,
              acts: list[torch.Tensor] | None = None, log_std_min: float = -2.5,
              matmul_dtype: torch.dtype = torch.float32) -> dict[str, float]:
    """One KL-constrained natural-gradient step on the surrogate E[π/π_old · A] (maximised).

    ``anchor = (expert_obs, expert_act_n, w)`` adds w · E_expert[log π(a_E | s_E)] to the surrogate: the
    demonstration-augmented policy gradient of DAPG (Rajeswaran et al. 2018) and of GAIL+BC (Jena et al.
    2020). With advantages standardised, w is the weight of one expert pair's log-likelihood relative to a
    one-standard-deviation advantage. Its gradient vanishes at the BC optimum, so it does not hold GAIL back
    where the expert's own actions are already reproduced; it pulls back when the adversarial signal moves
    the policy away from them on the expert's states — the slow drift of a long run, where D's reward is
    nearly flat and the standardised advantages are mostly noise that TRPO would follow with full δ steps.
    ``acts`` = ``mlp_activations(policy.net, policy.obs_norm(obs))`` at the current parameters when the caller
    kept them (the rollout does); otherwise they are computed here. The surrogate's gradient at θ_old is
    exact and analytic: there the ratio is 1, so ∇ = Jᵀ (A · (a − μ) / σ²) / n, one back-propagation by
    hand through those activations, no autograd graph and no second forward pass.
    Returns stats: ``kl``, ``surrogate_gain``, ``expected_gain``, ``step_fraction`` (0 when reverted),
    ``line_search_ok`` (1/0), ``cg_rel_residual`` (‖g − F x‖ / ‖g‖ of the CG solution; absent when the step
    stopped before CG).
    """
    if policy.learned_std:
        return trpo_step_learned_std(policy, obs, act_n, advantages, max_kl=max_kl, cg_iters=cg_iters,
                                     cg_damping=cg_damping, fvp_subsample=fvp_subsample,
                                     line_search_steps=line_search_steps, shrink=shrink,
                                     accept_ratio=accept_ratio, log_std_min=log_std_min, generator=generator,
                                     anchor=anchor, acts=acts, matmul_dtype=matmul_dtype)
    params = list(policy.net.parameters())
    linears = _linears(policy.net)
    if acts is None:
        acts = mlp_activations(policy.net, policy.obs_norm(obs))
    obs_n, old_mean = acts[0], acts[-1]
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

    # ---- gradient of the surrogate at θ_old (ratio 1): Jᵀ of ∂surrogate/∂μ ----
    with torch.no_grad():
        g = _vjp_blocked(linears, acts, advantages.unsqueeze(-1) * (act_n - old_mean) / (var * obs_n.shape[0]),
                         matmul_dtype)
        mu_anchor0 = None
        if anchor is not None:
            a_acts = mlp_activations(policy.net, a_obs_n, dtype=matmul_dtype)
            mu_anchor0 = a_acts[-1]
            g = g + _vjp_blocked(linears, a_acts, a_w * (a_act_n - mu_anchor0) / (var * a_obs_n.shape[0]), matmul_dtype)
        surr0 = float(surrogate(old_mean, mu_anchor0))
    theta0 = parameters_to_vector(params).detach().clone()
    reverted = {"kl": 0.0, "surrogate_gain": 0.0, "expected_gain": 0.0, "step_fraction": 0.0, "line_search_ok": 0.0}
    if not torch.isfinite(g).all() or float(g.abs().max()) < 1e-10:
        return reverted

    # ---- natural gradient direction by CG on the Fisher matrix ----
    acts_sub = _fvp_subsample(acts, fvp_subsample, generator)
    fvp = fisher_vector_product(policy, acts_sub[0], cg_damping, acts=acts_sub)
    natural = _natural_step(fvp, g, cg_iters, max_kl)
    if natural is None:
        return reverted
    full_step, expected, reverted["cg_rel_residual"] = natural

    # ---- backtracking line search; revert on failure ----
    def try_step(frac: float) -> tuple[float, float, dict]:
        vector_to_parameters(theta0 + frac * full_step, params)
        mu = _mean(policy, obs_n, matmul_dtype)  # one forward gives both the KL and the surrogate
        kl = float(((old_mean - mu) ** 2).sum(-1).mean() / (2 * var))
        gain = float(surrogate(mu, _mean(policy, a_obs_n, matmul_dtype) if anchor is not None else None)) - surr0
        return kl, gain, {}

    def restore() -> None:
        vector_to_parameters(theta0, params)

    accepted = _line_search(try_step, restore, expected, max_kl, line_search_steps, shrink, accept_ratio)
    if accepted is None:
        return reverted | {"expected_gain": expected}
    return accepted | {"cg_rel_residual": reverted["cg_rel_residual"]}


def _natural_step(fvp: Callable[[torch.Tensor], torch.Tensor], g: torch.Tensor, cg_iters: int, max_kl: float
                  ) -> tuple[torch.Tensor, float, float] | None:
    """The natural-gradient step scaled to the KL bound: (full step, its linear gain gᵀ step, CG's relative
    residual ‖g − F x‖ / ‖g‖), or None when CG gives no usable direction."""
    step_dir, residual = _conjugate_gradient(fvp, g, cg_iters)
    shs = float(step_dir @ (g - residual))  # xᵀ F x, with F x = g − r from CG's own residual
    if not (shs > 0 and torch.isfinite(step_dir).all()):
        return None
    rel_residual = float(torch.linalg.vector_norm(residual) / torch.linalg.vector_norm(g))
    full_step = step_dir * (2 * max_kl / shs) ** 0.5
    return full_step, float(g @ full_step), rel_residual


def _line_search(try_step: Callable[[float], tuple[float, float, dict]], restore: Callable[[], None],
                 expected: float, max_kl: float, steps: int, shrink: float, accept_ratio: float) -> dict | None:
    """Backtracking from the full step: ``try_step(frac)`` sets the parameters to θ_old + frac · step and returns
    (mean KL, surrogate gain, extra stats); the first fraction within the KL bound whose gain is positive and at
    least ``accept_ratio`` × frac × ``expected`` is kept and its stats returned; otherwise ``restore()`` and None."""
    frac = 1.0
    with torch.no_grad():
        for _ in range(steps):
            kl, gain, extra = try_step(frac)
            if kl <= max_kl and gain > 0 and gain > accept_ratio * frac * expected:
                return {"kl": kl, "surrogate_gain": gain, "expected_gain": expected, "step_fraction": frac,
                        "line_search_ok": 1.0, **extra}
            frac *= shrink
        restore()
    return None


def _fvp_subsample(acts: list[torch.Tensor], fraction: float, generator: torch.Generator | None
                   ) -> list[torch.Tensor]:
    """The layer inputs of a random ``fraction`` of the batch's rows (all rows when it is 1)."""
    n = acts[0].shape[0]
    m = max(1, int(round(fraction * n)))
    if m >= n:
        return acts[:-1]
    sub = torch.randperm(n, generator=generator, device=generator.device if generator else "cpu")[:m]
    sub = sub.to(acts[0].device)
    return [a[sub] for a in acts[:-1]]


def trpo_step_learned_std(policy: GaussianPolicy, obs: torch.Tensor, act_n: torch.Tensor,
                          advantages: torch.Tensor, *, max_kl: float, cg_iters: int, cg_damping: float,
                          fvp_subsample: float, line_search_steps: int, shrink: float, accept_ratio: float,
                          log_std_min: float = -2.5, generator: torch.Generator | None = None,
                          anchor: tuple[torch.Tensor, torch.Tensor, float] | None = None,
                          acts: list[torch.Tensor] | None = None, matmul_dtype: torch.dtype = torch.float32
                          ) -> dict[str, float]:
    """``trpo_step`` for a policy with a learned per-component log std s: one natural-gradient step on (θ, s).

    The likelihood now carries −Σ s_d, so the surrogate's gradient in s at θ_old is E[A · ((a − μ)²/σ² − 1)]
    (and w · E_expert[(a_E − μ_E)²/σ² − 1] from the anchor, which pulls σ toward the RMS of the expert
    residuals); CG runs on the block-diagonal Fisher matrix (``fisher_vector_product`` for θ, 2·I for s); the
    line search tests the full Gaussian KL (``gaussian_kl``). s stays ≥ ``log_std_min``. Same stats as
    ``trpo_step``, plus ``log_std_mean``.
    """
    params = list(policy.net.parameters())
    linears = _linears(policy.net)
    if acts is None:
        acts = mlp_activations(policy.net, policy.obs_norm(obs))
    obs_n, old_mean = acts[0], acts[-1]
    s0 = policy.log_std.detach().clone()
    var0 = torch.exp(2 * s0)

    def loglik(a: torch.Tensor, mu: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        return (-0.5 * (a - mu) ** 2 / torch.exp(2 * s) - s).sum(-1)

    old_logp = loglik(act_n, old_mean, s0)
    if anchor is not None:
        a_obs_n, a_act_n, a_w = policy.obs_norm(anchor[0]).detach(), anchor[1], float(anchor[2])

    def surrogate(mu: torch.Tensor, s: torch.Tensor, mu_anchor: torch.Tensor | None = None) -> torch.Tensor:
        surr = (torch.exp(loglik(act_n, mu, s) - old_logp) * advantages).mean()
        if mu_anchor is not None:
            surr = surr + a_w * loglik(a_act_n, mu_anchor, s).mean()
        return surr

    with torch.no_grad():
        resid = act_n - old_mean
        g_net = _vjp_blocked(linears, acts, advantages.unsqueeze(-1) * resid / (var0 * obs_n.shape[0]), matmul_dtype)
        g_s = (advantages.unsqueeze(-1) * (resid ** 2 / var0 - 1)).mean(0)
        mu_anchor0 = None
        if anchor is not None:
            a_acts = mlp_activations(policy.net, a_obs_n, dtype=matmul_dtype)
            mu_anchor0 = a_acts[-1]
            a_resid = a_act_n - mu_anchor0
            g_net = g_net + _vjp_blocked(linears, a_acts, a_w * a_resid / (var0 * a_obs_n.shape[0]), matmul_dtype)
            g_s = g_s + a_w * (a_resid ** 2 / var0 - 1).mean(0)
        surr0 = float(surrogate(old_mean, s0, mu_anchor0))
    g = torch.cat([g_net, g_s])
    n_net = g_net.numel()
    theta0 = torch.cat([parameters_to_vector(params).detach(), s0])
    reverted = {"kl": 0.0, "surrogate_gain": 0.0, "expected_gain": 0.0, "step_fraction": 0.0, "line_search_ok": 0.0,
                "log_std_mean": float(s0.mean())}
    if not torch.isfinite(g).all() or float(g.abs().max()) < 1e-10:
        return reverted

    acts_sub = _fvp_subsample(acts, fvp_subsample, generator)
    fvp_net = fisher_vector_product(policy, acts_sub[0], cg_damping, acts=acts_sub)

    def fvp(v: torch.Tensor) -> torch.Tensor:
        return torch.cat([fvp_net(v[:n_net]), (2.0 + cg_damping) * v[n_net:]])

    natural = _natural_step(fvp, g, cg_iters, max_kl)
    if natural is None:
        return reverted
    full_step, expected, reverted["cg_rel_residual"] = natural

    def try_step(frac: float) -> tuple[float, float, dict]:
        theta = theta0 + frac * full_step
        vector_to_parameters(theta[:n_net], params)
        s = theta[n_net:].clamp_min(log_std_min)
        policy.log_std.copy_(s)
        mu = _mean(policy, obs_n, matmul_dtype)
        kl = float(gaussian_kl(old_mean, s0, mu, s))
        gain = float(surrogate(mu, s, _mean(policy, a_obs_n, matmul_dtype) if anchor is not None else None)) - surr0
        return kl, gain, {"log_std_mean": float(s.mean())}

    def restore() -> None:
        vector_to_parameters(theta0[:n_net], params)
        policy.log_std.copy_(s0)

    accepted = _line_search(try_step, restore, expected, max_kl, line_search_steps, shrink, accept_ratio)
    if accepted is None:
        return reverted | {"expected_gain": expected}
    return accepted | {"cg_rel_residual": reverted["cg_rel_residual"]}
