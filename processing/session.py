"""Sessions as arrays: :func:`open_session` and :class:`Stream`.

A :class:`Session` is what a lab gets from ``pyxdf.load_xdf`` or a rosbag2 reader, made for
touchrig's session files (see :mod:`devices.sessionfile` for the names):

- ``Session.topics``, ``Session.events`` (the ``/session/events`` stream as dicts),
  ``Session.trials`` (one :class:`Trial` per trial), ``Session.metadata``;
- ``Session.stream(topic)`` -> :class:`Stream`: numpy arrays ``t_ns`` (the payload's
  acquisition timestamp on session time), ``log_time_ns`` (host arrival), ``publish_time_ns``
  (device clock), ``sequence``, and one array per payload field, nested fields flattened with
  dots and vectors as ``(N, k)`` arrays; the channel's units, nominal rate and frame.

How a file is read
------------------
A finalized file is read through its summary: the chunk index says which chunks hold a topic
and which time range, so ``stream(topic, start_ns=..., end_ns=...)`` decompresses only those
chunks. A file without a usable summary (killed, damaged) is read once sequentially when
opened, which builds the same chunk index (damaged chunks skipped and listed in
:attr:`Session.damaged`); every later read uses it. Both give the same arrays for what is
readable.

Several topics are read in one pass over the chunks with :meth:`Session.streams`,
:meth:`Session.times_of` and :meth:`Session.messages_of` (a session's chunks each hold a
slice of every stream, so one pass per topic decompresses the whole file once per topic).
Decompressed chunks are also kept in a per-Session cache (least recently used, bounded by
``cache_bytes``, 256 MiB by default; thread-safe) keyed by the chunk's file offset, so later
reads of the same Session (the clock refit's times, then the streams) decompress each chunk
once while the decompressed file fits in the bound.

Payloads are decoded with one decoder per schema (:func:`processing.load.decoder_for`, shared
and safe under threads). Images (``foxglove.RawImage``, ``CompressedImage``,
``CompressedVideo``) stay lazy: their :class:`Stream` holds the times and frame attributes
only, and :meth:`Stream.frame` / :meth:`Stream.frames` decode one or a range on demand.
"""

from __future__ import annotations

import json
import logging
import struct
import threading
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Header, Metadata, Schema, Statistics

from devices.sessionfile import (
    CH_DEVICE,
    CH_FRAME_ID,
    CH_NOMINAL_RATE_HZ,
    CH_UNITS,
    EV_TRIAL_START,
    EV_TRIAL_STOP,
    EVENTS_TOPIC,
)
from processing.load import (
    ChunkError,
    _record,
    _Scan,
    chunk_payload,
    decoder_for,
    inner_records,
    top_records,
)

log = logging.getLogger(__name__)

try:  # several times faster than json on the many small messages of a serial instrument
    from orjson import loads as _loads
except ImportError:  # pragma: no cover - orjson is a dependency; json gives the same dicts
    _loads = json.loads  # type: ignore[assignment]

__all__ = ["CHUNK_CACHE_BYTES", "IMAGE_SCHEMAS", "Session", "SessionError", "Stream", "Trial",
           "open_session"]

#: Schemas whose payloads are images: read lazily.
IMAGE_SCHEMAS = frozenset({"foxglove.RawImage", "foxglove.CompressedImage",
                           "foxglove.CompressedVideo"})
_MSG_HEAD = struct.Struct("<HIQQ")
_HEAD = struct.Struct("<BQ")
_MSG_OP = int(Opcode.MESSAGE)
#: Default bound of a Session's cache of decompressed chunks, bytes (256 MiB).
CHUNK_CACHE_BYTES = 256 * 1024 * 1024


class SessionError(ValueError):
    """A session file that cannot be read as asked (unknown topic, not an MCAP file)."""


