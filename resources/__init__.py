"""Dagster resources wrapping the outside world (data lake, settings, torch device)."""

from resources.lake import DataLakeResource, SettingsResource, TorchDeviceResource

__all__ = ["DataLakeResource", "SettingsResource", "TorchDeviceResource"]
