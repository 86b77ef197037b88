"""TRPO's two hand-written passes against autograd, in one process: the surrogate's gradient over the paper batch
(Jᵀ g over 50,000 rows, ``pipeline.gail.trpo._vjp_blocked``) and one Fisher-vector product on its 10 % subsample
(``fisher_vector_product``), each against the autograd computation of the same quantity (a vector-Jacobian
product through ``net(x)``; the FVP by double back-propagation of the KL, as the naive reference loop of
``bench/gail_throughput.py`` does it).

Prints the median milliseconds of each (``--repeats`` calls after a warm-up), the ratio, and the largest
difference between the two results, which must be float32 rounding.

    .venv/bin/python bench/trpo_passes.py [--threads 2] [--repeats 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pipeline.gail.networks import GaussianPolicy, mlp_activations
from pipeline.gail.trpo import _linears, _vjp_blocked, fisher_vector_product

BATCH = 50_000
SUBSAMPLE = 5_000
OBS_DIM = 10


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads (0 = torch's default)")
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    policy = GaussianPolicy(tuple(f"x{i}" for i in range(OBS_DIM)), (100, 100), log_std=0.9, generator=gen)
    net, params = policy.net, list(policy.net.parameters())
    x = torch.randn(BATCH, OBS_DIM, generator=gen)
    cot = torch.randn(BATCH, 3, generator=gen) / BATCH
    acts = mlp_activations(net, x)
    sub = x[:SUBSAMPLE]
    v = torch.randn(sum(p.numel() for p in params), generator=gen)
    var = float(torch.exp(2 * policy.log_std))

    def grad_autograd() -> torch.Tensor:
        out = net(x)
        return torch.cat([g.reshape(-1) for g in torch.autograd.grad((out * cot).sum(), params)])

    def grad_ours() -> torch.Tensor:
        return _vjp_blocked(_linears(net), acts, cot)

    fvp = fisher_vector_product(policy, sub, 0.1, acts=mlp_activations(net, sub))
    mu_old = net(sub).detach()

    def fvp_autograd() -> torch.Tensor:
        kl = ((net(sub) - mu_old) ** 2).sum(-1).mean() / (2 * var)
        g = torch.cat([t.reshape(-1) for t in torch.autograd.grad(kl, params, create_graph=True)])
        return torch.cat([t.reshape(-1) for t in torch.autograd.grad((g * v).sum(), params)]) + 0.1 * v

    print(f"torch threads {torch.get_num_threads()}, batch {BATCH:,}, FVP subsample {SUBSAMPLE:,}, "
          f"median of {args.repeats} calls")
    for name, ours, ref in (("surrogate gradient Jᵀg", grad_ours, grad_autograd),
                            ("Fisher-vector product", lambda: fvp(v), fvp_autograd)):
        diff = float((ours() - ref()).abs().max() / ref().abs().max())
        t_ours, t_ref = _median_ms(ours, args.repeats), _median_ms(ref, args.repeats)
        print(f"{name}: ours {t_ours:.2f} ms, autograd {t_ref:.2f} ms, autograd / ours {t_ref / t_ours:.2f}x, "
              f"largest difference {diff:.1e} of the largest entry")


if __name__ == "__main__":
    main()
