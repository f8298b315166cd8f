"""The ILD1402 wire format: golden values, command and reply round trips, error replies, the
serial rate limit, and properties of the stream parser (garbage, splits, flipped bits)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from devices.ild1402 import protocol as p

# -- values and millimetres -------------------------------------------------------------------


@pytest.mark.parametrize(("raw", "mm"), [(161, 50.003), (8184, 100.000), (16207, 149.997)])
def test_golden_values_of_the_100_model(raw: int, mm: float) -> None:
    """DV 161 / 8184 / 16207 are the start, middle and end of the -100's range."""
    got = p.distance_mm(raw, measuring_range_mm=100.0, smr_mm=50.0)
    assert got == pytest.approx(mm, abs=0.0005)
    assert p.status_of(raw) is p.Status.OK


def test_one_count_is_about_6_2_um_and_the_formula_is_the_manuals() -> None:
    step = p.distance_mm(8185) - p.distance_mm(8184)  # type: ignore[operator]
    assert step * 1000 == pytest.approx(6.23, abs=0.01)
    # x = (DV * 1.02 / 16368 - 0.01) * MR, from the start of the range
    assert p.displacement_mm(1000, 100.0) == pytest.approx((1000 * 1.02 / 16368 - 0.01) * 100)
    # another model: ILD1402-10 (MR 10 mm, SMR 20 mm)
    assert p.distance_mm(8184, 10.0, 20.0) == pytest.approx(25.0)


def test_every_distance_value_round_trips_through_millimetres() -> None:
    raw = np.arange(0, p.MAX_DISTANCE_VALUE + 1)
    mm = np.array([p.distance_mm(int(v)) for v in raw])
    assert np.array_equal(p.from_mm_array(mm), raw)


@pytest.mark.parametrize(("raw", "status"), [
    (16370, p.Status.NO_OBJECT), (16372, p.Status.TOO_CLOSE), (16374, p.Status.TOO_FAR),
    (16376, p.Status.NOT_EVALUABLE), (16380, p.Status.MOVING_TOWARDS),
    (16382, p.Status.MOVING_AWAY)])
def test_error_codes_are_a_status_never_a_distance(raw: int, status: p.Status) -> None:
    assert p.status_of(raw) is status
    assert p.distance_mm(raw) is None
    assert p.is_valid_value(raw)


@pytest.mark.parametrize("raw", [16368, 16369, 16371, 16378, 16383])
def test_undefined_codes_are_flagged_never_dropped(raw: int) -> None:
    """Issue 13: 16368, or 16378 (the ILD1700's "external laser off"), are outside the
    ILD1402's table: a status of their own, with the raw value kept, never a lost value."""
    assert not p.is_valid_value(raw)
    assert p.status_of(raw) is p.Status.UNKNOWN_CODE
    assert p.distance_mm(raw) is None
    hand_made = bytes([0x80 | (raw >> 7), raw & 0x7F]) * 3  # H = 1 D13..D7, L = 0 D6..D0
    words = _words(p.StreamParser().feed(hand_made + bytes([0x80, 0x01])))
    assert [(w.raw, w.lost_before) for w in words] == [(raw, 0)] * 3 + [(1, 0)]


def test_targets_out_of_range_become_the_sensors_error_codes() -> None:
    assert p.from_mm(float("inf")) == 16370  # nothing hit
    assert p.from_mm(float("nan")) == 16370
    assert p.from_mm(30.0) == 16372  # closer than the start-of-range reserve
    assert p.from_mm(48.9) == 16372
    assert p.from_mm(49.1) < 161  # inside the start-of-range reserve: still a value
    assert p.from_mm(151.5) == 16374
    assert p.from_mm(150.9) > 16207


def test_binary_and_ascii_value_encodings() -> None:
    # H = 1 D13..D7, L = 0 D6..D0
    assert p.encode_values([8184]) == bytes([0x80 | (8184 >> 7), 8184 & 0x7F])
    assert p.encode_values([0, 16383]) == b"\x80\x00\xff\x7f"
    assert p.encode_ascii_values([2099, 16370]) == b" 2099\r16370\r"
    with pytest.raises(ValueError, match="14 bits"):
        p.encode_values([16384])


# -- commands and replies ---------------------------------------------------------------------


