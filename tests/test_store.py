"""The MCAP store: schemas, type safety, flushing, failures; read back by plain readers."""

from __future__ import annotations

import errno
import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from acquire.store import SessionWriter, StoreError
from devices.base import StreamSpec
from devices.schemas import event, json_schema, raw_image
from processing.load import recover, scan

SIG = json_schema("touchrig.Test", {"v": {"type": "number"}})


def test_round_trip_through_the_plain_mcap_reader(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    img = np.arange(12, dtype=np.uint16).reshape(3, 4)
    with SessionWriter(path) as w:
        w.add_stream("cam", "x", StreamSpec("depth", raw_image(), 30.0, {"data": "mm"},
                                            frame_id="cam"))
        w.add_stream("laser", "x", StreamSpec("distance", SIG, 1500.0,
                                              device_time_derived=True))
        w.add_channel("/session/events", event())
        w.write_topic("/cam/depth", img, log_time_ns=2_000, publish_time_ns=7, sequence=1,
                      timestamp_ns=1_500, frame_id="cam")
        w.write_topic("/laser/distance", {"v": 1.25}, log_time_ns=2_100, publish_time_ns=8,
                      sequence=5, timestamp_ns=2_050)
        w.write_topic("/session/events", {"metadata": {"kind": "note", "text": "hi"}},
                      log_time_ns=2_200)
        w.add_metadata("rig", {"name": "t"})
    with open(path, "rb") as f:
        reader = make_reader(f)
        factory = DecoderFactory()
        got = {}
        for schema, ch, msg in reader.iter_messages():
            if ch.message_encoding == "json":
                got[ch.topic] = (msg, msg.data)
            else:
                decoder = factory.decoder_for(ch.message_encoding, schema)
                assert decoder is not None
                got[ch.topic] = (msg, decoder(msg.data))
        summary = reader.get_summary()
        assert summary is not None
        meta = {c.topic: c.metadata for c in summary.channels.values()}
    depth_msg, depth = got["/cam/depth"]
    assert (depth_msg.log_time, depth_msg.publish_time, depth_msg.sequence) == (2_000, 7, 1)
    assert depth.encoding == "16UC1" and depth.width == 4 and depth.height == 3
    assert depth.step == 8 and depth.frame_id == "cam"
    assert np.array_equal(np.frombuffer(depth.data, "<u2").reshape(3, 4), img)
    assert depth.timestamp.ToNanoseconds() == 1_500
    assert meta["/cam/depth"]["nominal_rate_hz"] == "30.0"
    assert json.loads(meta["/cam/depth"]["units"]) == {"data": "mm"}
    # whether publish_time is the instrument's clock or computed (index over rate)
    assert meta["/cam/depth"]["device_time"] == "instrument"
    assert meta["/laser/distance"]["device_time"] == "derived"
    _, laser = got["/laser/distance"]
    assert json.loads(laser) == {"timestamp": {"sec": 0, "nsec": 2_050}, "v": 1.25}
    _, ev = got["/session/events"]
    assert {kv.key: kv.value for kv in ev.metadata} == {"kind": "note", "text": "hi"}


def test_a_topic_cannot_change_type(tmp_path: Path) -> None:
    with SessionWriter(tmp_path / "s.mcap") as w:
        w.add_channel("/a/b", SIG)
        assert w.add_channel("/a/b", SIG) == w.channel_id("/a/b")
        with pytest.raises(ValueError, match="already has schema touchrig.Test"):
            w.add_channel("/a/b", raw_image())


def test_finish_is_idempotent_and_a_borrowed_stream_stays_open() -> None:
    buf = io.BytesIO()
    w = SessionWriter(buf)
    w.add_channel("/a/b", SIG)
    w.write_topic("/a/b", {"v": 1}, log_time_ns=1)
    w.finish()
    w.finish()
    assert not buf.closed
    assert buf.getvalue().endswith(b"\x89MCAP0\r\n")


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    (tmp_path / "s.mcap").write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        SessionWriter(tmp_path / "s.mcap")
    assert (tmp_path / "s.mcap").read_bytes() == b"precious"


def test_data_reaches_the_disk_within_the_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    w = SessionWriter(path, flush_interval_s=0.2, chunk_size_bytes=64 * 2**20)
    w.add_channel("/a/b", SIG)
    end = time.monotonic() + 0.7
    n = 0
    while time.monotonic() < end:
        w.write_topic("/a/b", {"v": n}, log_time_ns=n + 1, sequence=n)
        n += 1
        time.sleep(0.001)
    w.maybe_flush()
    time.sleep(0.25)
    w.maybe_flush()
    # the file is not finalized, yet a reader sees everything flushed so far
    s = scan(path)
    assert not s.finalized
    assert s.streams[0].count == n
    w.finish()
    assert scan(path).finalized


class FullDisk(io.RawIOBase):
    """A file that accepts ``limit`` bytes and then fails like a full disk."""

    def __init__(self, f: io.BufferedWriter, limit: int) -> None:
        self.f, self.limit, self.n = f, limit, 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:  # type: ignore[override]
        if self.n + len(b) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.n += len(b)
        return self.f.write(b)

    def flush(self) -> None:
        self.f.flush()

    def tell(self) -> int:
        return self.n


def test_full_disk_raises_store_error_and_keeps_what_was_flushed(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with open(path, "wb") as raw:
        w = SessionWriter(FullDisk(raw, 200_000), flush_interval_s=0.05,
                          chunk_size_bytes=16 * 1024, compression="none")
        w.add_channel("/a/b", SIG)
        written = 0
        with pytest.raises(StoreError) as info:
            for i in range(100_000):
                w.write_topic("/a/b", {"v": i, "pad": "x" * 50}, log_time_ns=i + 1, sequence=i)
                written += 1
        assert info.value.errno == errno.ENOSPC
        assert "No space left" in str(info.value)
        with pytest.raises(StoreError):
            w.write_topic("/a/b", {"v": 0}, log_time_ns=1)
        w.finish()
    s = scan(path)
    assert not s.finalized
    assert 0.5 * written < s.streams[0].count <= written
    rep = recover(path, tmp_path / "fixed.mcap")
    assert rep.messages == s.streams[0].count
    assert scan(tmp_path / "fixed.mcap").finalized
