"""Reading session files, whole or broken.

Everything here reads the MCAP file only; no driver and no session runner is imported, so it
runs on a laptop, in a notebook or on a cluster long after the rig is gone.

The reader walks the file record by record (:func:`iter_records`): it works for finalized
files and for files whose writer was killed (reading stops cleanly at the first incomplete
record and reports where, :attr:`SessionSummary.truncated_at`), and it steps over a damaged
chunk (bad CRC, undecompressable, an unknown opcode) and keeps every intact record after it,
noting the damage (:attr:`SessionSummary.damaged`). :func:`recover` rewrites such a file into
a finalized one. Arrays per stream come from :func:`processing.session.open_session`.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import threading
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

from isal.isal_zlib import crc32 as _crc32  # zlib's CRC-32 at 12 GB/s (zlib's: 2)
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)

from devices.sessionfile import EVENTS_TOPIC

log = logging.getLogger(__name__)

__all__ = [
    "MAGIC",
    "DecodedMessage",
    "SessionSummary",
    "StreamSummary",
    "chunk_payload",
    "copy_records",
    "decode_message",
    "decoder_for",
    "inner_records",
    "iter_records",
    "read_messages",
    "recover",
    "scan",
    "top_records",
]

#: The eight bytes an MCAP file starts and ends with.
MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class ChunkError(ValueError):
    """A chunk that cannot be read (bad CRC, bad compression, truncated inside)."""


@dataclass
class _Scan:
    """Where a sequential read ended and what it stepped over.

    Attributes
    ----------
    finalized
        A footer (and the closing magic) was reached.
    truncated_at
        Byte offset where reading stopped before a footer, else None.
    error
        Why reading stopped.
    damaged
        One line per damaged record that was skipped (offset, what, what to do).
    statistics
        The file's own Statistics record, when it was read.
    """

    finalized: bool = False
    truncated_at: int | None = None
    error: str = ""
    damaged: list[str] = field(default_factory=list)
    statistics: Statistics | None = None


def top_records(f: Any, state: _Scan, *, path: str | Path = "",
                validate_crcs: bool = True) -> Iterator[tuple[int, int, bytes]]:
    """Every whole top-level record of an open MCAP file: ``(opcode, offset, body)``.

    Stops quietly at an incomplete record (a killed writer), noting the offset in ``state``;
    stops after the footer. The data section's CRC is checked when ``validate_crcs``.

    Raises
    ------
    ValueError
        When the file does not start with the MCAP magic.
    """
    magic = f.read(8)
    if magic != MAGIC:
        raise ValueError(f"{path} is not an MCAP file (it starts with {magic[:8]!r})")
    try:
        size = os.fstat(f.fileno()).st_size
    except (AttributeError, OSError):
        size = None
    pos = 8
    crc = zlib.crc32(magic) if validate_crcs else 0
    in_data = True
    while True:
        head = f.read(9)
        if len(head) < 9:
            state.truncated_at = pos
            state.error = "no footer" if not head else "truncated record header"
            break
        op, length = _HEAD.unpack(head)
        if size is not None and pos + 9 + length > size:
            state.truncated_at = pos
            state.error = (f"record 0x{op:02x} at byte {pos} claims {length} bytes, "
                           f"the file ends {size - pos - 9} bytes later")
            break
        body = f.read(length)
        if len(body) < length:
            state.truncated_at = pos
            state.error = f"record 0x{op:02x} at byte {pos} is cut short"
            break
        if op == Opcode.DATA_END:
            in_data = False
            want = _U32.unpack_from(body, 0)[0] if len(body) >= 4 else 0
            if validate_crcs and want and want != crc:
                state.damaged.append(f"byte {pos}: the data section's CRC does not match "
                                     f"(expected {want:#010x}, found {crc:#010x})")
        elif validate_crcs and in_data:
            crc = zlib.crc32(body, zlib.crc32(head, crc))
        yield op, pos, body
        pos += 9 + length
        if op == Opcode.FOOTER:
            if f.read(8) == MAGIC:
                state.finalized = True
            else:
                state.truncated_at = pos
                state.error = "the closing magic after the footer is missing"
            break


def chunk_payload(body: bytes, *, validate_crc: bool = True) -> tuple[int, int, bytes]:
    """A chunk record's ``(message_start_time, message_end_time, records)``, decompressed.

    Raises
    ------
    ChunkError
        When the chunk is cut short, its compression is unknown or broken, or its CRC fails.
    """
    try:
        start, end, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
        clen = _U32.unpack_from(body, 28)[0]
        compression = body[32:32 + clen].decode()
        dlen = _U64.unpack_from(body, 32 + clen)[0]
    except (struct.error, UnicodeDecodeError) as err:
        raise ChunkError(f"chunk header unreadable ({err})") from err
    data = body[40 + clen:40 + clen + dlen]
    if len(data) < dlen:
        raise ChunkError(f"chunk data cut short ({len(data)} of {dlen} bytes)")
    try:
        if compression == "zstd":
            import zstandard

            data = zstandard.decompress(data, usize)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(data)
        elif compression:
            raise ChunkError(f"unknown chunk compression {compression!r}")
    except ChunkError:
        raise
    except Exception as err:
        raise ChunkError(f"{compression} decompression failed ({err})") from err
    if len(data) != usize:
        raise ChunkError(f"chunk decompressed to {len(data)} bytes, its header says {usize}")
    if validate_crc and ucrc and (found := _crc32(data)) != ucrc:
        raise ChunkError(f"chunk CRC mismatch (expected {ucrc:#010x}, "
                         f"found {found:#010x})")
    return start, end, data


def inner_records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """``(opcode, body_start, body_end)`` of every record inside a decompressed chunk.

    Raises
    ------
    ChunkError
        When a record inside runs past the chunk's end.
    """
    n = len(data)
    pos = 0
    unpack = _HEAD.unpack_from
    while pos + 9 <= n:
        op, length = unpack(data, pos)
        start = pos + 9
        end = start + length
        if end > n:
            raise ChunkError(f"a record inside the chunk at offset {pos} runs past its end")
        yield op, start, end
        pos = end


_READERS: dict[int, Callable[[ReadDataStream, int], Any]] = {
    Opcode.HEADER: lambda s, n: Header.read(s),
    Opcode.FOOTER: lambda s, n: Footer.read(s),
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: Message.read,
    Opcode.ATTACHMENT: lambda s, n: Attachment.read(s),
    Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.STATISTICS: lambda s, n: Statistics.read(s),
}
#: Records a reader of the data skips (indexes, offsets): known, not damage.
_SKIPPED = {Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
            Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET, Opcode.DATA_END}


def _record(op: int, body: bytes | memoryview) -> Any:
    return _READERS[op](ReadDataStream(BytesIO(body)), len(body))


def iter_records(path: str | Path, state: _Scan | None = None) -> Iterator[Any]:
    """Every readable record of a session file in order (``mcap.records`` objects).

    Chunks are opened and their records yielded. A damaged chunk (CRC, compression, an
    unknown opcode in its place) is skipped and noted in ``state.damaged``; reading goes on
    with the next record. Reading stops quietly at an incomplete tail (a killed writer).

    Parameters
    ----------
    path
        The MCAP file.
    state
        Filled in with whether a footer was reached, where reading stopped otherwise, what
        was skipped, and the file's Statistics record.
    """
    state = state if state is not None else _Scan()
    with open(path, "rb") as f:
        for op, pos, body in top_records(f, state, path=path):
            if op == Opcode.CHUNK:
                try:
                    _, _, data = chunk_payload(body)
                    inner = [(iop, s, e) for iop, s, e in inner_records(data)]
                except ChunkError as err:
                    state.damaged.append(f"byte {pos}: chunk skipped: {err}")
                    log.warning("%s: chunk at byte %d skipped: %s", path, pos, err)
                    continue
                view = memoryview(data)
                for iop, s, e in inner:
                    if iop in _READERS:
                        yield _record(iop, view[s:e])
            elif op in _READERS:
                try:
                    r = _record(op, body)
                except Exception as err:
                    state.damaged.append(f"byte {pos}: record 0x{op:02x} unreadable ({err})")
                    continue
                if isinstance(r, Statistics):
                    state.statistics = r
                yield r
            elif op not in _SKIPPED:
                state.damaged.append(f"byte {pos}: unknown record opcode 0x{op:02x} "
                                     f"({len(body)} bytes) skipped")
    if state.truncated_at is not None:
        log.info("%s: reading stopped near byte %d (%s)", path, state.truncated_at, state.error)


# -- decoding -------------------------------------------------------------------------------

_DECODERS: dict[tuple[str, str, bytes], Callable[[bytes], Any]] = {}
_DECODERS_LOCK = threading.Lock()


def decoder_for(schema: Schema) -> Callable[[bytes], Any]:
    """The protobuf decoder of a schema: built once per schema (name and definition), shared.

    Safe under threads: the table is only written under a lock and a decoder is never
    replaced; a schema's identity is its name, encoding and bytes (not the file's schema id,
    which another file reuses for another schema).
    """
    key = (schema.encoding, schema.name, schema.data)
    dec = _DECODERS.get(key)
    if dec is None:
        with _DECODERS_LOCK:
            dec = _DECODERS.get(key)
            if dec is None:
                from mcap_protobuf.decoder import DecoderFactory

                made = DecoderFactory().decoder_for("protobuf", schema)
                if made is None:
                    raise ValueError(f"schema {schema.name} ({schema.encoding}) has no "
                                     "protobuf decoder")
                dec = made
                _DECODERS[key] = dec
    return dec


def decode_message(schema: Schema | None, channel: Channel, data: bytes) -> Any:
    """Decode one message: protobuf to a message object, JSON to a dict, else the bytes."""
    if channel.message_encoding == "json":
        return json.loads(data)
    if channel.message_encoding == "protobuf" and schema is not None:
        return decoder_for(schema)(data)
    return data


@dataclass(frozen=True)
class DecodedMessage:
    """One message with its times and decoded payload."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    message: Any
    schema_name: str


