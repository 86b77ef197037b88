"""GFS byte-range subsetting through the .idx inventory: only the wanted messages are fetched, an inventory
that does not match its GRIB file is refused, a landed file is never rewritten."""

from __future__ import annotations

import eccodes as ec
import pytest
from conftest import MONTH, landed
from fetch_services import grib_messages

from pipeline.config import load_routes
from pipeline.fetch import IndexMismatchError, fetch_gfs_month, plan_month
from pipeline.fetch.gfs import parse_idx, wanted_fields
from pipeline.fetch.landing import PARTIAL_DIR
from pipeline.fetch.plan import PRESSURE_LEVELS_HPA

GRIB_PATH = "/gfs/gfs.20160401/00/atmos/gfs.t00z.pgrb2.0p25.f000"
OTHER_PATH = "/gfs/gfs.20160401/06/atmos/gfs.t06z.pgrb2.0p25.f003"


def _plan(lake, days=1):
    return plan_month(load_routes(lake.routes_path), MONTH, first_days=days)


def _fields(path):
    out = []
    for msg in grib_messages(path.read_bytes()):
        h = ec.codes_new_from_message(msg)
        out.append((ec.codes_get(h, "shortName"), ec.codes_get(h, "level")))
        ec.codes_release(h)
    return out


def test_only_the_wanted_messages_are_fetched(services, client, gfs_source, empty_lake, world):
    report = fetch_gfs_month(empty_lake, _plan(empty_lake), gfs_source, client)
    files = empty_lake.gfs_files(MONTH)
    assert [p.name for p in files] == ["gfs_4_20160401_0000_000.grb2", "gfs_4_20160401_0000_003.grb2",
                                       "gfs_4_20160401_0600_000.grb2", "gfs_4_20160401_0600_003.grb2",
                                       "gfs_4_20160401_1200_000.grb2", "gfs_4_20160401_1200_003.grb2",
                                       "gfs_4_20160401_1800_000.grb2", "gfs_4_20160401_1800_003.grb2"]
    # the period's last cycle also asks for its 6 h step; the three-day world has it on its last day only
    assert len(report.landed) == 8 and report.empty == [gfs_source.url(_plan(empty_lake).gfs_files()[-1]) + " (HTTP 404)"]
    got = _fields(files[0])
    assert len(got) == 4 * len(PRESSURE_LEVELS_HPA) + 2
    assert not any(lev in (70, 50) for name, lev in got if name in "truv")  # the unwanted levels stayed behind
    # the wanted messages are the world's own bytes
    assert sorted(grib_messages(files[0].read_bytes())) == sorted(grib_messages(
        (world.gfs_dir(MONTH) / files[0].name).read_bytes()))
    # subsetting: the 16-byte header probe and the wanted messages went over the wire, not the unwanted ones
    sent = sum(e["sent"] for e in services.log if e["path"] == GRIB_PATH)
    assert sent == 16 + files[0].stat().st_size < len(services.files[GRIB_PATH])
    assert not (empty_lake.root / PARTIAL_DIR).exists() or not any((empty_lake.root / PARTIAL_DIR).rglob("*.part"))


def test_a_landed_file_is_never_rewritten(services, client, gfs_source, empty_lake):
    fetch_gfs_month(empty_lake, _plan(empty_lake), gfs_source, client)
    first = empty_lake.gfs_dir(MONTH) / "gfs_4_20160401_0000_000.grb2"
    before = (first.stat().st_mtime_ns, first.read_bytes())
    services.log.clear()
    report = fetch_gfs_month(empty_lake, _plan(empty_lake), gfs_source, client)
    assert report.landed == [] and len(report.already_landed) == 8
    assert [e["path"] for e in services.log] == ["/gfs/gfs.20160401/18/atmos/gfs.t18z.pgrb2.0p25.f006.idx"]
    assert (first.stat().st_mtime_ns, first.read_bytes()) == before


