"""Where each GRIB message of a file starts and ends, checked before eccodes or cfgrib open the file.

GRIB has no checksum. eccodes finds messages by scanning for the ``GRIB`` magic, so it silently skips
garbage between messages and can crash the process on a GRIB2 message whose section lengths are damaged.
This walker follows the same framing rules as eccodes' reader (a test compares its offsets and lengths with
eccodes' ``offset``/``totalLength`` keys on real files) but refuses what eccodes would skip:

* a message runs from ``GRIB`` to ``7777`` over the length its indicator section states; GRIB2 section
  lengths must chain from section 1 to the end marker;
* between messages (and at the end of the file) only zero bytes may appear: ECMWF pads each GRIB1 message
  to a multiple of 120 bytes, other producers write no padding; anything else is damage;
* GRIB1 messages over 8 MB (the 3-byte length's limit) use ECMWF's large-message coding: the top bit of the
  length is set, the remaining 23 bits count 120-byte blocks, and a data section shorter than 120 bytes
  tells how much of the last block is not part of the message (length = blocks·120 − section-4 length + 4).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


class GribFileError(ValueError):
    """A GRIB file that is corrupt, truncated or lacks a required field; the message names the file."""


@dataclass(frozen=True)
class GribSpan:
    """One message: byte offset in the file, total length in bytes, GRIB edition."""

    offset: int
    length: int
    edition: int


_LARGE_GRIB1 = 0x800000
_PAD_CHUNK = 1 << 16


def _uint3(b: bytes) -> int:
    return int.from_bytes(b[:3], "big")


def _read_at(fh, pos: int, n: int) -> bytes:
    fh.seek(pos)
    return fh.read(n)


def _grib1_length(fh, path: Path, number: int, offset: int, coded: int, size: int) -> int:
    """Total length of a GRIB1 message, decoding ECMWF's large-message coding when the top bit is set."""
    if not coded & _LARGE_GRIB1:
        return coded
    trunc = GribFileError(f"{path}: truncated GRIB message #{number} at byte {offset} (large GRIB1 headers)")
    pos = offset + 8
    sec1 = _read_at(fh, pos, 8)
    if len(sec1) < 8:
        raise trunc
    sec1_len, flags = _uint3(sec1), sec1[7]
    pos += sec1_len
    for present in (flags & 0x80, flags & 0x40):  # optional grid (2) and bitmap (3) sections
        if present:
            head = _read_at(fh, pos, 3)
            if len(head) < 3 or _uint3(head) < 3:
                raise trunc
            pos += _uint3(head)
    head = _read_at(fh, pos, 3)
    if len(head) < 3 or pos >= size:
        raise trunc
    sec4_len = _uint3(head)
    if sec4_len < 120:
        return (coded & 0x7FFFFF) * 120 - sec4_len + 4
    return coded


def _check_grib2_sections(fh, path: Path, number: int, offset: int, length: int) -> None:
    """Section lengths must chain from section 1 to the end marker: eccodes can crash on damaged ones."""
    pos, end, last = offset + 16, offset + length - 4, 0
    while pos < end:
        head = _read_at(fh, pos, 5)
        sec_len, sec_num = int.from_bytes(head[:4], "big"), head[4] if len(head) == 5 else -1
        if len(head) < 5 or sec_len < 5 or pos + sec_len > end or not (1 <= sec_num <= 7):
            raise GribFileError(f"{path}: GRIB message #{number} at byte {offset} has a damaged section at byte "
                                f"{pos} (length {sec_len}, number {sec_num})")
        if sec_num < last and sec_num not in (2, 3, 4):  # sections 2-7 may repeat for several fields
            raise GribFileError(f"{path}: GRIB message #{number} at byte {offset}: section {sec_num} out of order")
        last = sec_num
        pos += sec_len
    if pos != end:
        raise GribFileError(f"{path}: GRIB message #{number} at byte {offset}: sections do not reach the end marker")


def _skip_zero_padding(fh, pos: int, size: int) -> int:
    """First non-zero byte at or after ``pos`` (``size`` if only zeros follow)."""
    while pos < size:
        chunk = _read_at(fh, pos, min(_PAD_CHUNK, size - pos))
        stripped = chunk.lstrip(b"\x00")
        if stripped:
            return pos + len(chunk) - len(stripped)
        pos += len(chunk)
    return size


def grib_message_spans(path: Path) -> list[GribSpan]:
    """Every message of the file in order; raise ``GribFileError`` naming the file and byte on damage."""
    path = Path(path)
    size = os.path.getsize(path)
    spans: list[GribSpan] = []
    with open(path, "rb") as fh:
        offset = _skip_zero_padding(fh, 0, size) if size else 0
        if offset == size:
            raise GribFileError(f"{path}: empty GRIB file")
        while offset < size:
            number = len(spans) + 1
            head = _read_at(fh, offset, 16)
            if head[:4] != b"GRIB":
                if not spans:
                    raise GribFileError(f"{path}: not a GRIB file (no 'GRIB' header)")
                raise GribFileError(
                    f"{path}: unexpected bytes at byte {offset} after GRIB message #{len(spans)} (only zero padding "
                    f"may separate messages; damaged or concatenated with something else?)")
            if len(head) < 8:
                raise GribFileError(f"{path}: truncated GRIB message #{number} at byte {offset}")
            edition = head[7]
            if edition == 2:
                if len(head) < 16:
                    raise GribFileError(f"{path}: truncated GRIB message #{number} at byte {offset}")
                length = int.from_bytes(head[8:16], "big")
            elif edition == 1:
                length = _grib1_length(fh, path, number, offset, _uint3(head[4:7]), size)
            else:
                raise GribFileError(f"{path}: GRIB message #{number} at byte {offset} has unknown edition {edition}")
            if length < 16 or offset + length > size:
                raise GribFileError(
                    f"{path}: truncated GRIB message #{number} at byte {offset}: needs {length} bytes, "
                    f"file has {size - offset}")
            if _read_at(fh, offset + length - 4, 4) != b"7777":
                raise GribFileError(f"{path}: GRIB message #{number} at byte {offset} does not end with '7777' "
                                    f"after its stated length of {length} bytes")
            if edition == 2:
                _check_grib2_sections(fh, path, number, offset, length)
            spans.append(GribSpan(offset, length, edition))
            offset = _skip_zero_padding(fh, offset + length, size)
    return spans


def check_grib_framing(path: Path) -> int:
    """The number of GRIB messages in the file; raise ``GribFileError`` on truncation or damage."""
    return len(grib_message_spans(path))
