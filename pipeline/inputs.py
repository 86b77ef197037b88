"""Which weather inputs a month, a model or a run has: the GRIB block (the six NOAA/GFS features along the track)
and the METAR block (the five destination METAR features), each optional.

The paper's state (§5.1) has both. A lake with surveillance files alone still runs every stage, with the blocks
its months lack left out (never filled with stand-in values): the enriched tables of such a month have no columns
for an absent source, and the month's record (``YYYY-MM.inputs.json`` beside its ``enriched_trajectories`` table)
says which source was absent and why. The model stages read several months at once and use the blocks present in
every one of them (``common_inputs``), and say which months lacked which.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.features import METAR_FEATURES, NOAA_FEATURES

GRIB, METAR = "grib", "metar"


@dataclass(frozen=True)
class InputSet:
    """The optional weather blocks present (True) or absent (False); the paper's configuration has both."""

    noaa: bool = True
    """The six NOAA/GFS features along the track (from the month's GRIB files)."""
    metar: bool = True
    """The five destination METAR features (from the METAR archives)."""

    @property
    def absent(self) -> tuple[str, ...]:
        """``grib`` / ``metar`` for each block absent."""
        return tuple(n for n, ok in ((GRIB, self.noaa), (METAR, self.metar)) if not ok)

    @property
    def complete(self) -> bool:
        return self.noaa and self.metar

    def describe(self) -> str:
        """``radar; GRIB; METAR`` or e.g. ``radar; no GRIB; no METAR``."""
        return "; ".join(["radar", "GRIB" if self.noaa else "no GRIB", "METAR" if self.metar else "no METAR"])

    def features(self) -> tuple[str, ...]:
        """The weather feature columns the enriched points carry."""
        return (NOAA_FEATURES if self.noaa else ()) + (METAR_FEATURES if self.metar else ())

    def __and__(self, other: InputSet) -> InputSet:
        return InputSet(self.noaa and other.noaa, self.metar and other.metar)

    def to_dict(self) -> dict:
        return {"noaa": self.noaa, "metar": self.metar, "absent": list(self.absent), "inputs": self.describe()}

    @classmethod
    def of_columns(cls, columns) -> InputSet:
        """The blocks whose every column is in ``columns`` (an enriched table's)."""
        cols = set(columns)
        return cls(noaa=all(c in cols for c in NOAA_FEATURES), metar=all(c in cols for c in METAR_FEATURES))


@dataclass(frozen=True)
class MonthInputs:
    """One month's record: the blocks present and, for each absent one, why."""

    month: str
    inputs: InputSet
    why_absent: dict[str, str] = field(default_factory=dict)
    """``grib`` / ``metar`` → why the source is absent for the month (no files, or no report valid in it)."""

    def to_dict(self) -> dict:
        return {"month": self.month, **self.inputs.to_dict(), "why_absent": dict(self.why_absent)}

    @classmethod
    def from_dict(cls, doc: dict, where: str = "") -> MonthInputs:
        try:
            return cls(str(doc["month"]), InputSet(bool(doc["noaa"]), bool(doc["metar"])),
                       {str(k): str(v) for k, v in (doc.get("why_absent") or {}).items()})
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{where}: not a month's inputs record ({exc})") from None


def month_inputs_path(wh, month: str):
    from pipeline.warehouse import ENRICHED_TRAJECTORIES

    return wh.path(ENRICHED_TRAJECTORIES, f"{month}.inputs", "json")


def write_month_inputs(wh, record: MonthInputs):
    from pipeline.warehouse import write_json

    return write_json(month_inputs_path(wh, record.month), record.to_dict())


def read_month_inputs(wh, month: str) -> MonthInputs:
    """The month's record; a month enriched before records were kept has none and is read off its table's
    columns (its enrichment then had every source: earlier code stopped without one)."""
    p = month_inputs_path(wh, month)
    if p.is_file():
        return MonthInputs.from_dict(json.loads(p.read_text()), str(p))
    import pyarrow.parquet as pq

    from pipeline.warehouse import ENRICHED_TRAJECTORIES

    names = pq.read_schema(wh.path(ENRICHED_TRAJECTORIES, month)).names
    return MonthInputs(month, InputSet.of_columns(names))


@dataclass(frozen=True)
class WindowInputs:
    """The blocks present in every month a model stage reads, and the months that lack each."""

    inputs: InputSet
    months: tuple[str, ...]
    lacking: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """``grib`` / ``metar`` → the months without it."""

    def notes(self) -> list[str]:
        """One line per absent block: in which months, and that the models leave it out everywhere."""
        out = []
        for block, months in self.lacking.items():
            if not months:
                continue
            name = "GRIB (the six NOAA/GFS features)" if block == GRIB else "METAR (the five destination features)"
            every = len(months) == len(self.months)
            out.append(f"no {name} in {'any month' if every else f'{len(months)} of {len(self.months)} months'}"
                       f" ({', '.join(months[:6])}{' …' if len(months) > 6 else ''}): the models use no {block.upper()}"
                       f" features{'' if every else ' (the feature set present in every month read)'}")
        return out


def common_inputs(wh, months=None) -> WindowInputs:
    """The blocks present in every enriched month of the training window (or ``months``)."""
    from pipeline.warehouse import ENRICHED_TRAJECTORIES, MissingTableError

    months = tuple(sorted(set(wh.months(ENRICHED_TRAJECTORIES) if months is None else months)))
    if not months:
        raise MissingTableError(f"{wh.lake.asset_dir(ENRICHED_TRAJECTORIES)}: no enriched month "
                                f"(materialise {ENRICHED_TRAJECTORIES} first)")
    records = [read_month_inputs(wh, m) for m in months]
    inputs = InputSet()
    for r in records:
        inputs = inputs & r.inputs
    lacking = {GRIB: tuple(r.month for r in records if not r.inputs.noaa),
               METAR: tuple(r.month for r in records if not r.inputs.metar)}
    return WindowInputs(inputs, months, {k: v for k, v in lacking.items() if v})


# ---- what a month of the lake holds -------------------------------------------------------------------------


def metar_absent(dl, month: str) -> str | None:
    """Why the month has no METAR archive at all (None: there are some; whether one holds a report of the month
    is ``metar_observations``' to say)."""
    from pipeline.landing import inventory_month

    if dl.metar_files():
        return None
    return inventory_month(dl, month, digests=False).describe_missing(dl, ("metar",))


def grib_absent(dl, month: str, source: str) -> str | None:
    """Why the month has no GRIB file of the weather source (None: it has some)."""
    from pipeline.landing import inventory_month

    if dl.weather_files(month, source):
        return None
    return inventory_month(dl, month, source, digests=False).describe_missing(dl, ("weather",))


def month_sources(dl, wh, month: str, source: str) -> MonthInputs:
    """The month's inputs as its upstream outputs hold them: GRIB when ``gfs_fields`` wrote its cube, METAR when
    ``metar_observations`` wrote its table; why each absent one is absent."""
    from pipeline.warehouse import GFS_FIELDS, METAR_OBSERVATIONS

    why = {}
    if not wh.weather_cube_path(month).is_file():
        why[GRIB] = grib_absent(dl, month, source) or f"no {GFS_FIELDS} cube for {month} (materialise {GFS_FIELDS})"
    if not wh.path(METAR_OBSERVATIONS, month).is_file():
        why[METAR] = metar_absent(dl, month) or (f"the METAR archives under {dl.metar_dir} have no report valid in "
                                                 f"{month} (or {METAR_OBSERVATIONS} was not materialised)")
    return MonthInputs(month, InputSet(noaa=GRIB not in why, metar=METAR not in why), why)
