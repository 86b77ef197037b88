"""Airport coordinates from the maintained `airportsdata` database (never typed in by hand)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pipeline.geo import FT_TO_M


class UnknownAirportError(KeyError):
    """An ICAO code that the airport database does not know."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else "unknown airport"


@dataclass(frozen=True)
class Airport:
    icao: str
    name: str
    lat_deg: float
    lon_deg: float
    elevation_m: float


@lru_cache(maxsize=1)
def _database() -> dict:
    import airportsdata

    return airportsdata.load("ICAO")


def airport(icao: str) -> Airport:
    """Look up an airport by its 4-letter ICAO code (case-insensitive)."""
    code = str(icao).strip().upper()
    rec = _database().get(code)
    if rec is None:
        raise UnknownAirportError(f"unknown ICAO airport code {icao!r} (not in the airportsdata database)")
    return Airport(
        icao=code,
        name=rec["name"],
        lat_deg=float(rec["lat"]),
        lon_deg=float(rec["lon"]),
        elevation_m=float(rec["elevation"]) * FT_TO_M,
    )


def airports_near(ap: Airport, radius_m: float) -> list[Airport]:
    """Every other aerodrome of the database within ``radius_m`` of ``ap``'s reference point."""
    from pipeline.geo import haversine_m

    db = _database()
    codes = [c for c in db if c != ap.icao]
    lat = np.array([db[c]["lat"] for c in codes], dtype=np.float64)
    lon = np.array([db[c]["lon"] for c in codes], dtype=np.float64)
    near = np.flatnonzero(haversine_m(lon, lat, ap.lon_deg, ap.lat_deg) <= radius_m)
    return [airport(codes[i]) for i in near]