def _hex(data: bytes) -> str:
    return " ".join(data[i:i + 4].hex().upper() for i in range(0, len(data), 4))


def test_documented_dat_out_on_example() -> None:
    assert _hex(p.encode_command(p.Command.DAT_OUT_ON)) == "2B2B2B0D 494C4431 20770002"
    reply = bytes.fromhex("494C4431A077000220200D0A")
    assert p.encode_reply(p.Command.DAT_OUT_ON) == reply
    got = p.decode_reply(reply)
    assert got == p.Reply(p.Command.DAT_OUT_ON, (), error=False)
    assert got.raise_for_error() is got


@pytest.mark.parametrize(("command", "data", "words"), [
    (p.Command.GET_INFO, (), "20490002"),
    (p.Command.SET_OUTPUT_CHANNEL, (1,), "20900003 00000001"),
    (p.Command.SET_SCANRATE, (p.scanrate_index(375),), "20850003 00000003"),
    (p.Command.ASCII_OUTPUT, (0,), "20880003 00000000"),
    (p.Command.DAT_OUT_OFF, (), "20760002"),
    (p.Command.LASER_ON, (), "20870002"),
    (p.Command.LASER_OFF, (), "20860002"),
    (p.Command.SET_AV, (0, 32), "207F0004 00000000 00000020"),
])
def test_command_words(command: p.Command, data: tuple[int, ...], words: str) -> None:
    assert _hex(p.encode_command(command, *data)) == "2B2B2B0D 494C4431 " + words
    (frame,) = p.CommandParser().feed(p.encode_command(command, *data))
    assert frame == p.CommandFrame(command, data)
    assert p.N_DATA[command] == len(data)


def test_scanrates_map_to_their_parameter() -> None:
    assert [p.scanrate_index(r) for r in (1500, 1000, 750, 375, 50)] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="1500, 1000, 750, 375, 50"):
        p.scanrate_index(2000)


@pytest.mark.parametrize(("code", "error"), [
    (1, p.UnknownCommandError), (2, p.BadValueError), (3, p.InvalidParameterError),
    (4, p.SensorTimeoutError), (5, p.CommandFailedError), (9, p.CommandFailedError)])
def test_error_replies_raise_clear_exceptions(code: int, error: type[p.SensorError]) -> None:
    data = p.encode_error_reply(p.Command.GET_SETTINGS, code)
    assert _hex(data) == f"494C4431 E04A0003 {code:08X} 20200D0A"
    reply = p.decode_reply(data)
    assert reply.error and reply.error_code == code and reply.command == p.Command.GET_SETTINGS
    with pytest.raises(error, match="GET_SETTINGS") as info:
        reply.raise_for_error()
    assert info.value.code == code and info.value.command == p.Command.GET_SETTINGS


def test_an_error_reply_without_its_code_word_is_still_an_error() -> None:
    reply = p.decode_reply(bytes.fromhex("494C4431E0850002") + p.REPLY_END)
    with pytest.raises(p.CommandFailedError, match=r"SET_SCANRATE.*no error code"):
        reply.raise_for_error()


def test_text_reply_round_trip_and_info_fields() -> None:
    text = "ILD 1402: Standard\r\nS/N: 1234570\r\nScanrate: 1500Hz\r\nOut Channel: digital"
    reply = p.decode_reply(p.encode_text_reply(p.Command.GET_INFO, text))
    assert reply.command == p.Command.GET_INFO and reply.text == text
    info = p.parse_info(reply.text)
    assert info["Scanrate"] == "1500Hz" and info["S/N"] == "1234570"
    assert info["ILD 1402"] == "Standard"


def test_decode_reply_refuses_what_is_not_one_reply() -> None:
    good = p.encode_reply(p.Command.LASER_ON)
    for bad in (good[:-1], good + b"x", good[:-4] + b"    ", b"ILD1\x20\x77\x00\x02  \r\n"):
        with pytest.raises(ValueError, match="not one ILD1402 reply"):
            p.decode_reply(bad)


