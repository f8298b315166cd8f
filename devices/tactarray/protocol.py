"""The touchrig pressure-mat bridge frame: pure encode/decode, no I/O.

Pressure Profile Systems publish no protocol or SDK for the TactArray, so touchrig does not
speak to the mat's electronics. A lab runs the vendor software (the SDK, or Chameleon TVR) on
the mat's computer and a small *bridge* there forwards every frame in this format over TCP
(a byte stream: the bridge listens, touchrig connects) or UDP (one frame per datagram:
touchrig listens). :mod:`devices.tactarray.emulator` is a reference sender.

Frame, version 1 (all fields little-endian)::

    offset size field
    0      4    magic  "TRPM" (54 52 50 4D)
    4      1    version = 1
    5      1    value type: 1 uint16, 2 float32
    6      1    units: 0 raw counts, 1 kPa, 2 psi, 3 mmHg, 4 N/cm^2
    7      1    flags, reserved: send 0
    8      4    frame counter (uint32, +1 per frame the mat produced, wraps at 2^32)
    12     8    sender timestamp (int64, microseconds on the sender's clock: any epoch, but
                one clock for the whole run, taken when the mat produced the frame)
    20     2    rows (uint16)
    22     2    columns (uint16)
    24     4    payload length n in bytes (uint32) = rows x columns x value size
    28     4    header check: CRC-32 (zlib/PNG polynomial) of bytes 0 .. 28
    32     n    element values, row-major: row 0 column 0, row 0 column 1, ...
    32+n   4    CRC-32 of bytes 0 .. 32+n

The header check lets a reader reject a false magic at once, instead of waiting for the
payload length a garbage header claims. A reader resynchronises on the magic after any
garbage and never yields a frame whose CRC does not match. A frame whose CRC matches but
whose length is not rows x columns x value size is a *size defect*: it is counted and
reported (:attr:`FrameParser.defects`), never yielded and never taken for garbage.

A bridge sends the counter of every frame the mat produced, so that touchrig can count the
frames lost between the mat and the bridge (counter gaps) as well as those lost on the way.

The module also holds :class:`CsvLayout`, the configurable layout of Chameleon TVR CSV
exports that the emulator writes and :mod:`acquire.importers.tactarray` reads.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from devices.framing import seek_marker

__all__ = [
    "HEADER",
    "HEADER_SIZE",
    "MAGIC",
    "MAX_ELEMENTS",
    "UNITS",
    "VERSION",
    "CsvLayout",
    "Defect",
    "Frame",
    "FrameParser",
    "ValueType",
    "encode",
    "encode_frame",
]

MAGIC = b"TRPM"
VERSION = 1
#: version, value type, units, flags, counter, sender time us, rows, cols, payload length
HEADER = struct.Struct("<4sBBBBIqHHI")
_CRC = struct.Struct("<I")
HEADER_SIZE = HEADER.size + _CRC.size  # 32
#: Largest mat accepted (256 x 256 elements); longer payloads are garbage.
MAX_ELEMENTS = 256 * 256


class ValueType(IntEnum):
    """How element values are encoded."""

    UINT16 = 1
    FLOAT32 = 2


_DTYPES: dict[int, np.dtype] = {ValueType.UINT16: np.dtype("<u2"),
                                ValueType.FLOAT32: np.dtype("<f4")}

#: Units code -> unit name (``counts`` are the mat's raw readings, before calibration).
UNITS: dict[int, str] = {0: "counts", 1: "kPa", 2: "psi", 3: "mmHg", 4: "N/cm2"}
_UNIT_CODES = {name: code for code, name in UNITS.items()}
_MAX_PAYLOAD = MAX_ELEMENTS * 4


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded bridge frame.

    Attributes
    ----------
    counter
        The sender's frame counter (uint32).
    sender_time_us
        The sender's timestamp, microseconds.
    units
        A name of :data:`UNITS` (``counts``, ``kPa``...).
    values
        (rows, columns) array, uint16 or float32, read-only.
    """

    counter: int
    sender_time_us: int
    units: str
    values: np.ndarray

    @property
    def rows(self) -> int:
        return int(self.values.shape[0])

    @property
    def cols(self) -> int:
        return int(self.values.shape[1])


@dataclass(frozen=True, slots=True)
class Defect:
    """A frame that arrived whole (its CRC matches) but cannot be used.

    Attributes
    ----------
    kind
        ``size`` (payload length is not rows x columns x value size) or ``unsupported``
        (an unknown version, value type or units code).
    counter
        The frame's counter.
    detail
        One sentence for humans.
    """

    kind: str
    counter: int
    detail: str


