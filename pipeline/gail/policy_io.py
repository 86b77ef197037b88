"""Policies on disk: ``policy.pt`` (a ``state_dict``, loaded with ``weights_only=True``) + ``policy.json``, and
beside a GAIL policy ``learners.pt``: the discriminator and critic it was trained with, which a warm-started
retraining carries on from (``pipeline.gail.warm``).

``policy.json`` holds what is needed to rebuild the network and to read it without torch: the observation
layout (``obs_names``, ``uses_metar``, ``uses_noaa``; its feature set ``inputs``: which weather blocks the policy
takes, ``pipeline.inputs``), hidden sizes, log std (a number when fixed, three when learned), the expert normalisation statistics, and
free-form metadata (route, Δt, preset, BC/GAIL summary). Used for ``cluster_policy``, ``one_policy`` and the
BC policies alike (docs/architecture.md).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from pipeline.features import NOAA_FEATURES
from pipeline.gail.expert import ACTION_NAMES, obs_names
from pipeline.gail.networks import GaussianPolicy
from pipeline.inputs import InputSet
from pipeline.warehouse import LEARNERS_NAME, atomic_write

FORMAT_VERSION = 1


def state_digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 of named tensors (names, shapes, dtypes, bytes), in name order."""
    h = hashlib.sha256()
    for name, t in sorted(tensors.items()):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}|{tuple(t.shape)}|{t.dtype}|".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def policy_digest(policy: GaussianPolicy) -> str:
    """``state_digest`` of the policy's parameters and buffers: which policy a ``learners.pt`` belongs to."""
    return state_digest(policy.state_dict())


def save_policy(policy: GaussianPolicy, model_dir: str | Path, meta: dict | None = None,
                learners: tuple[torch.nn.Module, torch.nn.Module] | None = None) -> Path:
    """Write ``model_dir/policy.pt`` and ``model_dir/policy.json`` (atomically each); returns ``model_dir``.

    ``learners`` (discriminator, critic): also ``learners.pt`` with the policy's digest; without them a
    ``learners.pt`` left by an earlier policy is removed, so that it never passes for this one's."""
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    if learners is None:
        (model_dir / LEARNERS_NAME).unlink(missing_ok=True)
    state = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    doc = {
        "format_version": FORMAT_VERSION,
        "kind": "GaussianPolicy",
        "obs_names": list(policy.obs_names),
        "uses_metar": policy.uses_metar,
        "uses_noaa": policy.uses_noaa,
        "inputs": policy_inputs(policy).to_dict(),
        "action_names": list(ACTION_NAMES),
        "hidden_sizes": list(policy.hidden),
        "log_std": policy.log_std.tolist(),
        "obs_mean": state["obs_norm.mean"].tolist(),
        "obs_std": state["obs_norm.std"].tolist(),
        "act_mean": state["act_norm.mean"].tolist(),
        "act_std": state["act_norm.std"].tolist(),
        "meta": meta or {},
    }
    atomic_write(model_dir / "policy.pt", lambda p: torch.save(state, p))
    atomic_write(model_dir / "policy.json", lambda p: p.write_text(json.dumps(doc, indent=2, default=str)))
    if learners is not None:
        disc, critic = learners
        doc_l = {"policy_digest": policy_digest(policy),
                 "disc": {k: v.detach().cpu() for k, v in disc.state_dict().items()},
                 "critic": {k: v.detach().cpu() for k, v in critic.state_dict().items()}}
        atomic_write(model_dir / LEARNERS_NAME, lambda p: torch.save(doc_l, p))
    return model_dir


