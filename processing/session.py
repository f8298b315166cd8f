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
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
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

__all__ = ["IMAGE_SCHEMAS", "Session", "SessionError", "Stream", "Trial", "open_session"]

#: Schemas whose payloads are images: read lazily.
IMAGE_SCHEMAS = frozenset({"foxglove.RawImage", "foxglove.CompressedImage",
                           "foxglove.CompressedVideo"})
_MSG_HEAD = struct.Struct("<HIQQ")
_HEAD = struct.Struct("<BQ")
_MSG_OP = int(Opcode.MESSAGE)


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


def _flatten(doc: dict[str, Any], prefix: str, out: dict[str, Any]) -> None:
    for k, v in doc.items():
        if isinstance(v, dict):
            _flatten(v, f"{prefix}{k}.", out)
        else:
            out[prefix + k] = v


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
    if isinstance(first, int) and all(type(v) is int for v in values):
        try:
            return np.array(values, dtype=np.int64)
        except OverflowError:
            return np.array(values, dtype=np.float64)
    if isinstance(first, int | float):
        try:
            arr = np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            return np.array(values, dtype=object)
        return arr
    if isinstance(first, str):
        return np.array(["" if v is None else v for v in values], dtype=str)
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


def _columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    keys: dict[str, None] = {}
    for r in rows[:1]:
        keys.update(dict.fromkeys(r))
    if any(r.keys() != rows[0].keys() for r in rows[1:]):
        for r in rows:
            keys.update(dict.fromkeys(r))
    return {k: _column([r.get(k) for r in rows]) for k in keys}


def _ts_ns(value: Any) -> int | None:
    if isinstance(value, dict):
        try:
            return int(value["sec"]) * 1_000_000_000 + int(value.get("nsec", 0))
        except (KeyError, TypeError, ValueError):
            return None
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    return None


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


def _image_row(schema: str, data: bytes) -> dict[str, Any]:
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
    """Raw messages of one channel: times, sequence numbers, payloads, where they are."""

    log: list[int] = field(default_factory=list)
    pub: list[int] = field(default_factory=list)
    seq: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)
    where: list[tuple[int, int, int]] = field(default_factory=list)

    def sort(self) -> None:
        """Put the messages in log-time order (stable), if they are not."""
        lt = self.log
        if all(lt[i] <= lt[i + 1] for i in range(len(lt) - 1)):
            return
        order = sorted(range(len(lt)), key=lt.__getitem__)
        self.log = [lt[i] for i in order]
        self.pub = [self.pub[i] for i in order]
        self.seq = [self.seq[i] for i in order]
        if self.data:
            self.data = [self.data[i] for i in order]
        if self.where:
            self.where = [self.where[i] for i in order]


