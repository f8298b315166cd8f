"""The TactArray bridge frame format: property tests of the parser (garbage never yields a
frame, valid frames embedded in random bytes are all recovered however the bytes are split,
a flipped bit never yields a corrupted frame), and defects counted rather than dropped."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from devices.tactarray import protocol as p

shapes = st.tuples(st.integers(1, 12), st.integers(1, 27))
counts = shapes.flatmap(lambda s: hnp.arrays(np.uint16, s))
pressures = shapes.flatmap(lambda s: hnp.arrays(np.float32, s, elements=st.floats(
    -10, 1000, width=32)))
frame_specs = st.tuples(st.integers(0, 2**32 - 1), st.integers(-(2**63), 2**63 - 1),
                        st.one_of(counts, pressures),
                        st.sampled_from(["counts", "kPa", "psi", "mmHg", "N/cm2"]))


def _encode(spec: tuple) -> bytes:
    counter, t_us, values, units = spec
    return p.encode_frame(counter, t_us, values, units)


def _key(counter: int, t_us: int, values: np.ndarray, units: str) -> tuple:
    return (counter, t_us, units, values.dtype.str, values.shape, values.tobytes())


def _fkey(f: p.Frame) -> tuple:
    return _key(f.counter, f.sender_time_us, f.values, f.units)


def _feed(data: bytes, cuts: list[int]) -> tuple[list[p.Frame], p.FrameParser]:
    parser = p.FrameParser()
    out: list[p.Frame] = []
    last = 0
    for c in sorted({min(c, len(data)) for c in cuts}):
        out += parser.feed(data[last:c])
        last = c
    out += parser.feed(data[last:])
    return out, parser


def _want(spec: tuple) -> tuple:
    counter, t_us, values, units = spec
    arr = values.astype("<u2") if values.dtype == np.uint16 else values.astype("<f4")
    return _key(counter, t_us, arr, units)


@settings(max_examples=200, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.lists(frame_specs, max_size=6),
       st.lists(st.binary(max_size=80), min_size=7, max_size=7),
       st.lists(st.integers(0, 6000), max_size=20))
def test_valid_frames_in_garbage_are_all_recovered(specs, garbage, cuts) -> None:
    data = b"".join(g + _encode(s) for g, s in zip(garbage, specs, strict=False)) + garbage[-1]
    got, parser = _feed(data, cuts)
    assert [_fkey(f) for f in got] == [_want(s) for s in specs]
    assert parser.defects == []
    assert parser.garbage_bytes <= sum(len(g) for g in garbage)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000))
def test_random_bytes_never_produce_a_frame(data) -> None:
    got, parser = _feed(data, [len(data) // 3, len(data) // 2])
    assert got == []
    assert parser.defects == []
    assert parser.buffered <= len(data)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_a_false_magic_in_garbage_costs_nothing_after_it(junk) -> None:
    """A magic followed by a header that claims a huge payload must not swallow a frame."""
    fake = p.MAGIC + struct.pack("<BBBBIqHHI", 1, 1, 0, 0, 5, 0, 100, 100, 20000) + b"\0" * 4
    good = p.encode_frame(7, 123, np.arange(6, dtype=np.uint16).reshape(2, 3))
    got, _ = _feed(junk + fake + good, [])
    assert [f.counter for f in got] == [7]


@settings(max_examples=300, deadline=None)
@given(st.lists(frame_specs, min_size=1, max_size=4), st.data())
def test_a_flipped_bit_never_yields_a_corrupted_frame(specs, data) -> None:
    stream = b"".join(_encode(s) for s in specs)
    bit = data.draw(st.integers(0, len(stream) * 8 - 1))
    broken = bytearray(stream)
    broken[bit // 8] ^= 1 << (bit % 8)
    got, parser = _feed(bytes(broken), [])
    originals = {_want(s) for s in specs}
    for f in got:
        assert _fkey(f) in originals
    assert len(got) >= len(specs) - 1  # only the hit frame may be lost
    assert parser.defects == []  # a corrupted frame is a CRC error, never a "defect"


@settings(max_examples=100, deadline=None)
@given(frame_specs, st.integers(1, 7))
def test_a_frame_of_the_wrong_size_is_a_counted_defect_and_the_next_is_kept(spec, cut) -> None:
    counter, t_us, values, units = spec
    good = _encode(spec)
    payload = good[p.HEADER_SIZE:-4][:-cut]
    short = p.encode(counter, t_us, values.shape[0], values.shape[1], payload,
                     value_type=good[5], units=units)
    after = p.encode_frame((counter + 1) % 2**32, t_us, values, units)
    got, parser = _feed(short + after, [])
    assert [f.counter for f in got] == [(counter + 1) % 2**32]
    (d,) = parser.pop_defects()
    assert d.kind == "size" and d.counter == counter
    assert f"{len(payload)} payload bytes" in d.detail
    assert parser.garbage_bytes == 0 and parser.crc_errors == 0
    assert parser.pop_defects() == []


def test_golden_frame_layout() -> None:
    """The bytes a lab's bridge must produce for a 1 x 2 frame of raw counts."""
    frame = p.encode_frame(258, 1_000_000, np.array([[1, 65535]], dtype=np.uint16))
    head = bytes.fromhex("5452504d" "01" "01" "00" "00" "02010000" "40420f0000000000"
                         "0100" "0200" "04000000")
    assert frame[:28] == head
    assert frame[28:32] == struct.pack("<I", zlib.crc32(head))
    assert frame[32:36] == bytes.fromhex("0100ffff")
    assert frame[36:] == struct.pack("<I", zlib.crc32(frame[:36]))
    assert len(frame) == p.HEADER_SIZE + 4 + 4


