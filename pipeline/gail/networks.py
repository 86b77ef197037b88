"""Policy G, discriminator D and value critic as in the paper (§5.1): MLPs with two tanh layers of 100.

All inputs are normalised with statistics of the expert data (Ho & Ermon's ``obsnorm_mode=expertdata``);
the statistics live in buffers, so they travel with the ``state_dict``. Actions are handled in normalised
units ``a_n = (a - mean) / std`` of the expert actions; the policy's log std is in those units: one fixed
scalar in the paper (§5.1), or one learned value per action component (``GailConfig.policy_std``).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pipeline.features import NOAA_FEATURES


class Normaliser(nn.Module):
    """``(x - mean) / std`` with expert statistics; a constant feature gets std 1."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> Normaliser:
        x = x.to(torch.float64)
        self.mean.copy_(x.mean(0).to(self.mean.dtype))
        std = x.std(0)
        self.std.copy_(torch.where(std > 1e-8 * (1 + x.abs().mean(0)), std, torch.ones_like(std)).to(self.std.dtype))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x_n: torch.Tensor) -> torch.Tensor:
        return x_n * self.std + self.mean


LOW_PRECISION = (torch.bfloat16, torch.float16)
"""Dtypes the matrix products may run in (``GailConfig.matmul_dtype``)."""
LOW_PRECISION_MIN_WIDTH = 32
"""A layer's products run in the low precision only when both of its widths are at least this: the 100 × 100
hidden layer (88 % of the paper networks' multiply-adds); the narrow input (10–16 features) and output (1–3)
layers stay float32, where bfloat16 products are not faster and their rounding would touch every input or
output directly."""


BLOCK_ROWS = 4096
"""Rows per block of the batch-wide passes (``mlp_output``, ``pipeline.gail.trpo._vjp_blocked``): a block's hidden
activations (4096 × 100 float32 = 1.6 MB) stay in a core's cache between the layers."""


def tanh_(z: torch.Tensor) -> torch.Tensor:
    """tanh of ``z`` in place. On the CPU it is computed as 2·σ(2z) − 1: torch's CPU tanh takes about 3.5× its
    sigmoid here and is the largest cost of a GAIL iteration after the matrix products, while the identity is
    equal to it within 2e-7 (the sigmoid's rounding near ±1). Elsewhere (a CUDA card) torch's tanh."""
    if z.device.type != "cpu":
        return z.tanh_()
    return _twice_minus_one_(z.mul_(2.0).sigmoid_())


_MINUS_ONE = torch.tensor(-1.0)


def _twice_minus_one_(s: torch.Tensor) -> torch.Tensor:
    """2s − 1 in place, in one pass over the CPU tensor ``s`` (−1 + 2·s)."""
    return torch.add(_MINUS_ONE, s, alpha=2.0, out=s)