def _collect(data: bytes, k: int, out: dict[int, _Raw], lo: int, hi: int,
             want: str) -> None:
    """Append the messages of chunk ``k`` (decompressed ``data``) to ``out`` by channel."""
    unpack = _MSG_HEAD.unpack_from
    head = _HEAD.unpack_from
    pos, n = 0, len(data)
    while pos + 9 <= n:
        op, length = head(data, pos)
        s = pos + 9
        pos = s + length
        if op != _MSG_OP:
            continue
        cid, seq, lt, pt = unpack(data, s)
        raw = out.get(cid)
        if raw is None or lt < lo or lt >= hi:
            continue
        raw.log.append(lt)
        raw.pub.append(pt)
        raw.seq.append(seq)
        if want == "data":
            raw.data.append(data[s + 22:pos])
        elif want == "where":  # images: keep where the payload is, not the payload
            raw.data.append(b"")
            raw.where.append((k, s + 22, pos))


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
        Damaged records skipped while indexing, and where reading stopped on a killed file.
    metadata
        Metadata records by name (``touchrig``, ``rig``, ``session_summary``, ...).
    attachments
        Attachment names.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunks: list[_ChunkRef] = []
        self._loose: dict[int, list[tuple[int, int, int, bytes]]] = {}
        self._cache: tuple[int, bytes] | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[str] = []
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
                        summary.statistics.chunk_count and not summary.chunk_indexes):
                    return False
                self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                self.attachments = [a.name for a in summary.attachment_indexes]
                self.library = reader.get_header().library
        except Exception as err:  # no footer, a broken summary: read sequentially
            log.debug("%s: no usable summary (%s); reading it sequentially", self.path, err)
            return False
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        self.statistics = summary.statistics
        self._chunks = [
            _ChunkRef(ci.chunk_start_offset, ci.chunk_length, ci.message_start_time,
                      ci.message_end_time, frozenset(ci.message_index_offsets))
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
                chans = set()
                for iop, s, e in inner_records(data):
                    if iop == _MSG_OP:
                        chans.add(_MSG_HEAD.unpack_from(data, s)[0])
                    elif iop in {Opcode.SCHEMA, Opcode.CHANNEL}:
                        self._register(_record(iop, memoryview(data)[s:e]))
            except ChunkError as err:
                state.damaged.append(f"byte {pos}: chunk skipped: {err}")
                return
            self._chunks.append(_ChunkRef(pos, 9 + len(body), start, end, frozenset(chans)))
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
        """Decompressed records of chunk ``k`` (the last one is kept)."""
        cache = self._cache
        if cache is not None and cache[0] == k:
            return cache[1]
        ref = self._chunks[k]
        with open(self.path, "rb") as f:
            f.seek(ref.offset)
            raw = f.read(ref.length)
        if len(raw) < 9 or raw[0] != Opcode.CHUNK:
            raise ChunkError(f"{self.path}: no chunk at byte {ref.offset} where the index "
                             f"says one is (opcode {raw[:1].hex() or 'none'})")
        _, _, data = chunk_payload(raw[9:])
        self._cache = (k, data)
        return data

    def _messages(self, cids: set[int], start_ns: int | None, end_ns: int | None,
                  want: str = "data") -> dict[int, _Raw]:
        """Raw messages of some channels in [start_ns, end_ns), by log time, per channel.

        ``want``: ``data`` (payloads), ``where`` (where each payload is) or ``times``.
        """
        out: dict[int, _Raw] = {c: _Raw() for c in cids}
        lo = -1 if start_ns is None else start_ns
        hi = 1 << 64 if end_ns is None else end_ns
        for k, ref in enumerate(self._chunks):
            if not (ref.channels & cids) or ref.end_ns < lo or ref.start_ns >= hi:
                continue
            try:
                data = self._chunk_data(k)
            except (ChunkError, OSError) as err:
                note = f"byte {ref.offset}: chunk skipped: {err}"
                if note not in self.damaged:
                    self.damaged.append(note)
                    log.warning("%s: %s", self.path, note)
                continue
            _collect(data, k, out, lo, hi, want)
        for cid in cids:
            raw = out[cid]
            for lt, pt, seq, body in self._loose.get(cid, []):
                if lo <= lt < hi:
                    raw.log.append(lt)
                    raw.pub.append(pt)
                    raw.seq.append(seq)
                    if want != "times":
                        raw.data.append(body)
                    if want == "where":
                        raw.where.append((-1, 0, 0))
        for raw in out.values():
            raw.sort()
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
        :meth:`Stream.frame`).

        Raises
        ------
        SessionError
            When the file has no such topic.
        """
        ch = self.channel(topic)
        sch = self._schemas.get(ch.schema_id)
        name = sch.name if sch else ""
        image = name in IMAGE_SCHEMAS and ch.message_encoding == "protobuf"
        raw = self._messages({ch.id}, start_ns, end_ns, "where" if image else "data")[ch.id]
        frames = None
        if image:
            assert sch is not None
            rows = [_image_row(name, self._payload_at(w, d))
                    for w, d in zip(raw.where, raw.data, strict=True)]
            frames = _FrameIndex(self, sch, raw.where, topic, raw.data)
        else:
            rows = self._decode_rows(ch, sch, raw.data)
        lt, pt, seq = raw.log, raw.pub, raw.seq
        log_ns = np.array(lt, dtype=np.int64)
        t_list = [_ts_ns(r.pop("timestamp", None)) for r in rows]
        if rows and any(t is None for t in t_list):
            t_ns = log_ns.copy()
        else:
            t_ns = np.array(t_list, dtype=np.int64)
        flat_rows = []
        for r in rows:
            if any(isinstance(v, dict) for v in r.values()):
                out: dict[str, Any] = {}
                _flatten(r, "", out)
                flat_rows.append(out)
            else:
                flat_rows.append(r)
        meta = dict(ch.metadata)
        try:
            units = json.loads(meta.get(CH_UNITS, "") or "{}")
        except ValueError:
            units = {}
        nominal = meta.get(CH_NOMINAL_RATE_HZ, "")
        return Stream(topic, name, t_ns, log_ns, np.array(pt, dtype=np.int64),
                      np.array(seq, dtype=np.int64), _columns(flat_rows) if flat_rows else {},
                      units if isinstance(units, dict) else {},
                      float(nominal) if nominal else None, meta.get(CH_FRAME_ID, ""),
                      meta.get(CH_DEVICE, ""), meta, frames)

    def times(self, topic: str, *, start_ns: int | None = None,
              end_ns: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(log_time_ns, publish_time_ns, sequence)`` of a topic without decoding payloads
        (int64 arrays in log-time order): what the clock refit needs."""
        ch = self.channel(topic)
        raw = self._messages({ch.id}, start_ns, end_ns, "times")[ch.id]
        return (np.array(raw.log, dtype=np.int64), np.array(raw.pub, dtype=np.int64),
                np.array(raw.seq, dtype=np.int64))

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """The channel metadata of a topic (device, plugin, nominal rate, units, frame)."""
        return dict(self.channel(topic).metadata)

    def _payload_at(self, where: tuple[int, int, int], loose: bytes) -> bytes:
        k, s, e = where
        if k < 0:
            return loose
        return self._chunk_data(k)[s:e]

    def _decode_rows(self, ch: Channel, sch: Schema | None,
                     datas: Sequence[bytes]) -> list[dict[str, Any]]:
        if ch.message_encoding == "json":
            if not datas:
                return []
            try:
                docs = json.loads(b"[" + b",".join(datas) + b"]")
            except ValueError:
                docs = [self._json_or_none(d) for d in datas]
            return [d if isinstance(d, dict) else {"value": d} for d in docs]
        if ch.message_encoding == "protobuf" and sch is not None:
            dec = decoder_for(sch)
            return [_proto_dict(dec(d)) for d in datas]
        return [{"data": bytes(d)} for d in datas]

    def _json_or_none(self, data: bytes) -> Any:
        try:
            return json.loads(data)
        except ValueError:
            log.warning("%s: a JSON message does not parse; kept as None", self.path)
            return {}

    def messages(self, topic: str, *, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[int, Any]]:
        """``(log_time_ns, decoded payload)`` of a topic in log-time order."""
        ch = self.channel(topic)
        sch = self._schemas.get(ch.schema_id)
        raw = self._messages({ch.id}, start_ns, end_ns)[ch.id]
        for t, d in zip(raw.log, raw.data, strict=True):
            if ch.message_encoding == "json":
                yield t, json.loads(d)
            elif ch.message_encoding == "protobuf" and sch is not None:
                yield t, decoder_for(sch)(d)
            else:
                yield t, d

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


def open_session(path: str | Path) -> Session:
    """Open a session file (finalized, killed or damaged) for reading as arrays.

    Parameters
    ----------
    path
        The ``.mcap`` session file; it is only read.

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
    return Session(p)