def encode(counter: int, sender_time_us: int, rows: int, cols: int, payload: bytes, *,
           value_type: int = ValueType.UINT16, units: str | int = "counts",
           version: int = VERSION) -> bytes:
    """Encode one frame from its parts, without checking that they agree.

    :func:`encode_frame` is the normal entry; this one also builds the defective frames an
    emulator injects (a payload of the wrong length, an unknown version).

    Parameters
    ----------
    counter
        Frame counter (taken modulo 2^32).
    sender_time_us
        Sender timestamp, microseconds.
    rows, cols
        Declared shape.
    payload
        Element bytes.
    value_type
        A :class:`ValueType`.
    units
        A name or code of :data:`UNITS`.
    """
    code = _UNIT_CODES[units] if isinstance(units, str) else int(units)
    head = HEADER.pack(MAGIC, version, int(value_type), code, 0, counter & 0xFFFFFFFF,
                       int(sender_time_us), rows, cols, len(payload))
    head += _CRC.pack(zlib.crc32(head))
    body = head + payload
    return body + _CRC.pack(zlib.crc32(body))


def encode_frame(counter: int, sender_time_us: int, values: np.ndarray,
                 units: str = "counts") -> bytes:
    """Encode one frame of element values.

    Parameters
    ----------
    counter
        Frame counter (taken modulo 2^32).
    sender_time_us
        Sender timestamp, microseconds.
    values
        (rows, columns) array: unsigned integers are sent as uint16 (raw counts), floats as
        float32 (pressure in ``units``).
    units
        A name of :data:`UNITS`.

    Raises
    ------
    ValueError
        For an array that is not 2-D, too large, or of counts outside 0 .. 65535.
    """
    arr = np.asarray(values)
    if arr.ndim != 2 or arr.size > MAX_ELEMENTS or arr.size == 0:
        raise ValueError(f"values must be a non-empty 2-D array of at most {MAX_ELEMENTS} "
                         f"elements, not shape {arr.shape}")
    if units not in _UNIT_CODES:
        raise ValueError(f"units {units!r}: use one of {', '.join(_UNIT_CODES)}")
    if np.issubdtype(arr.dtype, np.integer):
        if arr.min() < 0 or arr.max() > 0xFFFF:
            raise ValueError("raw counts must be within 0 .. 65535")
        vt, data = ValueType.UINT16, arr.astype("<u2")
    else:
        vt, data = ValueType.FLOAT32, arr.astype("<f4")
    rows, cols = arr.shape
    return encode(counter, sender_time_us, rows, cols, np.ascontiguousarray(data).tobytes(),
                  value_type=vt, units=units)