def read_messages(path: str | Path, topics: Iterable[str] | None = None,
                  *, decode: bool = True) -> Iterator[DecodedMessage]:
    """Messages of a session in file order, decoded.

    Parameters
    ----------
    path
        The session file (finalized or not).
    topics
        Only these topics (all when None).
    decode
        Decode payloads (else ``message`` is the raw bytes).
    """
    wanted = set(topics) if topics is not None else None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for r in iter_records(path):
        if isinstance(r, Schema):
            schemas[r.id] = r
        elif isinstance(r, Channel):
            channels[r.id] = r
        elif isinstance(r, Message):
            ch = channels.get(r.channel_id)
            if ch is None or (wanted is not None and ch.topic not in wanted):
                continue
            sch = schemas.get(ch.schema_id)
            msg = decode_message(sch, ch, r.data) if decode else r.data
            yield DecodedMessage(ch.topic, r.log_time, r.publish_time, r.sequence, msg,
                                 sch.name if sch else "")


# -- summary --------------------------------------------------------------------------------


@dataclass
class StreamSummary:
    """Figures of one stream of a session file."""

    topic: str
    schema: str
    count: int = 0
    rate_hz: float = 0.0
    nominal_rate_hz: float | None = None
    dropped: int = 0
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    bytes: int = 0
    segments: int = 0
    _last_seq: int | None = field(default=None, repr=False)

    def note(self, r: Message) -> None:
        """Count one message of this stream (in file order)."""
        self.count += 1
        self.bytes += len(r.data)
        if self.first_log_ns is None:
            self.first_log_ns = r.log_time
            self.segments = 1
        self.last_log_ns = r.log_time
        seq = r.sequence
        if self._last_seq is not None:
            if seq > self._last_seq + 1:
                self.dropped += seq - self._last_seq - 1
            elif seq < self._last_seq:
                self.segments += 1  # the device restarted its counter (a reconnect)
        self._last_seq = seq

    def as_dict(self) -> dict[str, Any]:
        return {"topic": self.topic, "schema": self.schema, "count": self.count,
                "rate_hz": round(self.rate_hz, 3), "nominal_rate_hz": self.nominal_rate_hz,
                "dropped": self.dropped, "bytes": self.bytes}


