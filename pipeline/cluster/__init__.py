"""Clustering stage (paper §4.1–4.2): stable train/test split, nDTW distances, Ward clustering with
silhouette-chosen K, and the METAR random-forest classifier of a future flight's cluster."""

from .config import METAR_FEATURES, ClusterConfig

__all__ = ["METAR_FEATURES", "ClusterConfig"]
