"""Reading session files, whole or broken.

Everything here reads the MCAP file only; no driver and no session runner is imported, so it
runs on a laptop, in a notebook or on a cluster long after the rig is gone.

Files are read sequentially with ``mcap``'s stream reader, which works for finalized files and
for files whose writer was killed: reading stops cleanly at the first incomplete record and
reports where (:attr:`SessionSummary.truncated_at`). :func:`recover` rewrites such a file into a
finalized one.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

from mcap.records import (
    Attachment,
    Channel,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader

log = logging.getLogger(__name__)

__all__ = [
    "DecodedMessage",
    "SessionSummary",
    "StreamSummary",
    "copy_records",
    "decode_message",
    "read_messages",
    "recover",
    "scan",
]


@dataclass
class _Scan:
    """Where a sequential read ended."""

    finalized: bool = False
    truncated_at: int | None = None
    error: str = ""


class _CountingFile:
    """Counts the bytes read, to report where a broken file stops."""

    def __init__(self, f: Any) -> None:
        self.f = f
        self.pos = 0

    def read(self, n: int | None = -1) -> bytes:
        data: bytes = self.f.read(n)
        self.pos += len(data)
        return data

    def readable(self) -> bool:
        return True


def iter_records(path: str | Path, state: _Scan | None = None) -> Iterator[Any]:
    """Every record of a session file in order, stopping quietly at a broken tail.

    Parameters
    ----------
    path
        The MCAP file.
    state
        Filled in with whether a footer was reached, and where reading stopped otherwise.
    """
    state = state if state is not None else _Scan()
    with open(path, "rb") as raw:
        f = _CountingFile(raw)
        reader = StreamReader(cast(IO[bytes], f), validate_crcs=True,
                              record_size_limit=1 << 32)
        it = reader.records
        count = 0
        while True:
            try:
                record = next(it)
            except StopIteration:
                break
            except Exception as err:  # truncated or corrupt tail
                if count == 0:
                    raise ValueError(f"{path} is not an MCAP file ({type(err).__name__}: "
                                     f"{err})") from err
                state.truncated_at = f.pos
                state.error = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
                log.info("%s: reading stopped near byte %d (%s)", path, f.pos, state.error)
                break
            if isinstance(record, Footer):
                state.finalized = True
            count += 1
            yield record


# -- decoding -------------------------------------------------------------------------------

_DECODERS: dict[int, Any] = {}


def decode_message(schema: Schema | None, channel: Channel, data: bytes) -> Any:
    """Decode one message: protobuf to a message object, JSON to a dict."""
    if channel.message_encoding == "json":
        return json.loads(data)
    if channel.message_encoding == "protobuf" and schema is not None:
        dec = _DECODERS.get(schema.id)
        if dec is None or getattr(dec, "_schema_data", None) != schema.data:
            from mcap_protobuf.decoder import DecoderFactory

            dec = DecoderFactory().decoder_for(channel.message_encoding, schema)
            _DECODERS[schema.id] = dec
        return dec(data) if dec else data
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
    _DECODERS.clear()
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

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "finalized": self.finalized,
            "truncated_at": self.truncated_at, "error": self.error,
            "duration_s": round(self.duration_s, 6), "start_ns": self.start_ns,
            "end_ns": self.end_ns, "library": self.library,
            "streams": [s.as_dict() for s in self.streams], "events": self.events,
            "metadata": self.metadata, "attachments": self.attachments,
        }


def _event_dict(msg: Any, log_time: int) -> dict[str, Any]:
    meta = {kv.key: kv.value for kv in msg.metadata}
    return {"time_ns": log_time, "start_ns": msg.start_time.ToNanoseconds(),
            "end_ns": msg.end_time.ToNanoseconds(), "kind": meta.pop("kind", ""), **meta}


def scan(path: str | Path, *, events_topic: str = "/session/events") -> SessionSummary:
    """Read a whole session file and summarise it.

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
            st.count += 1
            st.bytes += len(r.data)
            if st.first_log_ns is None:
                st.first_log_ns = r.log_time
                st.segments = 1
            st.last_log_ns = r.log_time
            seq = r.sequence
            if st._last_seq is not None:
                if seq > st._last_seq + 1:
                    st.dropped += seq - st._last_seq - 1
                elif seq < st._last_seq:
                    st.segments += 1  # the device restarted its counter (a reconnect)
            st._last_seq = seq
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
    for st in streams.values():
        if st.count > 1 and st.first_log_ns is not None and st.last_log_ns is not None:
            span = (st.last_log_ns - st.first_log_ns) / 1e9
            st.rate_hz = (st.count - 1) / span if span > 0 else 0.0
    # Streams written without sequence numbers (events, clock estimates: always 0) show no
    # gaps, so they report no drops.
    duration = (t_max - t_min) / 1e9 if t_min is not None and t_max is not None else 0.0
    return SessionSummary(Path(path), state.finalized, state.truncated_at, state.error,
                          duration, t_min, t_max, sorted(streams.values(), key=lambda s: s.topic),
                          events, metadata, attachments, library)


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
            "truncated_at": state.truncated_at, "error": state.error}


def recover(src: str | Path, dst: str | Path) -> RecoverReport:
    """Rewrite a (possibly unfinalized) session file into a finalized one.

    Every whole record before the broken tail is kept: schemas, channels, messages,
    metadata and attachments.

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
                                     "error": got["error"]})
        w.finish()  # type: ignore[no-untyped-call]
    return RecoverReport(Path(src), dst, got["messages"], got["finalized"],
                         got["truncated_at"], got["last_log_ns"])