@dataclass(frozen=True)
class _ChunkRef:
    """Where one readable chunk is, its time range and the channels in it."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    channels: frozenset[int]
    #: File offsets of the chunk's MessageIndex records by channel (finalized files).
    message_index: dict[int, int] = field(default_factory=dict)
    #: Record offsets inside the decompressed chunk by channel (found while indexing).
    records: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Trial:
    """One trial, from its ``trial_start`` and ``trial_stop`` events (session time, ns).

    ``stop_ns`` is None and ``completed`` False when the trial never stopped (a killed
    session).
    """

    trial: int
    block: int
    label: str
    gesture: str
    level: str
    direction: str
    start_ns: int
    stop_ns: int | None
    completed: bool

    def as_dict(self) -> dict[str, Any]:
        return {"trial": self.trial, "block": self.block, "label": self.label,
                "gesture": self.gesture, "level": self.level, "direction": self.direction,
                "start_ns": self.start_ns, "stop_ns": self.stop_ns,
                "completed": self.completed}


@dataclass
class Stream:
    """One stream of a session as arrays (one row per message).

    Attributes
    ----------
    topic, schema
        The MCAP topic and schema name.
    t_ns
        The payload's acquisition timestamp on session time, ns (int64); ``log_time_ns``
        when the payload has no ``timestamp``.
    log_time_ns
        Host arrival on session time, ns (int64).
    publish_time_ns
        The device's clock (or derived time), ns (int64).
    sequence
        The device's sequence numbers (int64; gaps are drops).
    fields
        One array per payload field, nested names joined with dots (``position.x``); numbers
        as float64 (None as NaN) or int64, flags as bool, text as str, vectors as ``(N, k)``.
        For images: the frame attributes only (width, height, encoding, step, format).
        For ``foxglove.Grid`` (the pressure mat): one ``(N, rows, columns)`` array per
        float32 field of the grid (``pressure_kpa``, ``raw_counts``).
    units, nominal_rate_hz, frame_id, device, metadata
        From the channel's metadata.
    """

    topic: str
    schema: str
    t_ns: np.ndarray
    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    sequence: np.ndarray
    fields: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    nominal_rate_hz: float | None = None
    frame_id: str = ""
    device: str = ""
    metadata: dict[str, str] = field(default_factory=dict)
    _frames: _FrameIndex | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def __getitem__(self, name: str) -> np.ndarray:
        """A field's array, or one of the time columns."""
        if name in {"t_ns", "log_time_ns", "publish_time_ns", "sequence"}:
            return np.asarray(getattr(self, name))
        try:
            return self.fields[name]
        except KeyError:
            raise KeyError(f"{self.topic} has no field {name!r}; it has "
                           f"{', '.join(self.fields) or 'none'}") from None

    @property
    def is_image(self) -> bool:
        """Whether this is a lazy image stream (see :meth:`frame`)."""
        return self._frames is not None

    @property
    def t_s(self) -> np.ndarray:
        """``t_ns`` in seconds from the stream's first sample (float64)."""
        return (self.t_ns - self.t_ns[0]) / 1e9 if len(self) else np.zeros(0)

    def frame_bytes(self, i: int) -> bytes:
        """The encoded payload of frame ``i`` (the image data as stored)."""
        return self._need_frames().payload(i)[1]

    def frame(self, i: int) -> np.ndarray:
        """Decode frame ``i``: ``(height, width)`` or ``(height, width, channels)``.

        ``foxglove.RawImage`` by its encoding (mono8/16, 8UC1, 16UC1, 32FC1, rgb8, bgr8,
        rgba8, bgra8; others as ``(height, step)`` bytes), ``CompressedImage`` with OpenCV.

        Raises
        ------
        ValueError
            For ``CompressedVideo`` (frames depend on earlier ones: decode the stream with
            PyAV from :meth:`frame_bytes`).
        """
        return self._need_frames().decode(i)

    def message(self, i: int) -> Any:
        """Frame ``i``'s message, decoded (the protobuf object: its attributes and the
        encoded pixels in ``data``), for callers that decode the image their own way."""
        schema, data = self._need_frames().payload(i)
        return decoder_for(schema)(data)

    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Decode frames ``start`` to ``stop`` (exclusive) into one ``(n, ...)`` array."""
        fr = self._need_frames()
        stop = len(self) if stop is None else min(stop, len(self))
        return np.stack([fr.decode(i) for i in range(start, stop)]) if stop > start else \
            np.zeros((0,))

    def _need_frames(self) -> _FrameIndex:
        if self._frames is None:
            raise ValueError(f"{self.topic} ({self.schema}) is not an image stream")
        return self._frames

    def to_pandas(self) -> Any:
        """A ``pandas.DataFrame``: the time columns and every field, vectors split into
        ``name.0``, ``name.1``, ... (pandas is an optional dependency).

        Raises
        ------
        ImportError
            When pandas is not installed (``pip install pandas``).
        """
        try:
            import pandas as pd
        except ImportError as err:
            raise ImportError("Stream.to_pandas needs pandas: pip install pandas") from err
        cols: dict[str, Any] = {"t_ns": self.t_ns, "log_time_ns": self.log_time_ns,
                                "publish_time_ns": self.publish_time_ns,
                                "sequence": self.sequence}
        for name, arr in self.fields.items():
            if arr.ndim == 1:
                cols[name] = arr
            else:
                flat = arr.reshape(arr.shape[0], -1)
                idx = list(np.ndindex(*arr.shape[1:]))
                for j, ij in enumerate(idx):
                    cols[f"{name}." + ".".join(map(str, ij))] = flat[:, j]
        return pd.DataFrame(cols)


# -- payloads to rows -----------------------------------------------------------------------


def _proto_dict(msg: Any) -> dict[str, Any]:
    """A protobuf message as a dict; Timestamps and Durations as int ns, bytes kept."""
    out: dict[str, Any] = {}
    for fd in msg.DESCRIPTOR.fields:
        v = getattr(msg, fd.name)
        if fd.message_type is not None:
            full = fd.message_type.full_name
            repeated = fd.is_repeated
            if full in {"google.protobuf.Timestamp", "google.protobuf.Duration"}:
                out[fd.name] = [x.ToNanoseconds() for x in v] if repeated else \
                    v.ToNanoseconds()
            elif fd.message_type.GetOptions().map_entry:
                out[fd.name] = dict(v)
            elif repeated:
                out[fd.name] = [_proto_dict(x) for x in v]
            else:
                out[fd.name] = _proto_dict(v)
        elif fd.is_repeated:
            out[fd.name] = list(v)
        else:
            out[fd.name] = v
    return out


def _column(values: list[Any]) -> np.ndarray:
    """One field's values as an array: numbers (None as NaN), flags, text, vectors."""
    first = next((v for v in values if v is not None), None)
    if first is None:
        return np.full(len(values), np.nan)
    if isinstance(first, bool):
        if all(isinstance(v, bool) for v in values):
            return np.array(values, dtype=bool)
        return np.array([np.nan if v is None else float(v) for v in values])
    if isinstance(first, int | float):
        auto = np.array(values)  # int64 when all are ints, float64 when any is a float
        if auto.dtype.kind in "if" and auto.ndim == 1:
            return auto.astype(np.int64) if auto.dtype.kind == "i" else auto
        try:  # None among them (NaN), or ints beyond int64
            return np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            return np.array(values, dtype=object)
    if isinstance(first, str):
        return np.array(["" if v is None else v for v in values], dtype=str)
    if isinstance(first, np.ndarray):
        try:
            return np.stack([np.asarray(v, dtype=np.float64) for v in values])
        except (TypeError, ValueError):
            pass
    if isinstance(first, list | tuple):
        try:
            arr = np.array(values, dtype=np.float64)
            if arr.ndim >= 2:
                return arr
        except (TypeError, ValueError):
            pass
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


