"""The one preset registry: ``paper`` (the paper's parameters), ``quick`` and ``ci`` for every stage.

Each stage's frozen config module holds a ``PRESETS`` dict with one entry per name in ``PRESET_NAMES`` and
builds from it with :func:`from_registry`; :func:`load_preset` gives all stages' configs of one preset at once.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

PRESET_NAMES: tuple[str, ...] = ("paper", "quick", "ci")
"""``paper``: the paper's values (§5.1); ``quick``: minutes on a CPU; ``ci``: tiny worlds and models, seconds."""


class PresetError(ValueError):
    """An unknown preset name, or a registry that does not define every preset."""


def check_preset(name: str) -> str:
    if name not in PRESET_NAMES:
        raise PresetError(f"unknown preset {name!r}; choose one of {PRESET_NAMES}")
    return name


def from_registry(registry: dict, name: str, **overrides):
    """The registry's config for preset ``name`` with ``overrides`` (field → value) applied."""
    check_preset(name)
    if set(registry) != set(PRESET_NAMES):
        raise PresetError(f"preset registry defines {sorted(registry)}, expected {sorted(PRESET_NAMES)}")
    return dataclasses.replace(registry[name], **overrides)


@dataclass(frozen=True)
class Preset:
    """Every stage's config for one preset name."""

    name: str
    ingest: object
    cluster: object
    gail: object
    evaluation: object


def load_preset(name: str, *, configuration: str = "paper", gail_overrides: dict | None = None) -> Preset:
    """All stages' configs of preset ``name``; ``configuration`` is the training configuration
    (``pipeline.gail.config.CONFIGURATIONS``: ``paper`` or ``learned_std``); ``gail_overrides`` are run options such
    as the training region."""
    from pipeline.cluster.config import ClusterConfig
    from pipeline.evaluate.config import EvaluationConfig
    from pipeline.gail.config import GailConfig
    from pipeline.ingest.config import IngestConfig

    check_preset(name)
    return Preset(name, IngestConfig.from_preset(name), ClusterConfig.from_preset(name),
                  GailConfig.from_preset(name, configuration, **(gail_overrides or {})), EvaluationConfig.from_preset(name))
