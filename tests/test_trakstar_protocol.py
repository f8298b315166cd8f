"""The Bird protocol of the 3D Guidance trackers: known words, scaling, rates and command
bytes; properties of the record parser (every well-framed record in any byte stream is
recovered and nothing else is; a broken record never yields a value)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from devices.trakstar import protocol as p

#: Property tests: no deadline, as other suites share the two cores.
PROPERTY = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

POS_ANG = int(p.Format.POSITION_ANGLES)
POS_QUAT = int(p.Format.POSITION_QUATERNION)

# -- words -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("ls", "ms", "word"), [
    (0x00, 0x00, 0),
    (0x7F, 0x3F, 32764),     # largest positive word
    (0x00, 0x40, -32768),    # most negative
    (0x7F, 0x7F, -4),        # -1 step
    (0x01, 0x00, 4),         # +1 step: the low 2 bits are never sent
    (0x00, 0x20, 16384),     # half scale
    (0x00, 0x60, -16384),
    (0xFF, 0x7F, -4),        # the phasing bit on LS is not data
])
def test_word_decoding_known_values(ls: int, ms: int, word: int) -> None:
    assert p.decode_word(ls, ms) == word
    assert p.encode_word(word) == bytes([ls & 0x7F, ms])


@settings(deadline=None)
@given(st.integers(-8192, 8191))
def test_every_14_bit_word_round_trips(steps: int) -> None:
    word = steps * 4
    data = p.encode_word(word, first=True)
    assert data[0] & 0x80 and not data[1] & 0x80
    assert p.decode_word(data[0], data[1]) == word


def test_position_scaling_36_and_72_inches() -> None:
    half = p.encode_word(16384, first=True) + p.encode_word(-8192) + p.encode_word(32764)
    rec = half + bytes(6)  # zero angles
    r36 = p.decode_record(rec, POS_ANG, 36)
    r72 = p.decode_record(rec, POS_ANG, 72)
    assert r36.position_mm[0] == pytest.approx(18 * 25.4)     # half of 36 in
    assert r72.position_mm[0] == pytest.approx(36 * 25.4)     # half of 72 in
    assert r36.position_mm[1] == pytest.approx(-9 * 25.4)
    assert r36.position_mm[2] == pytest.approx(32764 / 32768 * 36 * 25.4)
    assert p.encode_scaling(36) == b"\x00\x00" and p.encode_scaling(72) == b"\x01\x00"
    assert p.decode_scaling(b"\x01\x00") == 72 and p.decode_scaling(b"\x00\x00") == 36
    with pytest.raises(ValueError, match="36 or 72"):
        p.encode_scaling(48)


def test_angles_and_quaternion_scaling() -> None:
    words = [0, 0, 0, 16384, -16384, -32768]
    r = p.decode_record(p.encode_record(words), POS_ANG, 36)
    assert r.angles_deg == pytest.approx((90.0, -90.0, -180.0))
    q = p.decode_record(p.encode_record([0, 0, 0, 16384, -16384, 16384, 16384]), POS_QUAT, 36)
    assert q.quaternion == pytest.approx((0.5, -0.5, 0.5, 0.5))
    assert q.orientation_xyzw() == pytest.approx((-0.5, 0.5, 0.5, 0.5))


def test_record_sizes_and_phasing_bit() -> None:
    assert p.RECORD_BYTES[POS_ANG] == 12 and p.RECORD_BYTES[POS_QUAT] == 14
    assert p.RECORD_BYTES[p.Format.POSITION] == 6 and p.RECORD_BYTES[p.Format.MATRIX] == 18
    for fmt in (POS_ANG, POS_QUAT):
        rec = p.encode_pose(fmt, (-300.0, 12.5, 700.0), (0.1, -0.2, 0.3, 0.9), 36)
        assert len(rec) == p.RECORD_BYTES[fmt]
        assert rec[0] & 0x80 and not any(b & 0x80 for b in rec[1:])
        grouped = p.encode_pose(fmt, (0, 0, 0), (0, 0, 0, 1), 36, bird_address=3)
        assert len(grouped) == p.RECORD_BYTES[fmt] + 1 and grouped[-1] == 3


def test_positions_beyond_full_scale_saturate() -> None:
    rec = p.decode_record(p.encode_pose(POS_ANG, (5000.0, -5000.0, 0.0), (0, 0, 0, 1), 36),
                          POS_ANG, 36)
    assert rec.position_mm[0] == pytest.approx(8191 / 8192 * 36 * 25.4)
    assert rec.position_mm[1] == pytest.approx(-36 * 25.4)


# -- rate, commands, errors --------------------------------------------------------------------


@pytest.mark.parametrize(("hz", "data"), [(240.0, b"\x00\xf0"), (20.0, b"\x00\x14"),
                                          (255.0, b"\x00\xff"), (80.0, b"\x00\x50"),
                                          (103.5, b"\x80\x67")])
def test_rate_is_hz_times_256_little_endian(hz: float, data: bytes) -> None:
    assert p.encode_rate(hz) == data
    assert p.decode_rate(data) == hz


def test_rate_rounds_to_1_256_hz() -> None:
    assert p.decode_rate(p.encode_rate(103.3)) == pytest.approx(103.3, abs=1 / 512)
    with pytest.raises(ValueError, match="16-bit"):
        p.encode_rate(300)


def test_command_bytes() -> None:
    assert p.stream() == b"@" and p.stream_stop() == b"?" and p.point() == b"B"
    assert p.point(0) == b"\xf1\x42" and p.stream(2) == b"\xf3\x40"
    assert p.examine(p.Param.ERROR_CODE) == b"\x4f\x0a"
    assert p.examine(p.Param.POSITION_SCALING) == b"O\x03"
    assert p.examine(p.Param.SENSOR_SERIAL, 3) == b"\xf4\x4f\x1a"
    assert p.change(p.Param.MEASUREMENT_RATE, p.encode_rate(240)) == b"\x50\x07\x00\xf0"
    assert p.change(p.Param.FBB_AUTO_CONFIG, b"\x01") == b"\x50\x32\x01"
    assert p.change(p.Param.GROUP_MODE, b"\x01") == b"P#\x01"
    assert p.set_format(POS_QUAT, 1) == b"\xf2\x5d" and p.set_format(POS_ANG) == b"Y"
    assert p.address(13) == b"\xfe"
    with pytest.raises(ValueError):
        p.address(14)
    with pytest.raises(ValueError, match="takes 2 byte"):
        p.change(p.Param.MEASUREMENT_RATE, b"\x01")


def test_error_codes() -> None:
    assert p.error_text(0) == "no error"
    assert p.error_text(6) == "WARNING(6): Invalid RS232 command"
    assert p.error_text(32) == "WARNING(32): Sensor saturated"
    assert p.error_text(1).startswith("FATAL(1)")
    assert p.error_text(99) == "WARNING(99): unknown error code"
    assert set(range(20, 28)) <= p.FATAL_ERRORS and 6 not in p.FATAL_ERRORS


def test_command_parser_splits_the_hosts_bytes() -> None:
    parser = p.CommandParser()
    data = (p.change(p.Param.FBB_AUTO_CONFIG, b"\x01") + p.examine(p.Param.MODEL_ID)
            + p.examine(p.Param.SENSOR_SERIAL, 2) + p.set_format(POS_QUAT, 1) + p.stream()
            + b"s\x00\x00" + p.examine(0x55))
    cmds = []
    for i in range(len(data)):  # one byte at a time: partial commands wait
        cmds += parser.feed(data[i:i + 1])
    ops = [(c.op, c.sensor, c.args) for c in cmds]
    assert ops[:5] == [(p.CHANGE, None, b"\x32\x01"), (p.EXAMINE, None, b"\x0f"),
                       (p.EXAMINE, 2, b"\x1a"), (POS_QUAT, 1, b""), (p.STREAM, None, b"")]
    # METAL and its two bytes are not commands of the driver: three invalid ones, then an
    # EXAMINE of an unknown parameter, invalid too
    assert [c.valid for c in cmds[5:]] == [False, False, False, False]


# -- orientation conventions -------------------------------------------------------------------


@settings(deadline=None)
@given(st.floats(-179, 179), st.floats(-89, 89), st.floats(-179, 179))
def test_angles_are_intrinsic_zyx(az: float, el: float, roll: float) -> None:
    q = np.array(p.angles_to_quaternion_xyzw(az, el, roll))
    ref = Rotation.from_euler("ZYX", [az, el, roll], degrees=True).as_quat()
    assert abs(abs(float(q @ ref)) - 1.0) < 1e-9
    back = p.quaternion_xyzw_to_angles(q)
    assert back == pytest.approx((az, el, roll), abs=1e-6)


# -- the record parser: strategies -------------------------------------------------------------

positions = st.lists(st.integers(-8192, 8191), min_size=3, max_size=3)


@st.composite
def record_words(draw: st.DrawFn, fmt: int) -> tuple[int, ...]:
    pos = [w * 4 for w in draw(positions)]
    if fmt == POS_ANG:
        az, roll = draw(st.integers(-8192, 8191)), draw(st.integers(-8192, 8191))
        el = draw(st.integers(-4096, 4096))
        return (*pos, az * 4, el * 4, roll * 4)
    v = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if np.linalg.norm(v) < 0.1:
        v = np.array([1.0, 0.0, 0.0, 0.0])
    v = v / np.linalg.norm(v)
    return (*pos, *(p.word_from_value(float(c), 1.0) for c in v))


def frame_windows(data: bytes, fmt: int, addresses: set[int] | None = None) -> list[tuple]:
    """Oracle: the words of every well-framed, plausible record in ``data``, in order."""
    n = p.RECORD_BYTES[fmt] + (1 if addresses else 0)
    out = []
    for i in range(len(data) - n + 1):
        window = data[i:i + n]
        if window[0] & 0x80 and not any(b & 0x80 for b in window[1:]):
            words = p.record_words(window[: p.RECORD_BYTES[fmt]])
            if addresses and window[-1] not in addresses:
                continue
            if p.plausible(words, fmt):
                out.append(words)
    return out


def feed(parser: p.RecordParser, data: bytes, cuts: list[int]) -> list[p.Record]:
    out: list[p.Record] = []
    last = 0
    for c in sorted({min(c, len(data)) for c in cuts}):
        out += parser.feed(data[last:c])
        last = c
    return out + parser.feed(data[last:])


fmts = st.sampled_from([POS_ANG, POS_QUAT])
cuts = st.lists(st.integers(0, 3000), max_size=20)


# -- the record parser: properties -------------------------------------------------------------


@PROPERTY
@given(fmts, st.data(), st.lists(st.binary(max_size=40), min_size=8, max_size=8), cuts)
def test_valid_records_in_random_bytes_are_all_recovered(fmt, data, garbage, cut) -> None:
    words = data.draw(st.lists(record_words(fmt), max_size=7))
    stream = b"".join(g + p.encode_record(w) for g, w in zip(garbage, words, strict=False)) \
        + garbage[-1]
    got = [r.words for r in feed(p.RecordParser(fmt, 36), stream, cut)]
    # exactly the well-framed plausible records of the bytes, whatever else they contain ...
    assert got == frame_windows(stream, fmt)
    # ... among which every record that was sent, in order
    it = iter(got)
    assert all(any(g == w for g in it) for w in words)


@PROPERTY
@given(fmts, st.binary(max_size=2000), cuts)
def test_random_bytes_yield_only_well_framed_records(fmt, data, cut) -> None:
    parser = p.RecordParser(fmt, 72)
    got = feed(parser, data, cut)
    assert [r.words for r in got] == frame_windows(data, fmt)
    assert parser.buffered < p.RECORD_BYTES[fmt]


@st.composite
def unframed_garbage(draw: st.DrawFn, fmt: int) -> bytes:
    """Bytes in which no record is complete: every phasing byte is followed by fewer than a
    record's worth of 7-bit bytes."""
    n = p.RECORD_BYTES[fmt]
    out = bytearray(draw(st.binary(max_size=30)).translate(bytes(b & 0x7F for b in range(256))))
    for _ in range(draw(st.integers(0, 40))):
        out.append(draw(st.integers(0x80, 0xFF)))
        k = draw(st.integers(0, n - 2))
        out += bytes(draw(st.lists(st.integers(0, 0x7F), min_size=k, max_size=k)))
    return bytes(out)


