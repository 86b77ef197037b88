"""GRIB framing: real ECMWF files (padding between GRIB1 messages) and large GRIB1 messages are accepted and
walked exactly as eccodes walks them; truncated or damaged files are refused with the file and byte named."""

from datetime import datetime
from pathlib import Path

import eccodes as ec
import numpy as np
import pytest

from pipeline.ingest.grib_framing import GribFileError, check_grib_framing, grib_message_spans
from pipeline.weather.grib_write import write_gfs_grib2

DATA = Path(__file__).resolve().parents[1] / "data"
REAL_FILES = ["era5-levels-members-2times.grib", "uv_on_different_levels.grib", "t_on_different_level_types.grib",
              "regular_ll_sfc.grib", "lambert_grid.grib", "tiggelam_cnmc_sfc.grib2"]


def eccodes_spans(path: Path) -> list[tuple[int, int, int]]:
    out = []
    with open(path, "rb") as fh:
        while (h := ec.codes_grib_new_from_file(fh)) is not None:
            try:
                out.append((int(ec.codes_get(h, "offset")), ec.codes_get(h, "totalLength"), ec.codes_get(h, "edition")))
            finally:
                ec.codes_release(h)
    return out


@pytest.mark.parametrize("name", REAL_FILES)
def test_real_files_are_walked_like_eccodes_walks_them(name):
    spans = grib_message_spans(DATA / name)
    assert [(s.offset, s.length, s.edition) for s in spans] == eccodes_spans(DATA / name)


def test_the_real_era5_file_has_zero_padding_between_its_grib1_messages():
    path = DATA / "era5-levels-members-2times.grib"
    spans = grib_message_spans(path)
    assert len(spans) == 80 and {s.edition for s in spans} == {1}
    data = path.read_bytes()
    gaps = [b.offset - (a.offset + a.length) for a, b in zip(spans, spans[1:], strict=False)]
    assert set(gaps) == {8}  # ECMWF pads each 14752-byte message to 123 blocks of 120 bytes
    assert all(data[a.offset + a.length:b.offset] == b"\0" * 8 for a, b in zip(spans, spans[1:], strict=False))


def _large_grib1(path: Path, ni: int, nj: int, copies: int = 2) -> int:
    """Two GRIB1 messages over 8 MB (24-bit packing), each followed by 8 zero bytes."""
    h = ec.codes_grib_new_from_samples("regular_ll_sfc_grib1")
    try:
        for key, value in dict(Ni=ni, Nj=nj, latitudeOfFirstGridPointInDegrees=80.0,
                               latitudeOfLastGridPointInDegrees=80.0 - 0.05 * (nj - 1),
                               longitudeOfFirstGridPointInDegrees=0.0, longitudeOfLastGridPointInDegrees=0.05 * (ni - 1),
                               iDirectionIncrementInDegrees=0.05, jDirectionIncrementInDegrees=0.05,
                               bitsPerValue=24).items():
            ec.codes_set(h, key, value)
        ec.codes_set_values(h, 280.0 + np.random.default_rng(0).normal(size=ni * nj))
        with open(path, "wb") as fh:
            for _ in range(copies):
                ec.codes_write(h, fh)
                fh.write(b"\0" * 8)
        return ec.codes_get(h, "totalLength")
    finally:
        ec.codes_release(h)


@pytest.mark.parametrize(("ni", "nj", "block_coded"), [(2000, 1600, False), (2500, 2400, True)])
def test_large_grib1_messages_and_the_120_byte_block_length_coding(tmp_path, ni, nj, block_coded):
    """Between 8 and 16 MB eccodes writes the true length (top bit set); above, the 120-byte block coding."""
    path = tmp_path / "large.grib1"
    total = _large_grib1(path, ni, nj)
    coded = int.from_bytes(path.read_bytes()[4:7], "big")
    assert total > 0x7FFFFF and coded & 0x800000 and (coded != total) == block_coded
    spans = grib_message_spans(path)
    assert [(s.offset, s.length) for s in spans] == [(0, total), (total + 8, total)]
    assert [(s.offset, s.length, s.edition) for s in spans] == eccodes_spans(path)
    trunc = tmp_path / "large-truncated.grib1"
    trunc.write_bytes(path.read_bytes()[: total + 8 + total // 2])
    with pytest.raises(GribFileError, match=rf"large-truncated\.grib1: truncated GRIB message #2 at byte {total + 8}"):
        check_grib_framing(trunc)


def _gfs_file(path: Path) -> Path:
    lats, lons, lev = np.arange(42.0, 39.9, -0.5), np.arange(-1.0, 1.01, 0.5), np.array([850.0, 500.0])
    shape = (lev.size, lats.size, lons.size)
    iso = {"t": np.full(shape, 270.0), "r": np.full(shape, 50.0), "u": np.full(shape, 5.0), "v": np.full(shape, -3.0)}
    sf = {"sp": np.full(shape[1:], 95000.0), "gust": np.full(shape[1:], 7.0)}
    return write_gfs_grib2(path, reference_time=datetime(2016, 4, 1), step_h=0, lats_deg=lats, lons_deg=lons,
                           levels_hpa=lev, isobaric=iso, surface=sf)


def test_grib2_with_zero_padding_between_messages_is_accepted(tmp_path):
    plain = _gfs_file(tmp_path / "plain.grb2")
    spans = grib_message_spans(plain)
    data = plain.read_bytes()
    padded = tmp_path / "padded.grb2"
    padded.write_bytes(b"".join(data[s.offset:s.offset + s.length] + b"\0" * (7 + 13 * i) for i, s in enumerate(spans)))
    got = grib_message_spans(padded)
    assert [s.length for s in got] == [s.length for s in spans]
    assert [(s.offset, s.length, s.edition) for s in got] == eccodes_spans(padded)


def test_damaged_files_are_refused_with_the_true_reason(tmp_path):
    with pytest.raises(GribFileError, match=r"era5-levels-corrupted\.grib: GRIB message #1 at byte 0 does not end "
                                            r"with '7777' after its stated length of 1588 bytes"):
        check_grib_framing(DATA / "era5-levels-corrupted.grib")
    real = (DATA / "uv_on_different_levels.grib").read_bytes()
    junk = tmp_path / "junk-between.grib"
    junk.write_bytes(real[:1440] + b"\0\0<html>" + real[1440:])
    with pytest.raises(GribFileError, match=r"junk-between\.grib: unexpected bytes at byte 1442 after GRIB message #1"):
        check_grib_framing(junk)
    trunc = tmp_path / "truncated.grib"
    trunc.write_bytes(real[:-100])
    with pytest.raises(GribFileError, match=r"truncated\.grib: truncated GRIB message #16 at byte 21600"):
        check_grib_framing(trunc)
    zeros = tmp_path / "zeros.grib"
    zeros.write_bytes(b"\0" * 4096)
    with pytest.raises(GribFileError, match=r"zeros\.grib: empty GRIB file"):
        check_grib_framing(zeros)
    plain = _gfs_file(tmp_path / "plain.grb2")
    data = plain.read_bytes()
    broken = tmp_path / "broken.grb2"
    broken.write_bytes(data[:16] + b"\xff\xff\xff\xff" + data[20:])  # framing intact, section 1 damaged
    with pytest.raises(GribFileError, match=r"broken\.grb2: GRIB message #1 at byte 0 has a damaged section"):
        check_grib_framing(broken)