def _grid_cells(row: dict[str, Any]) -> None:
    """Replace a ``foxglove.Grid`` row's ``data`` bytes by one ``(rows, columns)`` float
    array per float32 field (``pressure_kpa``, ...); other layouts keep the bytes."""
    fields = row.get("fields") or []
    cols, stride, data = int(row.get("column_count", 0)), int(row.get("cell_stride", 0)), \
        row.get("data", b"")
    if not fields or not cols or not stride or len(data) % (stride * cols) or \
            any(f.get("type") != 7 or f.get("offset", 0) % 4 for f in fields) or stride % 4:
        return
    cells = np.frombuffer(data, "<f4").reshape(-1, cols, stride // 4)
    for f in fields:
        row[str(f["name"])] = cells[:, :, int(f["offset"]) // 4].astype(np.float64)
    del row["data"]


def _add_columns(name: str, values: list[Any], out: dict[str, np.ndarray]) -> None:
    """Add one field's column; a field of objects becomes one column per member, named
    with dots (``pose.position.x``)."""
    first = next((v for v in values if v is not None), None)
    if not isinstance(first, dict):
        out[name] = _column(values)
        return
    keys: dict[str, None] = dict.fromkeys(first)
    try:  # the common case: objects with the same number of members, each of first's
        uniform = len(set(map(len, values))) == 1
        columns = [list(map(itemgetter(k), values)) for k in keys] if uniform else []
    except (TypeError, KeyError):  # a None, a non-object or another member among them
        uniform = False
    if not uniform:
        for v in values:
            if isinstance(v, dict):
                keys.update(dict.fromkeys(v))
        for k in keys:
            _add_columns(f"{name}.{k}", [v.get(k) if isinstance(v, dict) else None
                                         for v in values], out)
        return
    for k, col in zip(keys, columns, strict=True):
        _add_columns(f"{name}.{k}", col, out)


def _table(rows: list[dict[str, Any]], log_ns: np.ndarray) -> tuple[np.ndarray,
                                                                    dict[str, np.ndarray]]:
    """``(t_ns, columns)`` of decoded payloads, built column by column.

    ``t_ns`` comes from the payloads' ``timestamp`` (``{sec, nsec}`` in JSON, ns from
    protobuf); the arrival times when a payload has none.
    """
    if not rows:
        return log_ns.copy(), {}
    cols: dict[str, np.ndarray] = {}
    _add_columns("", rows, cols)
    cols = {k[1:]: v for k, v in cols.items()}  # drop the leading dot
    t_ns = None
    sec, nsec = cols.pop("timestamp.sec", None), cols.pop("timestamp.nsec", None)
    if sec is not None and sec.dtype.kind in "iu":
        ns = nsec if nsec is not None and nsec.dtype.kind in "iu" else 0
        t_ns = sec.astype(np.int64) * 1_000_000_000 + ns
    stamp = cols.pop("timestamp", None)
    if t_ns is None and stamp is not None and stamp.dtype.kind in "iu":
        t_ns = stamp.astype(np.int64)
    return (t_ns if t_ns is not None else log_ns.copy()), cols


# -- lazy images ----------------------------------------------------------------------------

#: Field numbers of the foxglove image schemas: timestamp, frame_id, and the image's data.
_IMAGE_FIELDS: dict[str, dict[int, str]] = {
    "foxglove.RawImage": {1: "timestamp", 7: "frame_id", 2: "width", 3: "height",
                          4: "encoding", 5: "step", 6: "data"},
    "foxglove.CompressedImage": {1: "timestamp", 4: "frame_id", 3: "format", 2: "data"},
    "foxglove.CompressedVideo": {1: "timestamp", 2: "frame_id", 4: "format", 3: "data"},
}


def _varint(buf: memoryview | bytes, pos: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def _wire_fields(buf: memoryview | bytes) -> dict[int, Any]:
    """Top-level protobuf fields without copying length-delimited ones (memoryviews)."""
    out: dict[int, Any] = {}
    pos, n = 0, len(buf)
    view = memoryview(buf)
    while pos < n:
        tag, pos = _varint(view, pos)
        num, wt = tag >> 3, tag & 7
        if wt == 0:
            out[num], pos = _varint(view, pos)
        elif wt == 2:
            ln, pos = _varint(view, pos)
            out[num] = view[pos:pos + ln]
            pos += ln
        elif wt == 1:
            out[num] = int.from_bytes(view[pos:pos + 8], "little")
            pos += 8
        elif wt == 5:
            out[num] = int.from_bytes(view[pos:pos + 4], "little")
            pos += 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wt}")
    return out


def _image_row(schema: str, data: bytes | memoryview) -> dict[str, Any]:
    """Timestamp (ns) and frame attributes of an image message, the pixels left alone."""
    names = _IMAGE_FIELDS[schema]
    raw = _wire_fields(data)
    row: dict[str, Any] = {}
    for num, name in names.items():
        v = raw.get(num)
        if name == "data":
            row["bytes"] = len(v) if v is not None else 0
        elif name == "timestamp":
            ts = _wire_fields(v) if v is not None else {}
            row["timestamp"] = int(ts.get(1, 0)) * 1_000_000_000 + int(ts.get(2, 0))
        elif name in {"frame_id", "encoding", "format"}:
            row[name] = bytes(v).decode() if v is not None else ""
        else:
            row[name] = int(v) if v is not None else 0
    return row


class _FrameIndex:
    """Where every frame of an image stream is: (chunk, offset of its data in the chunk)."""

    def __init__(self, session: Session, schema: Schema, where: list[tuple[int, int, int]],
                 topic: str, loose: list[bytes]) -> None:
        self.session = session
        self.schema = schema
        self.where = where  # (chunk number or -1, start, end) of the message's payload
        self.topic = topic
        self.loose = {i: b for i, b in enumerate(loose) if where[i][0] < 0}

    def payload(self, i: int) -> tuple[Any, bytes]:
        k, s, e = self.where[i]
        if k < 0:
            return self.schema, self.loose[i]
        data = self.session._chunk_data(k)
        return self.schema, bytes(data[s:e])

    def decode(self, i: int) -> np.ndarray:
        _, data = self.payload(i)
        msg = decoder_for(self.schema)(data)
        name = self.schema.name
        if name == "foxglove.RawImage":
            return _raw_image_array(msg)
        if name == "foxglove.CompressedImage":
            import cv2

            img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ValueError(f"{self.topic} frame {i}: {msg.format} data does not decode")
            return np.asarray(img)
        raise ValueError(f"{self.topic}: {name} frames depend on earlier ones; decode the "
                         "stream with PyAV from Stream.frame_bytes(i)")


_RAW_DTYPES: dict[str, tuple[str, int]] = {
    "mono8": ("u1", 1), "8UC1": ("u1", 1), "mono16": ("<u2", 1), "16UC1": ("<u2", 1),
    "32FC1": ("<f4", 1), "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4),
    "bgra8": ("u1", 4), "8UC3": ("u1", 3),
}


def _raw_image_array(msg: Any) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(msg.data, np.uint8)
    spec = _RAW_DTYPES.get(msg.encoding)
    if spec is None:
        return buf[: h * step].reshape(h, step).copy()
    dtype, ch = spec
    rows = buf[: h * step].reshape(h, step)
    item = np.dtype(dtype).itemsize
    px = rows[:, : w * ch * item].copy().view(dtype)
    return px.reshape(h, w, ch) if ch > 1 else px.reshape(h, w)


@dataclass
class _Raw:
    """Raw messages of one channel: times, sequence numbers, payloads, where they are.

    For an image channel (``image``: its schema name) the payloads are not kept: ``where``
    says where each is, ``rows`` holds its timestamp and frame attributes, parsed while the
    chunk was at hand.
    """

    log: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pub: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    data: list[Any] = field(default_factory=list)
    where: list[tuple[int, int, int]] = field(default_factory=list)
    image: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)
    _parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)

    def add(self, log: np.ndarray, pub: np.ndarray, seq: np.ndarray) -> None:
        self._parts.append((log, pub, seq))

    def extend(self, other: _Raw) -> None:
        """Append another channel part's messages (not yet finished) after these."""
        self._parts.extend(other._parts)
        self.data.extend(other.data)
        self.where.extend(other.where)
        self.rows.extend(other.rows)

    def finish(self) -> None:
        """Join the parts and put the messages in log-time order (stable)."""
        if self._parts:
            self.log = np.concatenate([p[0] for p in self._parts]).astype(np.int64)
            self.pub = np.concatenate([p[1] for p in self._parts]).astype(np.int64)
            self.seq = np.concatenate([p[2] for p in self._parts]).astype(np.int64)
            self._parts = []
        if self.log.size > 1 and bool(np.any(np.diff(self.log) < 0)):
            order = np.argsort(self.log, kind="stable")
            self.log, self.pub, self.seq = self.log[order], self.pub[order], self.seq[order]
            idx = order.tolist()
            if self.data:
                self.data = [self.data[i] for i in idx]
            if self.where:
                self.where = [self.where[i] for i in idx]
            if self.rows:
                self.rows = [self.rows[i] for i in idx]