@PROPERTY
@given(fmts, st.data(), cuts)
def test_garbage_never_yields_a_value(fmt, data, cut) -> None:
    garbage = data.draw(unframed_garbage(fmt))
    parser = p.RecordParser(fmt, 36)
    assert feed(parser, garbage, cut) == []
    # a truncated record never completes from the next record's bytes, nor on its own
    rec = p.encode_record(data.draw(record_words(fmt)))
    cut_at = data.draw(st.integers(1, len(rec) - 1))
    parser = p.RecordParser(fmt, 36)
    got = parser.feed(rec[:cut_at] + rec + rec[:cut_at])
    assert [r.words for r in got] == [p.record_words(rec)]
    assert parser.broken_records == 1 and parser.buffered == cut_at


@PROPERTY
@given(fmts, st.data())
def test_a_flipped_phasing_bit_never_yields_a_wrong_value(fmt, data) -> None:
    words = data.draw(st.lists(record_words(fmt), min_size=1, max_size=8))
    stream = bytearray(b"".join(p.encode_record(w) for w in words))
    i = data.draw(st.integers(0, len(stream) - 1))
    stream[i] ^= 0x80
    got = p.RecordParser(fmt, 36).feed(bytes(stream))
    assert all(r.words in words for r in got)
    assert len(got) >= len(words) - 2  # the hit record, and the next if it was cut into