def test_a_file_missing_from_the_archive_is_listed_and_the_month_goes_on(services, client, gfs_source, empty_lake):
    del services.files[OTHER_PATH], services.files[OTHER_PATH + ".idx"]
    plan = _plan(empty_lake)
    report = fetch_gfs_month(empty_lake, plan, gfs_source, client)
    assert len(report.landed) == 7
    assert report.empty == [f"{gfs_source.url(plan.gfs_files()[i])} (HTTP 404)" for i in (3, 8)]


def _swap_idx(services, path, new_idx: str):
    services.files[path + ".idx"] = new_idx.encode()


@pytest.mark.parametrize("case, message", [
    ("other-cycle", "d=2016040106 .* expected d=2016040100 step 0 h: the inventory belongs to another file"),
    ("beyond-file", "lies beyond the GRIB file's"),
    ("shifted", "another field|no GRIB2 message at the offset|is .* bytes long"),
    ("swapped-names", "is another field"),
    ("garbage", "line 1 is not an inventory line"),
    ("missing-field", "no GUST:surface message in the inventory"),
])
def test_an_inventory_that_does_not_match_is_refused(services, client, gfs_source, empty_lake, case, message):
    idx = services.files[GRIB_PATH + ".idx"].decode()
    lines = idx.splitlines()
    if case == "other-cycle":
        new = services.files["/gfs/gfs.20160401/06/atmos/gfs.t06z.pgrb2.0p25.f000.idx"].decode()
    elif case == "beyond-file":  # the inventory of a file with more messages
        size = len(services.files[GRIB_PATH])
        new = idx + f"{len(lines) + 1}:{size + 10}:d=2016040100:HGT:10 mb:anl:\n"
    elif case == "shifted":  # every offset moved by 100 bytes
        new = "\n".join(":".join([p[0], str(int(p[1]) + 100 if int(p[1]) else 0), *p[2:]])
                        for p in (ln.split(":") for ln in lines)) + "\n"
    elif case == "swapped-names":  # TMP and RH at 500 mb exchanged
        t = next(i for i, ln in enumerate(lines) if ":TMP:500 mb:" in ln)
        r = next(i for i, ln in enumerate(lines) if ":RH:500 mb:" in ln)
        lines[t], lines[r] = lines[t].replace(":TMP:", ":RH:"), lines[r].replace(":RH:", ":TMP:")
        new = "\n".join(lines) + "\n"
    elif case == "garbage":
        new = "<html>not an index</html>\n"
    else:
        new = "\n".join(ln for ln in lines if ":GUST:" not in ln) + "\n"
    _swap_idx(services, GRIB_PATH, new)
    with pytest.raises(IndexMismatchError, match=message):
        fetch_gfs_month(empty_lake, _plan(empty_lake), gfs_source, client)
    assert landed(empty_lake) == []
    assert not any((empty_lake.root / PARTIAL_DIR).rglob("*.part"))  # bytes chosen by a wrong inventory are dropped


def test_parse_idx_real_lines():
    text = ("1:0:d=2016040100:PRMSL:mean sea level:anl:\n2:990253:d=2016040100:TMP:500 mb:3 hour fcst:\n"
            "3:1200000:d=2016040100:GUST:surface:3 hour fcst:\n")
    e = parse_idx(text, "x.idx")
    assert [(x.number, x.offset, x.var, x.level, x.forecast) for x in e] == [
        (1, 0, "PRMSL", "mean sea level", "anl"), (2, 990253, "TMP", "500 mb", "3 hour fcst"),
        (3, 1200000, "GUST", "surface", "3 hour fcst")]
    with pytest.raises(IndexMismatchError, match="offsets do not start at 0 and increase"):
        parse_idx("1:0:d=2016040100:A:surface:anl:\n2:0:d=2016040100:B:surface:anl:\n", "x.idx")


def test_wanted_fields_are_the_cube_variables():
    f = wanted_fields((500, 300))
    assert [(x.var, x.level) for x in f] == [("TMP", "500 mb"), ("TMP", "300 mb"), ("RH", "500 mb"), ("RH", "300 mb"),
                                             ("UGRD", "500 mb"), ("UGRD", "300 mb"), ("VGRD", "500 mb"),
                                             ("VGRD", "300 mb"), ("PRES", "surface"), ("GUST", "surface")]