def _field(buf: np.ndarray, offs: np.ndarray, at: int, size: int) -> np.ndarray:
    """Little-endian unsigned ints of ``size`` bytes at ``offs + at`` (vectorised)."""
    idx = offs[:, None] + np.arange(at, at + size)
    return np.ascontiguousarray(buf[idx]).view(f"<u{size}").ravel()


def _record_offsets(data: bytes) -> dict[int, list[int]]:
    """Offsets of the message records of a decompressed chunk, by channel (a chunk without
    a usable message index)."""
    unpack = _MSG_HEAD.unpack_from
    head = _HEAD.unpack_from
    out: dict[int, list[int]] = {}
    pos, n = 0, len(data)
    while pos + 9 <= n:
        op, length = head(data, pos)
        if op == _MSG_OP and length >= 22:
            out.setdefault(unpack(data, pos + 9)[0], []).append(pos)
        pos += 9 + length
    return out


def _gather(data: bytes, k: int, offs: np.ndarray, raw: _Raw, lo: int, hi: int,
            want: str) -> None:
    """Append the messages at record offsets ``offs`` of chunk ``k`` to ``raw``."""
    if offs.size == 0:
        return
    buf = np.frombuffer(data, np.uint8)
    o = np.sort(offs.astype(np.int64))
    length = _field(buf, o, 1, 8).astype(np.int64)
    log = _field(buf, o, 15, 8).astype(np.int64)
    keep = (log >= lo) & (log < hi)
    if not keep.all():
        o, length, log = o[keep], length[keep], log[keep]
    raw.add(log, _field(buf, o, 23, 8).astype(np.int64), _field(buf, o, 11, 4))
    if want == "times":
        return
    starts = (o + 31).tolist()
    ends = (o + 9 + length).tolist()
    if want == "data":  # bytes slices: cheaper to make and to join than memoryviews
        raw.data.extend([data[a:b] for a, b in zip(starts, ends, strict=True)])
    else:  # images: where the payload is and its attributes, not the payload
        raw.data.extend([b""] * len(starts))
        raw.where.extend([(k, a, b) for a, b in zip(starts, ends, strict=True)])
        view = memoryview(data)
        raw.rows.extend([_image_row(raw.image, view[a:b])
                         for a, b in zip(starts, ends, strict=True)])