@PROPERTY
@given(fmts, st.data())
def test_a_flipped_data_bit_changes_at_most_the_word_it_hit(fmt, data) -> None:
    """The Bird protocol has no checksum: a flipped bit 0 to 6 cannot be detected, but it
    never misframes a record -- only the word it hit can be wrong, or the record is dropped
    as implausible."""
    words = data.draw(st.lists(record_words(fmt), min_size=1, max_size=8))
    stream = bytearray(b"".join(p.encode_record(w) for w in words))
    i = data.draw(st.integers(0, len(stream) - 1))
    stream[i] ^= 1 << data.draw(st.integers(0, 6))
    hit_record, hit_word = divmod(i, p.RECORD_BYTES[fmt])
    hit_word //= 2
    for r in p.RecordParser(fmt, 36).feed(bytes(stream)):
        original = words[r.cycle]
        diff = [k for k, (a, b) in enumerate(zip(r.words, original, strict=True)) if a != b]
        assert diff == [] or (r.cycle == hit_record and diff == [hit_word])


@PROPERTY
@given(fmts, st.integers(1, 3), st.sampled_from(["drop", "flip bit 7"]), st.data())
def test_a_damaged_record_leaves_a_gap_in_the_cycles(fmt, n_sensors, damage, data) -> None:
    """Every record after a lost byte, or a byte whose phasing bit flipped, keeps its
    measurement cycle (and sensor), in plain and in group mode."""
    sensors = list(range(n_sensors))
    cycles = data.draw(st.integers(2, 6))
    sent = [(k, s, data.draw(record_words(fmt))) for k in range(cycles) for s in sensors]
    group = n_sensors > 1
    chunks = [p.encode_record(w, s + 1 if group else None) for _, s, w in sent]
    j = data.draw(st.integers(0, len(chunks) - 2))  # not the last record: it would wait
    i = data.draw(st.integers(0, len(chunks[j]) - 1))
    if damage == "drop":
        chunks[j] = chunks[j][:i] + chunks[j][i + 1:]
    else:
        chunks[j] = chunks[j][:i] + bytes([chunks[j][i] ^ 0x80]) + chunks[j][i + 1:]
    got = p.RecordParser(fmt, 36, sensors).feed(b"".join(chunks))
    expect = [(k, s, w) for i, (k, s, w) in enumerate(sent) if i != j]
    assert [(r.cycle, r.sensor, r.words) for r in got] == expect


