"""An MCAP writer whose chunks are compressed and written by threads of their own.

``mcap.writer.Writer`` compresses every chunk in the thread that adds the message which fills
it, with ``zstandard.compress`` at zstd's default level on one thread, and has no option for
either; while it compresses, nothing else is encoded, and while it writes, nothing is
compressed. :class:`ChunkedMcapWriter` writes the same file (the same records, summary,
indexes and CRCs; ``mcap.records`` classes for every record but the Message and Chunk
headers, see below) as a pipeline:

- the calling thread assembles a chunk: a list of its records' bytes, the messages' data
  referenced (small records and data copied together);
- ``compression_threads`` threads take closed chunks side by side, each joining one (a
  single copy), checking it (CRC-32) and compressing it in one call (zstd with
  ``zstd_params`` on one zstd thread, lz4 or none);
- a write thread writes each Chunk record, its MessageIndex records and keeps its ChunkIndex
  for the summary, in the order the chunks were closed.

zstd, the CRC and file writes release the GIL, so on two cores compression and writing run
beside the next chunks' assembly. At most ``queue_chunks`` closed chunks are on their way
(the caller blocks then), so memory stays bounded at a few chunk sizes.

Records outside the chunks (metadata, attachments) follow the chunks closed before them, the
open chunk staying open, as with ``mcap.writer.Writer``: given the same calls and no
compression, the two write the same bytes. :meth:`flush` and :meth:`finish` wait until the
compression and write threads have handled everything before them: when :meth:`flush`
returns, every record so far is with the operating system. An error of any of these threads
(a full disk) is raised by the next call.

The Message record's header (31 bytes a message; an IMU chunk has thousands) and the Chunk
record's header (so that the compressed bytes go to the file as zstd returns them instead
of being copied twice through ``mcap.records.Chunk.write``'s buffer) are packed here from
the MCAP specification's layout; the tests hold both to ``mcap.records``' own output.
"""

from __future__ import annotations

import queue
import struct
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from io import BufferedWriter, RawIOBase
from typing import IO, Any

from isal.isal_zlib import crc32  # zlib's CRC-32 at about 6x the speed
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["MCAP_MAGIC", "Buffer", "ChunkedMcapWriter", "chunk_head", "message_head"]

#: What a message's data may be given as.
Buffer = bytes | bytearray | memoryview

#: The 8 bytes that open and close an MCAP file.
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: A Message record up to its data (MCAP spec): opcode, record length (u64), channel id
#: (u16), sequence (u32), log_time and publish_time (u64, ns).
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 22  # channel id + sequence + two times, bytes
#: A Chunk record up to its compression name: opcode, record length, message start and end
#: time, uncompressed size (u64), uncompressed CRC-32 (u32), the name's length (u32).
_CHUNK_HEAD = struct.Struct("<BQQQQII")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # the fixed fields after the record length, bytes
_U64 = struct.Struct("<Q")
_FOOTER_HEAD = struct.Struct("<BQQQ")  # opcode, length, summary start, summary offset start
_STOP = None
#: Message data below this size are copied into the chunk's buffer, larger are referenced.
_SMALL_BYTES = 16384


def _end(rb: RecordBuilder) -> bytes:
    """The bytes a RecordBuilder holds (it starts again empty)."""
    return rb.end()  # type: ignore[no-any-return,no-untyped-call]


def _record(rec: Any) -> bytes:
    """One record's bytes, by its own ``mcap.records`` class."""
    rb = RecordBuilder()
    rec.write(rb)
    return _end(rb)


def message_head(channel_id: int, sequence: int, log_time: int, publish_time: int,
                 data_length: int) -> bytes:
    """A Message record's bytes up to its data (what ``mcap.records.Message.write`` writes
    before the data)."""
    return _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + data_length, channel_id,
                              sequence, log_time, publish_time)


def chunk_head(compression: str, *, message_start_time: int, message_end_time: int,
               uncompressed_size: int, uncompressed_crc: int, data_length: int) -> bytes:
    """A Chunk record's bytes up to its (compressed) records: what
    ``mcap.records.Chunk.write`` writes before them."""
    name = compression.encode()
    return (_CHUNK_HEAD.pack(Opcode.CHUNK, _CHUNK_FIXED + len(name) + data_length,
                             message_start_time, message_end_time, uncompressed_size,
                             uncompressed_crc, len(name))
            + name + _U64.pack(data_length))


