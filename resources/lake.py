"""The data lake, the preset and the torch device, chosen once in ``assets/definitions.py``."""

from __future__ import annotations

import dagster as dg

from pipeline.config import RouteConfig, load_routes
from pipeline.lake import DataLake
from pipeline.presets import Preset, check_preset, load_preset
from pipeline.warehouse import Warehouse


class DataLakeResource(dg.ConfigurableResource):
    """``DATA_ROOT``: landing zone (read-only), routes.yaml and warehouse (docs/architecture.md)."""

    root: str
    training_window_months: int = 0
    """0 = model stages read every month; N = only the last N months (``TRAINING_WINDOW_MONTHS``)."""

    def lake(self) -> DataLake:
        lake = DataLake(self.root, self.training_window_months)
        lake.ensure_root()
        return lake

    def warehouse(self) -> Warehouse:
        return Warehouse(self.lake())

    def routes(self) -> list[RouteConfig]:
        return load_routes(self.lake().routes_path)


class SettingsResource(dg.ConfigurableResource):
    """Run-wide settings: the algorithm preset (``pipeline.presets``) and this run's training options."""

    preset: str = "paper"
    training_seed: int = 0
    """Training replicate (``TRAINING_SEED``): 0 = the default seeds; N > 0 = an independent seed per policy."""

    training_box_margin_deg: float | None = None
    """Training region margin in degrees (``TRAINING_BOX_MARGIN_DEG``; None = the preset's; 0 = the paper's box).
    Each policy records it; the evaluation and ``pipeline.predict`` roll out in the region it was trained in."""

    weather_source: str | None = None
    """``gfs`` or ``era5`` (``WEATHER_SOURCE``; None = the preset's ``IngestConfig.weather_source``)."""

    training_configuration: str = "paper"
    """``paper`` (the paper's fixed σ) or ``learned_std`` (learned σ): ``pipeline.gail.config.CONFIGURATIONS``
    (``TRAINING_CONFIGURATION``). Each policy records it."""

    training_matmul_dtype: str | None = None
    """Precision of GAIL's matrix products (``TRAINING_MATMUL_DTYPE``: ``float32``, ``bfloat16`` or ``auto``;
    None = the preset's ``GailConfig.matmul_dtype``). Each policy records it."""

    training_stopping: str | None = None
    """When training stops (``TRAINING_STOPPING``: ``fixed``, the paper's budget, or ``held_out``, the stopping
    rule on the calibration flights with warm starts; None = the preset's ``GailConfig.stopping``)."""

    training_policy_average: float | None = None
    """``GailConfig.policy_average`` (``TRAINING_POLICY_AVERAGE``: 0 keeps TRPO's iterate, a weight in (0, 1) a
    moving average of its weights; None = the preset's). Each policy records it."""

    def checked_preset(self) -> str:
        return check_preset(self.preset)

    def configs(self) -> Preset:
        """Every stage's config of the preset, with this run's overrides."""
        gail = {} if self.training_box_margin_deg is None else {"box_margin_deg": self.training_box_margin_deg}
        if self.training_matmul_dtype is not None:
            gail["matmul_dtype"] = self.training_matmul_dtype
        if self.training_stopping is not None:
            gail["stopping"] = self.training_stopping
        if self.training_policy_average is not None:
            gail["policy_average"] = self.training_policy_average
        p = load_preset(self.checked_preset(), configuration=self.training_configuration, gail_overrides=gail)
        if self.weather_source is not None:
            from dataclasses import replace

            p = replace(p, ingest=replace(p.ingest, weather_source=self.weather_source))
        return p

    def ingest_config(self):
        return self.configs().ingest

    def cluster_config(self):
        return self.configs().cluster

    def gail_config(self):
        return self.configs().gail

    def evaluation_config(self):
        return self.configs().evaluation


class TorchDeviceResource(dg.ConfigurableResource):
    """Where torch training runs: ``auto`` picks CUDA when present, else CPU."""

    device: str = "auto"

    def torch_device(self) -> str:
        if self.device != "auto":
            return self.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
