"""Warm starts of a retraining: a cluster's policy starts from its own previous month's policy.

When a new month lands, the policies of the stable cluster keys (``pipeline.cluster.incremental``) are trained
again on the months read now. Each starts from the saved GAIL policy of the same key whose months are a strict
subset of the months read now, the one with the most months (the previous retraining's result): kept either as
the current policy or, once a newer one replaced it, in the policy's ``history/`` (``Warehouse.archive_policy``).
Choosing by months, not by "the latest file", makes a rerun on the same inputs start from the same policy and so
give the same result. A new cluster, or a saved policy whose observation layout differs from what the lake
gives now (GRIB or METAR appeared or went), starts from scratch and says why.

The discriminator and critic saved with that policy (``learners.pt``, ``pipeline.gail.policy_io``) come with it:
GAIL then carries on with a discriminator that already tells the policy's flights from the experts' and a critic
that already values its states, instead of fresh ones whose first rewards and advantages are noise and move the
warm policy away from what it had learned.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.policy_io import load_learners, load_policy


@dataclass(frozen=True)
class WarmStart:
    policy: GaussianPolicy | None
    """The policy to start from; None = from scratch."""
    record: dict
    """What it started from (``from``: ``scratch`` or ``previous_policy``, with the previous policy's months,
    iterations, directory, and ``learners``: whether its discriminator and critic came with it, else why not)
    or why it did not."""
    learners: dict | None = None
    """The previous policy's discriminator and critic (``{"disc": state_dict, "critic": state_dict}``); None =
    GAIL starts them fresh."""

    @property
    def warm(self) -> bool:
        return self.policy is not None


def choose_warm_start(candidates: list[Path], months: tuple[str, ...], obs_names: tuple[str, ...],
                      device: str = "cpu") -> WarmStart:
    """Among saved policy directories ``candidates`` (each with ``policy.{pt,json}``), the one trained on the
    largest strict subset of ``months`` whose observation layout is ``obs_names``."""
    wanted = set(months)
    best, best_key, skipped = None, None, []
    for d in candidates:
        try:
            policy = load_policy(d, device)
        except (OSError, ValueError, KeyError, RuntimeError) as exc:
            skipped.append(f"{d.name}: unreadable ({exc})")
            continue
        had = set(policy.meta.get("months", ()))
        if not had or not had < wanted:
            continue
        if tuple(policy.obs_names) != tuple(obs_names):
            skipped.append(f"{d.name}: inputs {list(policy.obs_names)} differ from {list(obs_names)}")
            continue
        key = (len(had), max(had))
        if best_key is None or key > best_key:
            best, best_key = (d, policy), key
    if best is None:
        why = "no saved policy of this key was trained on a strict subset of the months " + ", ".join(months)
        return WarmStart(None, {"from": "scratch", "why": why, **({"skipped": skipped} if skipped else {})})
    d, policy = best
    meta = policy.meta
    learners, why = load_learners(d, policy)
    return WarmStart(policy, {"from": "previous_policy", "months": list(meta.get("months", ())),
                              "iterations": meta.get("iterations"), "seed": meta.get("seed"),
                              "started_from": (meta.get("started_from") or {}).get("from"), "dir": d.name,
                              "learners": True if learners is not None else why}, learners)


def recorded_learners(candidates: list[Path], started: dict, device: str = "cpu") -> tuple[dict | None, str]:
    """The discriminator and critic saved beside the policy a BC warm start's ``started`` record (``WarmStart.
    started_from``) names, by its directory among ``candidates`` and its months; (None, why) where that policy is
    gone, unreadable, changed since (other months), or has none."""
    named = [d for d in candidates if d.name == started.get("dir")]
    if not named:
        return None, f"the policy {started.get('dir')!r} the BC warm start began from is gone"
    try:
        policy = load_policy(named[0], device)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        return None, f"{named[0]} is unreadable ({exc})"
    if sorted(policy.meta.get("months", ())) != sorted(started.get("months") or ()):
        return None, "the previous policy changed since the BC warm start"
    learners, why = load_learners(named[0], policy)
    return learners, why
