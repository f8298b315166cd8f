"""Wire format of ``sim-signal``: CRC-checked binary frames, pure encode/decode, no I/O.

Frame layout (little-endian)::

    offset size field
    0      2    sync  A5 5A
    2      1    kind  1 DATA, 2 ACK, 3 ERR, 16 COMMAND
    3      1    stream id (DATA: 0 signal, 1 frame)
    4      4    seq (uint32, per stream)
    8      8    device time (uint64, microseconds of the source's own clock)
    16     4    payload length n (uint32, at most MAX_PAYLOAD)
    20     2    header check: low 16 bits of the CRC-32 of bytes 2 .. 20
    22     n    payload (DATA signal: float32 x channels; DATA frame: uint16 image rows;
                ACK/ERR/COMMAND: ASCII text)
    22+n   4    CRC-32 of bytes 2 .. 22+n

The header check lets the parser reject a false sync word at once, instead of waiting for the
payload length a garbage header claims. The parser resynchronises on the sync word after any
garbage and never yields a frame whose CRC does not match.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

from devices.framing import seek_marker

__all__ = [
    "HEADER",
    "MAX_PAYLOAD",
    "SYNC",
    "Frame",
    "FrameParser",
    "Kind",
    "encode",
]

SYNC = b"\xa5\x5a"
HEADER = struct.Struct("<BBIQI")  # kind, stream, seq, device_time_us, length
_HCHK = struct.Struct("<H")
_HEADER_END = len(SYNC) + HEADER.size + _HCHK.size
_CRC = struct.Struct("<I")
#: Largest payload accepted (a 2048 x 2048 uint16 image); longer lengths are garbage.
MAX_PAYLOAD = 2048 * 2048 * 2


class Kind(IntEnum):
    """Frame kinds."""

    DATA = 1
    ACK = 2
    ERR = 3
    COMMAND = 16


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame."""

    kind: int
    stream: int
    seq: int
    device_time_us: int
    payload: bytes


def encode(kind: int, payload: bytes = b"", *, stream: int = 0, seq: int = 0,
           device_time_us: int = 0) -> bytes:
    """Encode one frame.

    Parameters
    ----------
    kind
        A :class:`Kind`.
    payload
        At most :data:`MAX_PAYLOAD` bytes.
    stream, seq, device_time_us
        DATA frame fields; device time in microseconds.
    """
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    header = HEADER.pack(kind, stream, seq & 0xFFFFFFFF, device_time_us, len(payload))
    body = header + _HCHK.pack(zlib.crc32(header) & 0xFFFF) + payload
    return SYNC + body + _CRC.pack(zlib.crc32(body))


class FrameParser:
    """Incremental decoder: feed it bytes as they arrive, get whole frames back.

    Attributes
    ----------
    garbage_bytes
        Bytes skipped while looking for a valid frame.
    crc_errors
        Candidate frames rejected by their CRC (or an impossible length or kind).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.crc_errors = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Add ``data`` and return every frame completed by it, in order."""
        buf = self._buf
        buf += data
        out: list[Frame] = []
        pos = 0
        n = len(buf)
        while True:
            start, skipped = seek_marker(buf, pos, SYNC)
            self.garbage_bytes += skipped
            pos += skipped
            if start is None:  # a trailing A5 may begin the next sync word: kept
                break
            if n - pos < _HEADER_END:
                break
            kind, stream, seq, dev_us, length = HEADER.unpack_from(buf, pos + 2)
            (hchk,) = _HCHK.unpack_from(buf, pos + 2 + HEADER.size)
            header_ok = zlib.crc32(buf[pos + 2 : pos + 2 + HEADER.size]) & 0xFFFF == hchk
            if not header_ok or length > MAX_PAYLOAD or kind not in _KINDS:
                self.crc_errors += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            end = pos + _HEADER_END + length + _CRC.size
            if n < end:
                break
            body = memoryview(buf)[pos + 2 : end - _CRC.size]
            (crc,) = _CRC.unpack_from(buf, end - _CRC.size)
            if zlib.crc32(body) != crc:
                body.release()
                self.crc_errors += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            payload = bytes(body[HEADER.size + _HCHK.size :])
            body.release()
            out.append(Frame(kind, stream, seq, dev_us, payload))
            pos = end
        if pos:
            del buf[:pos]
        return out

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)


_KINDS = frozenset(int(k) for k in Kind)