@PROPERTY
@given(fmts, st.integers(2, 4), st.data())
def test_a_replaced_byte_never_moves_a_record_in_group_mode(fmt, n_sensors, data) -> None:
    """Any one byte replaced by any other value: no record is put in a wrong cycle or given
    to a wrong sensor (a damaged address byte drops its record), and only the hit record can
    carry a wrong word (a data bit, undetectable without a checksum)."""
    sensors = list(range(n_sensors))
    sent = [(k, s, data.draw(record_words(fmt))) for k in range(3) for s in sensors]
    stream = bytearray(b"".join(p.encode_record(w, s + 1) for _, s, w in sent))
    i = data.draw(st.integers(0, len(stream) - 1))
    stream[i] = data.draw(st.integers(0, 255).filter(lambda v: v != stream[i]))
    hit = i // (p.RECORD_BYTES[fmt] + 1)
    originals = {(k, s): (j, w) for j, (k, s, w) in enumerate(sent)}
    for r in p.RecordParser(fmt, 36, sensors).feed(bytes(stream)):
        assert (r.cycle, r.sensor) in originals
        j, words = originals[(r.cycle, r.sensor)]
        wrong = sum(a != b for a, b in zip(r.words, words, strict=True))
        assert wrong == 0 or (j == hit and wrong == 1)


