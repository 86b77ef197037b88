"""NOAA GFS: only the fields the weather cube uses, cut out of each GRIB2 file by byte ranges.

Every GFS file has an inventory (``.idx`` on NOAA's cloud buckets, ``.inv`` on NCEI), one line per GRIB
message: ``N:offset:d=YYYYMMDDHH:VAR:LEVEL:FCST:``. A message runs from its offset to the next line's offset
(the last one to the end of the file), so the wanted messages are fetched with HTTP ``Range`` requests and
concatenated into a valid, smaller GRIB2 file. An inventory that does not describe the file (offsets past its
end, another cycle or step, a message at an offset that is not the one listed) is refused.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pipeline.fetch.http import FetchError, HttpClient, HttpStatusError
from pipeline.fetch.landing import FetchReport, discard, land, partial_path
from pipeline.fetch.plan import GfsFile, MonthPlan
from pipeline.ingest.grib import GribFileError, check_grib_framing
from pipeline.lake import DataLake
from pipeline.weather.grib_write import ISOBARIC_CODES, SURFACE_CODES, gfs_archive_name


class IndexMismatchError(FetchError):
    """A GRIB inventory that does not match its GRIB file; the message names both and what differs."""


@dataclass(frozen=True)
class GfsSource:
    """Where a GFS archive keeps its files: ``base_url/path`` with ``{ymd} {hh} {fff} {ym}`` filled in."""

    name: str
    base_url: str
    path: str
    index_suffix: str

    def url(self, f: GfsFile) -> str:
        ref = f.reference_time
        return f"{self.base_url.rstrip('/')}/" + self.path.format(
            ymd=f"{ref:%Y%m%d}", ym=f"{ref:%Y%m}", hh=f"{ref:%H}", fff=f"{f.step_h:03d}")


GFS_SOURCES = {
    # NOAA's Open Data bucket of the operational 0.25° GFS (cycles from early 2021 on).
    "aws": GfsSource("aws", "https://noaa-gfs-bdp-pds.s3.amazonaws.com",
                     "gfs.{ymd}/{hh}/atmos/gfs.t{hh}z.pgrb2.0p25.f{fff}", ".idx"),
    # NCEI's historical 0.5° forecast archive (older months, e.g. the paper's April 2016).
    "ncei": GfsSource("ncei", "https://www.ncei.noaa.gov/data/global-forecast-system/access/historical/forecast/"
                      "grid-004-0.5-degree", "{ym}/{ymd}/gfs_4_{ymd}_{hh}00_{fff}.grb2", ".inv"),
}

AWS_FIRST_MONTH = "2021-03"
"""From this month on the cloud bucket holds every cycle; earlier months come from NCEI's archive."""


def gfs_source_for_month(month: str) -> GfsSource:
    """``auto``: NCEI's historical archive before ``AWS_FIRST_MONTH``, NOAA's cloud bucket from then on."""
    return GFS_SOURCES["aws" if month >= AWS_FIRST_MONTH else "ncei"]


_NOAA_NAMES = {"t": "TMP", "r": "RH", "u": "UGRD", "v": "VGRD", "sp": "PRES", "gust": "GUST"}


@dataclass(frozen=True)
class GfsField:
    """One wanted message: NOAA's inventory name and level, and the GRIB2 codes that identify it."""

    var: str
    level: str
    codes: tuple[int, int, int]
    """(discipline, parameter category, parameter number)."""
    surface_type: int
    """GRIB2 type of first fixed surface: 1 = ground, 100 = isobaric."""
    level_pa: float | None


def wanted_fields(levels_hpa: tuple[int, ...]) -> list[GfsField]:
    """Isobaric ``t r u v`` on every level and surface ``sp gust`` (``pipeline.ingest.grib``'s variables)."""
    out = [GfsField(_NOAA_NAMES[n], f"{lev} mb", ISOBARIC_CODES[n], 100, lev * 100.0)
           for n in ("t", "r", "u", "v") for lev in levels_hpa]
    out += [GfsField(_NOAA_NAMES[n], "surface", SURFACE_CODES[n], 1, None) for n in ("sp", "gust")]
    return out


@dataclass(frozen=True)
class IdxEntry:
    number: int
    offset: int
    date: str
    var: str
    level: str
    forecast: str


