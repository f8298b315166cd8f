"""The pipelined MCAP writer under SessionWriter, held to mcap's own writer and readers."""

from __future__ import annotations

import errno
import io
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from acquire.mcap_writer import ChunkedMcapWriter, chunk_head, message_head
from acquire.store import SessionWriter, StoreError
from devices.base import StreamSpec
from devices.schemas import json_schema, raw_image
from processing.session import open_session

SIG = json_schema("touchrig.Test", {"v": {"type": "number"}})


def _record_bytes(rec: Any) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()  # type: ignore[no-any-return,no-untyped-call]


def _same_calls(w: Any) -> None:
    """Schemas, channels, messages across several chunks, metadata and an attachment in
    the middle of a chunk, a flush, and the end."""
    w.start(profile="", library="test")
    s = w.register_schema("s", "jsonschema", b"{}")
    a = w.register_channel("/a", "json", s, {"k": "v"})
    w.add_metadata("first", {"a": "b"})
    b = w.register_channel("/b", "json", s, {})
    for i in range(300):
        w.add_message(a if i % 3 else b, 1000 + i, b"x" * (i % 50), 5 + i, i)
        if i == 100:
            w.add_metadata("middle", {"x": "y"})
        if i == 150:
            w.add_attachment(7, 8, "f.json", "application/json", b"{}")
        if i == 200:
            w.flush()
    w.add_metadata("end", {})
    w.finish()


def test_without_compression_it_writes_the_bytes_mcaps_writer_writes() -> None:
    theirs, ours = io.BytesIO(), io.BytesIO()
    _same_calls(Writer(theirs, chunk_size=2000, compression=CompressionType.NONE))
    _same_calls(ChunkedMcapWriter(ours, chunk_size_bytes=2000, compression="none"))
    assert len(theirs.getvalue()) > 8 * 2000  # several chunks
    assert ours.getvalue() == theirs.getvalue()


def test_packed_headers_are_what_mcap_records_write() -> None:
    data = b"\x01\x02\x03payload"
    assert message_head(7, 2**32 - 1, 2**63, 12, len(data)) + data == _record_bytes(
        Message(channel_id=7, log_time=2**63, data=data, publish_time=12, sequence=2**32 - 1))
    assert chunk_head("zstd", message_start_time=5, message_end_time=9, uncompressed_size=77,
                      uncompressed_crc=0xDEADBEEF, data_length=len(data)) + data == \
        _record_bytes(Chunk(compression="zstd", data=data, message_start_time=5,
                            message_end_time=9, uncompressed_crc=0xDEADBEEF,
                            uncompressed_size=77))


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunks_indexes_and_crcs_read_back(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "s.mcap"
    img = np.arange(64 * 48, dtype=np.uint16).reshape(48, 64)
    with SessionWriter(path, chunk_size_bytes=20_000, compression=compression,
                       compression_threads=2) as w:
        cam = w.add_stream("cam", "x", StreamSpec("depth", raw_image(), 30.0))
        sig = w.add_stream("laser", "x", StreamSpec("distance", SIG, 1500.0))
        for i in range(40):
            w.write_topic("/cam/depth", img + i, log_time_ns=10_000 + 100 * i, sequence=i)
            for k in range(10):
                t = 10_000 + 100 * i + 10 * k
                w.write(sig, b'{"v":%d}' % k, log_time_ns=t, publish_time_ns=t + 1,
                        sequence=10 * i + k)
            # a message given as buffers is written as their concatenation
            w.write(cam, (b"", memoryview(b"head-"), b"tail"), log_time_ns=20_000 + i,
                    publish_time_ns=3, sequence=1000 + i)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        got = [(ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in
               reader.iter_messages(log_time_order=False)]
        summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 40 * 12 == len(got)
    assert summary.statistics.channel_message_counts == {cam: 80, sig: 400}
    assert summary.statistics.message_start_time == 10_000
    assert summary.statistics.message_end_time == 20_039
    assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 3
    assert [(s, d) for t, _, s, d in got if s >= 1000] == [(1000 + i, b"head-tail")
                                                          for i in range(40)]
    assert [d for t, _, s, d in got if t == "/laser/distance"][:3] == [b'{"v":0}', b'{"v":1}',
                                                                       b'{"v":2}']
    # the chunk index points at each chunk, its message indexes at each message
    entries = 0
    for ci in summary.chunk_indexes:
        chunk = _record_at(path, ci.chunk_start_offset)
        assert isinstance(chunk, Chunk) and ci.compression == chunk.compression == (
            "" if compression == "none" else compression)
        raw = _decompressed(chunk)
        assert len(raw) == ci.uncompressed_size
        for channel_id, index_offset in ci.message_index_offsets.items():
            index = _record_at(path, index_offset)
            assert isinstance(index, MessageIndex) and index.channel_id == channel_id
            for log_time, offset in index.records:
                assert raw[offset] == 0x05  # a Message record
                assert int.from_bytes(raw[offset + 9:offset + 11], "little") == channel_id
                assert int.from_bytes(raw[offset + 15:offset + 23], "little") == log_time
                entries += 1
    assert entries == len(got)
    s = open_session(path)
    depth = s.stream("/cam/depth")
    assert len(depth) == 80


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_compressed_images_go_into_chunks_of_their_own_without_compression(
        tmp_path: Path, compression: str) -> None:
    from mcap.records import Channel as McapChannel
    from mcap.records import Schema as McapSchema

    from devices.schemas import compressed_image

    path = tmp_path / "s.mcap"
    img = np.arange(64 * 48, dtype=np.uint16).reshape(48, 64)
    jpeg = bytes(range(256)) * 40  # 10 kB that no codec shrinks much
    written = []
    with SessionWriter(path, chunk_size_bytes=30_000, compression=compression) as w:
        w.add_stream("cam", "x", StreamSpec("depth", raw_image(), 30.0))
        w.add_stream("cam", "x", StreamSpec("color", compressed_image(), 30.0))
        for i in range(30):
            t = 1_000 + 33 * i
            w.write_topic("/cam/depth", img + i, log_time_ns=t, sequence=i)
            w.write_topic("/cam/color", jpeg[i:] + jpeg[:i],
                          log_time_ns=t + 5, sequence=i)
            written += [("/cam/depth", t), ("/cam/color", t + 5)]
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        got = [(ch.topic, m.log_time) for _, ch, m in reader.iter_messages()]
        summary = reader.get_summary()
    assert got == written  # in log-time order across chunks that overlap in time
    assert summary is not None
    kinds: dict[str, set[str]] = {}
    for ci in summary.chunk_indexes:
        chunk = _record_at(path, ci.chunk_start_offset)
        assert chunk.compression == ci.compression
        assert len(_decompressed(chunk)) == ci.uncompressed_size
        if ci.compression == "":
            assert ci.compressed_size == ci.uncompressed_size
        topics = {summary.channels[c].topic for c in ci.message_index_offsets}
        kinds.setdefault(ci.compression, set()).update(topics)
    assert kinds == {compression: {"/cam/depth"}, "": {"/cam/color"}}
    # read from its start, the file gives every channel and schema before its messages
    seen_channels, seen_schemas = set(), set()
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, McapSchema):
                seen_schemas.add(rec.id)
            elif isinstance(rec, McapChannel):
                assert rec.schema_id in seen_schemas
                seen_channels.add(rec.id)
            elif isinstance(rec, Message):
                assert rec.channel_id in seen_channels
    assert len(seen_channels) == 2
    s = open_session(path)
    assert len(s.stream("/cam/color")) == len(s.stream("/cam/depth")) == 30


def _record_at(path: Path, offset: int) -> Any:
    with open(path, "rb") as f:
        f.seek(offset)
        return next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))