@dataclass
class SessionSummary:
    """What ``touchrig info`` reports of a session file."""

    path: Path
    finalized: bool
    truncated_at: int | None
    error: str
    duration_s: float
    start_ns: int | None
    end_ns: int | None
    streams: list[StreamSummary]
    events: list[dict[str, Any]]
    metadata: dict[str, dict[str, str]]
    attachments: list[str]
    library: str = ""
    #: One line per damaged record that was skipped, and any disagreement with the file's
    #: own Statistics record (a file can have a footer and still be damaged).
    damaged: list[str] = field(default_factory=list)
    #: Messages the file's Statistics record counts (None when there is none).
    expected_messages: int | None = None

    @property
    def messages(self) -> int:
        """Messages read."""
        return sum(s.count for s in self.streams)

    @property
    def intact(self) -> bool:
        """Finalized, nothing skipped and every message its Statistics counts was read."""
        return self.finalized and not self.damaged

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "finalized": self.finalized,
            "truncated_at": self.truncated_at, "error": self.error,
            "intact": self.intact, "damaged": self.damaged, "messages": self.messages,
            "expected_messages": self.expected_messages,
            "duration_s": round(self.duration_s, 6), "start_ns": self.start_ns,
            "end_ns": self.end_ns, "library": self.library,
            "streams": [s.as_dict() for s in self.streams], "events": self.events,
            "metadata": self.metadata, "attachments": self.attachments,
        }


