"""The session store: one MCAP file per session, written by
:class:`acquire.mcap_writer.ChunkedMcapWriter` (mcap's records; chunks compressed and written
by threads of their own, so that encoding goes on meanwhile).

Conventions (the names are :mod:`devices.sessionfile`'s; see the README's MCAP layout):

- topics ``/<device>/<stream>``, plus ``/session/events``, ``/session/log`` and
  ``/clock/<device>``;
- ``log_time`` = host arrival on session time, ``publish_time`` = device time, the MCAP
  ``sequence`` = the device's sequence number (gaps are drops);
- every channel has a real schema (Foxglove protobuf or JSON Schema) and metadata with the
  device, plugin, nominal rate, units and frame;
- zstd chunks, closed and flushed at least every ``flush_interval_s`` so that a killed
  process loses at most that much; channels of already compressed messages
  (:data:`PRECOMPRESSED_SCHEMAS`) in uncompressed chunks of their own.

:class:`SessionWriter` registers a topic's schema and channel on first use, refuses a change
of type on a topic, never closes a stream it did not open, and finishes idempotently.
"""

from __future__ import annotations

import ctypes
import functools
import json
import logging
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any, NoReturn, Self

import zstandard
from mcap.records import Attachment, Channel, Message, Metadata
from mcap.records import Schema as McapSchema
from mcap.stream_reader import StreamReader

from acquire.mcap_writer import Buffer, ChunkedMcapWriter
from devices.base import StreamSpec
from devices.errors import TouchrigError
from devices.schemas import RecordedSchema, Schema
from devices.sessionfile import (
    CH_DESCRIPTION,
    CH_DEVICE,
    CH_DEVICE_TIME,
    CH_FRAME_ID,
    CH_NOMINAL_RATE_HZ,
    CH_PLUGIN,
    CH_STREAM,
    CH_UNITS,
    DEVICE_TIME_DERIVED,
    DEVICE_TIME_INSTRUMENT,
    LIBRARY,
    device_topic,
)

log = logging.getLogger(__name__)
_monotonic_ns = time.monotonic_ns

__all__ = ["PRECOMPRESSED_SCHEMAS", "PROFILE", "SessionWriter", "StoreError"]

#: MCAP profile written in the header.
PROFILE = ""  # Foxglove's readers expect the empty profile for protobuf/json channels

#: Schemas whose messages are compressed already (JPEG, PNG, WebP; video): their channels'
#: chunks are written without compression, which would only copy them at some cost.
PRECOMPRESSED_SCHEMAS = frozenset({"foxglove.CompressedImage", "foxglove.CompressedVideo"})

def _records(path: Path) -> Iterator[Any]:
    """Every whole record of an MCAP file, stopping quietly at a broken tail."""
    with open(path, "rb") as f:
        try:
            yield from StreamReader(f).records
        except Exception as err:  # an unfinalized file ends in a broken record
            log.info("%s: copy stops at a broken record (%s)", path, err)



_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters


