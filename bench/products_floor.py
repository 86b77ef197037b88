"""The matrix products a piece of torch code runs, counted and replayed alone: its arithmetic and the time
those products take on this machine with nothing else around them.

``record_products(fn)`` runs ``fn`` once under a dispatch mode that sees every operator below autograd (so
the backward passes' products are seen too) and keeps each matrix product — mm, addmm, bmm, baddbmm, mv,
addmv, in place or not, with or without ``out=`` — with the shapes, strides and dtypes of its tensors and its
scalar arguments. ``product_flops`` counts them (2 FLOP per multiply-add). ``replay_seconds`` runs the same
products again, in the same order, on random tensors of the same layouts, and times the whole list: the
products-only time of ``fn``, what it would take if it did nothing but its matrix products at the rate the
BLAS gives them here. Tensors of one layout are made once and shared by every product that uses that layout,
so the replay reads and writes less distinct memory than ``fn`` did: it is a floor, not an estimate of ``fn``.

    from products_floor import record_products, product_flops, replay_seconds
    calls = record_products(lambda: step())
    print(product_flops(calls) / 1e9, "GFLOP", replay_seconds(calls), "s")
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.utils._python_dispatch import TorchDispatchMode

aten = torch.ops.aten
PRODUCTS = {aten.mm, aten.addmm, aten.addmm_, aten.bmm, aten.baddbmm, aten.baddbmm_, aten.mv, aten.addmv,
            aten.addmv_}
"""Operator packets counted as matrix products (every overload: functional, in place, ``out=``)."""


@dataclass(frozen=True)
class Layout:
    """A tensor's shape, strides and dtype: what a replayed product needs to see the same memory pattern."""

    shape: tuple[int, ...]
    stride: tuple[int, ...]
    dtype: torch.dtype
    device: str

    @classmethod
    def of(cls, t: torch.Tensor) -> Layout:
        return cls(tuple(t.shape), tuple(t.stride()), t.dtype, str(t.device))


@dataclass(frozen=True)
class ProductCall:
    """One recorded product: the operator overload, its arguments with tensors replaced by their ``Layout``."""

    op: torch._ops.OpOverload
    args: tuple
    kwargs: tuple[tuple[str, object], ...]

    @property
    def flops(self) -> int:
        """2 × multiply-adds of the product, from the shapes of its two factors."""
        shapes = [a.shape for a in self.args if isinstance(a, Layout)]
        packet = self.op.overloadpacket
        # the two factors: first in mm, bmm, mv; after the added term in addmm, baddbmm, addmv
        a, b = shapes[:2] if packet in (aten.mm, aten.bmm, aten.mv) else shapes[1:3]
        if len(b) == 1:  # matrix × vector
            return 2 * a[0] * a[1]
        batch = a[0] if len(a) == 3 else 1
        return 2 * batch * a[-2] * a[-1] * b[-1]


def _freeze(x):
    if isinstance(x, torch.Tensor):
        return Layout.of(x)
    if isinstance(x, (list, tuple)):
        return type(x)(_freeze(v) for v in x)
    return x


class _ProductRecorder(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.calls: list[ProductCall] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func.overloadpacket in PRODUCTS:
            self.calls.append(ProductCall(func, _freeze(tuple(args)), tuple((k, _freeze(v)) for k, v in kwargs.items())))
        return func(*args, **kwargs)


def record_products(fn: Callable[[], object]) -> list[ProductCall]:
    """Run ``fn()`` once and return every matrix product it ran, in order."""
    rec = ProductRecording()
    rec.start()
    try:
        fn()
    finally:
        calls = rec.stop()
    return calls


class ProductRecording:
    """``record_products`` for code that cannot be wrapped in a function: ``start()`` … ``stop()`` (for example
    from a training loop's progress callback, to record exactly one iteration)."""

    def __init__(self) -> None:
        self._rec: _ProductRecorder | None = None
        self.calls: list[ProductCall] = []

    def start(self) -> None:
        if self._rec is not None:
            raise RuntimeError("ProductRecording.start: already recording")
        self._rec = _ProductRecorder()
        self._rec.__enter__()

    def stop(self) -> list[ProductCall]:
        if self._rec is None:
            raise RuntimeError("ProductRecording.stop: not recording")
        self._rec.__exit__(None, None, None)
        self.calls, self._rec = self._rec.calls, None
        return self.calls


def product_flops(calls: list[ProductCall]) -> int:
    """FLOP of the recorded products (2 per multiply-add; the bias and β·C additions not counted)."""
    return sum(c.flops for c in calls)


def _materialise(x, pool: dict[Layout, torch.Tensor], gen: torch.Generator):
    if isinstance(x, Layout):
        if x not in pool:
            t = torch.empty_strided(x.shape, x.stride, dtype=x.dtype, device=x.device)
            # fill the whole storage (a strided view may not cover every element of it)
            flat = t.as_strided((t.untyped_storage().nbytes() // t.element_size(),), (1,))
            flat.copy_(torch.randn(flat.shape, generator=gen, dtype=torch.float32).to(x.dtype) * 0.1)
            pool[x] = t
        return pool[x]
    if isinstance(x, (list, tuple)):
        return type(x)(_materialise(v, pool, gen) for v in x)
    return x


def replay_seconds(calls: list[ProductCall], repeats: int = 7, seed: int = 0) -> float:
    """Median wall seconds of running every product in ``calls`` once, in order (the first run untimed)."""
    pool: dict[Layout, torch.Tensor] = {}
    gen = torch.Generator().manual_seed(seed)
    bound = [(c.op, _materialise(c.args, pool, gen), {k: _materialise(v, pool, gen) for k, v in c.kwargs})
             for c in calls]
    cuda = any(t.device.type == "cuda" for t in pool.values())
    times = []
    with torch.no_grad():
        for r in range(repeats + 1):
            for t in pool.values():  # in-place products accumulate; keep the values bounded between runs
                if t.dtype.is_floating_point:
                    t.clamp_(-1.0, 1.0)
            t0 = time.perf_counter()
            for op, args, kwargs in bound:
                op(*args, **kwargs)
            if cuda:
                torch.cuda.synchronize()
            if r:
                times.append(time.perf_counter() - t0)
    return statistics.median(times)