def test_protocol_check_and_the_switch_from_1401() -> None:
    (q,) = p.CommandParser().feed(b"xx" + p.PROTOCOL_QUERY)
    assert isinstance(q, p.ProtocolQuery)
    assert bytes([0x2B, 0x2B, 0x2B, 0x0D, ord("I"), ord("L"), 0x11, 0x01]) == p.SET_CIMODE_1402
    (switch,) = p.CommandParser().feed(p.SET_CIMODE_1402)
    assert switch == p.Legacy1401Command(0x11, b"")
    parser = p.StreamParser()
    got = parser.feed(b"---14CI1" + b"---14CI2" + b"---14CI7")
    assert [a.mode for a in got if isinstance(a, p.ProtocolAnswer)] == [1401, 1402, None]
    legacy = p.StreamParser(legacy=True)
    (ok,) = legacy.feed(p.CIMODE_1402_OK)
    assert ok == p.Legacy1401Reply(0x91, b"") and not ok.error
    (refused,) = legacy.feed(b"IL\xd1\x01\x01")
    assert refused.error and refused.data == b"\x01"  # type: ignore[union-attr]
    # a data stream never yields a 1401 reply: 'I' 'L' then a word is two stray bytes
    (word,) = p.StreamParser().feed(b"IL" + p.encode_values([300]))
    assert word == p.Word(300, lost_before=1)


def test_replies_and_boot_messages_between_values_never_yield_a_value() -> None:
    reply = p.encode_reply(p.Command.DAT_OUT_OFF)  # its word A0760002 has an H byte
    info = p.encode_text_reply(p.Command.GET_INFO, "Scanrate: 1000Hz")
    data = (p.encode_values([1, 2]) + reply + p.encode_values([3]) + b"CI1402\r\n" + info
            + b"---14CI2" + p.encode_values([4]))
    for cut in range(len(data) + 1):
        parser = p.StreamParser()
        got = parser.feed(data[:cut]) + parser.feed(data[cut:])
        assert [e.raw for e in got if isinstance(e, p.Word)] == [1, 2, 3, 4]
        assert [type(e).__name__ for e in got if not isinstance(e, p.Word)] == [
            "Reply", "Banner", "Reply", "ProtocolAnswer"]
        assert all(e.lost_before == 0 for e in got if isinstance(e, p.Word))
    banner = next(e for e in got if isinstance(e, p.Banner))
    assert banner.text == "CI1402"


def test_a_boot_message_cut_short_by_data_does_not_swallow_the_data() -> None:
    got = p.StreamParser().feed(b"CI1402" + p.encode_values([77, 78]))
    assert got == [p.Banner("CI1402"), p.Word(77), p.Word(78)]


def test_truncated_reply_waits_then_completes() -> None:
    data = p.encode_text_reply(p.Command.GET_INFO, "MR: 100")
    parser = p.StreamParser()
    assert parser.feed(data[:-3]) == []
    assert parser.buffered == len(data) - 3
    (reply,) = parser.feed(data[-3:])
    assert isinstance(reply, p.Reply) and reply.text == "MR: 100"


# -- the serial rate limit -------------------------------------------------------------------


@pytest.mark.parametrize(("rate", "baud", "fmt", "n"), [
    (1500, 115200, "binary", 1), (1500, 115200, "ascii", 1), (375, 9600, "binary", 1),
    (1500, 9600, "binary", 4), (1000, 9600, "binary", 3), (1500, 19200, "binary", 2),
    (1500, 9600, "ascii", 11), (50, 9600, "ascii", 1), (750, 38400, "ascii", 2)])
def test_rate_limit_formula(rate: int, baud: int, fmt: str, n: int) -> None:
    """n = int(b * 11 * rate / baud) + 1, b = 2 binary, 6 ASCII."""
    assert p.output_divisor(rate, baud, fmt) == n
    assert p.serial_rate_hz(rate, baud, fmt) == pytest.approx(rate / n)


def test_the_full_rate_at_115200_and_375_hz_at_9600() -> None:
    assert p.serial_rate_hz(1500, 115200) == 1500
    assert p.serial_rate_hz(375, 9600) == 375
    assert p.serial_rate_hz(1500, 9600) == 375


def test_skipped_samples_are_exposed() -> None:
    assert p.skipped_cycles(1500, 9600, "binary", range(9)) == [1, 2, 3, 5, 6, 7]
    assert p.skipped_cycles(1500, 115200, "binary", range(100)) == []
    assert [p.transmitted(c, 4) for c in range(5)] == [True, False, False, False, True]


