"""Route configuration (`DATA_ROOT/routes.yaml`): which origin–destination pairs the pipeline models.

The defaults are the paper's (§5.1): LEBL→LEMD, the rollout bounding box with corners
(-3.7038, 41.4) and (2.9504, 39.9864), an arrival radius of 5 km and Δt = 5 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from pipeline.airports import Airport, UnknownAirportError, airport

PAPER_BBOX = dict(lon_min=-3.7038, lon_max=2.9504, lat_min=39.9864, lat_max=41.4)

REGION_MARGIN_DEG = 0.25
"""Default margin (degrees) around the route's box of the region in which training episodes go on
(``GailConfig.box_margin_deg``); each policy records its own, and the evaluation and ``pipeline.predict`` roll
it out in that region (``pipeline.predict.policies``). Real northbound LEBL departures cross the paper's
41.4 N edge (the SID fix SLL lies at 41.52 N): with no margin, the expert's own states there end an episode
with the box-exit penalty. 0 gives the paper's box; docs/decisions.md records the measured effect."""


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class BoundingBox:
    """Rollout bounding box in degrees (paper §5.1, the red dots of Figure 1)."""

    lon_min: float
    lon_max: float
    lat_min: float
    lat_max: float

    def __post_init__(self) -> None:
        if not (self.lon_min < self.lon_max and self.lat_min < self.lat_max):
            raise ValueError(f"empty bounding box {self}")

    def contains(self, lon_deg, lat_deg):
        """Element-wise test (works on floats, numpy arrays and torch tensors)."""
        return (lon_deg >= self.lon_min) & (lon_deg <= self.lon_max) & (lat_deg >= self.lat_min) & (
            lat_deg <= self.lat_max
        )

    def padded(self, margin_deg: float) -> BoundingBox:
        return BoundingBox(
            self.lon_min - margin_deg, self.lon_max + margin_deg, self.lat_min - margin_deg, self.lat_max + margin_deg
        )


@dataclass(frozen=True)
class RouteConfig:
    """One origin–destination pair to model."""

    name: str
    """Route identifier, e.g. ``LEBL-LEMD``; prefixes cluster keys (no commas)."""
    origin: Airport | None
    """Departure airport, or None for "any": every arrival into the destination that crosses the box."""
    destination: Airport
    bbox: BoundingBox = field(default_factory=lambda: BoundingBox(**PAPER_BBOX))
    arrival_radius_m: float = 5000.0
    """Episodes and flights end within this distance of the destination (paper: 5 km)."""
    dt_s: float = 5.0
    """Resampling and policy time step (paper: 5 s)."""
    origin_radius_m: float = 30000.0
    """A complete flight's first airborne point lies within this distance of the origin."""

    @property
    def origin_icao(self) -> str:
        return self.origin.icao if self.origin is not None else "any"


def default_routes_yaml() -> str:
    """The paper's single route, as written into a fresh data lake."""
    b = PAPER_BBOX
    return (
        "# Origin–destination pairs to model (paper §5.1: Barcelona LEBL -> Madrid LEMD).\n"
        "# origin may be 'any': all arrivals into the destination that cross the bounding box.\n"
        "routes:\n"
        "  - name: LEBL-LEMD\n"
        "    origin: LEBL\n"
        "    destination: LEMD\n"
        f"    bbox: {{lon_min: {b['lon_min']}, lon_max: {b['lon_max']}, lat_min: {b['lat_min']}, lat_max: {b['lat_max']}}}\n"
        "    arrival_radius_km: 5.0\n"
        "    dt_s: 5.0\n"
        "    origin_radius_km: 30.0\n"
    )


_ALLOWED_KEYS = {"name", "origin", "destination", "bbox", "arrival_radius_km", "dt_s", "origin_radius_km"}


def _parse_route(path: Path, i: int, raw: object) -> RouteConfig:
    where = f"{path}: routes[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(raw).__name__}")
    unknown = set(raw) - _ALLOWED_KEYS
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(_ALLOWED_KEYS)}")
    for key in ("origin", "destination"):
        if key not in raw:
            raise ConfigError(f"{where}: missing required key {key!r}")
    try:
        origin = None if str(raw["origin"]).strip().lower() == "any" else airport(raw["origin"])
        destination = airport(raw["destination"])
    except UnknownAirportError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    name = str(raw.get("name") or f"{raw['origin']}-{raw['destination']}").upper()
    if "," in name or "/" in name or " " in name:
        raise ConfigError(f"{where}: route name {name!r} must not contain commas, slashes or spaces")
    try:
        bbox = BoundingBox(**{k: float(v) for k, v in (raw.get("bbox") or PAPER_BBOX).items()})
        arrival_radius_m = float(raw.get("arrival_radius_km", 5.0)) * 1000.0
        dt_s = float(raw.get("dt_s", 5.0))
        origin_radius_m = float(raw.get("origin_radius_km", 30.0)) * 1000.0
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    if dt_s <= 0 or arrival_radius_m <= 0 or origin_radius_m <= 0:
        raise ConfigError(f"{where}: dt_s, arrival_radius_km and origin_radius_km must be positive")
    return RouteConfig(name, origin, destination, bbox, arrival_radius_m, dt_s, origin_radius_m)


def load_routes(path: str | Path) -> list[RouteConfig]:
    """Read and validate ``routes.yaml``; raise ConfigError naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: routes file not found (write one, or run the synthetic world generator)")
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read routes file: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("routes"), list) or not doc["routes"]:
        raise ConfigError(f"{path}: expected a top-level 'routes:' list with at least one route")
    routes = [_parse_route(path, i, r) for i, r in enumerate(doc["routes"])]
    names = [r.name for r in routes]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: duplicate route names {names}")
    return routes


def route_by_name(routes: list[RouteConfig], name: str) -> RouteConfig:
    for r in routes:
        if r.name == name:
            return r
    raise ConfigError(f"unknown route {name!r}; configured routes: {[r.name for r in routes]}")