def parse_idx(text: str, where: str) -> list[IdxEntry]:
    """Parse a NOAA inventory; a malformed line is an error naming it."""
    entries = []
    for ln_no, ln in enumerate(text.splitlines(), start=1):
        if not ln.strip():
            continue
        parts = ln.split(":")
        if len(parts) < 6 or not parts[0].isdigit() or not parts[1].isdigit() or not parts[2].startswith("d="):
            raise IndexMismatchError(f"{where}: line {ln_no} is not an inventory line "
                                     f"(N:offset:d=YYYYMMDDHH:VAR:LEVEL:FCST:): {ln[:80]!r}")
        entries.append(IdxEntry(int(parts[0]), int(parts[1]), parts[2][2:], parts[3], parts[4], parts[5]))
    if not entries:
        raise IndexMismatchError(f"{where}: empty inventory")
    offsets = [e.offset for e in entries]
    if offsets[0] != 0 or any(b <= a for a, b in zip(offsets, offsets[1:], strict=False)):
        raise IndexMismatchError(f"{where}: offsets do not start at 0 and increase ({offsets[:5]}…)")
    return entries


def _forecast_hours(text: str) -> int | None:
    if text == "anl":
        return 0
    m = re.fullmatch(r"(\d+) hour fcst", text)
    return int(m.group(1)) if m else None


def select_messages(entries: list[IdxEntry], fields: list[GfsField], f: GfsFile, size_bytes: int,
                    where: str) -> list[tuple[GfsField, int, int]]:
    """(field, first byte, last byte) of every wanted message, in file order; refuse a mismatched inventory."""
    want_date = f"{f.reference_time:%Y%m%d%H}"
    if entries[-1].offset >= size_bytes:
        raise IndexMismatchError(f"{where}: message {entries[-1].number} at byte {entries[-1].offset} lies beyond "
                                 f"the GRIB file's {size_bytes} bytes: the inventory belongs to another file")
    out = []
    for fld in fields:
        hits = [i for i, e in enumerate(entries) if e.var == fld.var and e.level == fld.level]
        if not hits:
            raise IndexMismatchError(f"{where}: no {fld.var}:{fld.level} message in the inventory")
        if len(hits) > 1:
            raise IndexMismatchError(f"{where}: {fld.var}:{fld.level} listed {len(hits)} times (messages "
                                     f"{[entries[i].number for i in hits]}); cannot tell which one")
        i = hits[0]
        e = entries[i]
        if e.date != want_date or _forecast_hours(e.forecast) != f.step_h:
            raise IndexMismatchError(f"{where}: {e.var}:{e.level} is d={e.date} {e.forecast!r}, expected "
                                     f"d={want_date} step {f.step_h} h: the inventory belongs to another file")
        end = entries[i + 1].offset - 1 if i + 1 < len(entries) else size_bytes - 1
        out.append((fld, e.offset, end))
    return sorted(out, key=lambda x: x[1])


def _signed(b: bytes) -> int:
    """GRIB2 sign-and-magnitude integer (the top bit is the sign)."""
    v = int.from_bytes(b, "big")
    top = 1 << (8 * len(b) - 1)
    return -(v & (top - 1)) if v & top else v


def check_message(buf: bytes, fld: GfsField, step_h: int, where: str) -> None:
    """The bytes fetched for ``fld`` are exactly one GRIB2 message holding that field at that step."""
    if len(buf) < 16 or buf[:4] != b"GRIB" or buf[7] != 2:
        raise IndexMismatchError(f"{where}: no GRIB2 message at the offset listed for {fld.var}:{fld.level} "
                                 f"(got {buf[:8]!r})")
    length = int.from_bytes(buf[8:16], "big")
    if length != len(buf) or buf[-4:] != b"7777":
        raise IndexMismatchError(f"{where}: the message listed for {fld.var}:{fld.level} is {length} bytes long, "
                                 f"but the inventory gives it {len(buf)} bytes")
    pos, sec4 = 16, None
    while pos < len(buf) - 4:
        sec_len, sec_num = int.from_bytes(buf[pos:pos + 4], "big"), buf[pos + 4]
        if sec_len < 5:
            raise IndexMismatchError(f"{where}: damaged section at byte {pos} of {fld.var}:{fld.level}")
        if sec_num == 4:
            sec4 = buf[pos:pos + sec_len]
            break
        pos += sec_len
    if sec4 is None or len(sec4) < 28:
        raise IndexMismatchError(f"{where}: {fld.var}:{fld.level} has no product definition section")
    codes = (buf[6], sec4[9], sec4[10])
    unit, fcst = sec4[17], int.from_bytes(sec4[18:22], "big")
    surface, scale, value = sec4[22], _signed(sec4[23:24]), _signed(sec4[24:28])
    found = f"codes {codes}, surface type {surface}"
    if codes != fld.codes or surface != fld.surface_type:
        raise IndexMismatchError(f"{where}: the message at the offset listed for {fld.var}:{fld.level} is another "
                                 f"field ({found}; expected codes {fld.codes}, surface type {fld.surface_type})")
    if fld.level_pa is not None and abs(value / 10.0 ** scale - fld.level_pa) > 0.5:
        raise IndexMismatchError(f"{where}: the message listed for {fld.var}:{fld.level} is at "
                                 f"{value / 10.0 ** scale:g} Pa")
    hours = {1: fcst, 0: fcst / 60.0}.get(unit)
    if hours is not None and hours != step_h:
        raise IndexMismatchError(f"{where}: the message listed for {fld.var}:{fld.level} is a {hours:g} h "
                                 f"forecast, expected {step_h} h")


