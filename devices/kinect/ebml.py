"""A small EBML (Matroska) walker: checks the structure and CRC-32 elements of a recording.

Every level-1 element and cluster child must be whole, and every element that carries a
``CRC-32`` child (``k4arecorder``'s clusters and tags do) must match it. What is not whole is
recorded as :class:`devices.kinect.frames.Damage`; the walker never raises on damage, only on a
file that is not Matroska at all.
"""

from __future__ import annotations

import bisect
import logging
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from devices.kinect.frames import Damage, KinectRecordingError

log = logging.getLogger(__name__)

_EBML_ID = 0x1A45DFA3
_DOCTYPE = 0x4282
_SEGMENT = 0x18538067
_CLUSTER = 0x1F43B675
_TRACKS = 0x1654AE6B
_INFO = 0x1549A966
_TRACK_ENTRY = 0xAE
_TRACK_NUMBER = 0xD7
_TRACK_NAME = 0x536E
_TIMECODE_SCALE = 0x2AD7B1
_CLUSTER_TIMECODE = 0xE7
_SIMPLE_BLOCK = 0xA3
_BLOCK_GROUP = 0xA0
_BLOCK = 0xA1
_CRC32 = 0xBF
_VOID = 0xEC
_CLUSTER_ID_BYTES = b"\x1f\x43\xb6\x75"

_LEVEL1 = {0x114D9B74: "SeekHead", _INFO: "Info", _TRACKS: "Tracks", 0x1254C367: "Tags",
           0x1941A469: "Attachments", _CLUSTER: "Cluster", 0x1C53BB6B: "Cues",
           0x1043A770: "Chapters", _VOID: "Void", _CRC32: "CRC-32"}
_CLUSTER_CHILDREN = {_CLUSTER_TIMECODE, _SIMPLE_BLOCK, _BLOCK_GROUP, 0xA7, 0xAB, 0x5854, 0xAF,
                     _VOID, _CRC32}
#: Largest element read whole to check its CRC-32 (bigger ones are walked, not checked).
_MAX_CHECKED_BYTES = 256 * 2**20


class _EbmlError(ValueError):
    pass


def _vint(buf: bytes, pos: int, *, marker: bool) -> tuple[int, int]:
    """(value, length) of the EBML variable-size integer at ``buf[pos]``."""
    if pos >= len(buf):
        raise _EbmlError("ends inside a number")
    first = buf[pos]
    if first == 0:
        raise _EbmlError(f"0x00 at byte {pos} cannot start an EBML number")
    length = 9 - first.bit_length()
    if pos + length > len(buf):
        raise _EbmlError("ends inside a number")
    value = first if marker else first & ((0x80 >> (length - 1)) - 1)
    for b in buf[pos + 1:pos + length]:
        value = (value << 8) | b
    return value, length


def _element(buf: bytes, pos: int) -> tuple[int, int, int | None]:
    """(id, header length, data size or None when unknown) of the element at ``buf[pos]``."""
    eid, il = _vint(buf, pos, marker=True)
    if il > 4:
        raise _EbmlError(f"element ID at byte {pos} is {il} bytes long (at most 4)")
    size, sl = _vint(buf, pos + il, marker=False)
    unknown = size == (1 << (7 * sl)) - 1
    return eid, il + sl, None if unknown else size


def _uint(data: bytes) -> int:
    return int.from_bytes(data, "big") if data else 0


