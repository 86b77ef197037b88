"""One frozen configuration for BC + GAIL (paper §4.3, §5.1) and its named presets.

Defaults are the paper's values where it gives them (networks 2×100 tanh, log std 0.9, BC 100 epochs with
10-fold CV, 1500 iterations × 50,000 state-action pairs, 1000-point episodes) and Ho & Ermon's reference
implementation where it does not (γ = 0.995, λ = 0.97, CG 10 iterations, damping 0.1, max KL 0.01, a 10 %
subsample for Fisher-vector products, backtracking 0.5 × 10); see ``docs`` in ``../shared/docs/gail-notes.md``.

Discriminator epochs: the paper trains D for "100 epochs" over each 50,000-sample batch (§5.1). On this
problem that alone is ~100× the cost of everything else in an iteration and is the classic recipe for an
over-strong discriminator (notes §2.2: imitation #71, legged_lab #31, medipixel #315). Ho & Ermon's own code
takes one Adam step per iteration. The ``paper`` preset therefore keeps the paper's batch, networks and
iteration count but uses ``d_epochs=1`` over ``d_samples_per_epoch`` = 20,000 policy + 20,000 expert pairs in
minibatches of 4,000 (5 Adam steps per iteration, 7,500 over a run): the discriminator sees every part of the
state space each iteration without out-running the policy. Set ``d_epochs=100, d_samples_per_epoch=0`` for the
literal reading (0 = the whole batch).

Expert action noise: the demonstrations are (nearly) deterministic in the state, while the policy is a Gaussian
with a *fixed* std. Without care D separates the two by the policy's noise alone, its accuracy climbs to 1
whatever the policy's mean does, and the reward saturates (observed on the test world). With
``d_expert_action_noise`` D sees expert actions plus the same N(0, σ²) (normalised units) the policy adds, so
both sides carry identical noise, the pair distributions coincide exactly when the policy's mean equals the
expert's action, and D's accuracy can return to chance (instance noise, matched to the policy).

Long runs (the drift of a plain GAIL after ~50–80 iterations; measured with ``bench/gail_learning_curve.py``
on the paper-scale synthetic lake). Three causes, three remedies:

* **The trust region is wide at the paper's σ.** With a fixed std σ the KL is Σ Δμ² / 2σ², so a bound δ lets
  the mean action move by up to σ·√(2δ) (RMS over states). Ho & Ermon's δ = 0.01 was set for learned stds
  well below 1; at the paper's log std 0.9 (σ = 2.46 expert standard deviations) it allows 0.35 expert
  standard deviations *per iteration*, and TRPO takes that full step every iteration whatever the
  signal-to-noise of the advantages. ``max_kl = 0.001`` bounds it at 0.11.
* **The critic's scale was fixed from the first batch**, whose episodes have barely started; the box-exit
  values arrive later and are ~100× larger, so the critic fitted targets hundreds of its standard deviations
  away and its advantages were noise. Now the scale follows the returns with the values preserved
  (Pop-Art; ``vf_retarget``).
* **Nothing anchors the policy to the demonstrations once BC is done.** When D's reward is nearly flat the
  TRPO step follows noise, and 1500 such steps random-walk away from the expert. ``bc_anchor_weight`` adds
  the expert log-likelihood to the TRPO surrogate (DAPG, Rajeswaran et al. 2018; GAIL+BC, Jena et al. 2020):
  zero gradient at the BC optimum, a restoring force when the policy leaves the expert's actions on the
  expert's states, while the adversarial term still corrects the states BC never saw (compounding error).
  On cluster c0 of the lake (``quick``, 150 iterations, stochastic rollouts at M = 0 and 0.5): plain GAIL
  went from BC's 23 km 3-D RMSE to 38 km after 25 iterations and 50–210 km later; with the three remedies it
  fell steadily to 15 km.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from pipeline.config import REGION_MARGIN_DEG
from pipeline.presets import from_registry


@dataclass(frozen=True)
class GailConfig:
    """BC warm start + GAIL/TRPO hyper-parameters. Paper values are the defaults."""

    # ---- networks (§5.1) ----
    hidden_sizes: tuple[int, ...] = (100, 100)
    """Hidden layer widths of G, D and the value critic (paper: two tanh layers of 100)."""
    log_std: float = 0.9
    """Fixed log standard deviation of the Gaussian policy, in normalised action units (paper: 0.9)."""

    # ---- behavioural cloning warm start (§4.3, §5.1) ----
    bc_epochs: int = 100
    """Epochs of Adam on the MSE between expert and policy actions (paper: 100)."""
    bc_folds: int = 10
    """Folds of the flight-grouped cross-validation reporting the BC validation error (paper: 10)."""
    bc_lr: float = 1e-3
    """Adam learning rate of BC."""
    bc_batch_size: int = 2048
    """Minibatch size of BC (not given in the paper)."""

    # ---- environment (§5.1) ----
    max_points: int = 1000
    """Episodes are truncated when the trajectory has this many points, start included (paper: 1000)."""
    n_envs: int = 2500
    """Episodes stepped together; finished ones are replaced in place."""
    samples_per_iteration: int = 50_000
    """State-action pairs sampled per GAIL iteration (paper: 50,000); rounded up to a multiple of n_envs."""
    n_iterations: int = 1500
    """GAIL iterations (paper: 1500 batches)."""
    box_margin_deg: float = REGION_MARGIN_DEG
    """Episodes end (with the box-exit penalty, ``pipeline.gail.reward``) when they leave the route's box padded
    by this margin, in degrees: the same region the prediction runs use (``pipeline.config.REGION_MARGIN_DEG``).
    0 = the paper's box, whose 41.4 N edge ~4 % of the expert flights cross."""

    # ---- discriminator (Algorithm 1, line 6) ----
    d_lr: float = 1e-3
    """Adam learning rate of D."""
    d_epochs: int = 1
    """Passes over the sampled D data per iteration (paper: 100; see the module docstring)."""
    d_samples_per_epoch: int = 20_000
    """Policy pairs (and as many expert pairs) per D epoch; 0 = the whole batch."""
    d_minibatch_size: int = 4000
    """Policy pairs per D minibatch (each paired with as many expert pairs)."""
    d_expert_action_noise: bool = True
    """Add the policy's own fixed Gaussian noise to expert actions shown to D (see the module docstring)."""
    d_warmup_iterations: int = 10
    """First iterations that train only D and the critic, so the BC warm start is not moved by a random D."""
    reward_clip: float = 5.0
    """|logit| bound of the per-step reward (see ``pipeline.gail.reward``)."""

    # ---- advantages and critic (§4.3, GAE) ----
    gamma: float = 0.995
    """Discount factor γ (Ho & Ermon: 0.995)."""
    gae_lambda: float = 0.97
    """GAE λ (Ho & Ermon: 0.97)."""
    vf_lr: float = 1e-3
    """Adam learning rate of the value critic."""
    vf_epochs: int = 1
    """Passes of the critic over its sample per iteration."""
    vf_samples_per_epoch: int = 25_000
    """Transitions per critic epoch (0 = the whole batch)."""
    vf_minibatch_size: int = 5000
    """Critic minibatch size."""
    vf_retarget: bool = True
    """Let the critic's return standardisation follow the λ-returns each iteration, values preserved (Pop-Art;
    ``ValueCritic.retarget``). False = keep the first batch's scale."""
    vf_retarget_momentum: float = 0.5
    """Weight of the previous return statistics in the running update."""

    # ---- TRPO (Schulman et al. 2015, App. C) ----
    max_kl: float = 0.001
    """KL bound δ of the trust region (see the module docstring: 0.001 rather than Ho & Ermon's 0.01)."""
    cg_iters: int = 10
    """Conjugate-gradient iterations on Fisher-vector products."""
    cg_damping: float = 0.1
    """Damping added to the Fisher-vector product."""
    fvp_subsample: float = 0.1
    """Fraction of the batch used for Fisher-vector products (Ho & Ermon: 10 %)."""
    line_search_steps: int = 10
    """Backtracking steps before the update is reverted."""
    line_search_shrink: float = 0.5
    """Step shrink factor per backtracking step."""
    line_search_accept_ratio: float = 0.1
    """Accept when the surrogate improves by this fraction of its linear prediction."""
    bc_anchor_weight: float = 1.0
    """Weight of the expert log-likelihood added to the TRPO surrogate (DAPG; see ``trpo_step`` and the module
    docstring); 0 = plain GAIL."""
    bc_anchor_samples: int = 10_000
    """Expert pairs drawn per iteration for that term."""

    # ---- bookkeeping ----
    checkpoint_every: int = 25
    """Iterations between checkpoints (a killed run resumes from the last one)."""
    log_every: int = 10
    """Iterations between progress callbacks."""
    min_reach_fraction: float = 0.5
    """Asset-check threshold: fraction of deterministic rollouts that must reach the destination."""
    check_rollouts: int = 200
    """Rollouts used by the asset checks."""

    def __post_init__(self) -> None:
        if self.n_envs <= 0 or self.samples_per_iteration <= 0 or self.max_points < 2:
            raise ValueError(f"GailConfig: n_envs, samples_per_iteration must be > 0 and max_points ≥ 2 ({self})")
        if not 0.0 < self.fvp_subsample <= 1.0:
            raise ValueError(f"GailConfig.fvp_subsample must be in (0, 1], got {self.fvp_subsample}")
        if not self.box_margin_deg >= 0.0:
            raise ValueError(f"GailConfig.box_margin_deg must be ≥ 0, got {self.box_margin_deg}")
        if self.bc_folds < 2:
            raise ValueError(f"GailConfig.bc_folds must be ≥ 2, got {self.bc_folds}")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))

    @property
    def steps_per_iteration(self) -> int:
        """Vectorised env steps per iteration (each yields n_envs pairs)."""
        return -(-self.samples_per_iteration // self.n_envs)

    @classmethod
    def from_preset(cls, name: str, **overrides) -> GailConfig:
        """``paper`` (1500 × 50,000), ``quick`` (a few minutes on CPU) or ``ci`` (tiny, for tests)."""
        return from_registry(PRESETS, name, **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> GailConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"GailConfig: unknown field(s) {sorted(unknown)}")
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


PRESETS: dict[str, GailConfig] = {
    "paper": GailConfig(),
    "quick": GailConfig(
        bc_epochs=30, bc_folds=5, n_envs=1000, samples_per_iteration=20_000, n_iterations=300,
        d_samples_per_epoch=10_000, d_minibatch_size=2500, vf_samples_per_epoch=10_000, vf_minibatch_size=2500,
        checkpoint_every=25, log_every=10, check_rollouts=100,
    ),
    "ci": GailConfig(
        hidden_sizes=(32, 32), bc_epochs=5, bc_folds=2, bc_batch_size=256, max_points=200, n_envs=64,
        samples_per_iteration=640, n_iterations=3, d_samples_per_epoch=0, d_minibatch_size=320,
        vf_samples_per_epoch=0, vf_minibatch_size=320, cg_iters=5, fvp_subsample=0.5, checkpoint_every=1,
        log_every=1, min_reach_fraction=0.0, check_rollouts=16, d_warmup_iterations=1,
    ),
}