def _event_dict(msg: Any, log_time: int) -> dict[str, Any]:
    meta = {kv.key: kv.value for kv in msg.metadata}
    return {"time_ns": log_time, "start_ns": msg.start_time.ToNanoseconds(),
            "end_ns": msg.end_time.ToNanoseconds(), "kind": meta.pop("kind", ""), **meta}


def scan(path: str | Path, *, events_topic: str = EVENTS_TOPIC) -> SessionSummary:
    """Read a whole session file and summarise it.

    The messages read are compared with the file's Statistics record (when it has one): a
    chunk whose opcode was overwritten is skipped by every MCAP reader as an unknown record,
    so a file with a footer can still lack messages; each disagreement is reported in
    :attr:`SessionSummary.damaged`.

    Drops are gaps in each stream's MCAP sequence numbers (the devices' own counters), for
    every stream, regular or not; a sequence that goes backwards starts a new segment (a
    reconnect or restart), not a drop.
    Rates are over host arrival times (``log_time``).
    """
    state = _Scan()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    streams: dict[int, StreamSummary] = {}
    events: list[dict[str, Any]] = []
    metadata: dict[str, dict[str, str]] = {}
    attachments: list[str] = []
    library = ""
    t_min: int | None = None
    t_max: int | None = None
    for r in iter_records(path, state):
        if isinstance(r, Header):
            library = r.library
        elif isinstance(r, Schema):
            schemas[r.id] = r
        elif isinstance(r, Channel):
            if r.id in channels:  # repeated in the summary section
                continue
            channels[r.id] = r
            nominal = r.metadata.get("nominal_rate_hz")
            sch = schemas.get(r.schema_id)
            streams[r.id] = StreamSummary(r.topic, sch.name if sch else "",
                                          nominal_rate_hz=float(nominal) if nominal else None)
        elif isinstance(r, Message):
            st = streams.get(r.channel_id)
            if st is None:
                continue
            st.note(r)
            t_min = r.log_time if t_min is None else min(t_min, r.log_time)
            t_max = r.log_time if t_max is None else max(t_max, r.log_time)
            ch = channels[r.channel_id]
            if ch.topic == events_topic:
                events.append(_event_dict(decode_message(schemas.get(ch.schema_id), ch,
                                                         r.data), r.log_time))
        elif isinstance(r, Metadata):
            metadata[r.name] = dict(r.metadata)
        elif isinstance(r, Attachment):
            attachments.append(r.name)
    _rates(streams.values())
    # Streams written without sequence numbers (events, clock estimates: always 0) show no
    # gaps, so they report no drops.
    duration = (t_max - t_min) / 1e9 if t_min is not None and t_max is not None else 0.0
    damaged = list(state.damaged)
    expected = None
    if state.statistics is not None:
        expected = state.statistics.message_count
        damaged += _compare_statistics(state.statistics, streams)
    return SessionSummary(Path(path), state.finalized, state.truncated_at, state.error,
                          duration, t_min, t_max, sorted(streams.values(), key=lambda s: s.topic),
                          events, metadata, attachments, library, damaged, expected)


