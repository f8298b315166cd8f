"""Property tests of the sim-signal frame parser: garbage never yields a frame, valid frames
embedded in random bytes are all recovered, however the bytes are split."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from devices.simsignal import protocol as p

frames = st.lists(
    st.tuples(st.sampled_from([p.Kind.DATA, p.Kind.ACK, p.Kind.ERR, p.Kind.COMMAND]),
              st.integers(0, 1), st.integers(0, 2**32 - 1), st.integers(0, 2**63),
              st.binary(max_size=300)),
    max_size=8,
)


def _encode(spec: tuple) -> bytes:
    kind, stream, seq, dev, payload = spec
    return p.encode(kind, payload, stream=stream, seq=seq, device_time_us=dev)


def _feed(data: bytes, cuts: list[int]) -> tuple[list[p.Frame], p.FrameParser]:
    parser = p.FrameParser()
    out: list[p.Frame] = []
    last = 0
    for c in sorted({min(c, len(data)) for c in cuts}):
        out += parser.feed(data[last:c])
        last = c
    out += parser.feed(data[last:])
    return out, parser


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(frames, st.lists(st.binary(max_size=64), min_size=9, max_size=9),
       st.lists(st.integers(0, 4000), max_size=20))
def test_valid_frames_in_garbage_are_all_recovered(specs, garbage, cuts) -> None:
    data = b"".join(g + _encode(s) for g, s in zip(garbage, specs, strict=False)) + garbage[-1]
    got, _ = _feed(data, cuts)
    want = [(int(k), s, q, d, pl) for k, s, q, d, pl in specs]
    assert [(f.kind, f.stream, f.seq, f.device_time_us, f.payload) for f in got] == want


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_random_bytes_never_produce_a_frame(data) -> None:
    got, parser = _feed(data, [len(data) // 2])
    assert got == []
    assert parser.buffered <= len(data)


@settings(max_examples=300)
@given(frames.filter(bool), st.data())
def test_a_flipped_bit_never_yields_a_corrupted_value(specs, data) -> None:
    stream = b"".join(_encode(s) for s in specs)
    bit = data.draw(st.integers(0, len(stream) * 8 - 1))
    broken = bytearray(stream)
    broken[bit // 8] ^= 1 << (bit % 8)
    got, _ = _feed(bytes(broken), [])
    originals = {(int(k), s, q, d, pl) for k, s, q, d, pl in specs}
    for f in got:
        assert (f.kind, f.stream, f.seq, f.device_time_us, f.payload) in originals
    assert len(got) >= len(specs) - 1  # only the hit frame may be lost


def test_truncated_frame_waits_then_completes() -> None:
    frame = p.encode(p.Kind.DATA, b"abcdef", seq=7)
    parser = p.FrameParser()
    assert parser.feed(frame[:-3]) == []
    assert parser.buffered == len(frame) - 3
    (f,) = parser.feed(frame[-3:])
    assert f.seq == 7 and f.payload == b"abcdef"
    assert parser.garbage_bytes == 0 and parser.crc_errors == 0


def test_oversized_payload_is_refused() -> None:
    import pytest

    with pytest.raises(ValueError, match="exceeds"):
        p.encode(p.Kind.DATA, bytes(p.MAX_PAYLOAD + 1))