@dataclass
class _OpenChunk:
    """A chunk being assembled: its records' bytes in order, not yet joined.

    Records and message data under :data:`_SMALL_BYTES` are copied into ``small``; larger
    data are referenced in ``parts`` (after the small bytes before them), so that a chunk of
    IMU samples is a few buffers, not thousands, for the compressor and CRC to take in.
    """

    parts: list[Buffer] = field(default_factory=list)
    small: bytearray = field(default_factory=bytearray)
    size: int = 0
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    compression: str = ""  # the name written in its Chunk record


@dataclass
class _Record:
    """A record outside the chunks, and what to do with its (offset, length) once written."""

    data: bytes
    written: Callable[[int, int], None]


@dataclass
class _PackedChunk:
    """A compressed chunk on its way to the file."""

    head: bytes
    data: list[Buffer]  # the Chunk record's records, compressed or as they are, in parts
    chunk: _OpenChunk


def _compressor(compression: str, zstd_params: Any) -> tuple[str, Callable[[bytes], bytes]]:
    """(name written in the Chunk record, function of a chunk's records to their compressed
    bytes).

    zstd compresses with a :class:`zstandard.ZstdCompressor` of ``zstd_params`` per thread
    (one compressor is not for two threads at once); the frame says its content size, as
    ``mcap``'s does.
    """
    if compression == "zstd":
        import zstandard

        local = threading.local()

        def compress_zstd(records: bytes) -> bytes:
            zc = getattr(local, "zc", None)
            if zc is None:
                zc = local.zc = zstandard.ZstdCompressor(compression_params=zstd_params)
            return zc.compress(records)
        return "zstd", compress_zstd
    if compression == "lz4":
        import lz4.frame  # mcap's reader needs it too

        def compress_lz4(records: bytes) -> bytes:
            return lz4.frame.compress(records)  # type: ignore[no-any-return]
        return "lz4", compress_lz4
    if compression == "none":
        return "", lambda records: records
    raise ValueError(f"compression {compression!r}: use zstd, lz4 or none")


class _Stage:
    """A thread that hands every item of its queue, in order, to ``work``; started on the
    first item. ``work`` is skipped once ``failed()`` says an error is pending."""

    def __init__(self, name: str, work: Callable[[Any], None], depth: int,
                 on_error: Callable[[BaseException], None],
                 failed: Callable[[], bool]) -> None:
        self._name, self._work, self._on_error, self._failed = name, work, on_error, failed
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._thread: threading.Thread | None = None

    def put(self, item: Any) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
            self._thread.start()
        self._queue.put(item)

    def join(self) -> None:
        """Wait until every item so far has been handled."""
        self._queue.join()

    def stop(self) -> None:
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is _STOP:
                    return
                if not self._failed():
                    self._work(item)
            except BaseException as err:  # raised in the caller's thread by its next call
                self._on_error(err)
            finally:
                self._queue.task_done()