def hidden_addmm(lin: nn.Linear, h: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """tanh(``lin(h)``) of a hidden layer in float32 without autograd (``out``: where to write it). On the CPU
    the product yields the doubled pre-activation 2z itself (``addmm`` with α = β = 2), so ``tanh_``'s identity
    costs no extra pass for it."""
    if h.device.type != "cpu":
        return torch.addmm(lin.bias, h, lin.weight.T, out=out).tanh_()
    z2 = torch.addmm(lin.bias, h, lin.weight.T, beta=2.0, alpha=2.0, out=out)
    return _twice_minus_one_(z2.sigmoid_())


class _SigmoidTanh(torch.autograd.Function):
    """tanh as ``tanh_``'s identity, with tanh's own backward from the output (1 − y²)."""

    @staticmethod
    def forward(ctx, z: torch.Tensor) -> torch.Tensor:
        y = _twice_minus_one_(torch.mul(z, 2.0).sigmoid_())
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


def tanh(z: torch.Tensor) -> torch.Tensor:
    """Differentiable tanh: ``tanh_``'s identity on the CPU, torch's tanh elsewhere."""
    return _SigmoidTanh.apply(z) if z.device.type == "cpu" else torch.tanh(z)


class Tanh(nn.Module):
    """``nn.Tanh`` through ``tanh`` (the activation of every MLP here)."""

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return tanh(z)


def layer_dtype(lin: nn.Linear, dtype: torch.dtype) -> torch.dtype | None:
    """The precision of ``lin``'s products under ``dtype``: the low precision or None (the inputs' own)."""
    if dtype in LOW_PRECISION and min(lin.in_features, lin.out_features) >= LOW_PRECISION_MIN_WIDTH:
        return dtype
    return None


def linear(h: torch.Tensor, lin: nn.Linear, low: torch.dtype | None) -> torch.Tensor:
    """``lin(h)``; with ``low`` a bfloat16 product (inputs, weight and bias cast; float32 accumulation in the
    hardware), its result back in float32. Differentiable: gradients reach the float32 parameters."""
    if low is None:
        return torch.nn.functional.linear(h, lin.weight, lin.bias)
    return torch.addmm(lin.bias.to(low), h.to(low), lin.weight.to(low).T).float()


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, generator: torch.Generator | None = None) -> nn.Sequential:
    """tanh MLP; with a generator the weights are drawn from it (U(±1/√fan_in), like torch's default)."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(n_in, h), Tanh()]
        n_in = h
    layers.append(nn.Linear(n_in, n_out))
    net = nn.Sequential(*layers)
    if generator is not None:
        with torch.no_grad():
            for layer in net:
                if isinstance(layer, nn.Linear):
                    bound = 1.0 / math.sqrt(layer.in_features)
                    for p in (layer.weight, layer.bias):
                        p.copy_(torch.rand(p.shape, generator=generator) * 2 * bound - bound)
    return net


def mlp_activations(net: nn.Sequential, obs_n: torch.Tensor, out: list[torch.Tensor] | None = None,
                    dtype: torch.dtype = torch.float32) -> list[torch.Tensor]:
    """Inputs of every linear layer of the tanh MLP ``net`` followed by its output: ``[obs_n, h1, …, μ]``.

    Computed without autograd, the same values as ``net(obs_n)``; the GAIL rollout keeps them so that the
    TRPO step needs no forward pass at θ_old (``pipeline.gail.trpo``). ``out``: tensors of those shapes to
    write the hidden activations and the output into (the rollout's buffers), instead of new ones.
    ``dtype`` bfloat16: mixed precision, the wide layers' products in bfloat16 (``layer_dtype``); every
    activation is still computed and kept in float32."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        acts = [obs_n]
        for i, lin in enumerate(linears):
            low = layer_dtype(lin, dtype)
            dst = None if out is None else out[i]
            hidden = i < len(linears) - 1
            if low is not None:
                h = linear(acts[-1], lin, low)
                h = h if dst is None else dst.copy_(h)
                h = tanh_(h) if hidden else h
            elif hidden:
                h = hidden_addmm(lin, acts[-1], dst)
            elif dst is not None:
                h = torch.addmm(lin.bias, acts[-1], lin.weight.T, out=dst)
            else:
                h = torch.nn.functional.linear(acts[-1], lin.weight, lin.bias)
            acts.append(h)
    return acts


def _layer_no_grad(h: torch.Tensor, lin: nn.Linear, low: torch.dtype | None, hidden: bool) -> torch.Tensor:
    """One layer of ``mlp_output``: ``lin(h)`` in ``low`` precision (or float32), through tanh if ``hidden``."""
    if hidden and low is None:
        return hidden_addmm(lin, h)
    z = linear(h, lin, low)
    return tanh_(z) if hidden else z


def mlp_output(net: nn.Sequential, x: torch.Tensor, dtype: torch.dtype = torch.float32,
               block_rows: int = BLOCK_ROWS) -> torch.Tensor:
    """``net(x)`` without autograd, one block of ``block_rows`` rows at a time, so that a block's hidden
    activations stay in cache from one layer to the next instead of making a round trip to memory per layer
    (a 50,000-row batch's are 20 MB a layer); ``dtype`` the products' precision (``mlp_activations``). Only
    the output is kept."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    lows = [layer_dtype(lin, dtype) for lin in linears]
    last = len(linears) - 1
    with torch.no_grad():
        if x.shape[0] <= block_rows:  # one block (a prediction's few rows): no output buffer to copy into
            h = x
            for i, (lin, low) in enumerate(zip(linears, lows, strict=True)):
                h = _layer_no_grad(h, lin, low, i < last)
            return h
        out = torch.empty(x.shape[0], linears[-1].out_features, device=x.device, dtype=x.dtype)
        for r0 in range(0, x.shape[0], block_rows):
            h = x[r0:r0 + block_rows]
            for i, (lin, low) in enumerate(zip(linears, lows, strict=True)):
                h = _layer_no_grad(h, lin, low, i < last)
            out[r0:r0 + block_rows] = h
    return out


def mixed_forward(net: nn.Sequential, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``net(x)`` with autograd in mixed precision: the wide layers' products in ``dtype`` (``layer_dtype``;
    gradients flow back through the casts to the float32 parameters), everything else in float32."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    h = x
    for i, lin in enumerate(linears):
        z = linear(h, lin, layer_dtype(lin, dtype))
        h = tanh(z) if i < len(linears) - 1 else z
    return h


def _forward(net: nn.Sequential, x: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``net(x)`` for an ``mlp``; without autograd through ``mlp_output`` (the same values, in cache-sized
    blocks of rows); ``dtype`` the matrix products' precision (``mlp_activations``)."""
    if torch.is_grad_enabled():
        return mixed_forward(net, x, dtype) if dtype in LOW_PRECISION else net(x)
    return mlp_output(net, x, dtype)


class GaussianPolicy(nn.Module):
    """G: state → mean of a Gaussian over normalised (Δlon, Δlat, Δalt) per Δt (§5.1).

    ``obs_names`` is the observation layout (raw units, in order); ``uses_metar`` is True for OnePolicy,
    whose observation adds the five destination METAR features; ``uses_noaa`` is True when it has the six NOAA
    features (the paper's; False when trained on a lake without GRIB). ``log_std``: a float is the paper's fixed
    scalar log std (a 0-d buffer); a sequence of three is a per-component log std (a [3] buffer) that BC sets
    to its residuals and TRPO learns (``learned_std``). Either way it is a buffer, not an autograd parameter:
    both BC and the hand-written TRPO step update it explicitly.
    """

    def __init__(self, obs_names: tuple[str, ...], hidden: tuple[int, ...] = (100, 100),
                 log_std: float | tuple[float, ...] | list[float] = 0.9,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.obs_names = tuple(obs_names)
        self.uses_metar = any(n.startswith("metar_") for n in self.obs_names)
        self.uses_noaa = any(n in NOAA_FEATURES for n in self.obs_names)
        """False for a policy trained without GRIB: its observation has no NOAA block and its rollouts look
        nothing up in a weather cube."""
        self.hidden = tuple(hidden)
        self.obs_norm = Normaliser(len(obs_names))
        self.act_norm = Normaliser(3)
        self.net = mlp(len(obs_names), self.hidden, 3, generator)
        if isinstance(log_std, (int, float)):
            self.register_buffer("log_std", torch.tensor(float(log_std)))
        else:
            values = [float(v) for v in log_std]
            if len(values) != 3:
                raise ValueError(f"GaussianPolicy: a per-component log std needs 3 values, got {values}")
            self.register_buffer("log_std", torch.tensor(values))

    @property
    def learned_std(self) -> bool:
        """True for a per-component (learned) log std, False for the paper's fixed scalar."""
        return self.log_std.dim() == 1

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    def mean_n(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean action in normalised units for raw observations [N, obs_dim]."""
        return _forward(self.net, self.obs_norm(obs))

    def log_prob_n(self, obs: torch.Tensor, act_n: torch.Tensor) -> torch.Tensor:
        """Log density of normalised actions (the TRPO likelihood ratio uses it)."""
        mu = self.mean_n(obs)
        var = torch.exp(2 * self.log_std)
        return (-0.5 * (act_n - mu) ** 2 / var - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, generator: torch.Generator | None = None,
            deterministic: bool = False, noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample (or take the mean); returns (raw action [N, 3], normalised action [N, 3]).

        ``noise`` [N, 3]: standard normal draws to use instead of drawing from ``generator``."""
        a_n = self.mean_n(obs)
        if not deterministic:
            if noise is None:
                noise = torch.randn(a_n.shape, generator=generator, device=a_n.device, dtype=a_n.dtype)
            a_n = a_n + torch.exp(self.log_std) * noise
        return self.act_norm.inverse(a_n), a_n

    def _std_scalar(self) -> float:
        """exp(log_std) of the fixed scalar log std as a Python float, read from the device only when the buffer
        has changed since the last read (its version counter moves with every in-place write, loads included),
        so that a rollout step does not wait for the device."""
        try:
            key = (self.log_std.data_ptr(), self.log_std._version)
        except RuntimeError:  # an inference-mode tensor has no version counter
            return float(torch.exp(self.log_std))
        if getattr(self, "_std_cache", (None, None))[0] != key:
            self._std_cache = (key, float(torch.exp(self.log_std)))
        return self._std_cache[1]

    @torch.no_grad()
    def act_with_activations(self, obs: torch.Tensor, generator: torch.Generator | None = None,
                             out: list[torch.Tensor] | None = None, dtype: torch.dtype = torch.float32
                             ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """``act`` (stochastic, the same random draws) that also returns ``mlp_activations`` of the mean.

        ``out`` = [normalised obs, hidden activations…, mean, normalised action]: tensors to write into;
        ``dtype`` the matrix products' precision (``mlp_activations``)."""
        obs_n = self.obs_norm(obs) if out is None else torch.sub(obs, self.obs_norm.mean, out=out[0]).div_(
            self.obs_norm.std)
        acts = mlp_activations(self.net, obs_n, None if out is None else out[1:-1], dtype=dtype)
        noise = torch.randn(acts[-1].shape, generator=generator, device=obs.device, dtype=acts[-1].dtype)
        if out is None:
            a_n = acts[-1] + torch.exp(self.log_std) * noise
        elif self.learned_std:
            a_n = torch.addcmul(acts[-1], noise, torch.exp(self.log_std), out=out[-1])
        else:
            a_n = torch.add(acts[-1], noise, alpha=self._std_scalar(), out=out[-1])
        return self.act_norm.inverse(a_n), a_n, acts


class Discriminator(nn.Module):
    """D(s, a) as a logit. Sign convention in the name: ``logit_expert_is_high``.

    The paper's D is the probability that a pair comes from the *policy* (§4.3: pushed to 0 on expert
    pairs, to 1 on policy pairs), i.e. ``D_paper = sigmoid(-logit_expert_is_high)``.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (100, 100), generator: torch.Generator | None = None):
        super().__init__()
        self.obs_norm = Normaliser(obs_dim)
        self.net = mlp(obs_dim + 3, tuple(hidden), 1, generator)

    def logit_expert_is_high(self, obs: torch.Tensor, act_n: torch.Tensor, dtype: torch.dtype = torch.float32
                             ) -> torch.Tensor:
        """The logit; ``dtype`` the matrix products' precision (``mlp_activations``)."""
        return _forward(self.net, torch.cat([self.obs_norm(obs), act_n], dim=-1), dtype).squeeze(-1)


class ValueCritic(nn.Module):
    """V(s, progress): the separate critic for GAE (§4.3). ``progress`` = points so far / max points.

    The time-to-truncation input keeps V well defined under the 1000-point cut (Ho & Ermon's time-aware
    value function).
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (100, 100), generator: torch.Generator | None = None):
        super().__init__()
        self.obs_norm = Normaliser(obs_dim)
        self.net = mlp(obs_dim + 1, tuple(hidden), 1, generator)
        # Return scale: Adam moves weights by ~lr, not the output's units, so the net predicts standardised
        # returns. The scale follows the returns (``retarget``), because the first batch is not representative:
        # its episodes have barely started, none has left the box yet, and the box-exit value is ~100× larger.
        self.register_buffer("ret_mean", torch.zeros(()))
        self.register_buffer("ret_std", torch.ones(()))

    def forward(self, obs: torch.Tensor, progress: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Value in standardised return units; ``dtype`` the matrix products' precision."""
        return _forward(self.net, torch.cat([self.obs_norm(obs), progress.unsqueeze(-1)], dim=-1),
                        dtype).squeeze(-1)

    def value(self, obs: torch.Tensor, progress: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Value in reward units."""
        return self.forward(obs, progress, dtype) * self.ret_std + self.ret_mean

    @torch.no_grad()
    def retarget(self, mean: float, std: float) -> None:
        """Move the return standardisation to (mean, std) *preserving* ``value`` exactly (Pop-Art, van Hasselt
        et al. 2016): the output layer is rescaled so that every state's value in reward units is unchanged.
        A critic whose scale is fixed from an unrepresentative first batch fits targets hundreds of standard
        deviations away (observed: loss ~10³), and its advantages are then noise."""
        last = self.net[-1]
        old_mean, old_std = float(self.ret_mean), float(self.ret_std)
        last.weight.mul_(old_std / std)
        last.bias.copy_((old_std * last.bias + old_mean - mean) / std)
        self.ret_mean.fill_(mean)
        self.ret_std.fill_(std)
