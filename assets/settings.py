"""The deployment's environment, read once, here and nowhere else (the wiring of ``assets/definitions.py``).

| variable | default | meaning |
|---|---|---|
| ``DATA_ROOT`` | ``./data`` | the data lake |
| ``PRESET`` | ``paper`` | ``pipeline.presets.PRESET_NAMES`` |
| ``TORCH_DEVICE`` | ``auto`` | ``cuda`` when present, else ``cpu`` |
| ``SENSOR_INTERVAL_S`` | 30 | minimum seconds between sensor ticks |
| ``TRAINING_WINDOW_MONTHS`` | 0 | months the model stages read (0 = all) |
| ``FIRST_MONTH`` | ``2016-04`` | first monthly partition when the landing zone is empty |
| ``TRAINING_SEED`` | 0 | N > 0 trains an independent replicate of every policy |
| ``TRAINING_BOX_MARGIN_DEG`` | (preset) | training region: route box + this margin; 0 = the paper's box |
| ``WEATHER_SOURCE`` | (preset) | ``gfs`` or ``era5`` |
| ``TRAINING_CONFIGURATION`` | ``paper`` | ``paper`` (the paper's fixed σ) or ``learned_std`` (learned σ) |
| ``TRAINING_MATMUL_DTYPE`` | (preset) | GAIL's matrix products: ``float32``, ``bfloat16`` or ``auto`` |
| ``TRAINING_STOPPING`` | (preset) | ``fixed`` (the paper's budget) or ``held_out`` (stop on the calibration flights) |
| ``TRAINING_POLICY_AVERAGE`` | (preset) | 0: keep TRPO's iterate; in (0, 1): keep a moving average of its weights |

Assets never read the environment; they receive resources built from :data:`ENVIRONMENT`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from pipeline.gail.config import CONFIGURATIONS, MATMUL_DTYPES, STOPPING_RULES
from pipeline.lake import WEATHER_SOURCES, DataLake
from pipeline.presets import check_preset

DEFAULT_FIRST_MONTH = "2016-04"


class SettingsError(ValueError):
    """An environment variable with an unusable value; the message names it."""


def _int(env: Mapping[str, str], name: str, default: int, minimum: int = 0) -> int:
    raw = env.get(name, str(default)).strip()
    try:
        value = int(raw)
    except ValueError:
        raise SettingsError(f"{name} must be an integer ≥ {minimum}, got {raw!r}") from None
    if value < minimum:
        raise SettingsError(f"{name} must be an integer ≥ {minimum}, got {raw!r}")
    return value


def _margin(env: Mapping[str, str]) -> float | None:
    raw = env.get("TRAINING_BOX_MARGIN_DEG", "").strip()
    if not raw:
        return None
    try:
        value = float(raw)
    except ValueError:
        raise SettingsError(f"TRAINING_BOX_MARGIN_DEG must be a number of degrees ≥ 0, got {raw!r}") from None
    if not value >= 0.0:
        raise SettingsError(f"TRAINING_BOX_MARGIN_DEG must be a number of degrees ≥ 0, got {raw!r}")
    return value


def _policy_average(env: Mapping[str, str]) -> float | None:
    raw = env.get("TRAINING_POLICY_AVERAGE", "").strip()
    if not raw:
        return None
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value < 1.0:
        raise SettingsError(f"TRAINING_POLICY_AVERAGE must be a number in [0, 1), got {raw!r}")
    return value


@dataclass(frozen=True)
class Environment:
    data_root: str
    preset: str
    torch_device: str
    first_month: str
    """The first month with landing files (or ``FIRST_MONTH``): the start of the monthly partitions."""
    sensor_interval_s: int
    training_window_months: int
    training_seed: int
    training_box_margin_deg: float | None
    weather_source: str | None
    training_configuration: str = "paper"
    training_matmul_dtype: str | None = None
    training_stopping: str | None = None
    training_policy_average: float | None = None

    @classmethod
    def read(cls, env: Mapping[str, str] | None = None) -> Environment:
        env = os.environ if env is None else env
        data_root = str(Path(env.get("DATA_ROOT", "data")).expanduser().resolve())
        try:
            preset = check_preset(env.get("PRESET", "paper"))
        except ValueError as exc:
            raise SettingsError(f"PRESET: {exc}") from None
        months = DataLake(data_root).landing_months()
        weather = env.get("WEATHER_SOURCE", "").strip() or None
        if weather is not None and weather not in WEATHER_SOURCES:
            raise SettingsError(f"WEATHER_SOURCE must be one of {WEATHER_SOURCES}, got {weather!r}")
        configuration = env.get("TRAINING_CONFIGURATION", "").strip() or "paper"
        if configuration not in CONFIGURATIONS:
            raise SettingsError(f"TRAINING_CONFIGURATION must be one of {tuple(CONFIGURATIONS)}, got {configuration!r}")
        matmul = env.get("TRAINING_MATMUL_DTYPE", "").strip() or None
        if matmul is not None and matmul not in MATMUL_DTYPES:
            raise SettingsError(f"TRAINING_MATMUL_DTYPE must be one of {MATMUL_DTYPES}, got {matmul!r}")
        stopping = env.get("TRAINING_STOPPING", "").strip() or None
        if stopping is not None and stopping not in STOPPING_RULES:
            raise SettingsError(f"TRAINING_STOPPING must be one of {STOPPING_RULES}, got {stopping!r}")
        return cls(
            data_root=data_root,
            preset=preset,
            torch_device=env.get("TORCH_DEVICE", "auto"),
            first_month=months[0] if months else env.get("FIRST_MONTH", DEFAULT_FIRST_MONTH),
            sensor_interval_s=_int(env, "SENSOR_INTERVAL_S", 30, minimum=1),
            training_window_months=_int(env, "TRAINING_WINDOW_MONTHS", 0),
            training_seed=_int(env, "TRAINING_SEED", 0),
            training_box_margin_deg=_margin(env),
            weather_source=weather,
            training_configuration=configuration,
            training_matmul_dtype=matmul,
            training_stopping=stopping,
            training_policy_average=_policy_average(env),
        )


def credential(name: str):
    """``dg.EnvVar(name)`` when the variable is set, else None: an unset variable behind an ``EnvVar`` would fail
    every run that merely initialises the resource, including fetches that need no account. Only the presence
    of the variable is looked at here, never its value (Dagster reads it when a run needs it)."""
    import dagster as dg

    return dg.EnvVar(name) if os.environ.get(name) else None


ENVIRONMENT = Environment.read()
"""Read when the definitions are loaded (``dagster dev``, ``dagster job execute``, the daemon)."""
