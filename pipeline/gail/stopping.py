"""When to stop training: the held-out score stops improving (``pipeline.gail.validation``).

The rule, one for BC epochs and GAIL iterations alike: the policy is scored every ``every`` steps, the first time
before the first step (so a warm start that training cannot improve is kept as it is); a score counts as an
improvement when it is below the best so far by more than ``min_improvement`` (a fraction of the best); training
stops once ``patience`` scores in a row are not improvements and at least ``min_steps`` steps were taken, or at
the step cap. The best-scoring policy is kept and returned, not the last one. ``StoppingRule.fixed()`` never stops
early and keeps the last policy: the paper's fixed budget.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

SCORE_KEY = "dtw_mean_m"
"""The entry of a ``held_out_score`` dict the rule compares (lower is better)."""


@dataclass(frozen=True)
class StoppingRule:
    every: int
    """Steps (GAIL iterations or BC epochs) between scores."""
    patience: int
    """Scores in a row without improvement that stop training."""
    min_steps: int = 0
    """Steps taken before the rule may stop."""
    min_improvement: float = 0.01
    """A score improves on the best when it is lower by more than this fraction of the best."""
    enabled: bool = True
    """False: the fixed budget (the last policy is kept, nothing is scored)."""

    def __post_init__(self) -> None:
        if self.enabled and (self.every < 1 or self.patience < 1 or self.min_steps < 0
                             or not 0.0 <= self.min_improvement < 1.0):
            raise ValueError(f"StoppingRule: every, patience ≥ 1, min_steps ≥ 0, 0 ≤ min_improvement < 1 ({self})")

    @classmethod
    def fixed(cls) -> StoppingRule:
        return cls(every=1, patience=1, enabled=False)

    def due(self, step: int, last: int | None = None) -> bool:
        """Whether the policy is scored after ``step`` steps (0 = before the first): every ``every`` steps, and at
        the step cap ``last`` too, so the steps after the last multiple of ``every`` are not trained for nothing."""
        return self.enabled and (step % self.every == 0 or step == last)


@dataclass
class Stopper:
    """The rule's state over one run: the curve, the best score, its step and the best policy's weights."""

    rule: StoppingRule
    curve: list[dict] = field(default_factory=list)
    best_score: float = math.inf
    best_step: int | None = None
    best_state: dict | None = None
    since_best: int = 0
    stopped_at: int | None = None

    def observe(self, step: int, score: dict, policy) -> bool:
        """Record ``score`` (a ``held_out_score`` dict) after ``step`` steps; True when training should stop."""
        value = float(score[SCORE_KEY])
        improved = math.isfinite(value) and (self.best_step is None
                                             or value < self.best_score * (1.0 - self.rule.min_improvement))
        if improved:
            self.best_score, self.best_step, self.since_best = value, step, 0
            self.best_state = copy.deepcopy(policy.state_dict())
        else:
            self.since_best += 1
        self.curve.append({"step": int(step), **{k: float(v) for k, v in score.items()}, "best": bool(improved)})
        stop = self.since_best >= self.rule.patience and step >= self.rule.min_steps
        if stop:
            self.stopped_at = step
        return stop

    def restore_best(self, policy) -> None:
        """Load the best policy's weights into ``policy`` (nothing when nothing was scored)."""
        if self.best_state is not None:
            policy.load_state_dict(self.best_state)

    def summary(self) -> dict:
        """What the policy's record says about the rule: its settings, where it stopped and the curve."""
        return {"rule": "fixed" if not self.rule.enabled else "held_out",
                "every": self.rule.every, "patience": self.rule.patience, "min_steps": self.rule.min_steps,
                "min_improvement": self.rule.min_improvement, "best_step": self.best_step,
                "score": SCORE_KEY, "best_score_m": None if self.best_step is None else self.best_score,
                "stopped_at": self.stopped_at, "curve": list(self.curve)}

    def state_dict(self) -> dict:
        return {"curve": self.curve, "best_score": self.best_score, "best_step": self.best_step,
                "best_state": self.best_state, "since_best": self.since_best, "stopped_at": self.stopped_at}

    def load_state_dict(self, state: dict) -> None:
        self.curve = list(state["curve"])
        self.best_score = float(state["best_score"])
        self.best_step = state["best_step"]
        self.best_state = state["best_state"]
        self.since_best = int(state["since_best"])
        self.stopped_at = state["stopped_at"]
