"""Dagster layer: thin assets over ``pipeline``; the single ``Definitions`` is in ``assets.definitions``."""
