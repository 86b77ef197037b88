"""The data lake, the preset and the torch device, chosen once in ``assets/definitions.py``."""

from __future__ import annotations

import dagster as dg

from pipeline.config import RouteConfig, load_routes
from pipeline.gail.config import GailConfig
from pipeline.lake import DataLake

PRESETS = ("paper", "quick", "ci")


class DataLakeResource(dg.ConfigurableResource):
    """``DATA_ROOT``: landing zone (read-only), routes.yaml and warehouse (docs/architecture.md)."""

    root: str
    training_window_months: int = 0
    """0 = model stages read every month; N = only the last N months (``TRAINING_WINDOW_MONTHS``)."""

    def lake(self) -> DataLake:
        lake = DataLake(self.root, self.training_window_months)
        lake.ensure_root()
        return lake

    def routes(self) -> list[RouteConfig]:
        return load_routes(self.lake().routes_path)


class SettingsResource(dg.ConfigurableResource):
    """Run-wide settings: the algorithm preset (``paper`` full run, ``quick``, ``ci`` tiny)."""

    preset: str = "paper"
    training_seed: int = 0
    """Training replicate (``TRAINING_SEED``): 0 = the default seeds; N > 0 = an independent seed per policy."""

    training_box_margin_deg: float | None = None
    """Training region margin in degrees (``TRAINING_BOX_MARGIN_DEG``; None = the preset's,
    ``pipeline.config.REGION_MARGIN_DEG``; 0 = the paper's box)."""

    def checked_preset(self) -> str:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown PRESET {self.preset!r}; choose one of {PRESETS}")
        return self.preset

    def gail_config(self) -> GailConfig:
        """The preset's BC + GAIL configuration with this run's overrides."""
        overrides = {} if self.training_box_margin_deg is None else {"box_margin_deg": self.training_box_margin_deg}
        return GailConfig.from_preset(self.checked_preset(), **overrides)


class TorchDeviceResource(dg.ConfigurableResource):
    """Where torch training runs: ``auto`` picks CUDA when present, else CPU."""

    device: str = "auto"

    def torch_device(self) -> str:
        if self.device != "auto":
            return self.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
