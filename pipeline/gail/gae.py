"""Generalised advantage estimation (paper §4.3, Schulman et al. 2016) over a [T, N] rollout segment.

Termination and truncation are kept apart (notes §2.3 (c)): an episode that *terminated* (reached the
destination or left the box) has no value after its last transition, while one that was *truncated* (1000
points) or is still running at the end of the segment is bootstrapped with V of its next state. The λ-trace
is cut at every episode end either way, because the next row belongs to a fresh episode.
"""

from __future__ import annotations

import torch


def gae_advantages(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
                   terminated: torch.Tensor, done: torch.Tensor, gamma: float, lam: float
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and λ-returns, all [T, N].

    ``values[t]`` = V(s_t); ``next_values[t]`` = V(s_{t+1}) of the *same* episode (its final state when it
    ended at t); ``terminated[t]`` = the episode ended at t without a future (no bootstrap); ``done[t]`` =
    the episode ended at t for any reason (terminated or truncated).
    """
    not_term = 1.0 - terminated.to(rewards.dtype)
    not_done = 1.0 - done.to(rewards.dtype)
    delta = rewards + gamma * not_term * next_values - values
    adv = torch.empty_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = delta[t] + gamma * lam * not_done[t] * running
        adv[t] = running
    return adv, adv + values
