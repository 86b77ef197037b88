"""Deployment settings read once from the environment, for ``assets/definitions.py`` only.

``DATA_ROOT`` (default ``./data``), ``PRESET`` (``paper`` | ``quick`` | ``ci``), ``TORCH_DEVICE`` (``auto``),
``SENSOR_INTERVAL_S`` (30), ``TRAINING_WINDOW_MONTHS`` (0 = all), ``FIRST_MONTH`` (first partition when the landing zone is empty, ``2016-04``),
``TRAINING_SEED`` (0; N > 0 trains an independent replicate of every policy).
Assets never read the environment; they receive resources.
"""

from __future__ import annotations

import os
from pathlib import Path

from pipeline.lake import DataLake

DEFAULT_FIRST_MONTH = "2016-04"


def data_root() -> str:
    return str(Path(os.environ.get("DATA_ROOT", "data")).expanduser().resolve())


def preset() -> str:
    return os.environ.get("PRESET", "paper")


def torch_device() -> str:
    return os.environ.get("TORCH_DEVICE", "auto")


def first_landing_month() -> str:
    """The first month with landing files, which starts the monthly partitions."""
    months = DataLake(data_root()).landing_months()
    return months[0] if months else os.environ.get("FIRST_MONTH", DEFAULT_FIRST_MONTH)


def sensor_interval_s() -> int:
    """Minimum seconds between sensor ticks (``SENSOR_INTERVAL_S``, default 30)."""
    return int(os.environ.get("SENSOR_INTERVAL_S", "30"))


def training_window_months() -> int:
    """``TRAINING_WINDOW_MONTHS``: 0 (default) = train on every month, N = the last N months."""
    return int(os.environ.get("TRAINING_WINDOW_MONTHS", "0"))


def training_seed() -> int:
    """``TRAINING_SEED``: 0 (default) = the default training seeds, N > 0 = replicate N (independent seeds)."""
    raw = os.environ.get("TRAINING_SEED", "0")
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"TRAINING_SEED must be a non-negative integer, got {raw!r}") from None
    if value < 0:
        raise ValueError(f"TRAINING_SEED must be a non-negative integer, got {raw!r}")
    return value


def training_box_margin_deg() -> float | None:
    """``TRAINING_BOX_MARGIN_DEG``: unset = the preset's training region (route box + 0.25°), 0 = the paper's box."""
    raw = os.environ.get("TRAINING_BOX_MARGIN_DEG", "").strip()
    if not raw:
        return None
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"TRAINING_BOX_MARGIN_DEG must be a number of degrees ≥ 0, got {raw!r}") from None
    if not value >= 0.0:
        raise ValueError(f"TRAINING_BOX_MARGIN_DEG must be a number of degrees ≥ 0, got {raw!r}")
    return value