def test_unknown_version_is_a_defect_not_garbage() -> None:
    frame = p.encode(3, 0, 1, 1, b"\0\0", version=2)
    (got, parser) = _feed(frame, [])
    assert got == []
    (d,) = parser.pop_defects()
    assert d.kind == "unsupported" and "version 2" in d.detail


def test_truncated_frame_waits_then_completes() -> None:
    frame = p.encode_frame(9, 5, np.ones((3, 4), np.float32), "kPa")
    parser = p.FrameParser()
    assert parser.feed(frame[:-5]) == []
    assert parser.buffered == len(frame) - 5
    (f,) = parser.feed(frame[-5:])
    assert f.counter == 9 and f.units == "kPa" and f.values.shape == (3, 4)
    assert parser.garbage_bytes == 0 and parser.crc_errors == 0


def test_encode_refuses_what_the_format_cannot_carry() -> None:
    with pytest.raises(ValueError, match="2-D"):
        p.encode_frame(0, 0, np.zeros(5, np.uint16))
    with pytest.raises(ValueError, match="65535"):
        p.encode_frame(0, 0, np.full((2, 2), 70000, np.int64))
    with pytest.raises(ValueError, match="units"):
        p.encode_frame(0, 0, np.zeros((2, 2), np.float32), "bar")


def test_csv_layout_orders_and_header() -> None:
    lay = p.CsvLayout(rows=2, cols=3, element_order="column-major", header_rows=3)
    grid = np.arange(6).reshape(2, 3)
    cells = lay.from_grid(grid)
    assert cells.tolist() == [0, 3, 1, 4, 2, 5]
    assert lay.to_grid(cells[None]).tolist() == [grid.tolist()]
    lines = lay.header_lines()
    assert len(lines) == 3
    assert lines[-1].split(",") == ["Frame", "Time (s)", "R1C1", "R2C1", "R1C2", "R2C2",
                                    "R1C3", "R2C3"]
    with pytest.raises(ValueError, match="extra"):
        p.CsvLayout(colums=3)  # type: ignore[call-arg]
