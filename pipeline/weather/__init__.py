"""Weather shared by ingest, the GAIL environment and the synthetic world.

``WeatherCube`` is the per-month GFS cube (docs/architecture.md); ``isa`` maps altitude to pressure level.
Import ``grib_write`` explicitly: it is the only module here that needs eccodes.
"""

from pipeline.weather.cube import (
    ISOBARIC_FEATURES,
    NOAA_FEATURES,
    SURFACE_FEATURES,
    WeatherCoverageError,
    WeatherCube,
)
from pipeline.weather.isa import alt_m_from_pressure_hpa, pressure_hpa_from_alt_m

__all__ = [
    "ISOBARIC_FEATURES",
    "NOAA_FEATURES",
    "SURFACE_FEATURES",
    "WeatherCoverageError",
    "WeatherCube",
    "alt_m_from_pressure_hpa",
    "pressure_hpa_from_alt_m",
]
