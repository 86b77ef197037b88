"""The bench's product counter (``bench/products_floor.py``): it sees every matrix product a piece of code runs,
forward and backward, in place and with ``out=``, counts their arithmetic exactly and replays them."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import torch
from torch import nn

_SPEC = importlib.util.spec_from_file_location(
    "products_floor", Path(__file__).resolve().parents[2] / "bench" / "products_floor.py")
pf = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("products_floor", pf)  # dataclasses resolve their annotations through sys.modules
_SPEC.loader.exec_module(pf)


def test_forward_and_backward_products_are_counted_exactly():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(7, 20), nn.Tanh(), nn.Linear(20, 3))
    x = torch.randn(50, 7)

    def step():
        net.zero_grad()
        net(x).square().sum().backward()

    calls = pf.record_products(step)
    # forward: 50×7·7×20 and 50×20·20×3; backward: both weight gradients and the input gradient of the second
    # layer (the first layer's input needs none)
    forward = 2 * 50 * 7 * 20 + 2 * 50 * 20 * 3
    backward = 2 * 20 * 50 * 7 + 2 * 3 * 50 * 20 + 2 * 50 * 3 * 20
    assert pf.product_flops(calls) == forward + backward
    assert len(calls) == 5
    assert all(c.op.overloadpacket in pf.PRODUCTS for c in calls)


def test_in_place_out_and_vector_products_are_recorded():
    a, b, c, v = torch.randn(30, 40), torch.randn(40, 10), torch.zeros(30, 10), torch.randn(40)
    out = torch.empty(30, 10)

    def step():
        c.addmm_(a, b)
        torch.addmm(c, a, b, out=out)
        torch.mv(a, v)
        torch.zeros(10).addmv_(b.T, v)

    calls = pf.record_products(step)
    names = [c.op.overloadpacket for c in calls]
    assert names == [pf.aten.addmm_, pf.aten.addmm, pf.aten.mv, pf.aten.addmv_]
    assert pf.product_flops(calls) == 2 * (2 * 30 * 40 * 10) + 2 * 30 * 40 + 2 * 10 * 40
    # the transposed view keeps its strides, so the replay multiplies the same memory layout
    assert calls[-1].args[1].stride == (1, 10)


def test_recording_between_start_and_stop_sees_only_that_span():
    a, b = torch.randn(8, 8), torch.randn(8, 8)
    rec = pf.ProductRecording()
    a @ b
    rec.start()
    a @ b
    a @ b
    calls = rec.stop()
    a @ b
    assert len(calls) == 2 and rec.calls is calls


def test_replay_runs_the_recorded_products_and_leaves_the_originals_alone():
    a, b = torch.randn(64, 32), torch.randn(32, 16)
    c = torch.zeros(64, 16)
    calls = pf.record_products(lambda: c.addmm_(a, b))
    before = c.clone()
    seconds = pf.replay_seconds(calls, repeats=3)
    assert math.isfinite(seconds) and seconds > 0
    assert torch.equal(c, before)