class _ChunkCache:
    """Decompressed chunks by file offset, the least recently used dropped first.

    Holds at most ``max_bytes`` of chunk data, and always the chunk read last (so a bound
    of 0 keeps one chunk, as consecutive frames of an image stream need). Thread-safe: the
    lock guards the table only; two threads missing the same chunk at once both decompress
    it (the same bytes), which costs time, never correctness.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max(0, int(max_bytes))
        self._lock = threading.Lock()
        self._table: OrderedDict[int, bytes] = OrderedDict()
        self.nbytes = 0
        self.hits = 0
        self.misses = 0

    def __contains__(self, offset: int) -> bool:
        """Whether a chunk is held (a peek: neither a hit nor a use)."""
        with self._lock:
            return offset in self._table

    def get(self, offset: int) -> bytes | None:
        with self._lock:
            data = self._table.get(offset)
            if data is None:
                self.misses += 1
                return None
            self._table.move_to_end(offset)
            self.hits += 1
            return data

    def put(self, offset: int, data: bytes) -> None:
        with self._lock:
            old = self._table.pop(offset, None)
            if old is not None:
                self.nbytes -= len(old)
            self._table[offset] = data
            self.nbytes += len(data)
            while self.nbytes > self.max_bytes and len(self._table) > 1:
                _, dropped = self._table.popitem(last=False)
                self.nbytes -= len(dropped)


# -- the session ----------------------------------------------------------------------------


class Session:
    """A session file opened for reading (see :func:`open_session`).

    Attributes
    ----------
    path
        The file.
    finalized
        The file has a footer and a summary that was used for indexed reads.
    damaged
        Damaged records skipped, and where reading stopped on a killed file: found while
        indexing a file without a usable summary, and as chunks are read in a finalized one
        (``processing.load.scan`` checks a whole file against its Statistics record).
    metadata
        Metadata records by name (``touchrig``, ``rig``, ``session_summary``, ...).
    attachments
        Attachment names.

    Parameters
    ----------
    path
        The session file.
    cache_bytes
        Bound of the cache of decompressed chunks, bytes (default 256 MiB; 0 keeps only the
        chunk read last).
    """

    def __init__(self, path: str | Path, *, cache_bytes: int = CHUNK_CACHE_BYTES) -> None:
        self.path = Path(path)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunks: list[_ChunkRef] = []
        self._loose: dict[int, list[tuple[int, int, int, bytes]]] = {}
        self._cache = _ChunkCache(cache_bytes)
        self._validated: set[int] = set()
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[str] = []
        self._attachment_at: dict[str, int] = {}  # name -> file offset of its record (first)
        self.damaged: list[str] = []
        self.finalized = False
        self.truncated_at: int | None = None
        self.statistics: Statistics | None = None
        self.library = ""
        if not self._open_indexed():
            self._open_sequential()
        self._events: list[dict[str, Any]] | None = None

    # -- opening -----------------------------------------------------------------------

    def _open_indexed(self) -> bool:
        """Use the summary of a finalized file; False when there is none to trust."""
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f, validate_crcs=True)
                summary = reader.get_summary()
                if summary is None or summary.statistics is None or (
                        summary.statistics.chunk_count and not summary.chunk_indexes) or \
                        any(not ci.message_index_offsets for ci in summary.chunk_indexes):
                    return False  # no index to trust: index it ourselves
                self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                self.attachments = [a.name for a in summary.attachment_indexes]
                for a in summary.attachment_indexes:
                    self._attachment_at.setdefault(a.name, a.offset)
                self.library = reader.get_header().library
        except Exception as err:  # no footer, a broken summary: read sequentially
            log.debug("%s: no usable summary (%s); reading it sequentially", self.path, err)
            return False
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        self.statistics = summary.statistics
        self._chunks = [
            _ChunkRef(ci.chunk_start_offset, ci.chunk_length, ci.message_start_time,
                      ci.message_end_time, frozenset(ci.message_index_offsets),
                      dict(ci.message_index_offsets))
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)]
        self.finalized = True
        return True

    def _open_sequential(self) -> None:
        state = _Scan()
        try:
            with open(self.path, "rb") as f:
                for op, pos, body in top_records(f, state, path=self.path,
                                                 validate_crcs=False):
                    self._index_record(op, pos, body, state)
        except ValueError as err:
            raise SessionError(str(err)) from err
        self.damaged = list(state.damaged)
        self.truncated_at = state.truncated_at
        if state.truncated_at is not None:
            self.damaged.append(f"reading stopped near byte {state.truncated_at}: "
                                f"{state.error}")

    def _index_record(self, op: int, pos: int, body: bytes, state: _Scan) -> None:
        if op == Opcode.CHUNK:
            try:
                start, end, data = chunk_payload(body)
                offs: dict[int, list[int]] = {}
                for iop, s, e in inner_records(data):
                    if iop == _MSG_OP:
                        offs.setdefault(_MSG_HEAD.unpack_from(data, s)[0], []).append(s - 9)
                    elif iop in {Opcode.SCHEMA, Opcode.CHANNEL}:
                        self._register(_record(iop, memoryview(data)[s:e]))
            except ChunkError as err:
                state.damaged.append(f"byte {pos}: chunk skipped: {err}")
                return
            self._validated.add(len(self._chunks))  # checked by chunk_payload above
            self._cache.put(pos, data)  # the first read after opening decompresses nothing
            self._chunks.append(_ChunkRef(
                pos, 9 + len(body), start, end, frozenset(offs), {},
                {c: np.array(v, dtype=np.int64) for c, v in offs.items()}))
        elif op == Opcode.MESSAGE:
            cid, seq, lt, pt = _MSG_HEAD.unpack_from(body, 0)
            self._loose.setdefault(cid, []).append((lt, pt, seq, bytes(body[22:])))
        elif op in {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.ATTACHMENT,
                    Opcode.HEADER, Opcode.STATISTICS}:
            try:
                r = _record(op, body)
            except Exception as err:
                state.damaged.append(f"byte {pos}: record 0x{op:02x} unreadable ({err})")
                return
            if isinstance(r, Attachment):
                self._attachment_at.setdefault(r.name, pos)
            self._register(r)

    def _register(self, r: Any) -> None:
        if isinstance(r, Schema):
            self._schemas.setdefault(r.id, r)
        elif isinstance(r, Channel):
            self._channels.setdefault(r.id, r)
        elif isinstance(r, Metadata):
            self.metadata[r.name] = dict(r.metadata)
        elif isinstance(r, Attachment):
            self.attachments.append(r.name)
        elif isinstance(r, Header):
            self.library = r.library
        elif isinstance(r, Statistics):
            self.statistics = r

    # -- chunks ------------------------------------------------------------------------

    def _chunk_data(self, k: int) -> bytes:
        """Decompressed records of chunk ``k``, from the chunk cache when it is there."""
        ref = self._chunks[k]
        cached = self._cache.get(ref.offset)
        if cached is not None:
            return cached
        with open(self.path, "rb") as f:
            f.seek(ref.offset)
            raw = f.read(ref.length)
        if len(raw) < 9 or raw[0] != Opcode.CHUNK:
            raise ChunkError(f"{self.path}: no chunk at byte {ref.offset} where the index "
                             f"says one is (opcode {raw[:1].hex() or 'none'})")
        _, _, data = chunk_payload(raw[9:], validate_crc=k not in self._validated)
        self._validated.add(k)  # a chunk's CRC is checked once per Session
        self._cache.put(ref.offset, data)
        return data

    def _offsets(self, k: int, cid: int, data: bytes) -> np.ndarray:
        """Record offsets of channel ``cid`` in chunk ``k``: from the file's message index
        (checked against the chunk), else by walking the chunk's records."""
        ref = self._chunks[k]
        if cid in ref.records:
            return ref.records[cid]
        at = ref.message_index.get(cid)
        if at is not None:
            try:
                offs = self._read_message_index(at, cid)
                buf = np.frombuffer(data, np.uint8)
                if offs.size and int(offs.max()) + 31 <= len(data) and \
                        bool(np.all(buf[offs] == _MSG_OP)) and \
                        bool(np.all(_field(buf, offs, 9, 2) == cid)):
                    return offs
            except (OSError, ValueError, struct.error):
                pass
            log.debug("%s: message index of chunk %d unusable; walking it", self.path, k)
        found = _record_offsets(data)
        return np.array(found.get(cid, []), dtype=np.int64)

    def _read_message_index(self, at: int, cid: int) -> np.ndarray:
        with open(self.path, "rb") as f:
            f.seek(at)
            head = f.read(9)
            op, length = _HEAD.unpack(head)
            body = f.read(length)
        if op != Opcode.MESSAGE_INDEX or len(body) < 6 or \
                struct.unpack_from("<H", body, 0)[0] != cid:
            raise ValueError(f"no message index of channel {cid} at byte {at}")
        n = struct.unpack_from("<I", body, 2)[0]
        pairs = np.frombuffer(body, dtype="<u8", count=n // 8, offset=6).reshape(-1, 2)
        return pairs[:, 1].astype(np.int64)

    def _messages(self, wants: Mapping[int, str], start_ns: int | None,
                  end_ns: int | None) -> dict[int, _Raw]:
        """Raw messages of some channels in [start_ns, end_ns), by log time, per channel,
        in one pass over the chunks.

        ``wants``: channel id -> ``data`` (payloads), ``where`` (where each payload is) or
        ``times``.

        The chunks held by the chunk cache are visited first, then the others (each part
        put back in file order): a pass over a file larger than the cache then still finds
        the cache's share of it there, where a pass in file order would find none (each
        chunk evicted just before it is needed again).
        """
        cids = set(wants)
        out: dict[int, _Raw] = {c: _Raw(image=self._schema_of(c) if w == "where" else "")
                                for c, w in wants.items()}
        lo = -1 if start_ns is None else start_ns
        hi = (1 << 63) - 1 if end_ns is None else end_ns
        todo = [k for k, ref in enumerate(self._chunks) if ref.channels & cids
                and not (ref.end_ns < lo or ref.start_ns >= hi)]
        held = [k for k in todo if self._chunks[k].offset in self._cache]
        if held:
            first = set(held)
            todo = held + [k for k in todo if k not in first]
        parts: dict[int, list[tuple[int, _Raw]]] = {c: [] for c in cids}
        for k in todo:
            ref = self._chunks[k]
            here = ref.channels & cids
            try:
                data = self._chunk_data(k)
            except (ChunkError, OSError) as err:
                note = f"byte {ref.offset}: chunk skipped: {err}"
                if note not in self.damaged:
                    self.damaged.append(note)
                    log.warning("%s: %s", self.path, note)
                continue
            for cid in here:
                part = _Raw(image=out[cid].image)
                _gather(data, k, self._offsets(k, cid, data), part, lo, hi, wants[cid])
                parts[cid].append((k, part))
        for cid in cids:
            raw, want = out[cid], wants[cid]
            for _, part in sorted(parts[cid], key=itemgetter(0)):
                raw.extend(part)
            loose = [m for m in self._loose.get(cid, []) if lo <= m[0] < hi]
            if loose:
                raw.add(np.array([m[0] for m in loose], dtype=np.int64),
                        np.array([m[1] for m in loose], dtype=np.int64),
                        np.array([m[2] for m in loose], dtype=np.int64))
                if want != "times":
                    raw.data.extend(m[3] for m in loose)
                if want == "where":
                    raw.where.extend((-1, 0, 0) for _ in loose)
                    raw.rows.extend(_image_row(raw.image, m[3]) for m in loose)
        for raw in out.values():
            raw.finish()
        return out

    # -- public ------------------------------------------------------------------------

    @property
    def topics(self) -> list[str]:
        """Every topic in the file, sorted."""
        return sorted({c.topic for c in self._channels.values()})

    def channel(self, topic: str) -> Channel:
        """The MCAP channel record of a topic.

        Raises
        ------
        SessionError
            When the file has no such topic.
        """
        for c in self._channels.values():
            if c.topic == topic:
                return c
        raise SessionError(f"{self.path} has no topic {topic!r}; its topics: "
                           f"{', '.join(self.topics)}")

    def schema_name(self, topic: str) -> str:
        """The schema name of a topic."""
        sch = self._schemas.get(self.channel(topic).schema_id)
        return sch.name if sch else ""

    def stream(self, topic: str, *, start_ns: int | None = None,
               end_ns: int | None = None) -> Stream:
        """One topic as arrays, optionally only messages with ``start_ns <= log_time <
        end_ns`` (session time, ns).

        Image topics come back lazy (times and frame attributes; decode with
        :meth:`Stream.frame`). To read several topics, :meth:`streams` reads them in one
        pass over the chunks.

        Raises
        ------
        SessionError
            When the file has no such topic.
        """
        return self.streams([topic], start_ns=start_ns, end_ns=end_ns)[topic]

    def streams(self, topics: Iterable[str], *, start_ns: int | None = None,
                end_ns: int | None = None) -> dict[str, Stream]:
        """Several topics as arrays (each what :meth:`stream` gives), read in one pass over
        the chunks; optionally only messages with ``start_ns <= log_time < end_ns``
        (session time, ns).

        Raises
        ------
        SessionError
            When the file has no such topic.
        """
        chans = {t: self.channel(t) for t in topics}
        wants = {ch.id: "where" if self._is_image(ch) else "data" for ch in chans.values()}
        raws = self._messages(wants, start_ns, end_ns)
        return {t: self._stream_of(t, ch, raws[ch.id]) for t, ch in chans.items()}

    def _schema_of(self, cid: int) -> str:
        sch = self._schemas.get(self._channels[cid].schema_id)
        return sch.name if sch else ""

    def _is_image(self, ch: Channel) -> bool:
        sch = self._schemas.get(ch.schema_id)
        return sch is not None and sch.name in IMAGE_SCHEMAS and \
            ch.message_encoding == "protobuf"

    def _stream_of(self, topic: str, ch: Channel, raw: _Raw) -> Stream:
        """A :class:`Stream` from a channel's raw messages (decoded here)."""
        sch = self._schemas.get(ch.schema_id)
        name = sch.name if sch else ""
        frames = None
        if self._is_image(ch):
            assert sch is not None
            rows = raw.rows
            frames = _FrameIndex(self, sch, raw.where, topic, raw.data)
        else:
            rows = self._decode_rows(ch, sch, raw.data)
        t_ns, cols = _table(rows, raw.log)
        meta = dict(ch.metadata)
        try:
            units = json.loads(meta.get(CH_UNITS, "") or "{}")
        except ValueError:
            units = {}
        nominal = meta.get(CH_NOMINAL_RATE_HZ, "")
        return Stream(topic, name, t_ns, raw.log, raw.pub, raw.seq, cols,
                      units if isinstance(units, dict) else {},
                      float(nominal) if nominal else None, meta.get(CH_FRAME_ID, ""),
                      meta.get(CH_DEVICE, ""), meta, frames)

    def times(self, topic: str, *, start_ns: int | None = None,
              end_ns: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(log_time_ns, publish_time_ns, sequence)`` of a topic without decoding payloads
        (int64 arrays in log-time order): what the clock refit needs."""
        return self.times_of([topic], start_ns=start_ns, end_ns=end_ns)[topic]

    def attachment(self, name: str) -> bytes:
        """The data of the first attachment called ``name``.

        Raises
        ------
        SessionError
            When the file has no such attachment, or its record cannot be read.
        """
        at = self._attachment_at.get(name)
        if at is None:
            raise SessionError(f"{self.path} has no attachment {name!r}; its attachments: "
                               f"{', '.join(self.attachments) or 'none'}")
        with open(self.path, "rb") as f:
            f.seek(at)
            head = f.read(9)
            if len(head) != 9 or head[0] != Opcode.ATTACHMENT:
                raise SessionError(f"{self.path}: byte {at} is not the attachment {name!r}")
            body = f.read(int.from_bytes(head[1:9], "little"))
        try:
            r = _record(Opcode.ATTACHMENT, body)
        except Exception as err:
            raise SessionError(f"{self.path}: attachment {name!r} at byte {at} is unreadable "
                               f"({err})") from err
        return bytes(r.data)

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """The channel metadata of a topic (device, plugin, nominal rate, units, frame)."""
        return dict(self.channel(topic).metadata)

    def _decode_rows(self, ch: Channel, sch: Schema | None,
                     datas: Sequence[bytes]) -> list[dict[str, Any]]:
        if ch.message_encoding == "json":
            if not datas:
                return []
            try:
                docs = _loads(b"[" + b",".join(datas) + b"]")
            except ValueError:
                docs = [self._json_or_none(d) for d in datas]
            return [d if isinstance(d, dict) else {"value": d} for d in docs]
        if ch.message_encoding == "protobuf" and sch is not None:
            dec = decoder_for(sch)
            rows = [_proto_dict(dec(bytes(d))) for d in datas]
            if sch.name == "foxglove.Grid":
                for r in rows:
                    _grid_cells(r)
            return rows
        return [{"data": bytes(d)} for d in datas]

    def _json_or_none(self, data: bytes) -> Any:
        try:
            return _loads(bytes(data))
        except ValueError:
            log.warning("%s: a JSON message does not parse; kept as None", self.path)
            return {}

    def messages(self, topic: str, *, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[int, Any]]:
        """``(log_time_ns, decoded payload)`` of a topic in log-time order."""
        yield from self.messages_of([topic], start_ns=start_ns, end_ns=end_ns)[topic]

    def messages_of(self, topics: Iterable[str], *, start_ns: int | None = None,
                    end_ns: int | None = None) -> dict[str, list[tuple[int, Any]]]:
        """``(log_time_ns, decoded payload)`` of several topics, read in one pass."""
        chans = {t: self.channel(t) for t in topics}
        raws = self._messages({c.id: "data" for c in chans.values()}, start_ns, end_ns)
        out: dict[str, list[tuple[int, Any]]] = {}
        for topic, ch in chans.items():
            sch = self._schemas.get(ch.schema_id)
            raw = raws[ch.id]
            if ch.message_encoding == "json":
                dec: Any = _loads
            elif ch.message_encoding == "protobuf" and sch is not None:
                dec = decoder_for(sch)
            else:
                dec = bytes
            out[topic] = [(t, dec(bytes(d)))
                          for t, d in zip(raw.log.tolist(), raw.data, strict=True)]
        return out

    def times_of(self, topics: Iterable[str], *, start_ns: int | None = None,
                 end_ns: int | None = None) -> dict[str, tuple[np.ndarray, np.ndarray,
                                                               np.ndarray]]:
        """:meth:`times` of several topics, read in one pass over the chunks."""
        chans = {t: self.channel(t) for t in topics}
        raws = self._messages({c.id: "times" for c in chans.values()}, start_ns, end_ns)
        return {t: (raws[c.id].log, raws[c.id].pub, raws[c.id].seq) for t, c in chans.items()}

    @property
    def events(self) -> list[dict[str, Any]]:
        """The ``/session/events`` stream: ``time_ns``, ``start_ns``, ``end_ns``, ``kind``
        and the event's metadata (strings), in time order."""
        if self._events is None:
            evs: list[dict[str, Any]] = []
            if any(c.topic == EVENTS_TOPIC for c in self._channels.values()):
                for t, msg in self.messages(EVENTS_TOPIC):
                    evs.append(_event_dict(msg, t))
            self._events = evs
        return self._events

    @property
    def trials(self) -> list[Trial]:
        """One row per trial, from the ``trial_start`` and ``trial_stop`` events."""
        rows: dict[int, dict[str, Any]] = {}
        for e in self.events:
            if e["kind"] == EV_TRIAL_START:
                rows[int(e["trial"])] = {"e": e, "stop": None, "completed": False}
            elif e["kind"] == EV_TRIAL_STOP and int(e.get("trial", -1)) in rows:
                r = rows[int(e["trial"])]
                r["stop"] = e["start_ns"] if e["end_ns"] == e["start_ns"] else e["end_ns"]
                r["completed"] = str(e.get("completed", "")).lower() in {"yes", "true", "1"}
        out = []
        for k, r in sorted(rows.items()):
            e = r["e"]
            out.append(Trial(k, int(e.get("block", -1)), str(e.get("label", "")),
                             str(e.get("gesture", "")), str(e.get("level", "")),
                             str(e.get("direction", "")), int(e["start_ns"]), r["stop"],
                             bool(r["completed"])))
        return out


def _event_dict(msg: Any, log_time: int) -> dict[str, Any]:
    if isinstance(msg, dict):  # a JSON event
        return {"time_ns": log_time, **msg}
    meta = {kv.key: kv.value for kv in msg.metadata}
    return {"time_ns": log_time, "start_ns": msg.start_time.ToNanoseconds(),
            "end_ns": msg.end_time.ToNanoseconds(), "kind": meta.pop("kind", ""), **meta}


def open_session(path: str | Path, *, cache_bytes: int = CHUNK_CACHE_BYTES) -> Session:
    """Open a session file (finalized, killed or damaged) for reading as arrays.

    Parameters
    ----------
    path
        The ``.mcap`` session file; it is only read.
    cache_bytes
        Bound of the Session's cache of decompressed chunks, bytes (default 256 MiB; 0
        keeps only the chunk read last).

    Raises
    ------
    FileNotFoundError
        When there is no such file.
    SessionError
        When it is not an MCAP file.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such session file")
    return Session(p, cache_bytes=cache_bytes)
