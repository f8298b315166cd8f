"""Resynchronisation on a frame marker (devices.framing), on hand-made buffers."""

from devices.framing import partial_suffix, seek_marker


def test_marker_found_after_garbage() -> None:
    buf = b"xyz\xa5\x5aHEADER"
    assert seek_marker(buf, 0, b"\xa5\x5a") == (3, 3)
    assert seek_marker(buf, 3, b"\xa5\x5a") == (3, 0)


def test_no_marker_keeps_a_tail_that_may_begin_one() -> None:
    # the last two bytes ("++") may begin "+++\r": the 5 before them are garbage
    assert seek_marker(b"abcde++", 0, b"+++\r") == (None, 5)
    assert seek_marker(b"abcde", 0, b"+++\r") == (None, 5)
    assert seek_marker(b"", 0, b"+++\r") == (None, 0)
    assert seek_marker(b"ab\xa5", 0, b"\xa5\x5a") == (None, 2)


def test_the_earliest_of_several_markers_wins() -> None:
    buf = b"..---R..+++\r"
    assert seek_marker(buf, 0, b"+++\r", b"---R") == (2, 2)
    assert seek_marker(buf, 6, b"+++\r", b"---R") == (8, 2)


def test_partial_suffix_takes_the_longest_prefix_of_any_marker() -> None:
    assert partial_suffix(b"zz-", 0, [b"+++\r", b"---R"]) == 1
    assert partial_suffix(b"zz---", 0, [b"+++\r", b"---R"]) == 3
    assert partial_suffix(b"zz---", 4, [b"+++\r", b"---R"]) == 1  # only buf[4:] counts
    assert partial_suffix(b"zz---R", 0, [b"---R"]) == 0  # a whole marker is no partial one