def _decompressed(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)  # type: ignore[no-any-return]
    return chunk.data


def test_a_buffer_given_alone_is_copied_buffers_in_a_tuple_are_not(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    w = SessionWriter(path)
    ch = w.add_channel("/a/b", SIG)
    small, large = bytearray(b"first"), bytearray(b"a" * 100_000)
    w.write(ch, small, log_time_ns=1, publish_time_ns=1)
    w.write(ch, large, log_time_ns=2, publish_time_ns=2)
    pixels = np.zeros(50_000, np.uint8)
    w.write(ch, (b"head", memoryview(pixels)), log_time_ns=3, publish_time_ns=3)
    small[:] = b"later"  # a caller reusing its buffer does not change what was written
    large[:10] = b"b" * 10
    w.finish()
    with open(path, "rb") as f:
        assert [m.data for _, _, m in make_reader(f).iter_messages()] == [
            b"first", b"a" * 100_000, b"head" + bytes(50_000)]


class _FailingStream(io.RawIOBase):
    """Accepts ``limit`` bytes, then fails like a full disk."""

    def __init__(self, limit: int) -> None:
        self.limit, self.n = limit, 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        if self.n + len(b) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.n += len(b)
        return len(b)

    def tell(self) -> int:
        return self.n


def test_an_error_of_the_write_thread_is_raised_by_the_next_call_and_threads_end() -> None:
    w = SessionWriter(io.BufferedWriter(_FailingStream(50_000)), chunk_size_bytes=4096)
    ch = w.add_channel("/a/b", SIG)
    with pytest.raises(StoreError) as info:
        for i in range(100_000):
            w.write(ch, b"%030d" % i, log_time_ns=i, publish_time_ns=i)
        w.flush()
    assert info.value.errno == errno.ENOSPC
    assert i < 5000  # found within a few chunks of the disk filling up
    with pytest.raises(StoreError):
        w.write(ch, b"x", log_time_ns=1, publish_time_ns=1)
    w.finish()
    assert not [t for t in threading.enumerate() if t.name.startswith("mcap-")]


def test_finish_leaves_no_thread_behind(tmp_path: Path) -> None:
    w = SessionWriter(tmp_path / "s.mcap", chunk_size_bytes=1024)
    ch = w.add_channel("/a/b", SIG)
    for i in range(1000):
        w.write(ch, b"%030d" % i, log_time_ns=i, publish_time_ns=i)
    assert [t for t in threading.enumerate() if t.name.startswith("mcap-")]
    w.finish()
    assert not [t for t in threading.enumerate() if t.name.startswith("mcap-")]