def load_learners(model_dir: str | Path, policy: GaussianPolicy) -> tuple[dict | None, str]:
    """(``{"disc": state_dict, "critic": state_dict}``, "") from ``model_dir/learners.pt`` when it was saved with
    ``policy`` (the one loaded from ``model_dir``), else (None, why not)."""
    path = Path(model_dir) / LEARNERS_NAME
    if not path.is_file():
        return None, f"{path.name} not found (a policy saved without its discriminator and critic)"
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError, EOFError) as exc:
        return None, f"{path}: unreadable ({exc})"
    if not isinstance(doc, dict) or not {"policy_digest", "disc", "critic"} <= set(doc):
        return None, f"{path}: not a learners file (keys {sorted(doc) if isinstance(doc, dict) else type(doc)})"
    if doc["policy_digest"] != policy_digest(policy):
        return None, f"{path}: saved with another policy than {Path(model_dir) / 'policy.pt'}"
    return {"disc": doc["disc"], "critic": doc["critic"]}, ""


class PolicyInputError(ValueError):
    """A policy's feature set does not match the inputs a caller supplies; the message names what is missing."""


def policy_inputs(policy: GaussianPolicy) -> InputSet:
    """The weather blocks the policy's observation holds (the NOAA block; the METAR block, OnePolicy's)."""
    return InputSet(noaa=policy.uses_noaa, metar=policy.uses_metar)


def check_policy_inputs(policy: GaussianPolicy, *, weather: bool, metar: bool, where: str = "policy",
                        metar_hint: str = "the five destination METAR features") -> None:
    """Raise :class:`PolicyInputError` when the policy takes a block the caller does not supply: ``weather`` (a
    weather cube for the NOAA block) or ``metar`` (the destination METAR features). A block supplied but not
    taken is no error: the policy does not read it."""
    missing = []
    if policy.uses_noaa and not weather:
        missing.append("the six NOAA/GFS features along the track (a weather cube: the month's GRIB files, "
                       "gfs_fields)")
    if policy.uses_metar and not metar:
        missing.append(metar_hint)
    if missing:
        raise PolicyInputError(f"{where} was trained with {policy_inputs(policy).describe()} and needs "
                               f"{' and '.join(missing)}, which are not given")


def load_policy(model_dir: str | Path, device: str | torch.device = "cpu") -> GaussianPolicy:
    """Rebuild a saved policy on ``device`` in eval mode; ``policy.meta`` holds the saved metadata.

    The result knows its observation layout: ``policy.obs_names``, ``policy.uses_metar`` (True for
    OnePolicy, whose observation ends with the five destination METAR features) and ``policy.uses_noaa``
    (False when trained without GRIB). A layout that is not one of ``pipeline.gail.expert.obs_names``, or that
    disagrees with the recorded feature set, is an error naming the file. A policy saved before the feature set
    was recorded has the paper's layouts and loads as it is.
    """
    model_dir = Path(model_dir)
    pt, js = model_dir / "policy.pt", model_dir / "policy.json"
    for p in (pt, js):
        if not p.is_file():
            raise FileNotFoundError(f"policy file {p} not found (materialise the policy asset first)")
    doc = json.loads(js.read_text())
    if doc.get("format_version") != FORMAT_VERSION or doc.get("kind") != "GaussianPolicy":
        raise ValueError(f"{js}: unsupported policy format {doc.get('kind')!r} v{doc.get('format_version')!r}")
    names = tuple(doc["obs_names"])
    metar, noaa = any(n.startswith("metar_") for n in names), any(n in NOAA_FEATURES for n in names)
    if names != obs_names(metar, noaa):
        raise ValueError(f"{js}: observation layout {list(names)} is none of the known layouts "
                         f"(e.g. {list(obs_names(metar, noaa))})")
    for flag, value in (("uses_metar", metar), ("uses_noaa", noaa)):
        if flag in doc and bool(doc[flag]) != value:
            raise ValueError(f"{js}: {flag} = {doc[flag]} disagrees with its observation layout {list(names)}")
    log_std = doc["log_std"]
    policy = GaussianPolicy(tuple(doc["obs_names"]), tuple(doc["hidden_sizes"]),
                            float(log_std) if isinstance(log_std, (int, float)) else tuple(log_std))
    state = torch.load(pt, map_location="cpu", weights_only=True)
    policy.load_state_dict(state)
    policy.meta = dict(doc.get("meta", {}))
    return policy.to(device).eval()