@functools.cache
def _keep_chunk_memory() -> bool:
    """Let glibc keep freed chunk buffers for the next chunk instead of unmapping them.

    Every chunk is joined into a new buffer and compressed into another (4 MiB and more for
    camera streams), and images arrive in buffers of 0.7 MB; with glibc's defaults each is
    mapped afresh and returned at once, and the page faults of re-mapping cost a third of
    writing a camera stream (112 000 minor faults and 170 ms of CPU per 3 s of Azure Kinect
    depth + IR, measured with mcap's writer). Raising the mmap threshold to 64 MiB and the
    trim threshold to 128 MiB keeps that memory in the heap. No-op off glibc.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, 64 << 20)
                    and libc.mallopt(_M_TRIM_THRESHOLD, 128 << 20))
    except (OSError, AttributeError):
        return False


class StoreError(TouchrigError, OSError):
    """Writing the session file failed (a full disk, a removed folder)."""


class SessionWriter:
    """A thin, topic-keyed writer of one session file.

    Parameters
    ----------
    path_or_stream
        A path to create, or an open binary stream (which is never closed here).
    chunk_size_bytes
        Target chunk size, in bytes.
    compression
        ``zstd``, ``lz4`` or ``none``.
    compression_level
        zstd level. 1 and below use a hash table of 4096 entries (zstd's ``hash_log`` 12, which
        stays in the CPU's L1/L2 cache): on Azure Kinect depth + IR, level 1 so set compresses
        at about 2.5x the speed of zstd's default level 3, to 0.85 of its ratio (1.88 against
        2.23; plain level 1: 1.97 at 1.4x less speed).
    compression_threads
        Chunks compressed at once, each by one thread of its own (0 counts as 1); the
        caller's thread only assembles chunks. 2 keeps both cores of a two-core machine
        busy while the caller encodes.
    flush_interval_s
        Longest time between flushes, in s.
    library
        Written in the MCAP header (software and version).
    """

    def __init__(
        self,
        path_or_stream: str | Path | IO[bytes],
        *,
        chunk_size_bytes: int = 4 * 1024 * 1024,
        compression: str = "zstd",
        compression_level: int = 1,
        compression_threads: int = 2,
        flush_interval_s: float = 1.0,
        library: str = LIBRARY,
    ) -> None:
        if isinstance(path_or_stream, str | Path):
            self.path: Path | None = Path(path_or_stream)
            self._stream: IO[bytes] = open(self.path, "xb")  # noqa: SIM115 - closed in finish
            self._owns_stream = True
        else:
            self.path = None
            self._stream = path_or_stream
            self._owns_stream = False
        _keep_chunk_memory()
        params = None
        if compression == "zstd":
            params = zstandard.ZstdCompressionParameters.from_level(
                compression_level, **({"hash_log": 12} if compression_level <= 1 else {}))
        self._writer = ChunkedMcapWriter(self._stream, chunk_size_bytes=chunk_size_bytes,
                                         compression=compression, zstd_params=params,
                                         compression_threads=compression_threads)
        self._writer.start(profile=PROFILE, library=library)
        self._add_message = self._writer.add_message
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, int] = {}
        self._channel_schema: dict[str, Schema] = {}
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._last_flush = time.monotonic_ns()
        self.messages_written = 0
        self.bytes_written = 0
        self.finished = False
        self.failed: BaseException | None = None

    # -- registration ------------------------------------------------------------------

    def add_channel(self, topic: str, schema: Schema,
                    metadata: Mapping[str, str] | None = None) -> int:
        """Register ``topic`` with ``schema`` (once); return its channel id.

        Raises
        ------
        ValueError
            When the topic was registered with a different schema.
        """
        if topic in self._channels:
            if self._channel_schema[topic].key() != schema.key():
                raise ValueError(
                    f"topic {topic} already has schema {self._channel_schema[topic].name}; "
                    f"refusing {schema.name}"
                )
            return self._channels[topic]
        key = schema.key()
        schema_id = self._schemas.get(key)
        if schema_id is None:
            schema_id = self._guard(self._writer.register_schema, schema.name,
                                    schema.encoding, schema.data)
            self._schemas[key] = schema_id
        channel_id: int = self._guard(self._writer.register_channel, topic,
                                      schema.message_encoding, schema_id,
                                      dict(metadata or {}),
                                      compress=schema.name not in PRECOMPRESSED_SCHEMAS)
        self._channels[topic] = channel_id
        self._channel_schema[topic] = schema
        return channel_id

    def add_stream(self, device: str, plugin: str, spec: StreamSpec,
                   extra: Mapping[str, str] | None = None) -> int:
        """Register a device stream as ``/<device>/<stream>`` with its description.

        The channel metadata (keys of :mod:`devices.sessionfile`) carry the device, plugin,
        stream, nominal rate, units, frame, description and whether ``publish_time`` is the
        instrument's clock (``device_time: instrument``) or derived (``derived``); ``extra``
        adds keys (an importer's ``imported_from``).
        """
        meta = {
            CH_DEVICE: device,
            CH_PLUGIN: plugin,
            CH_STREAM: spec.name,
            CH_NOMINAL_RATE_HZ: "" if spec.rate_hz is None else repr(float(spec.rate_hz)),
            CH_UNITS: json.dumps(dict(spec.units), sort_keys=True),
            CH_FRAME_ID: spec.frame_id,
            CH_DESCRIPTION: spec.description,
            CH_DEVICE_TIME: (DEVICE_TIME_DERIVED if spec.device_time_derived
                             else DEVICE_TIME_INSTRUMENT),
            **dict(extra or {}),
        }
        return self.add_channel(device_topic(device, spec.name), spec.schema, meta)

    def copy_session(self, src: str | Path) -> int:
        """Copy every whole record of the session file ``src`` into this one.

        Schemas, channels (with their metadata), messages, metadata records and attachments
        are written as they are, so that an importer adds its streams to a copy of a session
        and the original is only read. A broken tail (an unfinalized file) ends the copy
        quietly.

        Returns
        -------
        int
            Messages copied.

        Raises
        ------
        StoreError
            When writing fails.
        """
        channels: dict[int, int] = {}
        schemas: dict[int, McapSchema] = {}
        n = 0
        for r in _records(Path(src)):
            if isinstance(r, McapSchema):
                schemas.setdefault(r.id, r)
            elif isinstance(r, Channel) and r.id not in channels:
                sch = schemas.get(r.schema_id)
                recorded = RecordedSchema(sch.name if sch else "", sch.encoding if sch else "",
                                          r.message_encoding, sch.data if sch else b"")
                channels[r.id] = self.add_channel(r.topic, recorded, r.metadata)
            elif isinstance(r, Message) and r.channel_id in channels:
                self.write(channels[r.channel_id], r.data, log_time_ns=r.log_time,
                           publish_time_ns=r.publish_time, sequence=r.sequence)
                n += 1
            elif isinstance(r, Metadata):
                self.add_metadata(r.name, r.metadata)
            elif isinstance(r, Attachment):
                self._guard(self._writer.add_attachment, r.create_time, r.log_time, r.name,
                            r.media_type, r.data)
        return n

    def channel_id(self, topic: str) -> int:
        """The id of a registered topic."""
        return self._channels[topic]

    # -- writing -----------------------------------------------------------------------

    def write(self, channel_id: int, data: Buffer | tuple[Buffer, ...], *, log_time_ns: int,
              publish_time_ns: int, sequence: int = 0) -> None:
        """Write one encoded message; flushes when the flush interval has passed.

        ``data`` is the message's bytes, or a tuple of buffers that make them up (written
        one after the other without being joined: a protobuf header and an image's pixels),
        which are kept, not copied, until their chunk is written: they must not change
        before the next :meth:`flush`.
        """
        if self.failed is not None:
            raise StoreError(f"the session file stopped accepting data: {self.failed}")
        try:
            n = self._add_message(channel_id, log_time_ns, data,
                                  publish_time_ns if publish_time_ns > 0 else 0,
                                  sequence & 0xFFFFFFFF)
        except OSError as err:
            self._guard_failed(err)
        self.messages_written += 1
        self.bytes_written += n
        if _monotonic_ns() - self._last_flush >= self._flush_interval_ns:
            self.flush()

    def write_topic(self, topic: str, payload: Any, *, log_time_ns: int,
                    publish_time_ns: int | None = None, timestamp_ns: int | None = None,
                    sequence: int = 0, frame_id: str = "") -> None:
        """Encode ``payload`` with the topic's schema and write it."""
        schema = self._channel_schema[topic]
        data = schema.encode(payload, log_time_ns if timestamp_ns is None else timestamp_ns,
                             frame_id)
        self.write(self._channels[topic], data, log_time_ns=log_time_ns,
                   publish_time_ns=log_time_ns if publish_time_ns is None else publish_time_ns,
                   sequence=sequence)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (string to string)."""
        self._guard(self._writer.add_metadata, name, {k: str(v) for k, v in data.items()})

    def add_attachment(self, name: str, data: bytes, *, media_type: str,
                       log_time_ns: int) -> None:
        """Attach a file (the rig YAML, a calibration file)."""
        self._guard(self._writer.add_attachment, log_time_ns, log_time_ns, name, media_type,
                    data)

    def flush(self) -> None:
        """Close the chunk in progress and push everything to the operating system."""
        self._guard(self._writer.flush)
        self._last_flush = time.monotonic_ns()

    def maybe_flush(self) -> None:
        """Flush if the flush interval has passed (call when idle)."""
        if time.monotonic_ns() - self._last_flush >= self._flush_interval_ns:
            self.flush()

    def _guard(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        if self.failed is not None:
            raise StoreError(f"the session file stopped accepting data: {self.failed}")
        try:
            return fn(*args, **kwargs)
        except OSError as err:
            self._guard_failed(err)

    def _guard_failed(self, err: OSError) -> NoReturn:
        self.failed = err
        where = self.path or "the output stream"
        raise StoreError(err.errno, f"writing {where} failed: {err.strerror or err}") from err

    # -- finishing ---------------------------------------------------------------------

    def finish(self) -> None:
        """Write the summary and footer; close the file if this writer opened it.

        Idempotent. After a write failure the file is closed as it is (readable up to the last
        flush with ``touchrig recover``) and the error is raised again.
        """
        if self.finished:
            return
        self.finished = True
        try:
            if self.failed is None:
                try:
                    self._writer.finish()
                except OSError as err:
                    self.failed = err
                    raise StoreError(err.errno, f"finishing {self.path} failed: "
                                     f"{err.strerror or err}") from err
        finally:
            self._writer.abandon()  # the chunk thread ends (it has ended if finish succeeded)
            if self._owns_stream:
                try:
                    self._stream.close()
                except OSError as err:
                    log.error("closing %s failed: %s", self.path, err)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.finish()
