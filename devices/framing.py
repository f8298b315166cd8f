"""Resynchronisation on a frame marker, shared by the incremental parsers of the wire formats.

A parser that has lost its place (garbage on the line, a frame that failed its CRC) skips to
the next marker; when the buffer holds none, it drops everything but a tail that may be the
beginning of the next marker, so that a marker split across two reads is not lost.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["partial_suffix", "seek_marker"]


def partial_suffix(buf: bytes | bytearray, pos: int, markers: Iterable[bytes]) -> int:
    """Length in bytes of the longest tail of ``buf[pos:]`` that may begin one of ``markers``.

    Parameters
    ----------
    buf
        The parser's buffer.
    pos
        Where the unread part of ``buf`` starts.
    markers
        The byte strings a frame may start with.

    Returns
    -------
    int
        0 when no tail of the unread bytes is a proper prefix of a marker.
    """
    best = 0
    tail_len = len(buf) - pos
    for m in markers:
        for k in range(min(len(m) - 1, tail_len), best, -1):
            if buf[len(buf) - k:] == m[:k]:
                best = k
                break
    return best


def seek_marker(buf: bytes | bytearray, pos: int, *markers: bytes) -> tuple[int | None, int]:
    """Find the next frame marker at or after ``pos``.

    Parameters
    ----------
    buf
        The parser's buffer.
    pos
        Where the unread part of ``buf`` starts.
    markers
        One or more byte strings a frame may start with.

    Returns
    -------
    start, skipped
        ``start`` is the offset of the first marker (of any of ``markers``), or None when the
        buffer holds none. ``skipped`` is the number of bytes from ``pos`` that are garbage:
        those before the marker, or, when there is none, all but a tail that may begin one.
        The caller counts them and continues at ``pos + skipped``.
    """
    found = [i for i in (buf.find(m, pos) for m in markers) if i >= 0]
    if found:
        start = min(found)
        return start, start - pos
    return None, len(buf) - pos - partial_suffix(buf, pos, markers)
