"""A running average of the policy's weights over GAIL iterations (Polyak averaging; not in the paper).

TRPO's iterates move within a small trust region of each other, so an exponential moving average of their
weights is a policy near all of them: ``θ̄ ← a·θ̄ + (1 − a)·θ`` after each policy step, ``a`` =
``GailConfig.policy_average`` (about ``1 / (1 − a)`` iterations averaged). Training goes on with the current
weights; the average is what is scored on the held-out flights and what is kept. The average starts at the
policy GAIL starts from (BC's, or a warm start's). Non-floating entries of the state (none in
``GaussianPolicy`` today) are copied, not averaged.
"""

from __future__ import annotations

import copy

import torch


class PolicyAverage:
    """The averaged policy, a copy of the policy GAIL trains, updated in place by ``update``."""

    def __init__(self, policy: torch.nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"PolicyAverage: decay must be in (0, 1), got {decay}")
        self.decay = float(decay)
        self.policy = copy.deepcopy(policy)
        for p in self.policy.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, policy: torch.nn.Module) -> None:
        """Fold ``policy``'s current weights into the average."""
        current = policy.state_dict()
        for name, avg in self.policy.state_dict().items():
            cur = current[name]
            if avg.is_floating_point():
                avg.mul_(self.decay).add_(cur, alpha=1.0 - self.decay)
            else:
                avg.copy_(cur)

    def state_dict(self) -> dict:
        return self.policy.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state)
