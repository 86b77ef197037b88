"""Generalised advantage estimation (paper §4.3, Schulman et al. 2016) over a [T, N] rollout segment.

Termination and truncation are kept apart: an episode that *terminated* (reached the destination or left the
box) has no value after its last transition, while one that was *truncated* (1000 points) or is still running
at the end of the segment is bootstrapped with V of its next state. The λ-trace is cut at every episode end
either way, because the next row belongs to a fresh episode.

The backward recursion A_t = δ_t + γλ (1 − done_t) A_{t+1} is evaluated as a scan, without a loop over time.
With c = γλ and e(t) the first step ≥ t at which the episode ends, A_t = Σ_{t ≤ k ≤ e(t)} c^{k−t} δ_k
= c^{−t} (S_t − S_{e(t)+1}) with S the reverse cumulative sum of c^k δ_k: one cumulative sum, one reverse
running minimum for e(t) and one gather. c^{−t} grows with t, so long segments are cut into blocks of
``block`` steps (c^{−block} stays small, and so does the rounding of the difference), evaluated from the last
one, each carrying its first advantage into the one before.
"""

from __future__ import annotations

import torch


def gae_advantages(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
                   terminated: torch.Tensor, done: torch.Tensor, gamma: float, lam: float, *, block: int = 32
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and λ-returns, all [T, N].

    ``values[t]`` = V(s_t); ``next_values[t]`` = V(s_{t+1}) of the *same* episode (its final state when it
    ended at t); ``terminated[t]`` = the episode ended at t without a future (no bootstrap); ``done[t]`` =
    the episode ended at t for any reason (terminated or truncated). ``block``: time steps per scan block.
    """
    if block < 1:
        raise ValueError(f"gae_advantages: block must be >= 1, got {block}")
    delta = torch.where(terminated.bool(), rewards, rewards + gamma * next_values) - values
    ends = done.bool()
    adv = torch.empty_like(rewards)
    carry = None  # advantage of the step after the current block
    for start in range(((rewards.shape[0] - 1) // block) * block, -1, -block):
        stop = min(start + block, rewards.shape[0])
        adv[start:stop] = carry = _scan(delta[start:stop], ends[start:stop], gamma * lam, carry)
        carry = carry[0]
    return adv, adv + values


def _scan(delta: torch.Tensor, ends: torch.Tensor, c: float, carry: torch.Tensor | None) -> torch.Tensor:
    """A over one block of T' steps, given the advantage ``carry`` [N] of the step after it (None: 0).

    Works on [N, T'] (time contiguous), where the cumulative operations are fastest on CPU."""
    n_t, dev = delta.shape[0], delta.device
    k = torch.arange(n_t + 1, device=dev, dtype=torch.float64)
    up = (c ** k).to(delta.dtype)  # c^k, k = 0 … T'
    down = (c ** -k[:-1]).to(delta.dtype)  # c^−t
    scaled = torch.zeros((delta.shape[1], n_t + 2), dtype=delta.dtype, device=dev)
    torch.mul(delta.T, up[:-1], out=scaled[:, :n_t])
    if carry is not None:
        scaled[:, n_t] = carry * up[-1]  # the step after the block, reached when no end comes first
    tail = scaled.flip(1).cumsum(1).flip(1)  # S_t = Σ_{k ≥ t} c^k δ_k; S_{T'} the carried term, S_{T'+1} = 0
    # index after the episode's end: e(t) + 1, or T' + 1 (past the carried term) when it runs on
    after = torch.where(ends.T, torch.arange(1, n_t + 1, device=dev), n_t + 1)
    after = after.flip(1).cummin(1).values.flip(1)
    return (down * (tail[:, :n_t] - tail.gather(1, after))).T