def test_group_mode_checks_the_address_byte() -> None:
    parser = p.RecordParser(POS_QUAT, 36, (0, 2))
    rec = [0, 0, 0, 32764, 0, 0, 0]
    got = parser.feed(p.encode_record(rec, 1) + p.encode_record(rec, 3)
                      + p.encode_record(rec, 2) + p.encode_record(rec, 1))
    # address 2 (sensor 1) is not on this stream: dropped, and taken for a damaged record of
    # sensor 0 in cycle 1, so that the next record of sensor 0 belongs to cycle 2
    assert [(r.sensor, r.cycle) for r in got] == [(0, 0), (2, 0), (0, 2)]
    assert parser.implausible_records == 1


def test_implausible_records_are_dropped() -> None:
    parser = p.RecordParser(POS_QUAT, 36)
    not_unit = p.encode_record([0, 0, 0, 16384, 0, 0, 0])   # norm 0.5
    assert parser.feed(not_unit) == [] and parser.implausible_records == 1
    parser = p.RecordParser(POS_ANG, 36)
    steep = p.encode_record([0, 0, 0, 0, 20000, 0])        # elevation 110 degrees
    assert parser.feed(steep) == [] and parser.implausible_records == 1


def test_broken_and_garbage_counters() -> None:
    parser = p.RecordParser(POS_ANG, 36)
    rec = p.encode_record([4, 8, 12, 16, 20, 24])
    got = parser.feed(b"\x01\x02\x03" + rec[:5] + rec + rec[1:] + rec)
    assert [r.cycle for r in got] == [1, 3]  # the broken one and the headless one are gaps
    assert parser.broken_records == 1
    assert parser.garbage_bytes == 3 + 11


def test_quantisation_of_a_pose_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        pos = rng.uniform(-800, 800, 3)
        q = Rotation.random(random_state=rng).as_quat()
        for fmt in (POS_ANG, POS_QUAT):
            r = p.decode_record(p.encode_pose(fmt, pos, q, 36), fmt, 36)
            assert np.allclose(r.position_mm, pos, atol=36 * 25.4 / 8192)
            got = np.array(r.orientation_xyzw())
            angle = 2 * math.degrees(math.acos(min(1.0, abs(float(got @ q)))))
            assert angle < 0.1, (fmt, angle)
