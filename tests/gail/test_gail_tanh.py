"""The hidden layers' tanh on the CPU (2·σ(2z) − 1): the same values and gradients as torch's tanh, in every
path a network is evaluated by."""

import torch

from pipeline.gail.networks import hidden_addmm, mlp, mlp_activations, mlp_output, tanh, tanh_


def _torch_net(net: torch.nn.Sequential) -> torch.nn.Sequential:
    """``net``'s layers with torch's own ``nn.Tanh`` between them (the same parameters)."""
    return torch.nn.Sequential(*[m if isinstance(m, torch.nn.Linear) else torch.nn.Tanh() for m in net])


def test_tanh_equals_torch_s_including_saturation_and_nan():
    z = torch.cat([torch.linspace(-30, 30, 20001), torch.tensor([0.0, -0.0, 1e-8, -1e-8, float("nan")])])
    ref = torch.tanh(z)
    for got in (tanh_(z.clone()), tanh(z)):
        assert torch.allclose(got, ref, atol=3e-7, rtol=0, equal_nan=True)
        assert got[torch.isfinite(ref)].abs().max() <= 1.0
        assert torch.isnan(got[-1])


def test_hidden_addmm_is_tanh_of_the_layer_and_writes_into_out():
    lin = torch.nn.Linear(7, 5)
    h = torch.randn(300, 7) * 4
    out = torch.empty(300, 5)
    with torch.no_grad():
        got = hidden_addmm(lin, h, out)
        ref = torch.tanh(lin(h))
    assert got.data_ptr() == out.data_ptr()
    assert torch.allclose(got, ref, atol=3e-7, rtol=0)


def test_every_forward_path_and_the_gradients_match_torch_s_tanh():
    net = mlp(10, (100, 100), 3, torch.Generator().manual_seed(0))
    ref_net = _torch_net(net)
    x = torch.randn(9000, 10) * 3  # more rows than one block of ``mlp_output``
    with torch.no_grad():
        ref = ref_net(x)
        assert torch.allclose(mlp_output(net, x), ref, atol=1e-6, rtol=0)
        assert torch.allclose(mlp_activations(net, x)[-1], ref, atol=1e-6, rtol=0)
    assert torch.allclose(net(x), ref, atol=1e-6, rtol=0)
    grads = torch.autograd.grad(net(x).square().sum(), list(net.parameters()))
    ref_grads = torch.autograd.grad(ref_net(x).square().sum(), list(ref_net.parameters()))
    for g, r in zip(grads, ref_grads, strict=True):
        assert torch.allclose(g, r, rtol=1e-4, atol=1e-4 * float(r.abs().max()))
    z = torch.randn(40, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tanh, (z,))
