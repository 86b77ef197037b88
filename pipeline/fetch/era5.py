"""ERA5 from the Copernicus Climate Data Store: the cube's variables on its levels, per day, as GRIB.

Two requests per day, one per dataset: ``reanalysis-era5-pressure-levels`` (temperature, relative humidity,
u and v wind on the plan's levels) and ``reanalysis-era5-single-levels`` (surface pressure and the
instantaneous 10 m gust), hourly, cut to the weather area (north, west, south, east). Each answer is checked
before it lands as ``era5/YYYY-MM/era5_{pl,sl}_YYYY-MM-DD.grib``: GRIB framing and one message per variable,
level and hour. The request goes through the data store's own client (``cdsapi``, ``CdsRetriever``) or any
other ``Retriever``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Protocol

from pipeline.fetch.http import FetchError
from pipeline.fetch.landing import FetchReport, discard, land, partial_path
from pipeline.fetch.plan import MonthPlan
from pipeline.ingest.grib import GribFileError, check_grib_framing
from pipeline.lake import DataLake

CDS_URL = "https://cds.climate.copernicus.eu/api"
PRESSURE_DATASET = "reanalysis-era5-pressure-levels"
SINGLE_DATASET = "reanalysis-era5-single-levels"
PRESSURE_VARIABLES = ("temperature", "relative_humidity", "u_component_of_wind", "v_component_of_wind")
"""ERA5's names for the cube's isobaric ``t r u v``."""
SINGLE_VARIABLES = ("surface_pressure", "instantaneous_10m_wind_gust")
"""ERA5's names for the cube's surface ``sp gust`` (the instantaneous gust, like GFS's surface GUST)."""
HOURS = tuple(f"{h:02d}:00" for h in range(24))


@dataclass(frozen=True)
class Era5Request:
    dataset: str
    request: dict
    file_name: str
    expected_messages: int
    """One GRIB message per variable, level and hour."""


def era5_requests(plan: MonthPlan, day: datetime) -> list[Era5Request]:
    """The day's two requests (pressure levels, single levels)."""
    b = plan.weather_box
    common = {"product_type": ["reanalysis"], "year": [f"{day:%Y}"], "month": [f"{day:%m}"], "day": [f"{day:%d}"],
              "time": list(HOURS), "data_format": "grib", "download_format": "unarchived",
              "area": [b.lat_max, b.lon_min, b.lat_min, b.lon_max]}
    levels = [str(lev) for lev in plan.levels_hpa]
    return [
        Era5Request(PRESSURE_DATASET, {**common, "variable": list(PRESSURE_VARIABLES), "pressure_level": levels},
                    f"era5_pl_{day:%Y-%m-%d}.grib", len(PRESSURE_VARIABLES) * len(levels) * len(HOURS)),
        Era5Request(SINGLE_DATASET, {**common, "variable": list(SINGLE_VARIABLES)},
                    f"era5_sl_{day:%Y-%m-%d}.grib", len(SINGLE_VARIABLES) * len(HOURS)),
    ]


class Retriever(Protocol):
    def retrieve(self, dataset: str, request: dict, target: Path) -> None:
        """Write the data store's answer to ``request`` into ``target``."""


@dataclass
class CdsRetriever:
    """The Climate Data Store through ``cdsapi`` (a CDS account; its API key; the ERA5 licences accepted on the
    data store's web site). The key is handed to the client only, never printed."""

    key: str = field(repr=False)
    url: str = CDS_URL

    def retrieve(self, dataset: str, request: dict, target: Path) -> None:
        try:
            import cdsapi
        except ImportError:
            raise FetchError("the ERA5 fetch needs the CDS client: pip install 'trajimitation[fetch]'") from None
        # The client logs its settings, key included, at debug level: those messages are dropped here.
        client = cdsapi.Client(url=self.url, key=self.key, quiet=True, progress=False,
                               debug_callback=lambda *args, **kwargs: None)
        client.retrieve(dataset, request, str(target))


def check_era5_file(path: Path, req: Era5Request, where: str) -> int:
    try:
        n = check_grib_framing(path)
    except GribFileError as exc:
        raise FetchError(f"{where}: the answer is not valid GRIB: {exc}") from None
    if n != req.expected_messages:
        raise FetchError(f"{where}: {n} GRIB messages, expected {req.expected_messages} "
                         f"(one per variable, level and hour)")
    return n


def fetch_era5_month(lake: DataLake, plan: MonthPlan, retriever: Retriever,
                     on_progress: Callable[[dict], None] | None = None) -> FetchReport:
    """Land ``era5/YYYY-MM/era5_{pl,sl}_YYYY-MM-DD.grib`` for every day of the month."""
    progress = on_progress or (lambda d: None)
    report = FetchReport("era5", plan.month)
    folder = lake.landing / "era5" / plan.month
    for day in plan.days():
        for req in era5_requests(plan, day):
            final = folder / req.file_name
            if final.exists():
                report.already_landed.append(str(final.relative_to(lake.landing)))
                continue
            part = partial_path(lake, final)
            discard(part)
            part.parent.mkdir(parents=True, exist_ok=True)
            where = f"CDS {req.dataset} {day:%Y-%m-%d}"
            try:
                try:
                    retriever.retrieve(req.dataset, req.request, part)
                except FetchError:
                    raise
                except Exception as exc:  # the client's own errors (HTTP, processing, download size)
                    raise FetchError(f"{where}: the data store's client failed: {type(exc).__name__}: {exc}") from exc
                if not part.is_file():
                    raise FetchError(f"{where}: the data store's client wrote no file")
                n = check_era5_file(part, req, where)
            except BaseException:
                discard(part)
                raise
            land(part, final)
            report.add_landed(lake, final)
            progress({"source": "era5", "landed": final.name, "messages": n})
    return report
