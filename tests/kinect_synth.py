"""Helpers to make synthetic k4arecorder-like MKV files (tests and benchmarks)."""

from __future__ import annotations

import zlib
from pathlib import Path

__all__ = ["give_b16g", "vint_at"]


def vint_at(data: bytes | bytearray, pos: int) -> tuple[int, int]:
    first = data[pos]
    length = 9 - first.bit_length()
    value = first & ((0x80 >> (length - 1)) - 1)
    for b in data[pos + 1:pos + length]:
        value = (value << 8) | b
    return value, length


def give_b16g(path: Path) -> None:
    """FFmpeg writes 16-bit raw tracks without a FourCC; give them k4arecorder's ``b16g``."""
    data = bytearray(path.read_bytes())
    pos = 0
    while True:  # the Tracks element itself, not its ID inside the SeekHead
        pos = data.find(b"\x16\x54\xae\x6b", pos + 1)
        assert pos > 0
        if data[pos - 3:pos - 1] != b"\x53\xab":
            break
    size, sl = vint_at(data, pos + 4)
    start, end = pos + 4 + sl, pos + 4 + sl + size
    p = start
    while (i := data.find(b"\x63\xa2", p, end)) >= 0:  # CodecPrivate: BITMAPINFOHEADER
        csize, cl = vint_at(data, i + 2)
        bmp = i + 2 + cl
        if csize >= 40 and data[bmp + 14:bmp + 16] == b"\x10\x00":
            data[bmp + 16:bmp + 20] = b"b16g"
        p = bmp + csize
    if data[start] == 0xBF:  # keep the Tracks CRC-32 right
        data[start + 2:start + 6] = zlib.crc32(bytes(data[start + 6:end])).to_bytes(4, "little")
    path.write_bytes(bytes(data))
