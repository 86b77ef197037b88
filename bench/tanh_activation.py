"""The hidden layers' tanh on the CPU: torch's tanh against 2·σ(2z) − 1 (``pipeline.gail.networks.tanh_``).

Prints, with the same torch thread count for both:

* one hidden layer (the 100 × 100 product and its tanh) on ``--rows`` rows: torch's ``addmm`` + ``tanh_``
  against ``hidden_addmm`` (the doubled pre-activation from the product, an in-place sigmoid, −1 + 2s), the
  median of ``--repeats`` calls each, and the largest difference of their results;
* whole GAIL iterations at the paper batch on the toy world of ``bench/gail_throughput.py``: ``--rounds``
  alternations of ``--iterations`` iterations with torch's tanh swapped into ``pipeline.gail.networks`` (the
  baseline) and with the module as it is, the first iteration of every block untimed; the median seconds of each
  phase and of the iteration, and their ratio.

    .venv/bin/python bench/tanh_activation.py [--threads 2] [--rounds 3] [--iterations 4]
"""

from __future__ import annotations

import argparse
import contextlib

import numpy as np
import torch
from gail_throughput import _OURS_KEYS, PHASES, _ours_setup, world
from trpo_passes import _median_ms

import pipeline.gail.networks as networks
from pipeline.gail.allocator import retain_freed_memory
from pipeline.gail.trainer import train_gail
from pipeline.gail.weather_torch import TorchWeather


def _torch_hidden_addmm(lin, h, out=None):
    return torch.addmm(lin.bias, h, lin.weight.T, out=out).tanh_()


TORCH_TANH = {"tanh_": torch.Tensor.tanh_, "hidden_addmm": _torch_hidden_addmm, "tanh": torch.tanh}
"""The functions of ``pipeline.gail.networks`` that compute tanh, as torch's own (the baseline)."""


@contextlib.contextmanager
def torch_tanh():
    """``pipeline.gail.networks`` with torch's tanh in every layer, for the duration."""
    kept = {name: getattr(networks, name) for name in TORCH_TANH}
    try:
        for name, fn in TORCH_TANH.items():
            setattr(networks, name, fn)
        yield
    finally:
        for name, fn in kept.items():
            setattr(networks, name, fn)


def layer(rows: int, repeats: int) -> None:
    lin = torch.nn.Linear(100, 100)
    h = torch.randn(rows, 100)
    out = torch.empty(rows, 100)
    with torch.no_grad():
        ref = _median_ms(lambda: _torch_hidden_addmm(lin, h, out), repeats)
        ours = _median_ms(lambda: networks.hidden_addmm(lin, h, out), repeats)
        diff = float((networks.hidden_addmm(lin, h) - _torch_hidden_addmm(lin, h)).abs().max())
    print(f"one hidden layer on {rows:,} rows: torch addmm + tanh {ref:.3f} ms, 2·σ(2z) − 1 "
          f"{ours:.3f} ms ({ours / ref:.2f}x); largest difference {diff:.1e}")


def iterations(rounds: int, n_iterations: int) -> None:
    cube, expert, route = world(60)
    weather = TorchWeather(cube)
    cfg, pol = _ours_setup(expert, "float32")
    rows: dict[str, list[dict]] = {"torch tanh": [], "2·σ(2z) − 1": []}
    for r in range(rounds):
        for name in rows:
            ctx = torch_tanh() if name == "torch tanh" else contextlib.nullcontext()
            with ctx:
                res = train_gail(expert, weather, route, pol, cfg, seed=r, n_iterations=n_iterations)
            rows[name] += res.history[1:]
    med = {name: {p: float(np.median([row[k] for row in hist])) for p, k in _OURS_KEYS.items()}
           for name, hist in rows.items()}
    total = {name: float(np.median([sum(row[k] for k in _OURS_KEYS.values()) for row in hist]))
             for name, hist in rows.items()}
    print(f"GAIL iterations at the paper batch, {rounds} × {n_iterations - 1} timed each, median seconds:")
    for name in rows:
        print(f"  {name:<12} " + "  ".join(f"{p} {med[name][p]:.4f}" for p in PHASES)
              + f"  iteration {total[name]:.4f}")
    base, ours = med["torch tanh"], med["2·σ(2z) − 1"]
    print("  ratio        " + "  ".join(f"{p} {ours[p] / base[p]:.2f}x" for p in PHASES)
          + f"  iteration {total['2·σ(2z) − 1'] / total['torch tanh']:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rows", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=4, help="iterations per block, the first untimed")
    args = ap.parse_args()
    if args.iterations < 2 or args.rounds < 1:
        ap.error("--iterations must be >= 2 and --rounds >= 1")
    torch.set_num_threads(args.threads)
    retain_freed_memory()  # as the trainer does
    print(f"torch threads {torch.get_num_threads()}")
    layer(args.rows, args.repeats)
    iterations(args.rounds, args.iterations)


if __name__ == "__main__":
    main()
