"""A small EBML (Matroska) walker: the recording's blocks, its structure and CRC-32 checked.

:meth:`Walker.blocks` reads the file once, level-1 element by level-1 element. A cluster is a
view of the file's memory mapping (or, where the file cannot be mapped, read whole into one
buffer reused from cluster to cluster), its ``CRC-32`` child checked on it, and its blocks
(``SimpleBlock`` and ``BlockGroup``/``Block``, with or without lacing) handed out as
memoryviews of it: no byte of a cluster is copied or read twice. Before a mapped cluster is
used the file's size is checked, so a file cut while it is read is reported as truncated
rather than faulting. Every level-1 element and cluster child must be whole, and every
element that carries a ``CRC-32`` child (``k4arecorder``'s clusters and tags do) must match
it. What is not whole is recorded as :class:`devices.kinect.frames.Damage`; the walker never
raises on damage, only on a file that is not Matroska at all.

The CRC-32 is ISA-L's (``isal``, about 12 GB/s) when installed, zlib's (about 2 GB/s) otherwise:
the same IEEE 802.3 checksum Matroska specifies.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import logging
import mmap
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from devices.kinect.frames import Damage, KinectRecordingError

try:  # the same CRC-32, six times faster
    from isal.isal_zlib import crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib is the fallback
    from zlib import crc32

log = logging.getLogger(__name__)

__all__ = ["Block", "EbmlError", "TrackEntry", "Walker", "element", "vint"]

_EBML_ID = 0x1A45DFA3
_DOCTYPE = 0x4282
_SEGMENT = 0x18538067
_CLUSTER = 0x1F43B675
_TRACKS = 0x1654AE6B
_INFO = 0x1549A966
_TRACK_ENTRY = 0xAE
_TRACK_NUMBER = 0xD7
_TRACK_NAME = 0x536E
_TRACK_UID = 0x73C5
_TIMECODE_SCALE = 0x2AD7B1
_CLUSTER_TIMECODE = 0xE7
_SIMPLE_BLOCK = 0xA3
_BLOCK_GROUP = 0xA0
_BLOCK = 0xA1
_CRC32 = 0xBF
_VOID = 0xEC
_CLUSTER_ID_BYTES = b"\x1f\x43\xb6\x75"
_TUPLE_NEW = tuple.__new__  # a Block without NamedTuple's argument handling
#: A BlockGroup's head when its Block comes first, both with 1-byte sizes, and a 1-byte track:
#: (BlockGroup ID, size, Block ID, size, track, relative time, flags).
_GROUP_HEAD = struct.Struct(">BBBBBhB").unpack_from

_LEVEL1 = {0x114D9B74: "SeekHead", _INFO: "Info", _TRACKS: "Tracks", 0x1254C367: "Tags",
           0x1941A469: "Attachments", _CLUSTER: "Cluster", 0x1C53BB6B: "Cues",
           0x1043A770: "Chapters", _VOID: "Void", _CRC32: "CRC-32"}
_CLUSTER_CHILDREN = {_CLUSTER_TIMECODE, _SIMPLE_BLOCK, _BLOCK_GROUP, 0xA7, 0xAB, 0x5854, 0xAF,
                     _VOID, _CRC32}
_BLOCK_IDS = frozenset((_SIMPLE_BLOCK, _BLOCK_GROUP))
#: Largest element read whole to check its CRC-32 (bigger ones are walked, not checked).
_MAX_CHECKED_BYTES = 256 * 2**20


class EbmlError(ValueError):
    """Bytes that are not a well-formed EBML element (used inside the walker)."""


def vint(buf: bytes | bytearray | memoryview, pos: int, *, marker: bool) -> tuple[int, int]:
    """(value, length) of the EBML variable-size integer at ``buf[pos]``.

    ``marker=True`` keeps the length marker bit (element IDs), False drops it (sizes).
    """
    if pos >= len(buf):
        raise EbmlError("ends inside a number")
    first = buf[pos]
    if first == 0:
        raise EbmlError(f"0x00 at byte {pos} cannot start an EBML number")
    length = 9 - first.bit_length()
    if pos + length > len(buf):
        raise EbmlError("ends inside a number")
    value = first if marker else first & ((0x80 >> (length - 1)) - 1)
    for b in buf[pos + 1:pos + length]:
        value = (value << 8) | b
    return value, length


def element(buf: bytes | bytearray | memoryview, pos: int) -> tuple[int, int, int | None]:
    """(id, header length, data size or None when unknown) of the element at ``buf[pos]``."""
    if pos + 1 < len(buf):  # the common case in clusters: a 1-byte ID and a 1-byte size
        b0, b1 = buf[pos], buf[pos + 1]
        if b0 & 0x80 and b1 & 0x80:
            return b0, 2, None if b1 == 0xFF else b1 & 0x7F
    eid, il = vint(buf, pos, marker=True)
    if il > 4:
        raise EbmlError(f"element ID at byte {pos} is {il} bytes long (at most 4)")
    size, sl = vint(buf, pos + il, marker=False)
    unknown = size == (1 << (7 * sl)) - 1
    return eid, il + sl, None if unknown else size


def _uint(data: bytes | memoryview) -> int:
    return int.from_bytes(data, "big") if data else 0


@dataclass(frozen=True, slots=True)
class TrackEntry:
    """A ``TrackEntry`` of the ``Tracks`` element: its number, UID and name."""

    number: int
    uid: int
    name: str


class Block(NamedTuple):
    """One frame of a block (a laced block gives one per frame).

    A named tuple: a third of a frozen dataclass's cost to make, and a recording has about
    1 700 blocks per second (mostly IMU samples).

    Attributes
    ----------
    track
        The Matroska track number.
    time_ns
        Track time of the block in ns (cluster timecode + relative time, times the
        ``TimecodeScale``).
    pos
        Byte offset of the block in the file (its header: track number, relative time, flags).
    data
        The frame's bytes: a view of the walker's cluster buffer, valid until the walker reads
        the next cluster (copy what must outlive it).
    damaged
        The block's cluster failed its CRC-32.
    """

    track: int
    time_ns: int
    pos: int
    data: memoryview
    damaged: bool


def _lace_sizes(buf: memoryview, p: int, end: int, lacing: int) -> tuple[list[int], int]:
    """(sizes of the laced frames, offset of the first) of a laced block's lace header."""
    if p >= end:
        raise EbmlError("a laced block without its frame count")
    n = buf[p] + 1
    p += 1
    sizes: list[int] = []
    if lacing == 2:  # fixed-size lacing
        total = end - p
        if total % n:
            raise EbmlError(f"{total} bytes do not split into {n} equal laced frames")
        return [total // n] * n, p
    if lacing == 1:  # Xiph lacing
        for _ in range(n - 1):
            size = 0
            while True:
                if p >= end:
                    raise EbmlError("a Xiph lace header runs past its block")
                b = buf[p]
                p += 1
                size += b
                if b < 255:
                    break
            sizes.append(size)
    else:  # EBML lacing: the first size, then signed differences
        size, ln = vint(buf, p, marker=False)
        p += ln
        sizes.append(size)
        for _ in range(n - 2):
            raw, ln = vint(buf, p, marker=False)
            p += ln
            size += raw - ((1 << (7 * ln - 1)) - 1)
            sizes.append(size)
    last = end - p - sum(sizes)
    if last < 0 or any(x < 0 for x in sizes):
        raise EbmlError("laced frame sizes run past their block")
    sizes.append(last)
    return sizes, p


class Walker:
    """Walks a Matroska file's structure once, handing out its blocks and recording damage.

    Parameters
    ----------
    path
        The file.
    verify_crc
        Check every ``CRC-32`` element against its parent's data.

    Raises
    ------
    KinectRecordingError
        The file does not start with an EBML header of a Matroska document and a Segment.
    """

    def __init__(self, path: Path, *, verify_crc: bool = True, use_mmap: bool = True) -> None:
        self.path = path
        self.verify_crc = verify_crc
        self.file_size = path.stat().st_size
        self._f: io.FileIO = open(path, "rb", buffering=0)  # noqa: SIM115 - closed in close()
        self.damage: list[Damage] = []
        self._damage_starts: list[int] = []
        self.truncated_at: int | None = None
        self.timecode_scale_ns = 1_000_000
        self.tracks: list[TrackEntry] = []
        self.clusters = 0
        self.crc_checked = 0
        self._buf = bytearray(0)
        self._map: mmap.mmap | None = None
        self._view: memoryview | None = None
        if use_mmap and self.file_size > 0:
            try:
                self._map = mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ)
                self._view = memoryview(self._map)
            except (OSError, ValueError):  # a pipe, a special file: read() as usual
                self._map = None
        self.segment_start, self.segment_end = self._header()
        self.pos = self.segment_start

    def close(self) -> None:
        """Close the file (a mapping still viewed by a block is left to the garbage
        collector)."""
        if self._map is not None:
            with contextlib.suppress(BufferError):  # a block's view is still alive
                if self._view is not None:
                    self._view.release()
                self._map.close()
            self._map = self._view = None
        self._f.close()

    @property
    def track_names(self) -> dict[int, str]:
        """Track number -> name, from the ``Tracks`` element walked so far."""
        return {t.number: t.name or f"track {t.number}" for t in self.tracks}

    def _read(self, pos: int, n: int) -> bytes:
        self._f.seek(pos)
        return self._f.read(n)

    def _read_buffer(self, pos: int, n: int) -> memoryview:
        """``n`` bytes from ``pos`` (fewer at the file's end): a view of the file's mapping,
        or read into the cluster buffer, which is reused from cluster to cluster."""
        end = min(pos + n, self.file_size)
        # a mapped page past the file's end would kill the process (SIGBUS): check first
        if self._view is not None and os.fstat(self._f.fileno()).st_size >= end:
            return self._view[pos:end]
        if len(self._buf) < n:
            self._buf = bytearray(max(n, len(self._buf) * 5 // 4))
        view = memoryview(self._buf)[:n]
        self._f.seek(pos)
        got = 0
        while got < n:
            k = self._f.readinto(view[got:])
            if not k:
                break
            got += k
        return view[:got]

    def _header(self) -> tuple[int, int]:
        head = self._read(0, 64)
        try:
            eid, hl, size = element(head, 0)
        except EbmlError:
            eid, hl, size = 0, 0, None
        if eid != _EBML_ID or size is None:
            raise KinectRecordingError(
                self.path, f"not a Matroska (MKV) file: it starts with bytes {head[:4].hex()}, "
                "not an EBML header", fix="Give a .mkv written by k4arecorder")
        body = self._read(hl, size)
        doctype = ""
        try:
            for cid, payload in self._children(body):
                if cid == _DOCTYPE:
                    doctype = bytes(payload).decode("ascii", "replace")
        except EbmlError:
            pass
        if doctype not in {"matroska", "webm"}:
            raise KinectRecordingError(
                self.path, f"an EBML file of type {doctype or 'unknown'!r}, not Matroska",
                fix="Give a .mkv written by k4arecorder")
        seg_pos = hl + size
        head = self._read(seg_pos, 16)
        try:
            eid, shl, ssize = element(head, 0)
        except EbmlError:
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
        i = bisect.bisect(self._damage_starts, d.start_byte)
        self._damage_starts.insert(i, d.start_byte)
        self.damage.insert(i, d)
        log.info("%s: %s", self.path, d.what)

    @property
    def done(self) -> bool:
        """The walk has reached the end of the segment or of the file."""
        return self.pos >= min(self.segment_end, self.file_size)

    def finish(self) -> None:
        """Walk the rest of the file (its blocks unused) and note a missing end."""
        for _ in self.blocks():
            pass
        if self.truncated_at is None and self.segment_end > self.file_size:
            self._truncated(self.file_size, f"the file ends at byte {self.file_size}, between "
                            f"elements, but its Segment declares {self.segment_end} bytes: "
                            "its end (later clusters or the index) is missing")

    def head(self) -> None:
        """Walk the level-1 elements before the first Cluster (``Info``, ``Tracks``...)."""
        while not self.done:
            try:
                eid, _hl, _size = element(self._read(self.pos, 12), 0)
            except EbmlError:
                return
            if eid == _CLUSTER:
                return
            for _ in self._step():
                pass

    def blocks(self) -> Iterator[Block]:
        """Every block from the walk's position to the end, in file order.

        Blocks of a cluster that fails its CRC-32 come with ``damaged=True``; blocks that are
        not whole are not delivered. :attr:`damage` and :attr:`truncated_at` say what was
        found.
        """
        while not self.done:
            cluster = self._whole_cluster()
            yield from self._step() if cluster is None else cluster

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

    def _step(self) -> Iterator[Block]:
        p = self.pos
        head = self._read(p, 12)
        try:
            eid, hl, size = element(head, 0)
        except EbmlError as err:
            if len(head) < 12 and p + len(head) >= self.file_size:
                self._truncated(p, f"the file ends at byte {self.file_size} inside an "
                                f"element header at byte {p}")
            else:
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
            yield from self._walk_children(p, data_start, min(self.segment_end,
                                                               self.file_size), cut=False)
            return
        yield from self._sized(p, eid, name, data_start, size)

    def _sized(self, p: int, eid: int, name: str, data_start: int,
               size: int) -> Iterator[Block]:
        """A level-1 element of known size at ``p``: a cluster's blocks, or a header check."""
        end = data_start + size
        if end > self.file_size and (self.segment_end >= self.file_size):
            if eid == _CLUSTER:
                yield from self._walk_children(p, data_start, self.file_size, cut=True)
            else:
                self._truncated(p, f"the file ends at byte {self.file_size} inside {name} "
                                f"at byte {p}, which declares {size} bytes")
            return
        end_limit = min(self.segment_end, self.file_size)
        if end > end_limit:
            self._resync(p, f"damaged structure at byte {p}: {name} declares {size} bytes, "
                         f"past the end of the segment at byte {end_limit}")
            return
        if eid == _CLUSTER:
            if size > _MAX_CHECKED_BYTES:
                yield from self._walk_children(p, data_start, end, cut=False)
            else:
                yield from self._cluster(p, data_start, end)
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

    def _check_crc(self, pos: int, name: str, data: bytes | memoryview,
                   time_us: int | None, *, cluster: bool = False) -> bool:
        if not self.verify_crc or len(data) < 6 or data[0] != _CRC32 or data[1] != 0x84:
            return True
        stored = int.from_bytes(data[2:6], "little")
        self.crc_checked += 1
        if crc32(data[6:]) == stored:
            return True
        if cluster:  # only now: its time is for the message
            tc = self._cluster_timecode(data)
            time_us = self._time_us(tc) if tc is not None else None
        at = f" (track time {time_us} us)" if time_us is not None else ""
        self._add_damage(Damage(pos, pos + len(data), f"{name} at byte {pos}{at} fails its "
                                "CRC-32: its data are damaged", time_us))
        return False

    def _time_us(self, timecode: int) -> int:
        return timecode * self.timecode_scale_ns // 1000

    def _whole_cluster(self) -> list[Block] | None:
        """The blocks of the cluster at :attr:`pos` when it is of known size and whole (the
        usual case, read without :meth:`_step`'s generators); None for anything else."""
        p = self.pos
        try:
            eid, hl, size = element(self._read(p, 12), 0)
        except EbmlError:
            return None
        if eid != _CLUSTER or size is None or size > _MAX_CHECKED_BYTES:
            return None
        end = p + hl + size
        if end > self.segment_end or end > self.file_size:
            return None
        return self._cluster(p, p + hl, end)

    def _cluster(self, pos: int, data_start: int, end: int) -> list[Block]:
        """The blocks of a whole cluster: one read, its CRC-32 on that buffer, one walk over
        its children (no second pass)."""
        self.clusters += 1
        data = self._read_buffer(data_start, end - data_start)
        self.pos = end
        damaged = not self._check_crc(pos, "Cluster", data, None, cluster=True)
        timecode: int | None = None
        out: list[Block] = []
        append = out.append
        scale = self.timecode_scale_ns
        n = len(data)
        p = 0
        while p < n:
            if timecode is not None and p + 8 <= n:  # k4arecorder's IMU sample: the hot path
                cid, gsz, bid, bsz, track, rel, flags = _GROUP_HEAD(data, p)
                if (cid == _BLOCK_GROUP and bid == _BLOCK and gsz & bsz & track & 0x80
                        and not flags & 0x06 and gsz != 0xFF and bsz != 0xFF):
                    stop = p + 2 + (gsz & 0x7F)
                    bend = p + 4 + (bsz & 0x7F)
                    if p + 8 <= bend <= stop <= n:
                        append(_TUPLE_NEW(Block, (track & 0x7F, (timecode + rel) * scale,
                                                  data_start + p + 4, data[p + 8:bend],
                                                  damaged)))
                        p = stop
                        continue
            cid = data[p]
            sz = data[p + 1] if p + 1 < n else 0
            if cid & 0x80 and sz & 0x80 and sz != 0xFF and cid in _CLUSTER_CHILDREN:
                chl, csize = 2, sz & 0x7F  # a 1-byte ID and a 1-byte size: most children
            else:
                head = self._child_head(data, p, data_start)
                if isinstance(head, str):
                    self._bad_child(damaged, data_start + p, end, pos, head, data)
                    break
                cid, chl, csize = head
            stop = p + chl + csize
            if stop > n:
                self._bad_child(damaged, data_start + p, end, pos,
                                f"element at byte {data_start + p} runs past its Cluster", data)
                break
            if cid in _BLOCK_IDS:
                if timecode is None:
                    timecode = self._cluster_timecode(data) or 0
                self._blocks_in(out, data, cid, p + chl, stop, data_start, timecode, damaged)
            elif cid == _CLUSTER_TIMECODE:
                if csize > 8:
                    self._bad_child(damaged, data_start + p, end, pos,
                                    f"a Timecode of {csize} bytes (at most 8)", data)
                    break
                timecode = _uint(data[p + chl:stop])
            p = stop
        return out

    @staticmethod
    def _child_head(data: memoryview, p: int, base: int) -> tuple[int, int, int] | str:
        """(id, header length, size) of the cluster child at ``data[p]``, or what is wrong."""
        try:
            cid, chl, size = element(data, p)
        except EbmlError as err:
            return str(err)
        if cid not in _CLUSTER_CHILDREN:
            return f"element 0x{cid:X} does not belong in a Cluster"
        if size is None:
            return f"element 0x{cid:X} at byte {base + p} has an unknown size"
        return cid, chl, size

    def _blocks_in(self, out: list[Block], data: memoryview, cid: int, s: int, stop: int,
                   base: int, timecode: int, damaged: bool) -> None:
        """Append the frames of the ``SimpleBlock`` or ``BlockGroup`` at ``data[s:stop]``."""
        if cid == _BLOCK_GROUP:
            bsz = data[s + 1] if s + 1 < stop else 0
            if data[s] == _BLOCK and bsz & 0x80 and bsz != 0xFF:  # the Block first: usual
                s, bend = s + 2, s + 2 + (bsz & 0x7F)
                if bend > stop:
                    return
                stop = bend
            else:
                span = self._block_in_group(data, s, stop)
                if span is None:
                    return
                s, stop = span
        track = data[s] if s < stop else 0
        if track & 0x80 and s + 4 <= stop and not data[s + 3] & 0x06:  # 1-byte track, no lacing
            rel = data[s + 1] << 8 | data[s + 2]
            if rel & 0x8000:
                rel -= 0x10000
            out.append(_TUPLE_NEW(Block, (track & 0x7F,
                                          (timecode + rel) * self.timecode_scale_ns, base + s,
                                          data[s + 4:stop], damaged)))
        else:
            out.extend(self._frames_of_block(data, s, stop, base, timecode, damaged=damaged))

    def _bad_child(self, damaged: bool, at: int, end: int, pos: int, what: str,
                   data: memoryview | bytes) -> None:
        """Note a cluster child that is not whole (unless the cluster's CRC-32 already
        failed, which says it)."""
        if damaged:
            return
        tc = self._cluster_timecode(data)
        time_us = self._time_us(tc) if tc is not None else None
        self._add_damage(Damage(at, end, f"damaged block structure at byte {at} in the "
                                f"Cluster at byte {pos}: {what}", time_us))

    @staticmethod
    def _cluster_timecode(data: memoryview | bytes) -> int | None:
        """The ``Timecode`` of a cluster's data (None when it has none before a bad child)."""
        p = 0
        while p < len(data):
            try:
                cid, chl, csize = element(data, p)
            except EbmlError:
                return None
            if csize is None or p + chl + csize > len(data):
                return None
            if cid == _CLUSTER_TIMECODE:
                return _uint(data[p + chl:p + chl + csize]) if csize <= 8 else None
            p += chl + csize
        return None

    @staticmethod
    def _block_in_group(data: memoryview | bytes, p: int, end: int) -> tuple[int, int] | None:
        """(start, end) of the ``Block`` inside a ``BlockGroup``'s data, or None."""
        while p < end:
            try:
                cid, chl, csize = element(data, p)
            except EbmlError:
                return None
            if csize is None or p + chl + csize > end:
                return None
            if cid == _BLOCK:
                return p + chl, p + chl + csize
            p += chl + csize
        return None

    def _frames_of_block(self, data: memoryview, start: int, stop: int, base: int,
                         timecode: int, *, damaged: bool) -> list[Block]:
        """The frames of the block at ``data[start:stop]`` (``base``: data's file offset)."""
        try:
            first = data[start] if start < stop else 0
            track, tl = (first & 0x7F, 1) if first & 0x80 else vint(data, start, marker=False)
            if start + tl + 3 > stop:
                raise EbmlError("a block shorter than its header")
            rel = int.from_bytes(data[start + tl:start + tl + 2], "big", signed=True)
            flags = data[start + tl + 2]
            p = start + tl + 3
            lacing = (flags >> 1) & 3
            t_ns = (timecode + rel) * self.timecode_scale_ns
            if not lacing:
                return [Block(track, t_ns, base + start, data[p:stop], damaged)]
            sizes, p = _lace_sizes(data, p, stop, lacing)
        except EbmlError as err:
            self._add_damage(Damage(base + start, base + stop, f"damaged block at byte "
                                    f"{base + start}: {err}"))
            return []
        out = []
        for size in sizes:
            out.append(Block(track, t_ns, base + start, data[p:p + size], damaged))
            p += size
        return out

    def _block_label(self, head: bytes, timecode: int | None) -> str:
        """``DEPTH block (track time 463945 us)`` from a block's first bytes, best effort."""
        try:
            track, tl = vint(head, 0, marker=False)
            rel = int.from_bytes(head[tl:tl + 2], "big", signed=True)
        except (EbmlError, IndexError):
            return "a block"
        name = self.track_names.get(track, f"track {track}")
        if timecode is None:
            return f"the {name} block"
        return f"the {name} block (track time {self._time_us(timecode + rel)} us)"

    def _walk_children(self, pos: int, data_start: int, limit: int,
                       *, cut: bool) -> Iterator[Block]:
        """A cluster child by child (unknown size, too big, or cut off by the file end).

        Such a cluster's CRC-32 is not checked: a recorder that was killed leaves clusters of
        unknown size, and a cut-off one cannot match. Its whole blocks are delivered.
        """
        self.clusters += 1
        p = data_start
        timecode = 0
        while p < limit:
            head = self._read(p, 24)
            try:
                cid, chl, csize = element(head, 0)
            except EbmlError as err:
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
                self._truncated(p, f"the file ends at byte {self.file_size}, inside "
                                f"{self._child_label(p, cid, chl, head, timecode)} that "
                                f"starts at byte {p} in the Cluster at byte {pos}")
                return
            if end > limit and not cut:
                self._resync(p, f"damaged block structure at byte {p}: an element runs past "
                             f"the Cluster at byte {pos}")
                return
            if cid == _CLUSTER_TIMECODE and csize <= 8:
                timecode = _uint(self._read(p + chl, csize))
            elif cid in (_SIMPLE_BLOCK, _BLOCK_GROUP):
                data = self._read_buffer(p + chl, csize)
                self.pos = end
                span = ((0, csize) if cid == _SIMPLE_BLOCK
                        else self._block_in_group(data, 0, csize))
                if span is not None:
                    yield from self._frames_of_block(data, span[0], span[1], p + chl,
                                                     timecode, damaged=False)
            p = end
        self.pos = p

    def _child_label(self, p: int, cid: int, chl: int, head: bytes, timecode: int) -> str:
        if cid == _SIMPLE_BLOCK:
            return self._block_label(head[chl:], timecode)
        if cid == _BLOCK_GROUP:
            inner = self._read(p + chl, 24)
            try:
                _bid, bhl, _bs = element(inner, 0)
                return self._block_label(inner[bhl:], timecode)
            except EbmlError:
                return "a block group"
        return "an element"

    def _parse_info(self, data: bytes) -> None:
        for cid, payload in self._children(data):
            if cid == _TIMECODE_SCALE and payload:
                self.timecode_scale_ns = _uint(payload) or 1_000_000

    def _parse_tracks(self, data: bytes) -> None:
        for cid, payload in self._children(data):
            if cid != _TRACK_ENTRY:
                continue
            number, uid, name = None, 0, ""
            for tid, tval in self._children(payload):
                if tid == _TRACK_NUMBER:
                    number = _uint(tval)
                elif tid == _TRACK_UID:
                    uid = _uint(tval)
                elif tid == _TRACK_NAME:
                    name = bytes(tval).decode("utf-8", "replace")
            if number is not None:
                self.tracks.append(TrackEntry(number, uid, name))

    @staticmethod
    def _children(data: bytes | memoryview) -> Iterator[tuple[int, bytes | memoryview]]:
        p = 0
        while p < len(data):
            try:
                cid, chl, csize = element(data, p)
            except EbmlError:
                return
            if csize is None:
                return
            yield cid, data[p + chl:p + chl + csize]
            p += chl + csize