class _Scanner:
    """Walks a Matroska file's structure alongside the demuxer, recording what is not whole.

    Call :meth:`advance_to` with a byte position; everything before it is checked first.
    """

    def __init__(self, path: Path, *, verify_crc: bool = True) -> None:
        self.path = path
        self.verify_crc = verify_crc
        self.file_size = path.stat().st_size
        self._f: IO[bytes] = open(path, "rb")  # noqa: SIM115 - closed in close()
        self.damage: list[Damage] = []
        self._damage_starts: list[int] = []
        self.truncated_at: int | None = None
        self.timecode_scale_ns = 1_000_000
        self.track_names: dict[int, str] = {}
        self.clusters = 0
        self.crc_checked = 0
        self._segment_start, self._segment_end = self._header()
        self.pos = self._segment_start

    def close(self) -> None:
        self._f.close()

    def _read(self, pos: int, n: int) -> bytes:
        self._f.seek(pos)
        return self._f.read(n)

    def _header(self) -> tuple[int, int]:
        head = self._read(0, 64)
        try:
            eid, hl, size = _element(head, 0)
        except _EbmlError:
            eid, hl, size = 0, 0, None
        if eid != _EBML_ID or size is None:
            raise KinectRecordingError(
                self.path, f"not a Matroska (MKV) file: it starts with bytes {head[:4].hex()}, "
                "not an EBML header", fix="Give a .mkv written by k4arecorder")
        body = self._read(hl, size)
        doctype = ""
        p = 0
        try:
            while p < len(body):
                cid, chl, csize = _element(body, p)
                if csize is None:
                    break
                if cid == _DOCTYPE:
                    doctype = body[p + chl:p + chl + csize].decode("ascii", "replace")
                p += chl + csize
        except _EbmlError:
            pass
        if doctype not in {"matroska", "webm"}:
            raise KinectRecordingError(
                self.path, f"an EBML file of type {doctype or 'unknown'!r}, not Matroska",
                fix="Give a .mkv written by k4arecorder")
        seg_pos = hl + size
        head = self._read(seg_pos, 16)
        try:
            eid, shl, ssize = _element(head, 0)
        except _EbmlError:
            eid, shl, ssize = 0, 0, None
        if eid != _SEGMENT:
            raise KinectRecordingError(
                self.path, f"no Matroska Segment after the header (byte {seg_pos}): the file "
                "ends or is damaged there", fix="Give a .mkv written by k4arecorder")
        start = seg_pos + shl
        if ssize is None:
            return start, self.file_size
        end = start + ssize
        if end > self.file_size:
            log.debug("%s: the Segment declares %d bytes, the file has %d", self.path, end,
                      self.file_size)
        return start, end

    # -- results ----------------------------------------------------------------------------

    def _add_damage(self, d: Damage) -> None:
        self.damage.append(d)
        i = bisect.bisect(self._damage_starts, d.start_byte)
        self._damage_starts.insert(i, d.start_byte)
        self.damage.sort(key=lambda x: x.start_byte)
        log.info("%s: %s", self.path, d.what)

    def damage_at(self, pos: int) -> Damage | None:
        """The damage covering byte ``pos``, if any (call :meth:`advance_to` first)."""
        for d in self.damage:
            if d.start_byte <= pos < d.end_byte:
                return d
        return None

    @property
    def done(self) -> bool:
        return self.pos >= min(self._segment_end, self.file_size)

    def finish(self) -> None:
        """Check the rest of the file."""
        self.advance_to(self.file_size)
        if self.truncated_at is None and self._segment_end > self.file_size:
            self._truncated(self.file_size, f"the file ends at byte {self.file_size}, between "
                            f"elements, but its Segment declares {self._segment_end} bytes: "
                            "its end (later clusters or the index) is missing")

    def advance_to(self, pos: int) -> None:
        """Check every level-1 element that starts at or before ``pos``."""
        while not self.done and self.pos <= pos:
            self._step()

    # -- walking ------------------------------------------------------------------------------

    def _resync(self, pos: int, what: str) -> None:
        """Skip damaged bytes from ``pos`` to the next Cluster."""
        nxt = self._find_cluster(pos + 1)
        end = nxt if nxt is not None else self.file_size
        self._add_damage(Damage(pos, end, f"{what}; bytes {pos} to {end} are skipped"))
        self.pos = end

    def _find_cluster(self, pos: int) -> int | None:
        chunk = 1 << 20
        while pos < self.file_size:
            buf = self._read(pos, chunk + 3)
            i = buf.find(_CLUSTER_ID_BYTES)
            if i >= 0:
                return pos + i
            pos += chunk
        return None

    def _step(self) -> None:
        p = self.pos
        end_limit = min(self._segment_end, self.file_size)
        head = self._read(p, 12)
        try:
            eid, hl, size = _element(head, 0)
        except _EbmlError as err:
            if len(head) < 12 and p + len(head) >= self.file_size:
                self._truncated(p, f"the file ends at byte {self.file_size} inside an "
                                f"element header at byte {p}")
                return
            self._resync(p, f"damaged structure at byte {p} ({err})")
            return
        name = _LEVEL1.get(eid)
        if name is None:
            self._resync(p, f"damaged structure at byte {p}: element ID 0x{eid:X} does not "
                         "belong at the top level of a Matroska segment")
            return
        data_start = p + hl
        if size is None:
            if eid != _CLUSTER:
                self._resync(p, f"{name} at byte {p} has an unknown size")
                return
            self._walk_open_cluster(p, data_start)
            return
        end = data_start + size
        if end > self.file_size and (self._segment_end >= self.file_size):
            if eid == _CLUSTER:
                self._walk_cluster_children(p, data_start, self.file_size, truncated=True)
            else:
                self._truncated(p, f"the file ends at byte {self.file_size} inside {name} "
                                f"at byte {p}, which declares {size} bytes")
            return
        if end > end_limit:
            self._resync(p, f"damaged structure at byte {p}: {name} declares {size} bytes, "
                         f"past the end of the segment at byte {end_limit}")
            return
        if eid == _CLUSTER:
            self._check_cluster(p, data_start, end)
        elif eid in (_TRACKS, _INFO) or (self.verify_crc and size <= _MAX_CHECKED_BYTES
                                         and eid not in (_VOID, _CRC32)):
            data = self._read(data_start, size) if size <= _MAX_CHECKED_BYTES else b""
            if data:
                self._check_crc(p, name, data, None)
                if eid == _TRACKS:
                    self._parse_tracks(data)
                elif eid == _INFO:
                    self._parse_info(data)
        self.pos = end

    def _truncated(self, pos: int, what: str) -> None:
        if self.truncated_at is None or pos < self.truncated_at:
            self.truncated_at = pos
        self._add_damage(Damage(pos, self.file_size, what))
        self.pos = self.file_size

    def _check_crc(self, pos: int, name: str, data: bytes, time_us: int | None) -> bool:
        if not self.verify_crc or len(data) < 6 or data[0] != _CRC32 or data[1] != 0x84:
            return True
        stored = int.from_bytes(data[2:6], "little")
        self.crc_checked += 1
        if zlib.crc32(data[6:]) == stored:
            return True
        at = f" (track time {time_us} us)" if time_us is not None else ""
        self._add_damage(Damage(pos, pos + len(data), f"{name} at byte {pos}{at} fails its "
                                "CRC-32: its data are damaged", time_us))
        return False

    def _time_us(self, timecode: int) -> int:
        return timecode * self.timecode_scale_ns // 1000

    def _check_cluster(self, pos: int, data_start: int, end: int) -> None:
        self.clusters += 1
        size = end - data_start
        if size > _MAX_CHECKED_BYTES:
            self._walk_open_cluster(pos, data_start, end)
            return
        data = self._read(data_start, size)
        timecode, bad, what = self._walk_children_buf(data, data_start)
        time_us = self._time_us(timecode) if timecode is not None else None
        if self._check_crc(pos, "Cluster", data, time_us) and bad is not None:
            self._add_damage(Damage(bad, end, f"damaged block structure at byte {bad} in "
                                    f"the Cluster at byte {pos}: {what}", time_us))
        self.pos = end

    def _walk_children_buf(self, data: bytes, base: int
                           ) -> tuple[int | None, int | None, str]:
        """(cluster timecode, offset of the first bad child or None, why) of a whole cluster."""
        timecode: int | None = None
        p = 0
        while p < len(data):
            try:
                cid, chl, csize = _element(data, p)
            except _EbmlError as err:
                return timecode, base + p, str(err)
            if cid not in _CLUSTER_CHILDREN or csize is None:
                return timecode, base + p, f"element 0x{cid:X} does not belong in a Cluster"
            if p + chl + csize > len(data):
                return timecode, base + p, f"element at byte {base + p} runs past its Cluster"
            if cid == _CLUSTER_TIMECODE:
                if csize > 8:
                    return timecode, base + p, f"a Timecode of {csize} bytes (at most 8)"
                timecode = _uint(data[p + chl:p + chl + csize])
            p += chl + csize
        return timecode, None, ""

    def _block_label(self, head: bytes, timecode: int | None) -> str:
        """``DEPTH block (track time 463945 us)`` from a block's first bytes, best effort."""
        try:
            track, tl = _vint(head, 0, marker=False)
            rel = int.from_bytes(head[tl:tl + 2], "big", signed=True)
        except (_EbmlError, IndexError):
            return "a block"
        name = self.track_names.get(track, f"track {track}")
        if timecode is None:
            return f"the {name} block"
        return f"the {name} block (track time {self._time_us(timecode + rel)} us)"

    def _walk_cluster_children(self, pos: int, data_start: int, limit: int,
                               *, truncated: bool) -> None:
        """Walk a cluster child by child (unknown size, too big, or cut off by the file end).

        Such a cluster's CRC-32 is not checked: a recorder that was killed leaves clusters of
        unknown size, and a cut-off one cannot match.
        """
        self.clusters += 1
        p = data_start
        timecode: int | None = None
        while p < limit:
            head = self._read(p, 24)
            try:
                cid, chl, csize = _element(head, 0)
            except _EbmlError as err:
                if p + len(head) >= self.file_size and len(head) < 12:
                    self._truncated(p, f"the file ends at byte {self.file_size} inside the "
                                    f"Cluster at byte {pos}")
                    return
                self._resync(p, f"damaged block structure at byte {p} in the Cluster at "
                             f"byte {pos} ({err})")
                return
            if cid in _LEVEL1 and cid not in (_VOID, _CRC32):
                self.pos = p  # end of an unknown-size cluster
                return
            if cid not in _CLUSTER_CHILDREN or csize is None:
                self._resync(p, f"damaged block structure at byte {p} in the Cluster at byte "
                             f"{pos}: element 0x{cid:X} does not belong in a Cluster")
                return
            end = p + chl + csize
            if end > self.file_size:
                label = "an element"
                if cid == _SIMPLE_BLOCK:
                    label = self._block_label(head[chl:], timecode)
                elif cid == _BLOCK_GROUP:
                    inner = self._read(p + chl, 24)
                    try:
                        _bid, bhl, _bs = _element(inner, 0)
                        label = self._block_label(inner[bhl:], timecode)
                    except _EbmlError:
                        label = "a block group"
                self._truncated(p, f"the file ends at byte {self.file_size}, inside {label} "
                                f"that starts at byte {p} in the Cluster at byte {pos}")
                return
            if end > limit and not truncated:
                self._resync(p, f"damaged block structure at byte {p}: an element runs past "
                             f"the Cluster at byte {pos}")
                return
            if cid == _CLUSTER_TIMECODE and csize <= 8:
                timecode = _uint(self._read(p + chl, csize))
            p = end
        self.pos = p

    def _walk_open_cluster(self, pos: int, data_start: int, end: int | None = None) -> None:
        self._walk_cluster_children(pos, data_start, end if end is not None else
                                    min(self._segment_end, self.file_size), truncated=False)

    def _parse_info(self, data: bytes) -> None:
        for cid, payload in self._children(data):
            if cid == _TIMECODE_SCALE and payload:
                self.timecode_scale_ns = _uint(payload) or 1_000_000

    def _parse_tracks(self, data: bytes) -> None:
        for cid, payload in self._children(data):
            if cid != _TRACK_ENTRY:
                continue
            number, name = None, ""
            for tid, tval in self._children(payload):
                if tid == _TRACK_NUMBER:
                    number = _uint(tval)
                elif tid == _TRACK_NAME:
                    name = tval.decode("utf-8", "replace")
            if number is not None:
                self.track_names[number] = name or f"track {number}"

    @staticmethod
    def _children(data: bytes) -> Iterator[tuple[int, bytes]]:
        p = 0
        while p < len(data):
            try:
                cid, chl, csize = _element(data, p)
            except _EbmlError:
                return
            if csize is None:
                return
            yield cid, data[p + chl:p + chl + csize]
            p += chl + csize
