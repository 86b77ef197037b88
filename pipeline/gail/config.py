"""One frozen configuration for BC + GAIL (paper §4.3, §5.1) and its named presets (``pipeline.presets``).

Defaults are the paper's values where it gives them (networks 2×100 tanh, log std 0.9, BC 100 epochs with
10-fold CV, 1500 iterations × 50,000 state-action pairs, 1000-point episodes) and Ho & Ermon's reference
implementation where it does not (γ = 0.995, λ = 0.97, CG 10 iterations, damping 0.1, a 10 % subsample for
Fisher-vector products, backtracking 0.5 × 10). Where this configuration departs from the paper, the field's
docstring says so and docs/decisions.md gives the reason and its measured effect:

* **Discriminator updates** (``d_epochs``, ``d_samples_per_epoch``): one pass over 20,000 + 20,000 pairs in
  minibatches of 4,000 per iteration instead of the paper's "100 epochs" over each batch, which alone costs
  ~100× the rest of an iteration and over-trains D. ``d_epochs=100, d_samples_per_epoch=0`` is the literal
  reading.
* **Expert action noise** (``d_expert_action_noise``): D sees expert actions plus the policy's own fixed
  Gaussian noise, so it cannot separate the two by the noise alone (instance noise matched to the policy).
* **Trust region** (``max_kl`` = 0.001): with the paper's fixed σ the KL is Σ Δμ² / 2σ², so Ho & Ermon's 0.01
  would let the mean action move by 0.35 expert standard deviations per iteration.
* **Critic scale** (``vf_retarget``, Pop-Art) and **BC anchor** (``bc_anchor_weight``, the expert
  log-likelihood added to the TRPO surrogate as in DAPG): remedies for the drift of a plain GAIL over long runs.
* **D warm-up** (``d_warmup_iterations``): the first iterations train D and the critic only.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from pipeline.config import REGION_MARGIN_DEG
from pipeline.presets import from_registry

MATMUL_DTYPES = ("float32", "bfloat16", "auto")
"""Values of ``GailConfig.matmul_dtype``."""
STOPPING_RULES = ("fixed", "held_out")
"""Values of ``GailConfig.stopping``."""


@dataclass(frozen=True)
class GailConfig:
    """BC warm start + GAIL/TRPO hyper-parameters. Paper values are the defaults."""

    # ---- networks (§5.1) ----
    hidden_sizes: tuple[int, ...] = (100, 100)
    """Hidden layer widths of G, D and the value critic (paper: two tanh layers of 100)."""
    log_std: float = 0.9
    """Fixed log standard deviation of the Gaussian policy, in normalised action units (paper: 0.9). With
    ``policy_std="learned"`` the starting value of each component before BC sets it."""
    policy_std: str = "fixed"
    """``fixed``: the paper's one fixed log std (§5.1). ``learned``: one log std per action component, set by BC
    to the log RMS of its training residuals (the maximum-likelihood σ for BC's mean) and then updated by TRPO
    with the full Gaussian KL in the trust region, as standard TRPO/GAIL implementations do (not in the paper;
    the ``learned_std`` configuration, ``CONFIGURATIONS``)."""
    log_std_min: float = -2.5
    """Lower bound of a learned log std (normalised action units): σ ≥ 8 % of the expert action's spread, so the
    policy cannot collapse to a deterministic one that D separates by its missing noise."""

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
    """Passes over the sampled D data per iteration (paper: 100 over the whole batch; see the module docstring)."""
    d_samples_per_epoch: int = 20_000
    """Policy pairs (and as many expert pairs) per D epoch; 0 = the whole batch."""
    d_minibatch_size: int = 4000
    """Policy pairs per D minibatch (each paired with as many expert pairs)."""
    d_expert_action_noise: bool = True
    """Add the policy's own fixed Gaussian noise to expert actions shown to D (not in the paper)."""
    d_warmup_iterations: int = 10
    """First iterations that train only D and the critic, so the BC warm start is not moved by a random D (not in
    the paper)."""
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
    """KL bound δ of the trust region (0.001 rather than Ho & Ermon's 0.01; see the module docstring)."""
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

    # ---- when to stop (pipeline.gail.stopping, on the held-out flights of pipeline.gail.validation) ----
    stopping: str = "fixed"
    """``fixed``: the paper's budget (``bc_epochs`` with ``bc_folds``-fold CV, ``n_iterations``; the last policy is
    kept). ``held_out``: BC and GAIL score the policy on the route's calibration flights of the policy's cluster and
    stop when the score stops improving, keeping the best policy; ``bc_epochs`` and ``n_iterations`` are then caps,
    and BC fits once (the calibration flights are its validation, no CV). A cluster with fewer than
    ``eval_min_flights`` calibration flights trains the fixed budget, and its record says why."""
    eval_every: int = 25
    """GAIL iterations between held-out scores."""
    eval_patience: int = 4
    """Held-out scores in a row without improvement that stop GAIL."""
    eval_min_iterations: int = 500
    """GAIL iterations before the rule may stop a run from scratch: GAIL's first iterations make BC's policy worse
    on the held-out flights (at the paper's batch it is back at BC's score after about 100 iterations and still
    improving at 1,500; ``quick``: 150 of 300), so an earlier stop keeps BC's policy."""
    eval_min_improvement: float = 0.01
    """A held-out score improves on the best when lower by more than this fraction of it."""
    eval_fractions: tuple[float, ...] = (0.0, 0.5)
    """Start fractions M of the held-out flights (the evaluation's start rule)."""
    eval_max_flights: int = 40
    """Held-out flights scored per policy (drawn with the policy's seed when there are more)."""
    eval_min_flights: int = 3
    """Fewer calibration flights than this: no held-out score, the fixed budget."""
    bc_eval_every: int = 5
    """BC epochs between held-out scores."""
    bc_eval_patience: int = 3
    """Held-out scores in a row without improvement that stop BC."""
    bc_min_epochs: int = 0
    """BC epochs before the rule may stop a fit from scratch: a BC policy's rollouts get worse before they get
    better (their errors compound over hundreds of steps), so early scores say little."""
    bc_max_pairs_per_epoch: int = 0
    """Expert pairs per BC epoch, drawn by whole flights afresh each epoch (0 = all pairs): BC's cost per epoch stops
    growing with the number of flights."""

    # ---- warm start of a retraining (a new month) ----
    warm_start: bool = True
    """With ``stopping="held_out"``: start BC and GAIL from the policy of the same cluster key trained on a strict
    subset of the months read now (the previous month's model), instead of from scratch; a new cluster, or a policy
    whose inputs differ, starts from scratch. The fixed budget always starts from scratch (the reproduction)."""
    warm_bc_epochs: int = 10
    """BC epoch cap of a warm start (with the held-out rule)."""
    warm_eval_patience: int = 2
    """``eval_patience`` of a warm-started GAIL run."""
    warm_min_iterations: int = 0
    """``eval_min_iterations`` of a warm-started GAIL run."""
    warm_max_kl: float | None = None
    """``max_kl`` of a warm-started GAIL run (None: ``max_kl``)."""

    # ---- the policy kept (pipeline.gail.averaging) ----
    policy_average: float = 0.0
    """0: the policy kept and scored is TRPO's iterate. In (0, 1): an exponential moving average of the iterates'
    weights with this weight on the previous average (about ``1 / (1 − a)`` iterations) is scored on the held-out
    flights and kept instead, while training goes on with the iterate (not in the paper)."""

    # ---- arithmetic ----
    matmul_dtype: str = "float32"
    """Precision of GAIL's matrix products (``pipeline.gail.precision``): ``float32``; ``bfloat16`` (mixed
    precision: every product of G, D and the critic in bfloat16 with float32 accumulation, while parameters,
    optimiser states, tanh, outputs, losses, advantages and the conjugate-gradient solve with its Fisher-vector
    products stay float32); ``auto`` = bfloat16 where the device multiplies bfloat16 natively (a CUDA card of
    compute capability ≥ 8, a CPU with AMX or AVX-512 BF16), else float32. BC and prediction stay float32."""

    # ---- bookkeeping ----
    checkpoint_every: int = 25
    """Iterations between checkpoints (a killed run resumes from the last one)."""
    log_every: int = 10
    """Iterations between progress callbacks."""
    min_reach_fraction: float = 0.5
    """Asset-check threshold: fraction of deterministic rollouts that must reach the destination. Below it the
    check fails with a warning (the policy is weak; downstream stages run and report it)."""
    block_reach_fraction: float = 0.25
    """Below this fraction (or with non-finite parameters or rollouts) the check fails with an error, which blocks
    the stages downstream: the policy's rollouts mostly never arrive."""
    check_rollouts: int = 200
    """Rollouts used by the asset checks."""

    def __post_init__(self) -> None:
        if self.n_envs <= 0 or self.samples_per_iteration <= 0 or self.max_points < 2:
            raise ValueError(f"GailConfig: n_envs, samples_per_iteration must be > 0 and max_points ≥ 2 ({self})")
        if not 0.0 < self.fvp_subsample <= 1.0:
            raise ValueError(f"GailConfig.fvp_subsample must be in (0, 1], got {self.fvp_subsample}")
        if not self.box_margin_deg >= 0.0:
            raise ValueError(f"GailConfig.box_margin_deg must be ≥ 0, got {self.box_margin_deg}")
        if self.policy_std not in ("fixed", "learned"):
            raise ValueError(f"GailConfig.policy_std must be 'fixed' or 'learned', got {self.policy_std!r}")
        if self.matmul_dtype not in MATMUL_DTYPES:
            raise ValueError(f"GailConfig.matmul_dtype must be one of {MATMUL_DTYPES}, got {self.matmul_dtype!r}")
        if self.bc_folds < 2:
            raise ValueError(f"GailConfig.bc_folds must be ≥ 2, got {self.bc_folds}")
        if self.stopping not in STOPPING_RULES:
            raise ValueError(f"GailConfig.stopping must be one of {STOPPING_RULES}, got {self.stopping!r}")
        if any(not 0.0 <= m < 1.0 for m in self.eval_fractions) or not self.eval_fractions:
            raise ValueError(f"GailConfig.eval_fractions must be fractions in [0, 1), got {self.eval_fractions}")
        if self.bc_max_pairs_per_epoch < 0:
            raise ValueError(f"GailConfig.bc_max_pairs_per_epoch must be ≥ 0, got {self.bc_max_pairs_per_epoch}")
        if not 0.0 <= self.block_reach_fraction <= self.min_reach_fraction <= 1.0:
            raise ValueError("GailConfig: 0 ≤ block_reach_fraction ≤ min_reach_fraction ≤ 1, got "
                             f"{self.block_reach_fraction}, {self.min_reach_fraction}")
        if not 0.0 <= self.policy_average < 1.0:
            raise ValueError(f"GailConfig.policy_average must be in [0, 1), got {self.policy_average}")
        if self.warm_max_kl is not None and not self.warm_max_kl > 0.0:
            raise ValueError(f"GailConfig.warm_max_kl must be > 0 (or None: max_kl), got {self.warm_max_kl}")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        object.__setattr__(self, "eval_fractions", tuple(float(m) for m in self.eval_fractions))

    @property
    def held_out(self) -> bool:
        """Whether training stops by the held-out score (``stopping``)."""
        return self.stopping == "held_out"

    def gail_rule(self, warm: bool = False):
        """The GAIL stopping rule (``pipeline.gail.stopping``); a warm start has its own patience and minimum."""
        from pipeline.gail.stopping import StoppingRule

        if not self.held_out:
            return StoppingRule.fixed()
        return StoppingRule(self.eval_every, self.warm_eval_patience if warm else self.eval_patience,
                            self.warm_min_iterations if warm else self.eval_min_iterations, self.eval_min_improvement)

    def bc_rule(self, warm: bool = False):
        """The BC stopping rule: every ``bc_eval_every`` epochs, ``bc_eval_patience``, not before ``bc_min_epochs``
        (from scratch)."""
        from pipeline.gail.stopping import StoppingRule

        if not self.held_out:
            return StoppingRule.fixed()
        return StoppingRule(self.bc_eval_every, self.bc_eval_patience, 0 if warm else self.bc_min_epochs,
                            self.eval_min_improvement)

    @property
    def steps_per_iteration(self) -> int:
        """Vectorised env steps per iteration (each yields n_envs pairs)."""
        return -(-self.samples_per_iteration // self.n_envs)

    @classmethod
    def from_preset(cls, name: str, configuration: str = "paper", **overrides) -> GailConfig:
        """``paper`` (1500 × 50,000), ``quick`` (a few minutes on CPU) or ``ci`` (tiny, for tests), in the
        training ``configuration`` (``CONFIGURATIONS``: the paper's model or the learned-σ variant)."""
        return from_registry(PRESETS, name, **(configuration_overrides(configuration) | overrides))

    @property
    def configuration(self) -> str:
        """The name in ``CONFIGURATIONS`` whose model fields this config has (``custom`` if none)."""
        for name, fields in CONFIGURATIONS.items():
            if all(getattr(self, k) == v for k, v in fields.items()):
                return name
        return "custom"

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
        eval_every=10, eval_patience=4, eval_min_iterations=150, bc_eval_every=5, bc_eval_patience=2,
        bc_min_epochs=20,
    ),
    "ci": GailConfig(
        hidden_sizes=(32, 32), bc_epochs=5, bc_folds=2, bc_batch_size=256, max_points=200, n_envs=64,
        samples_per_iteration=640, n_iterations=3, d_samples_per_epoch=0, d_minibatch_size=320,
        vf_samples_per_epoch=0, vf_minibatch_size=320, cg_iters=5, fvp_subsample=0.5, checkpoint_every=1,
        log_every=1, min_reach_fraction=0.0, block_reach_fraction=0.0, check_rollouts=16, d_warmup_iterations=1,
        stopping="held_out", eval_every=1, eval_patience=2, eval_min_iterations=3, eval_max_flights=8,
        bc_eval_every=1, bc_eval_patience=2, warm_bc_epochs=2, warm_eval_patience=1,
    ),
}


CONFIGURATIONS: dict[str, dict] = {
    "paper": {"policy_std": "fixed"},
    "learned_std": {"policy_std": "learned", "max_kl": 0.01},
}
"""Training configurations, orthogonal to the budget presets: ``paper`` reproduces the paper's model (fixed log
std 0.9, δ = 0.001); ``learned_std``: a learned per-component log std and Ho &
Ermon's δ = 0.01 (with σ near the expert residuals, ~0.3 instead of e^0.9 ≈ 2.5 normalised units, the same δ
would let the mean move ~8× less per iteration). docs/decisions.md has the measurements behind it."""


def configuration_overrides(name: str) -> dict:
    """The GailConfig fields of training configuration ``name``; a clear error for an unknown name."""
    if name not in CONFIGURATIONS:
        raise ValueError(f"unknown training configuration {name!r}; choose one of {tuple(CONFIGURATIONS)}")
    return dict(CONFIGURATIONS[name])