def _resume_point(part: Path, messages: list[tuple[GfsField, int, int]]) -> int:
    """Messages already in ``part`` from an interrupted try (cut back to the last whole message)."""
    have = part.stat().st_size if part.exists() else 0
    done, pos = 0, 0
    for _, a, b in messages:
        if pos + (b - a + 1) > have:
            break
        pos += b - a + 1
        done += 1
    if have != pos:
        with open(part, "r+b") as fh:
            fh.truncate(pos)
    return done


def fetch_gfs_file(client: HttpClient, source: GfsSource, f: GfsFile, fields: list[GfsField], part: Path) -> int:
    """Fetch the wanted messages of one GFS file into ``part`` (resuming at message granularity); return
    the number of messages."""
    url = source.url(f)
    idx_url = url + source.index_suffix
    where = f"{idx_url} (for {url})"
    entries = parse_idx(client.get_text(idx_url), where)
    head, size = client.get_range(url, 0, 15)
    if size is None:
        raise FetchError(f"GET {url}: the server does not say how large the file is (Content-Range */*)")
    if head[:4] != b"GRIB":
        raise FetchError(f"{url}: not a GRIB file (starts with {head[:8]!r})")
    messages = select_messages(entries, fields, f, size, where)
    part.parent.mkdir(parents=True, exist_ok=True)
    done = _resume_point(part, messages)
    with open(part, "ab") as fh:
        for fld, a, b in messages[done:]:
            buf, _ = client.get_range(url, a, b)
            check_message(buf, fld, f.step_h, where)
            fh.write(buf)
    return len(messages)


def fetch_gfs_month(lake: DataLake, plan: MonthPlan, source: GfsSource, client: HttpClient | None = None,
                    on_progress: Callable[[dict], None] | None = None) -> FetchReport:
    """Land ``gfs/YYYY-MM/gfs_4_YYYYMMDD_HH00_FFF.grb2`` for every cycle and step of the month.

    A file the archive does not have (HTTP 404) is listed in ``report.empty`` and the month goes on; every
    other failure stops the fetch with nothing partial in ``landing/``.
    """
    client = client or HttpClient()
    progress = on_progress or (lambda d: None)
    report = FetchReport("gfs", plan.month)
    fields = wanted_fields(plan.levels_hpa)
    for f in plan.gfs_files():
        final = lake.gfs_dir(plan.month) / gfs_archive_name(f.reference_time, f.step_h)
        if final.exists():
            report.already_landed.append(str(final.relative_to(lake.landing)))
            continue
        part = partial_path(lake, final)
        try:
            n = fetch_gfs_file(client, source, f, fields, part)
        except HttpStatusError as exc:
            if exc.status != 404:
                raise
            discard(part)
            report.empty.append(f"{source.url(f)} (HTTP 404)")
            continue
        except IndexMismatchError:
            discard(part)  # bytes chosen by a wrong inventory must not be resumed either
            raise
        try:
            count = check_grib_framing(part)
        except GribFileError as exc:
            discard(part)
            raise FetchError(f"{source.url(f)}: the assembled file is not valid GRIB: {exc}") from None
        if count != n:
            discard(part)
            raise FetchError(f"{source.url(f)}: assembled {count} GRIB messages, expected {n}")
        land(part, final)
        report.add_landed(lake, final)
        progress({"source": "gfs", "landed": final.name, "messages": n})
    report.http = client.stats()
    return report

