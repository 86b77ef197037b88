"""Policies on disk: ``policy.pt`` (a ``state_dict``, loaded with ``weights_only=True``) + ``policy.json``.

``policy.json`` holds what is needed to rebuild the network and to read it without torch: the observation
layout (``obs_names``, ``uses_metar``), hidden sizes, log std (a number when fixed, three when learned), the expert normalisation statistics, and
free-form metadata (route, Δt, preset, BC/GAIL summary). Used for ``cluster_policy``, ``one_policy`` and the
BC policies alike (docs/architecture.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from pipeline.gail.expert import ACTION_NAMES
from pipeline.gail.networks import GaussianPolicy
from pipeline.warehouse import atomic_write

FORMAT_VERSION = 1


def save_policy(policy: GaussianPolicy, model_dir: str | Path, meta: dict | None = None) -> Path:
    """Write ``model_dir/policy.pt`` and ``model_dir/policy.json`` (atomically each); returns ``model_dir``."""
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    doc = {
        "format_version": FORMAT_VERSION,
        "kind": "GaussianPolicy",
        "obs_names": list(policy.obs_names),
        "uses_metar": policy.uses_metar,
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
    return model_dir


def load_policy(model_dir: str | Path, device: str | torch.device = "cpu") -> GaussianPolicy:
    """Rebuild a saved policy on ``device`` in eval mode; ``policy.meta`` holds the saved metadata.

    The result knows its observation layout: ``policy.obs_names`` and ``policy.uses_metar`` (True for
    OnePolicy, whose observation ends with the five destination METAR features).
    """
    model_dir = Path(model_dir)
    pt, js = model_dir / "policy.pt", model_dir / "policy.json"
    for p in (pt, js):
        if not p.is_file():
            raise FileNotFoundError(f"policy file {p} not found (materialise the policy asset first)")
    doc = json.loads(js.read_text())
    if doc.get("format_version") != FORMAT_VERSION or doc.get("kind") != "GaussianPolicy":
        raise ValueError(f"{js}: unsupported policy format {doc.get('kind')!r} v{doc.get('format_version')!r}")
    log_std = doc["log_std"]
    policy = GaussianPolicy(tuple(doc["obs_names"]), tuple(doc["hidden_sizes"]),
                            float(log_std) if isinstance(log_std, (int, float)) else tuple(log_std))
    state = torch.load(pt, map_location="cpu", weights_only=True)
    policy.load_state_dict(state)
    policy.meta = dict(doc.get("meta", {}))
    return policy.to(device).eval()
