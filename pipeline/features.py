"""The feature names of the paper's enrichment (§5.1), named once for every stage.

Six NOAA/GFS features at each trajectory point and five METAR features of the destination at arrival
(the state of OnePolicy and the input of the cluster classifier, §4.2).
"""

from __future__ import annotations

from pipeline.weather.cube import ISOBARIC_FEATURES, NOAA_FEATURES, SURFACE_FEATURES

METAR_FEATURES: tuple[str, ...] = (
    "metar_wind_dir_deg",
    "metar_wind_speed_kt",
    "metar_altimeter_inhg",
    "metar_visibility_mi",
    "metar_gust_kt",
)
"""Paper §5.1: wind direction (°; VRB → 0), wind speed (kt), altimeter (inHg), visibility (statute miles;
CAVOK/9999 → 6.21) and gust (kt; none → 0), in this order."""

POSITION_FEATURES: tuple[str, ...] = ("lon_deg", "lat_deg", "alt_m")
"""A trajectory point's position: what the nDTW compares (paper §4.1) and what the policy moves (§3)."""

__all__ = ["ISOBARIC_FEATURES", "METAR_FEATURES", "NOAA_FEATURES", "POSITION_FEATURES", "SURFACE_FEATURES"]
