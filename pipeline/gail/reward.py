"""The reward the policy optimises, and why it has this form (paper §4.3).

The paper's cost is log D with D the discriminator's probability that a pair comes from the *policy*
(Algorithm 1). Written with ``logit = logit_expert_is_high`` (so ``D_paper = sigmoid(-logit)``):

* ``-log D_paper = -log(1 - D_E) = softplus(logit) ≥ 0`` — every step is paid, so the policy is paid to
  make episodes long: to stall instead of reaching the destination (the survival bias of Kostrikov et al.
  2019).
* ``log D_E = -softplus(-logit) ≤ 0`` (Ho & Ermon's ``favor_zero_expert_reward``) — every step costs, so the
  policy is paid to end episodes early, and leaving the bounding box ends them as surely as arriving.

Our environment ends on success (arrival radius), on failure (box) and on truncation (1000 points), so both
one-signed forms are biased. We use the sign-neutral sum of the two,

    r(s, a) = log D_E − log(1 − D_E) = logit_expert_is_high(s, a),   clipped to ±``reward_clip``,

(the form of AIRL and of Kostrikov's GAIL code), which is the paper's cost ``log D_paper`` minus its complement
``log(1 − D_paper)``: it is positive on pairs that look expert-like and negative on pairs that look
policy-like, and zero where D cannot tell, so the length of an episode is neither paid nor punished as such.
The three endings are then treated as follows:

* **reached** — a real terminal state, as for every expert trajectory: no value afterwards (an absorbing
  state with the neutral reward 0).
* **truncated** (1000 points) — not a property of the task: bootstrapped with V of the final state, like the
  end of a rollout segment; the critic sees the fraction of the 1000 points used.
* **left the box** — the expert never does this, so the exit is an absorbing state that is maximally
  policy-like (the DAC view of absorbing states, with D's value fixed at its bound): it
  earns ``-reward_clip`` for every step the episode could still have lasted, discounted,
  ``-reward_clip · (1 − γ^H) / (1 − γ)`` with H = max_points − points so far. Staying in the box until
  truncation can never return less than this, so leaving is never the cheaper way out of a bad region.
"""

from __future__ import annotations

import torch


def step_reward(logit_expert_is_high: torch.Tensor, reward_clip: float) -> torch.Tensor:
    """Per-step reward ``log D_E − log(1 − D_E)``, clipped."""
    return torch.clamp(logit_expert_is_high, -reward_clip, reward_clip)


def box_exit_reward(n_points: torch.Tensor, max_points: int, gamma: float, reward_clip: float) -> torch.Tensor:
    """Terminal reward for leaving the box with ``n_points`` points: the worst discounted return left."""
    remaining = (max_points - n_points).clamp(min=0).to(torch.float32)
    return -reward_clip * (1.0 - gamma ** remaining) / (1.0 - gamma)