@given(st.sampled_from(p.SCANRATES_HZ), st.sampled_from(p.BAUDRATES),
       st.sampled_from(["binary", "ascii"]))
def test_what_is_sent_always_fits_the_line(rate: int, baud: int, fmt: str) -> None:
    b = p.ASCII_BYTES if fmt == "ascii" else p.BINARY_BYTES
    n = p.output_divisor(rate, baud, fmt)
    assert rate / n * b * 11 <= baud
    assert n == 1 or rate / (n - 1) * b * 11 > baud  # and no more is skipped than needed


# -- stream parser properties ----------------------------------------------------------------

valid_values = st.one_of(st.integers(0, p.MAX_DISTANCE_VALUE), st.sampled_from(
    sorted(p.ERROR_VALUES)))
_MARKERS = (b"ILD1", b"---14CI", b"CI140", b"IL")


def _no_markers(data: bytes) -> bool:
    return not any(m in data for m in _MARKERS)


def _feed(parser: p.StreamParser, data: bytes, cuts: list[int]) -> list[p.Event]:
    out: list[p.Event] = []
    last = 0
    for c in sorted({min(c, len(data)) for c in cuts}):
        out += parser.feed(data[last:c])
        last = c
    return out + parser.feed(data[last:])


def _words(events: list[p.Event]) -> list[p.Word]:
    return [e for e in events if isinstance(e, p.Word)]


def _oracle(data: bytes) -> list[int]:
    """Every well-formed word (an H byte then an L byte), left to right."""
    out, i = [], 0
    while i + 1 < len(data):
        if data[i] & 0x80 and not data[i + 1] & 0x80:
            out.append(((data[i] & 0x7F) << 7) | data[i + 1])
            i += 2
        else:
            i += 1
    return out


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(valid_values, max_size=40), st.lists(st.binary(max_size=12), min_size=41,
                                                     max_size=41),
       st.lists(st.integers(0, 2000), max_size=12))
def test_valid_words_in_random_bytes_are_all_recovered_in_order(
        values: list[int], garbage: list[bytes], cuts: list[int]) -> None:
    data = b"".join(g + p.encode_values([v]) for g, v in zip(garbage, values, strict=False))
    data += garbage[-1]
    assume(_no_markers(data))
    got = [w.raw for w in _words(_feed(p.StreamParser(), data, cuts))]
    it = iter(got)
    assert all(any(g == v for g in it) for v in values), "sent values are a subsequence"
    assert got == _oracle(data)


@settings(max_examples=300)
@given(st.lists(valid_values, max_size=40),
       st.lists(st.binary(max_size=8).map(lambda b: bytes(c & 0x7F for c in b)),
                min_size=41, max_size=41))
def test_words_between_7bit_noise_are_recovered_exactly(values: list[int],
                                                        noise: list[bytes]) -> None:
    """Noise without flag bits (text, replies cut short) costs no value at all."""
    data = b"".join(g + p.encode_values([v]) for g, v in zip(noise, values, strict=False))
    data += noise[-1]
    assume(_no_markers(data))
    assert [w.raw for w in _words(p.StreamParser().feed(data))] == values


@settings(max_examples=300)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 2000), max_size=12))
def test_random_bytes_never_produce_a_value_that_was_not_sent(data: bytes,
                                                              cuts: list[int]) -> None:
    """Every value yielded is a well-formed word present in the bytes, whatever the split."""
    assume(_no_markers(data))
    parser = p.StreamParser()
    got = [w.raw for w in _words(_feed(parser, data, cuts))]
    assert got == _oracle(data)
    assert all(0 <= v <= p.MAX_VALUE for v in got)
    assert parser.buffered <= 1


@settings(max_examples=200)
@given(st.binary(max_size=500).map(lambda b: bytes(c & 0x7F for c in b)))
def test_7bit_bytes_never_produce_a_value(data: bytes) -> None:
    assert _words(p.StreamParser().feed(data)) == []


