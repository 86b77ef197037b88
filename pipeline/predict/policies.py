"""Trained policies as the prediction core uses them: where they live, and the region and arrival test they
were trained with, read back from each policy's own metadata.

A policy is rolled out where it was trained: the episode ends on leaving the route's box padded by the
policy's ``box_margin_deg`` and on coming within its ``arrival_radius_m`` of the destination (both written
at training time, ``pipeline.gail.train.policy_metadata``). The evaluation and ``pipeline.predict`` both roll
out through :func:`roll_policy`, so a policy trained with margin 0 is predicted with margin 0.
"""

from __future__ import annotations

import dataclasses

from pipeline.config import REGION_MARGIN_DEG, BoundingBox, RouteConfig
from pipeline.predict.settings import MULT_POLICIES, ONE_POLICY
from pipeline.warehouse import BC_OF, CLUSTER_POLICY, Warehouse
from pipeline.warehouse import ONE_POLICY as ONE_POLICY_ASSET

POLICY_ASSET_OF = {MULT_POLICIES: CLUSTER_POLICY, ONE_POLICY: ONE_POLICY_ASSET}
"""Prediction pipeline → the warehouse asset of its GAIL policies (keyed by cluster key / route name)."""
DEFAULT_MAX_POINTS = 1000
"""Points of a rollout, start included, when the policy does not say (paper §5.1: 1000-point episodes)."""


def policy_asset(pipeline: str, bc: bool = False) -> str:
    asset = POLICY_ASSET_OF[pipeline]
    return BC_OF[asset] if bc else asset


def load_pipeline_policy(wh: Warehouse, pipeline: str, key: str, device: str = "cpu", bc: bool = False):
    """The GAIL (or BC warm-start) policy of a pipeline for a cluster key (MultPolicies) or route (OnePolicy)."""
    return wh.policy(policy_asset(pipeline, bc), key, device)


def policy_margin_deg(policy) -> float:
    return float(getattr(policy, "meta", {}).get("box_margin_deg", REGION_MARGIN_DEG))


def policy_region(policy, route: RouteConfig) -> BoundingBox:
    """The region the policy was trained in: the route's box padded by its training margin."""
    return route.bbox.padded(policy_margin_deg(policy))


def policy_route(policy, route: RouteConfig) -> RouteConfig:
    """The route with the arrival radius the policy's episodes ended at."""
    radius = float(getattr(policy, "meta", {}).get("arrival_radius_m", route.arrival_radius_m))
    return route if radius == route.arrival_radius_m else dataclasses.replace(route, arrival_radius_m=radius)


def policy_max_points(policy) -> int:
    return int(getattr(policy, "meta", {}).get("max_points", DEFAULT_MAX_POINTS))


def with_sampling_log_std(policy, log_std: float):
    """A copy of ``policy`` that samples with ``log_std`` (normalised units, every component) instead of its own;
    the same mean, observation layout and metadata."""
    import copy

    import torch

    twin = copy.deepcopy(policy)
    with torch.no_grad():
        twin.log_std.fill_(float(log_std))
    twin.meta = dict(getattr(policy, "meta", {}), sampling_log_std=float(log_std))
    return twin


def roll_policy(policy, weather, route: RouteConfig, start, n_runs: int, generator, *, deterministic: bool = False,
                max_steps: int | None = None, compact_below: float = 0.75, sampling_log_std: float | None = None,
                noise_correlation: float = 0.0, floor_m=None, near_noise: tuple[float, float] | None = None,
                ground=None, start_generators=None, batch_invariant: bool | None = None, device=None):
    """``pipeline.gail.rollout.rollout`` in the policy's own training region and arrival test;
    ``sampling_log_std`` (None = the policy's own log std) is the noise the runs are sampled with;
    ``noise_correlation``, ``floor_m`` (per start), ``near_noise``, ``ground`` (a
    ``pipeline.forecast.ground.GroundFloor``), ``start_generators`` (one per start) and ``batch_invariant`` as in
    ``rollout``; ``weather`` None (a policy trained without GRIB) rolls out on ``device`` (default: the
    policy's) with no weather look-up."""
    return roll_policies([(policy, start, floor_m, start_generators)], weather, route, n_runs, generator,
                         deterministic=deterministic, max_steps=max_steps, compact_below=compact_below,
                         sampling_log_std=sampling_log_std, noise_correlation=noise_correlation,
                         near_noise=near_noise, ground=ground, batch_invariant=batch_invariant, device=device)[0]


def roll_policies(jobs, weather, route: RouteConfig, n_runs: int, generator=None, *, deterministic: bool = False,
                  max_steps: int | None = None, compact_below: float = 0.75, sampling_log_std: float | None = None,
                  noise_correlation: float = 0.0, near_noise: tuple[float, float] | None = None, ground=None,
                  batch_invariant: bool | None = None, device=None):
    """``roll_policy`` of several policies' starts in one joint rollout (``pipeline.gail.rollout.rollout_parts``):
    ``jobs`` is a list of (policy, ``StartBatch``, floor_m, start_generators[, n_runs, deterministic]), each rolled
    out in its own policy's region and arrival test, with its own runs per start and mean action where given
    (else ``n_runs`` and ``deterministic``); one ``RolloutResult`` per job, each what ``roll_policy`` gives for it
    alone when every job has its start generators."""
    from pipeline.gail.rollout import RolloutPart, rollout_parts

    parts = []
    for job in jobs:
        policy, start, floor_m, start_generators = job[:4]
        runs, mean = (job[4], job[5]) if len(job) > 4 else (n_runs, deterministic)
        if sampling_log_std is not None and not mean:
            policy = with_sampling_log_std(policy, sampling_log_std)
        parts.append(RolloutPart(policy, start, policy_route(policy, route), max_steps or policy_max_points(policy),
                                 policy_region(policy, route), floor_m, start_generators, runs, mean))
    return rollout_parts(parts, weather, n_runs, generator, deterministic=deterministic, compact_below=compact_below,
                         noise_correlation=noise_correlation, near_noise=near_noise, ground=ground,
                         batch_invariant=batch_invariant, device=device)
