"""International Standard Atmosphere: pressure altitude ↔ pressure level.

Surveillance altitudes are barometric (pressure) altitudes referenced to 1013.25 hPa, so the ISA maps them
exactly onto the GFS isobaric levels used for the paper's "isobaric" NOAA features (§5.1).
"""

from __future__ import annotations

import numpy as np

P0_HPA = 1013.25
T0_K = 288.15
LAPSE_K_PER_M = 0.0065
TROPOPAUSE_M = 11000.0
# Barometric exponent g0 / (R * L) for dry air.
_EXPONENT = 9.80665 / (287.05287 * LAPSE_K_PER_M)
P_TROPOPAUSE_HPA = P0_HPA * (1.0 - LAPSE_K_PER_M * TROPOPAUSE_M / T0_K) ** _EXPONENT
_SCALE_HEIGHT_STRAT_M = 287.05287 * (T0_K - LAPSE_K_PER_M * TROPOPAUSE_M) / 9.80665


def pressure_hpa_from_alt_m(alt_m):
    """Pressure (hPa) at a pressure altitude (m); troposphere and lower stratosphere. Works on numpy arrays."""
    alt_m = np.asarray(alt_m, dtype=np.float64)
    tropo = P0_HPA * np.power(np.clip(1.0 - LAPSE_K_PER_M * np.minimum(alt_m, TROPOPAUSE_M) / T0_K, 1e-9, None), _EXPONENT)
    strat = P_TROPOPAUSE_HPA * np.exp(-(alt_m - TROPOPAUSE_M) / _SCALE_HEIGHT_STRAT_M)
    return np.where(alt_m <= TROPOPAUSE_M, tropo, strat)


def alt_m_from_pressure_hpa(p_hpa):
    """Inverse of :func:`pressure_hpa_from_alt_m`."""
    p_hpa = np.asarray(p_hpa, dtype=np.float64)
    tropo = T0_K / LAPSE_K_PER_M * (1.0 - np.power(p_hpa / P0_HPA, 1.0 / _EXPONENT))
    strat = TROPOPAUSE_M - _SCALE_HEIGHT_STRAT_M * np.log(p_hpa / P_TROPOPAUSE_HPA)
    return np.where(p_hpa >= P_TROPOPAUSE_HPA, tropo, strat)


HPA_PER_INHG = 33.8639


def field_pressure_altitude_m(elevation_m, altimeter_inhg):
    """Pressure altitude (m) of a field at ``elevation_m`` whose QNH is ``altimeter_inhg``: the ISA pressure at
    that elevation in an atmosphere with QNH at sea level, read back as a pressure altitude. NaN QNH → the
    elevation."""
    qnh_hpa = np.asarray(altimeter_inhg, dtype=float) * HPA_PER_INHG
    field_hpa = qnh_hpa * pressure_hpa_from_alt_m(elevation_m) / P0_HPA
    with np.errstate(invalid="ignore"):
        alt = alt_m_from_pressure_hpa(field_hpa)
    return np.where(np.isfinite(alt), alt, np.asarray(elevation_m, dtype=float))