@settings(max_examples=500, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(valid_values, min_size=1, max_size=30), st.data())
def test_a_flipped_bit_never_yields_a_wrong_value_at_any_position(values: list[int],
                                                                 data: st.DataObject) -> None:
    """A flipped flag bit loses at most the word it hit; the words after it keep their
    positions (lost values are counted). Without a checksum, a flipped data bit changes that
    one value by exactly that bit, and nothing else."""
    stream = bytearray(p.encode_values(values))
    bit = data.draw(st.integers(0, len(stream) * 8 - 1))
    stream[bit // 8] ^= 1 << (bit % 8)
    hit_word, flag_bit = bit // 16, bit % 8 == 7
    got = _words(p.StreamParser().feed(bytes(stream)))
    index = -1
    for w in got:
        index += w.lost_before + 1
        assert index < len(values)
        if index == hit_word and not flag_bit:
            diff = w.raw ^ values[index]
            assert diff and diff & (diff - 1) == 0, "a data flip changes exactly one bit"
        else:
            assert w.raw == values[index], f"value {index} is wrong"
    positions = [i for i, _ in _positions(got)]
    if flag_bit:  # framing broken: exactly the hit word is lost, and counted
        assert positions == [i for i in range(len(values)) if i != hit_word]
    else:  # every word is there, unless the flip made the hit word an undefined code
        assert positions in ([*range(len(values))],
                             [i for i in range(len(values)) if i != hit_word])


def _positions(words: list[p.Word]) -> list[tuple[int, p.Word]]:
    out, index = [], -1
    for w in words:
        index += w.lost_before + 1
        out.append((index, w))
    return out


def test_a_dropped_byte_costs_one_value_and_shows_as_a_gap() -> None:
    values = list(range(100, 110))
    stream = bytearray(p.encode_values(values))
    del stream[7]  # the L byte of value 3
    del stream[10]  # then the H byte of value 5 (now at 10)
    got = p.StreamParser().feed(bytes(stream))
    assert [(i, w.raw) for i, w in _positions(_words(got))] == [
        (i, v) for i, v in enumerate(values) if i not in (3, 5)]


@settings(max_examples=200)
@given(st.lists(valid_values, max_size=30), st.lists(st.integers(0, 400), max_size=10))
def test_ascii_values_round_trip_whatever_the_split(values: list[int], cuts: list[int]) -> None:
    data = p.encode_ascii_values(values)
    assert [w.raw for w in _words(_feed(p.StreamParser("ascii"), data, cuts))] == values


def test_ascii_broken_field_is_skipped_and_counted() -> None:
    data = p.encode_ascii_values([2099, 2100, 2101])
    broken = data[:8] + data[9:]  # a digit of 2100 lost
    got = _words(p.StreamParser("ascii").feed(broken))
    assert [(w.raw, w.lost_before) for w in got] == [(2099, 0), (2101, 1)]


@settings(max_examples=200, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(list(p.N_DATA)), st.data()), max_size=6),
       st.lists(st.integers(0, 300), max_size=8))
def test_commands_round_trip_through_the_sensors_parser(
        specs: list[tuple[p.Command, st.DataObject]], cuts: list[int]) -> None:
    frames = []
    for command, draw in specs:
        data = draw.draw(st.lists(st.integers(0, 2**32 - 1), min_size=p.N_DATA[command],
                                  max_size=p.N_DATA[command]))
        frames.append(p.CommandFrame(command, tuple(data)))
    stream = b"".join(b"zz" + p.encode_command(f.command, *f.data) for f in frames)
    parser = p.CommandParser()
    got: list[object] = []
    last = 0
    for c in sorted({min(c, len(stream)) for c in cuts}):
        got += parser.feed(stream[last:c])
        last = c
    got += parser.feed(stream[last:])
    assert got == frames


def test_command_parser_drops_impossible_lengths() -> None:
    parser = p.CommandParser()
    bad = p.COMMAND_START + p.SENSOR_ID + bytes.fromhex("2077FFFF")
    good = p.encode_command(p.Command.LASER_OFF)
    assert parser.feed(bad + good) == [p.CommandFrame(p.Command.LASER_OFF, ())]
    assert parser.malformed == 1


def test_binary_values_never_hold_two_flag_clear_bytes_in_a_row() -> None:
    """Why text frames (two or more flag-clear bytes) cannot be mistaken inside data."""
    data = p.encode_values(list(range(0, 16368, 97)))
    assert not any(not a & 0x80 and not b & 0x80 for a, b in itertools.pairwise(data))