class ChunkedMcapWriter:
    """Writes one MCAP file; chunks are compressed and written by threads of their own.

    Parameters
    ----------
    stream
        A binary stream positioned at the file's start (a raw stream is buffered). Never
        closed here.
    chunk_size_bytes
        A chunk is closed once its uncompressed records pass this size, bytes.
    compression
        ``zstd``, ``lz4`` or ``none``.
    zstd_params
        :class:`zstandard.ZstdCompressionParameters` of zstd chunks (zstd's default level 3
        when None); their ``threads`` should be 0: chunks are compressed side by side instead.
    compression_threads
        Chunks compressed at once, each by a thread of its own (at least 1).
    queue_chunks
        Closed chunks that may be on their way to the file before the caller blocks.

    Channels registered with ``compress=False`` (messages that are compressed already, such
    as JPEG images) have chunks of their own, written without compression: zstd's level 1
    only copies a JPEG, at a cost of about 1 ms per MB. Their chunks overlap the others in
    time, which MCAP allows (readers order messages by their indexes); each holds the
    Schema and Channel records its messages need, so a reader that goes through the file
    from its start meets them first. With ``compression="none"`` there is one kind of chunk.
    """

    def __init__(self, stream: IO[bytes], *, chunk_size_bytes: int, compression: str,
                 zstd_params: Any = None, compression_threads: int = 2,
                 queue_chunks: int = 4) -> None:
        self._stream: IO[bytes] = (BufferedWriter(stream) if isinstance(stream, RawIOBase)
                                   else stream)
        try:
            self._offset = self._stream.tell()
        except OSError:  # a pipe: the file starts here
            self._offset = 0
        self._chunk_size = chunk_size_bytes
        self._compression, self._compress = _compressor(compression, zstd_params)
        self._threads = max(1, compression_threads)
        self._pool: ThreadPoolExecutor | None = None
        # the open chunk of compressed channels, and of those written as they are
        self._open = [_OpenChunk(compression=self._compression), _OpenChunk()]
        self._stored: set[int] = set()  # channels of the second
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(attachment_count=0, channel_count=0,
                                 channel_message_counts={}, chunk_count=0, message_count=0,
                                 message_end_time=0, message_start_time=0, metadata_count=0,
                                 schema_count=0)
        self._error: BaseException | None = None
        self._writing = _Stage("mcap-write", self._write_item, queue_chunks, self._fail,
                               self._failed)

    # -- the data section ------------------------------------------------------------------

    def start(self, *, profile: str, library: str) -> None:
        """Write the magic and the Header record."""
        self._write(MCAP_MAGIC + _record(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a Schema record (in the next chunk and the summary); return its id."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas[schema.id] = schema
        self._stats.schema_count += 1
        self._add_to_chunk(_record(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str], *, compress: bool = True) -> int:
        """Add a Channel record (in the next chunk and the summary); return its id.

        ``compress=False``: the channel's messages go into chunks written without
        compression (see the class), which also get the Channel record and its Schema's.
        """
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, metadata=metadata,
                          schema_id=schema_id)
        self._channels[channel.id] = channel
        self._stats.channel_count += 1
        if not compress and self._compression:
            self._stored.add(channel.id)
            schema = self._schemas.get(schema_id)
            if schema is not None:  # repeated where the messages are: MCAP allows it
                self._add_to_chunk(_record(schema), stored=True)
            self._add_to_chunk(_record(channel), stored=True)
        else:
            self._add_to_chunk(_record(channel))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: Buffer | tuple[Buffer, ...],
                    publish_time: int, sequence: int) -> int:
        """Add one Message record to the open chunk; return the length of its data, bytes.

        ``data`` is the message's bytes (another buffer is copied), or a tuple of buffers
        that make them up (a header and an image's pixels, say), kept as they are: those must
        not change until the chunk is written (the next :meth:`flush` at the latest). Times
        in ns, ``sequence`` a u32.
        """
        c = self._open[1] if channel_id in self._stored else self._open[0]
        index = c.index.get(channel_id)
        if index is None:
            index = c.index[channel_id] = []
        index.append((log_time, c.size))
        pieces: tuple[Buffer, ...] = data if type(data) is tuple else (data,)  # type: ignore[assignment]
        n = sum(map(len, pieces)) if len(pieces) > 1 else len(pieces[0])
        small = c.small
        small += _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + n, channel_id, sequence,
                                    log_time, publish_time)
        for piece in pieces:
            if len(piece) < _SMALL_BYTES:
                small += piece
                continue
            c.parts.append(small)
            # a buffer given alone is copied (the caller may reuse it), a tuple's are kept
            c.parts.append(piece if pieces is data or type(piece) is bytes else bytes(piece))
            small = c.small = bytearray()
        c.size += n + 31
        if c.messages:
            c.start_ns, c.end_ns = min(c.start_ns, log_time), max(c.end_ns, log_time)
        else:
            c.start_ns = c.end_ns = log_time
        c.messages += 1
        counts = self._stats.channel_message_counts
        counts[channel_id] = counts.get(channel_id, 0) + 1
        if c.size > self._chunk_size:
            self._close_chunk(c is self._open[1])
        return n

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record (after the chunks closed so far, as mcap's writer does:
        the open chunk stays open)."""
        def index(offset: int, length: int) -> None:
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=length,
                                                        name=name))
        self._put(_Record(_record(Metadata(name=name, metadata=data)), index))
        self._stats.metadata_count += 1

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        """Write an Attachment record (after the chunks closed so far; times in ns)."""
        def index(offset: int, length: int) -> None:
            self._attachment_indexes.append(AttachmentIndex(
                offset=offset, length=length, log_time=log_time, create_time=create_time,
                data_size=len(data), name=name, media_type=media_type))
        self._put(_Record(_record(Attachment(create_time=create_time, log_time=log_time,
                                             name=name, media_type=media_type, data=data)),
                          index))
        self._stats.attachment_count += 1

    def flush(self) -> None:
        """Close the open chunks (unless they have no message), write everything, flush."""
        self._close_chunk(False)
        self._close_chunk(True)
        self._drain()
        self._stream.flush()

    def finish(self) -> None:
        """Write the last chunk, DataEnd, the summary, the Footer and the closing magic.

        Does not close the stream.
        """
        self.flush()
        self.abandon()
        self._write(_record(DataEnd(data_section_crc=0)))
        start = self._offset
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []
        groups: list[tuple[Opcode, list[Any]]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        for opcode, records in groups:
            group_start = rb.count
            for rec in records:
                rec.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + group_start,
                                         group_length=rb.count - group_start))
        offsets_start = start + rb.count
        for off in offsets:
            off.write(rb)
        summary = _end(rb)
        crc = crc32(_FOOTER_HEAD.pack(Opcode.FOOTER, 20, start, offsets_start), crc32(summary))
        self._write(summary + _record(Footer(summary_start=start,
                                             summary_offset_start=offsets_start,
                                             summary_crc=crc)) + MCAP_MAGIC)
        self._stream.flush()

    def abandon(self) -> None:
        """End the compression and write threads once they have handled what they hold
        (nothing more is written after a failure)."""
        self._writing.stop()
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    # -- inside ------------------------------------------------------------------------------

    def _failed(self) -> bool:
        return self._error is not None

    def _fail(self, err: BaseException) -> None:
        if self._error is None:
            self._error = err

    def _statistics(self) -> Statistics:
        s = self._stats
        s.message_count = sum(s.channel_message_counts.values())
        s.message_start_time = min((i.message_start_time for i in self._chunk_indexes),
                                   default=0)
        s.message_end_time = max((i.message_end_time for i in self._chunk_indexes), default=0)
        return s

    def _add_to_chunk(self, rec: bytes, *, stored: bool = False) -> None:
        c = self._open[stored]
        c.small += rec
        c.size += len(rec)

    def _close_chunk(self, stored: bool) -> None:
        """Hand an open chunk on to be compressed (kept open while it has no message)."""
        if self._error is not None:
            raise self._error
        chunk = self._open[stored]
        if not chunk.messages:
            return
        self._stats.chunk_count += 1
        self._open[stored] = _OpenChunk(compression=chunk.compression)
        if chunk.small:
            chunk.parts.append(chunk.small)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="mcap-compress")
        self._writing.put(self._pool.submit(self._pack_chunk, chunk))

    def _put(self, item: _Record) -> None:
        if self._error is not None:
            raise self._error
        self._writing.put(item)

    def _drain(self) -> None:
        """Wait until every closed chunk is written; raise an error of either thread."""
        self._writing.join()
        if self._error is not None:
            raise self._error

    def _write(self, data: Buffer) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _pack_chunk(self, c: _OpenChunk) -> _PackedChunk:
        """A compression thread: one chunk's records joined (one copy), checked (CRC-32) and
        compressed, in three calls: zstd and the CRC release the GIL, and a thread that
        takes it back once a part waits behind the caller's Python (up to 5 ms each time),
        so a chunk is not compressed part by part. A chunk stored as it is keeps its parts
        (the write thread writes them one by one: no copy)."""
        if not c.compression:
            crc = 0
            for part in c.parts:
                crc = crc32(part, crc)
            parts, c.parts = c.parts, []
            head = chunk_head("", message_start_time=c.start_ns, message_end_time=c.end_ns,
                              uncompressed_size=c.size, uncompressed_crc=crc,
                              data_length=c.size)
            return _PackedChunk(head, parts, c)
        records = b"".join(c.parts)
        c.parts = []  # the messages' memory goes back before the file write
        crc = crc32(records)
        data = self._compress(records)
        del records
        head = chunk_head(self._compression, message_start_time=c.start_ns,
                          message_end_time=c.end_ns, uncompressed_size=c.size,
                          uncompressed_crc=crc, data_length=len(data))
        return _PackedChunk(head, [data], c)

    def _write_item(self, item: Future[_PackedChunk] | _Record) -> None:
        """The write thread: one Chunk record (once compressed), its MessageIndex records,
        its ChunkIndex; or another record."""
        start = self._offset
        if isinstance(item, _Record):
            self._write(item.data)
            item.written(start, len(item.data))
            return
        p = item.result()
        c = p.chunk
        self._write(p.head)
        for part in p.data:
            self._write(part)
        chunk_length = self._offset - start
        rb = RecordBuilder()
        offsets = {}
        for channel_id, records in c.index.items():
            offsets[channel_id] = self._offset + rb.count
            MessageIndex(channel_id=channel_id, records=records).write(rb)
        self._write(_end(rb))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=c.start_ns, message_end_time=c.end_ns,
            chunk_start_offset=start, chunk_length=chunk_length,
            message_index_offsets=offsets,
            message_index_length=self._offset - start - chunk_length,
            compression=c.compression, compressed_size=sum(map(len, p.data)),
            uncompressed_size=c.size))