class FrameParser:
    """Incremental decoder: feed it bytes as they arrive, get whole frames back.

    Works the same on a TCP byte stream and on UDP datagrams fed one after the other.

    Attributes
    ----------
    garbage_bytes
        Bytes skipped while looking for a valid frame.
    crc_errors
        Candidate frames rejected by their header check or CRC.
    defects
        Whole frames that could not be used (:class:`Defect`), oldest first; the caller
        takes them with :meth:`pop_defects`.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.crc_errors = 0
        self.defects: list[Defect] = []

    def feed(self, data: bytes) -> list[Frame]:
        """Add ``data`` and return every frame completed by it, in order."""
        buf = self._buf
        buf += data
        out: list[Frame] = []
        pos = 0
        n = len(buf)
        while True:
            start, skipped = seek_marker(buf, pos, MAGIC)
            self.garbage_bytes += skipped
            pos += skipped
            if start is None:  # a tail that may begin the next magic is kept
                break
            if n - pos < HEADER_SIZE:
                break
            (_, version, vtype, units, _flags, counter, t_us, rows, cols,
             length) = HEADER.unpack_from(buf, pos)
            (hchk,) = _CRC.unpack_from(buf, pos + HEADER.size)
            if zlib.crc32(memoryview(buf)[pos:pos + HEADER.size]) != hchk \
                    or length > _MAX_PAYLOAD:
                self.crc_errors += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            end = pos + HEADER_SIZE + length + _CRC.size
            if n < end:
                break
            view = memoryview(buf)
            (crc,) = _CRC.unpack_from(buf, end - _CRC.size)
            ok = zlib.crc32(view[pos:end - _CRC.size]) == crc
            if not ok:
                view.release()
                self.crc_errors += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            payload = bytes(view[pos + HEADER_SIZE:end - _CRC.size])
            view.release()
            pos = end
            dtype = _DTYPES.get(vtype)
            if version != VERSION or dtype is None or units not in UNITS:
                self.defects.append(Defect(
                    "unsupported", counter,
                    f"frame {counter}: version {version}, value type {vtype}, units code "
                    f"{units}; this reader takes version {VERSION}, value types 1-2 and units "
                    f"codes 0-{max(UNITS)}"))
                continue
            if length != rows * cols * dtype.itemsize or rows * cols == 0:
                self.defects.append(Defect(
                    "size", counter,
                    f"frame {counter}: {length} payload bytes for {rows} x {cols} elements of "
                    f"{dtype.itemsize} bytes (expected {rows * cols * dtype.itemsize})"))
                continue
            values = np.frombuffer(payload, dtype).reshape(rows, cols)
            out.append(Frame(counter, t_us, UNITS[units], values))
        if pos:
            del buf[:pos]
        return out

    def pop_defects(self) -> list[Defect]:
        """The defects found since the last call."""
        out, self.defects = self.defects, []
        return out

    def clear(self) -> int:
        """Drop buffered bytes (a restart); return how many were dropped."""
        n = len(self._buf)
        self._buf.clear()
        return n

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)


# -- Chameleon TVR CSV exports ---------------------------------------------------------------

#: Units a CSV export or a bridge may carry.
ValueUnits = Literal["counts", "kPa", "psi", "mmHg", "N/cm2"]


class CsvLayout(BaseModel):
    """Layout of a Chameleon TVR CSV export (no export specification is public).

    Every choice is a setting; the defaults are a guess to confirm against a real export:
    one header line of column names, then one line per frame with the frame index, the time
    in seconds since the recording started on the mat's computer, and the element values,
    row-major, in psi.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Lines before the first data line (titles, sensor information, column names).
    header_rows: int = Field(1, ge=0, le=1000)
    #: Cell separator.
    delimiter: str = Field(",", min_length=1, max_length=1)
    #: 0-based column of the frame index, or None.
    index_column: int | None = Field(0, ge=0)
    #: 0-based column of the frame time, or None (times are then index / rate_hz).
    time_column: int | None = Field(1, ge=0)
    #: Unit of the time column.
    time_units: Literal["s", "ms", "us"] = "s"
    #: 0-based column of the first element value.
    first_element_column: int = Field(2, ge=0)
    #: The mat's rows and columns.
    rows: int = Field(12, ge=1, le=256)
    cols: int = Field(27, ge=1, le=256)
    #: Order of the element columns.
    element_order: Literal["row-major", "column-major"] = "row-major"
    #: Unit of the element values (``counts``: raw, calibrated on import).
    value_units: ValueUnits = "psi"
    #: Frame rate, Hz, used when there is no time column.
    rate_hz: float = Field(29.3, gt=0)

    @property
    def elements(self) -> int:
        """Number of element columns."""
        return self.rows * self.cols

    @property
    def seconds_per_time_unit(self) -> float:
        return {"s": 1.0, "ms": 1e-3, "us": 1e-6}[self.time_units]

    def to_grid(self, values: np.ndarray) -> np.ndarray:
        """(frames, elements) values in column order to (frames, rows, cols)."""
        v = np.asarray(values)
        if self.element_order == "row-major":
            return v.reshape(len(v), self.rows, self.cols)
        return np.swapaxes(v.reshape(len(v), self.cols, self.rows), 1, 2)

    def from_grid(self, values: np.ndarray) -> np.ndarray:
        """(rows, cols) values to one line's element cells, in column order."""
        v = np.asarray(values)
        return v.reshape(-1) if self.element_order == "row-major" else v.T.reshape(-1)

    def header_lines(self, title: str = "touchrig TactArray emulator export") -> list[str]:
        """The ``header_rows`` lines a writer puts first; the last one names the columns."""
        if not self.header_rows:
            return []
        width = self.first_element_column + self.elements
        names = [""] * width
        if self.index_column is not None:
            names[self.index_column] = "Frame"
        if self.time_column is not None:
            names[self.time_column] = f"Time ({self.time_units})"
        for i, e in enumerate(self.from_grid(np.arange(self.elements).reshape(self.rows,
                                                                                self.cols))):
            r, c = divmod(int(e), self.cols)
            names[self.first_element_column + i] = f"R{r + 1}C{c + 1}"
        lines = [title, f"Rows: {self.rows}; Columns: {self.cols}; Units: {self.value_units}"]
        lines = lines[: self.header_rows - 1]
        lines += [""] * (self.header_rows - 1 - len(lines))
        return [*lines, self.delimiter.join(names)]