def _rates(streams: Iterable[StreamSummary]) -> None:
    for st in streams:
        if st.count > 1 and st.first_log_ns is not None and st.last_log_ns is not None:
            span = (st.last_log_ns - st.first_log_ns) / 1e9
            st.rate_hz = (st.count - 1) / span if span > 0 else 0.0


def _compare_statistics(stats: Statistics, streams: dict[int, StreamSummary]) -> list[str]:
    """Disagreements between the messages read and the file's Statistics record."""
    out = []
    read = sum(s.count for s in streams.values())
    if stats.message_count != read:
        out.append(f"the file's Statistics count {stats.message_count} messages, "
                   f"{read} were readable ({stats.message_count - read} lost in damaged "
                   "records); `touchrig recover` keeps every intact chunk")
    for cid, want in sorted(stats.channel_message_counts.items()):
        st = streams.get(cid)
        got = st.count if st is not None else 0
        if got != want:
            name = st.topic if st is not None else f"channel {cid}"
            out.append(f"{name}: {got} of {want} messages readable")
    return out


# -- recovery -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecoverReport:
    """What :func:`recover` kept."""

    source: Path
    output: Path
    messages: int
    was_finalized: bool
    truncated_at: int | None
    last_log_ns: int | None
    #: Damaged records that were skipped (the intact ones after them are kept).
    damaged: tuple[str, ...] = ()


def copy_records(src: str | Path, writer: Any, *, library: str = "touchrig") -> dict[str, Any]:
    """Copy every whole record of a session file into a started-or-not ``mcap`` Writer.

    Schemas, channels, messages, metadata and attachments are copied; the Writer is started
    with the source's header (or ``library``) and is left open, so the caller can add to the
    copy before finishing it. Returns ``messages``, ``last_log_ns``, ``finalized``,
    ``truncated_at`` and ``error`` of the source.
    """
    state = _Scan()
    n = 0
    last: int | None = None
    started = False
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    for r in iter_records(src, state):
        if isinstance(r, Header):
            writer.start(profile=r.profile, library=r.library)
            started = True
            continue
        if not started:
            writer.start(profile="", library=library)
            started = True
        if isinstance(r, Schema):
            if r.id not in schema_map:
                schema_map[r.id] = writer.register_schema(r.name, r.encoding, r.data)
        elif isinstance(r, Channel):
            if r.id not in channel_map:
                channel_map[r.id] = writer.register_channel(
                    r.topic, r.message_encoding, schema_map.get(r.schema_id, 0),
                    dict(r.metadata))
        elif isinstance(r, Message):
            cid = channel_map.get(r.channel_id)
            if cid is None:
                continue
            writer.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
            n += 1
            last = r.log_time if last is None else max(last, r.log_time)
        elif isinstance(r, Metadata):
            writer.add_metadata(r.name, dict(r.metadata))
        elif isinstance(r, Attachment):
            writer.add_attachment(r.log_time, r.create_time, r.name, r.media_type, r.data)
    if not started:
        writer.start(profile="", library=library)
    return {"messages": n, "last_log_ns": last, "finalized": state.finalized,
            "truncated_at": state.truncated_at, "error": state.error,
            "damaged": list(state.damaged)}


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Rewrite a (possibly unfinalized) session file into a finalized one.

    Every whole record before the broken tail is kept: schemas, channels, messages,
    metadata and attachments. A damaged chunk is skipped and every intact record after it
    (later chunks, the ``session_summary`` metadata, the ``session_stop`` event) is kept;
    the skipped records are listed in the ``recovered`` metadata record.

    Raises
    ------
    FileExistsError
        When ``dst`` exists (nothing is overwritten).
    """
    from mcap.writer import CompressionType, Writer

    dst = Path(dst)
    with open(dst, "xb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        got = copy_records(src, w, library="touchrig recover")
        w.add_metadata("recovered", {"source": str(src),
                                     "truncated_at": str(got["truncated_at"]),
                                     "error": got["error"],
                                     "damaged": json.dumps(got["damaged"])})
        w.finish()  # type: ignore[no-untyped-call]
    return RecoverReport(Path(src), dst, got["messages"], got["finalized"],
                         got["truncated_at"], got["last_log_ns"], tuple(got["damaged"]))
