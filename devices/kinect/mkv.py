"""Read an Azure Kinect (``k4arecorder``) MKV without the Azure Kinect SDK.

The Matroska file written by ``k4arecorder`` / ``k4a_record`` holds (Microsoft's "Azure Kinect
recording file format"):

- a ``COLOR`` track: ``V_MJPEG`` (MJPG) or ``V_MS/VFW/FOURCC`` with ``NV12`` / ``YUY2``;
- ``DEPTH`` and ``IR`` tracks: ``V_MS/VFW/FOURCC`` with FourCC ``b16g``, 16-bit big-endian
  pixels (depth in mm, IR in counts);
- an ``IMU`` track (codec ``S_K4A/IMU``) whose blocks are little-endian
  ``{u64 acc_timestamp_ns, f32 acc[3] (m/s^2), u64 gyro_timestamp_ns, f32 gyro[3] (rad/s)}``,
  40 bytes each, stamped with the device clock; the IMU temperature is not recorded (the SDK's
  playback returns NaN);
- tags ``K4A_START_OFFSET_NS``, ``K4A_DEPTH_DELAY_NS``, ``K4A_WIRED_SYNC_MODE``,
  ``K4A_SUBORDINATE_DELAY_NS``, ``K4A_DEVICE_SERIAL_NUMBER``, ``K4A_*_FIRMWARE_VERSION`` and
  per track ``K4A_COLOR_MODE`` (``MJPG_720P``), ``K4A_DEPTH_MODE`` (``NFOV_UNBINNED``),
  ``K4A_IR_MODE``, ``K4A_IMU_MODE`` and ``K4A_*_TRACK`` (the track's UID);
- the factory calibration as an attachment ``calibration.json`` (tag ``K4A_CALIBRATION_FILE``).

Block times are device time minus the start offset, so a frame's **device timestamp** is
``(block time + K4A_START_OFFSET_NS) // 1000`` in microseconds, as
``k4a_image_get_device_timestamp_usec`` gives it in playback; IMU samples carry their own
device timestamps (``acc_timestamp_ns // 1000``). ``K4A_DEPTH_DELAY_NS`` is reported and used
to group images into captures, as the SDK does; it is not added to any timestamp.

PyAV demuxes the file. Alongside it, a small EBML walker checks the structure as the packets
go by: every level-1 element and cluster child must be whole, and every element that carries
a ``CRC-32`` child (``k4arecorder``'s clusters do) must match it. A truncated or damaged file
is read up to what is whole; :class:`ReadReport` says where it broke. Only a file that is not
a Matroska file, not an Azure Kinect recording, or has no calibration is refused, with a
:class:`KinectRecordingError` naming the file, what is missing and what to do.
"""

from __future__ import annotations

import bisect
import json
import logging
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal

import numpy as np

from devices.errors import TouchrigError

if TYPE_CHECKING:
    from devices.kinect.calibration import KinectCalibration

log = logging.getLogger(__name__)

__all__ = [
    "COLOR_RESOLUTIONS_PX",
    "DEPTH_MODES_PX",
    "IMU_RECORD",
    "Capture",
    "ColorFrame",
    "Damage",
    "DepthFrame",
    "Frame",
    "ImuSample",
    "IrFrame",
    "KinectRecording",
    "KinectRecordingError",
    "ReadReport",
    "RecordingInfo",
    "TrackInfo",
    "open_recording",
    "parse_imu_block",
]

#: Depth mode -> (width, height) of the depth and IR images, in pixels.
DEPTH_MODES_PX: dict[str, tuple[int, int]] = {
    "NFOV_2X2BINNED": (320, 288),
    "NFOV_UNBINNED": (640, 576),
    "WFOV_2X2BINNED": (512, 512),
    "WFOV_UNBINNED": (1024, 1024),
    "PASSIVE_IR": (1024, 1024),
}

#: Colour resolution -> (width, height), in pixels.
COLOR_RESOLUTIONS_PX: dict[str, tuple[int, int]] = {
    "720P": (1280, 720),
    "1080P": (1920, 1080),
    "1440P": (2560, 1440),
    "1536P": (2048, 1536),
    "2160P": (3840, 2160),
    "3072P": (4096, 3072),
}

#: One IMU record of the ``IMU`` track (packed, little-endian, 40 bytes).
IMU_RECORD = np.dtype([("acc_timestamp_ns", "<u8"), ("acc_mps2", "<f4", (3,)),
                       ("gyro_timestamp_ns", "<u8"), ("gyro_radps", "<f4", (3,))])

_TRACK_NAMES = {"color": "COLOR", "depth": "DEPTH", "ir": "IR", "imu": "IMU"}
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"

Kind = Literal["color", "depth", "ir", "imu"]


class KinectRecordingError(TouchrigError, ValueError):
    """A file that cannot be read as an Azure Kinect recording.

    Parameters
    ----------
    path
        The file.
    problem
        What is wrong or missing.
    setting
        The tag, track or argument involved, if any.
    fix
        What to do about it.
    """

    def __init__(self, path: str | Path, problem: str, *, setting: str | None = None,
                 fix: str | None = None) -> None:
        self.path = Path(path)
        self.problem = problem
        self.setting = setting
        self.fix = fix
        msg = f"{path}: {problem}"
        if setting:
            msg += f" (setting: {setting})"
        if fix:
            msg += f". {fix}"
        super().__init__(msg)

    def noted(self, note: str) -> KinectRecordingError:
        """The same error with ``note`` added to the problem."""
        return KinectRecordingError(self.path, f"{self.problem} ({note})", setting=self.setting,
                                    fix=self.fix)


# -- what a recording holds -------------------------------------------------------------------


@dataclass(frozen=True)
class TrackInfo:
    """One track of the recording.

    Attributes
    ----------
    kind
        ``color``, ``depth``, ``ir`` or ``imu``.
    stream_index
        PyAV's stream index.
    codec
        FFmpeg's codec name (``mjpeg``, ``rawvideo``) or ``""`` for the IMU.
    pixel_format
        FFmpeg's pixel format (``gray16be`` for ``b16g``), ``""`` when none.
    width_px, height_px
        Image size in pixels (0 for the IMU).
    tags
        The track's tags (``K4A_DEPTH_MODE``, ``K4A_DEPTH_TRACK``...).
    """

    kind: str
    stream_index: int
    codec: str
    pixel_format: str
    width_px: int
    height_px: int
    tags: Mapping[str, str]


@dataclass(frozen=True)
class RecordingInfo:
    """The configuration of a recording, as the SDK's ``k4a_playback_get_record_configuration``.

    Attributes
    ----------
    path
        The file.
    file_size_bytes
        Its size.
    color_format
        ``MJPG``, ``NV12``, ``YUY2`` or ``BGRA32``; None without a colour track.
    color_resolution
        ``720P``, ``1080P``... (from ``K4A_COLOR_MODE`` or the track's height); None without
        colour.
    depth_mode
        ``NFOV_UNBINNED``...; None without a depth track (``PASSIVE_IR`` recordings have IR
        only).
    ir_mode
        ``ACTIVE`` or ``PASSIVE``; None without an IR track.
    imu_enabled
        Whether the file has an IMU track.
    fps
        Camera frame rate in frames per second (from the tracks' default duration).
    frame_period_us
        ``1e6 / fps`` rounded, in microseconds.
    start_offset_us
        ``K4A_START_OFFSET_NS`` in microseconds: device time at track time 0.
    depth_delay_us
        ``K4A_DEPTH_DELAY_NS`` in microseconds: depth capture delay off colour.
    subordinate_delay_us
        ``K4A_SUBORDINATE_DELAY_NS`` in microseconds.
    wired_sync_mode
        ``STANDALONE``, ``MASTER`` or ``SUBORDINATE``.
    length_us
        Recording length in microseconds (as ``k4a_playback_get_recording_length_usec``).
    serial_number, color_firmware, depth_firmware
        From the ``K4A_DEVICE_SERIAL_NUMBER`` and ``K4A_*_FIRMWARE_VERSION`` tags ("" if absent).
    creation_time_utc
        The Matroska ``DateUTC`` (ISO 8601), when recording started on the host's clock; ""
        when absent.
    calibration_file
        Name of the calibration attachment.
    tracks
        kind -> :class:`TrackInfo`.
    tags
        Every file-level tag, as read.
    """

    path: Path
    file_size_bytes: int
    color_format: str | None
    color_resolution: str | None
    depth_mode: str | None
    ir_mode: str | None
    imu_enabled: bool
    fps: float
    frame_period_us: int
    start_offset_us: int
    depth_delay_us: int
    subordinate_delay_us: int
    wired_sync_mode: str
    length_us: int
    serial_number: str
    color_firmware: str
    depth_firmware: str
    creation_time_utc: str
    calibration_file: str
    tracks: Mapping[str, TrackInfo]
    tags: Mapping[str, str]

    def as_metadata(self) -> dict[str, str]:
        """Strings for a session file's metadata record."""
        return {
            "file": str(self.path), "file_size_bytes": str(self.file_size_bytes),
            "color_format": self.color_format or "", "color_resolution":
                self.color_resolution or "", "depth_mode": self.depth_mode or "",
            "ir_mode": self.ir_mode or "", "imu_enabled": str(self.imu_enabled).lower(),
            "fps": repr(self.fps), "start_offset_us": str(self.start_offset_us),
            "depth_delay_us": str(self.depth_delay_us),
            "subordinate_delay_us": str(self.subordinate_delay_us),
            "wired_sync_mode": self.wired_sync_mode, "length_us": str(self.length_us),
            "serial_number": self.serial_number, "color_firmware": self.color_firmware,
            "depth_firmware": self.depth_firmware, "creation_time_utc": self.creation_time_utc,
            "calibration_file": self.calibration_file,
            "tags": json.dumps(dict(self.tags), sort_keys=True),
            "track_tags": json.dumps({k: dict(t.tags) for k, t in self.tracks.items()},
                                     sort_keys=True),
        }


@dataclass(frozen=True, slots=True)
class ColorFrame:
    """One colour image, as recorded.

    Attributes
    ----------
    device_time_us
        Device timestamp in microseconds (``k4a_image_get_device_timestamp_usec``).
    track_time_us
        Time in the file (device time minus the start offset), in microseconds.
    data
        The bytes recorded: a JPEG for MJPG (not re-encoded), the raw planes otherwise.
    format
        ``MJPG``, ``NV12``, ``YUY2`` or ``BGRA32``.
    width_px, height_px
        Image size in pixels.
    byte_offset
        Byte offset of the Matroska block in the file (its 4-byte block header, then the
        frame).
    """

    device_time_us: int
    track_time_us: int
    data: bytes
    format: str
    width_px: int
    height_px: int
    byte_offset: int
    kind: Literal["color"] = "color"

    def to_rgb(self) -> np.ndarray:
        """The image decoded to RGB, (height, width, 3) uint8 (OpenCV's decoders)."""
        import cv2

        if self.format == "MJPG":
            bgr = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"colour frame at byte {self.byte_offset} is not a "
                                 "decodable JPEG")
            return np.ascontiguousarray(bgr[..., ::-1])
        buf = np.frombuffer(self.data, np.uint8)
        w, h = self.width_px, self.height_px
        if self.format == "NV12":
            return np.asarray(cv2.cvtColor(buf.reshape(h * 3 // 2, w), cv2.COLOR_YUV2RGB_NV12))
        if self.format == "YUY2":
            return np.asarray(cv2.cvtColor(buf.reshape(h, w, 2), cv2.COLOR_YUV2RGB_YUY2))
        return np.ascontiguousarray(buf.reshape(h, w, 4)[..., 2::-1])  # BGRA32


@dataclass(frozen=True, slots=True)
class DepthFrame:
    """One depth image.

    Attributes
    ----------
    device_time_us
        Device timestamp in microseconds.
    track_time_us
        Time in the file, in microseconds.
    depth_mm
        (height, width) uint16 depth in millimetres along the optical axis; 0 = no
        measurement.
    byte_offset
        Byte offset of the Matroska block in the file (its 4-byte block header, then the
        frame).
    """

    device_time_us: int
    track_time_us: int
    depth_mm: np.ndarray
    byte_offset: int
    kind: Literal["depth"] = "depth"


@dataclass(frozen=True, slots=True)
class IrFrame:
    """One infrared image.

    Attributes
    ----------
    device_time_us
        Device timestamp in microseconds.
    track_time_us
        Time in the file, in microseconds.
    ir_counts
        (height, width) uint16 infrared brightness, sensor counts.
    byte_offset
        Byte offset of the Matroska block in the file (its 4-byte block header, then the
        frame).
    """

    device_time_us: int
    track_time_us: int
    ir_counts: np.ndarray
    byte_offset: int
    kind: Literal["ir"] = "ir"


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU sample (``k4a_imu_sample_t``).

    Attributes
    ----------
    acc_time_us, gyro_time_us
        Device timestamps of the accelerometer and gyroscope readings, in microseconds.
    acc_mps2
        Acceleration (x, y, z) in m/s^2, in the accelerometer's frame.
    gyro_radps
        Angular velocity (x, y, z) in rad/s, in the gyroscope's frame.
    temperature_c
        Always NaN: recordings do not store the IMU temperature (nor does the SDK return one
        in playback).
    track_time_us
        Block time in the file, in microseconds.
    byte_offset
        Byte offset of the Matroska block in the file (its 4-byte block header, then the
        frame).
    """

    acc_time_us: int
    gyro_time_us: int
    acc_mps2: tuple[float, float, float]
    gyro_radps: tuple[float, float, float]
    temperature_c: float
    track_time_us: int
    byte_offset: int
    kind: Literal["imu"] = "imu"

    @property
    def device_time_us(self) -> int:
        """The accelerometer timestamp, which the SDK sorts IMU samples by."""
        return self.acc_time_us


Frame = ColorFrame | DepthFrame | IrFrame | ImuSample


@dataclass(frozen=True, slots=True)
class Capture:
    """Images taken together (``k4a_capture_t``): any of them may be missing."""

    color: ColorFrame | None
    depth: DepthFrame | None
    ir: IrFrame | None


@dataclass(frozen=True)
class Damage:
    """A part of the file that is not whole.

    Attributes
    ----------
    start_byte, end_byte
        The byte range that cannot be trusted (end exclusive).
    what
        What is wrong, for a person.
    track_time_us
        The cluster's time in the file, in microseconds, when known.
    """

    start_byte: int
    end_byte: int
    what: str
    track_time_us: int | None = None


@dataclass
class ReadReport:
    """How a pass over the file went.

    Attributes
    ----------
    path
        The file.
    counts
        Frames delivered per kind (``color``, ``depth``, ``ir``, ``imu``).
    skipped
        Frames not delivered, per kind (damaged or not whole).
    damage
        Damaged or missing byte ranges, in file order.
    problems
        Everything that went wrong, one line each, naming byte offsets.
    truncated_at_byte
        Where the file ends before its structure does (None when it does not).
    last_track_time_us
        Time in the file of the last frame delivered, in microseconds.
    finished
        False while the pass is running or when the caller stopped early.
    """

    path: Path
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_TRACK_NAMES, 0))
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_TRACK_NAMES, 0))
    damage: list[Damage] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    truncated_at_byte: int | None = None
    last_track_time_us: int | None = None
    finished: bool = False

    @property
    def complete(self) -> bool:
        """True when the whole file was read and nothing was damaged or skipped."""
        return self.finished and not self.problems and not any(self.skipped.values())

    @property
    def broken_at_byte(self) -> int | None:
        """The first byte that is not whole, or None."""
        starts = [d.start_byte for d in self.damage]
        if self.truncated_at_byte is not None:
            starts.append(self.truncated_at_byte)
        return min(starts) if starts else None

    def summary(self) -> str:
        """One line for a log or a terminal."""
        got = ", ".join(f"{v} {k}" for k, v in self.counts.items())
        if self.complete:
            return f"{self.path}: read whole ({got})"
        lost = ", ".join(f"{v} {k}" for k, v in self.skipped.items() if v)
        head = f"{self.path}: read {got}"
        if lost:
            head += f"; skipped {lost}"
        if not self.problems:
            return head + ("" if self.finished else "; reading was stopped early")
        where = self.broken_at_byte
        at = f"; broken from byte {where}" if where is not None else ""
        line = f"{head}{at}: {self.problems[0]}" + (
            f" (+{len(self.problems) - 1} more)" if len(self.problems) > 1 else "")
        if any("CRC-32" in d.what for d in self.damage) and lost:
            line += ("; frames of damaged clusters were skipped (keep_damaged=True delivers "
                     "them as they are)")
        return line

    def as_metadata(self) -> dict[str, str]:
        """Strings for a session file's metadata record."""
        return {
            "complete": str(self.complete).lower(),
            "finished": str(self.finished).lower(),
            "counts": json.dumps(self.counts, sort_keys=True),
            "skipped": json.dumps(self.skipped, sort_keys=True),
            "broken_at_byte": "" if self.broken_at_byte is None else str(self.broken_at_byte),
            "truncated_at_byte": "" if self.truncated_at_byte is None
            else str(self.truncated_at_byte),
            "last_track_time_us": "" if self.last_track_time_us is None
            else str(self.last_track_time_us),
            "problems": json.dumps(self.problems),
        }


def parse_imu_block(data: bytes, *, track_time_us: int = 0,
                    byte_offset: int = 0) -> list[ImuSample]:
    """The IMU samples of one ``IMU`` block (one or more 40-byte records).

    Raises
    ------
    ValueError
        When the block is not a whole number of records.
    """
    if len(data) % IMU_RECORD.itemsize:
        raise ValueError(f"IMU block of {len(data)} bytes is not a multiple of "
                         f"{IMU_RECORD.itemsize}")
    recs = np.frombuffer(data, IMU_RECORD)
    out = []
    for r in recs.tolist():
        acc_ns, acc, gyro_ns, gyro = r
        out.append(ImuSample(int(acc_ns) // 1000, int(gyro_ns) // 1000,
                             (float(acc[0]), float(acc[1]), float(acc[2])),
                             (float(gyro[0]), float(gyro[1]), float(gyro[2])),
                             float("nan"), track_time_us, byte_offset))
    return out


# -- the Matroska structure -----------------------------------------------------------------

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


# -- the reader ---------------------------------------------------------------------------------


def _tag_int(path: Path, tags: Mapping[str, str], name: str, default: int = 0) -> int:
    raw = tags.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise KinectRecordingError(path, f"tag {name} is {raw!r}, not an integer",
                                   setting=name, fix="The file's tags are damaged") from None


def _track_kind(stream: Any) -> str | None:
    meta = stream.metadata
    for kind, name in _TRACK_NAMES.items():
        if f"K4A_{name}_TRACK" in meta:
            return kind
    title = str(meta.get("title", "")).upper()
    for kind, name in _TRACK_NAMES.items():
        if title == name:
            return kind
    return None


def _av_error_types() -> tuple[type[BaseException], ...]:
    import av

    return (av.FFmpegError, OSError, EOFError)


class KinectRecording:
    """An Azure Kinect recording, read with PyAV.

    Parameters
    ----------
    path
        The ``.mkv`` file.
    calibration_json
        The device's calibration JSON (bytes, text or a path to it) when the file has none
        (``k4a_device_get_raw_calibration``, pyk4a ``calibration_raw``); the file's attachment
        is used otherwise.
    verify_crc
        Check the CRC-32 of every element that has one (one extra read of the file).
    keep_damaged
        Deliver frames from clusters that fail their CRC-32 (otherwise they are skipped and
        counted in :attr:`ReadReport.skipped`).

    Raises
    ------
    KinectRecordingError
        When the file does not exist, is not a Matroska file, is not an Azure Kinect recording
        (no ``COLOR``/``DEPTH``/``IR`` track, no ``K4A_*`` tag) or has no calibration; the
        message names the file, what is missing and what to do.
    """

    def __init__(self, path: str | Path, *, calibration_json: bytes | str | Path | None = None,
                 verify_crc: bool = True, keep_damaged: bool = False) -> None:
        self.path = Path(path)
        self.verify_crc = verify_crc
        self.keep_damaged = keep_damaged
        if not self.path.is_file():
            raise KinectRecordingError(
                self.path, "no such file" if not self.path.exists() else "not a file",
                setting="path", fix="Give the path of a .mkv written by k4arecorder")
        scanner = _Scanner(self.path, verify_crc=False)  # header check only
        scanner.close()
        try:
            container = self._open_container()
            try:
                self.info, attachment = self._read_info(container)
            finally:
                container.close()
            self.calibration_json = self._calibration_bytes(attachment, calibration_json)
        except KinectRecordingError as err:
            declared = scanner._segment_end
            if declared > scanner.file_size:  # say so: it explains what is missing
                raise err.noted(f"the file is truncated: it ends at byte {scanner.file_size} "
                                f"of the {declared} its Segment declares") from err
            raise
        self._calibration: KinectCalibration | None = None
        self.report = ReadReport(self.path)

    # -- opening --------------------------------------------------------------------------------

    def _open_container(self) -> Any:
        import av

        try:
            return av.open(str(self.path), metadata_errors="replace")
        except _av_error_types() as err:
            raise KinectRecordingError(
                self.path, f"PyAV/FFmpeg cannot open it ({type(err).__name__}: {err}); the "
                "file's header is damaged or it ends before its tracks are described",
                fix="Nothing in it can be read; re-copy the recording from its source"
            ) from err

    def _read_info(self, container: Any) -> tuple[RecordingInfo, bytes | None]:
        path = self.path
        tags = {str(k): str(v) for k, v in container.metadata.items()}
        tracks: dict[str, TrackInfo] = {}
        attachment: bytes | None = None
        others: list[str] = []
        cal_name = tags.get("K4A_CALIBRATION_FILE", "")
        attachments: dict[str, bytes] = {}
        for s in container.streams:
            if s.type == "attachment":
                meta = {str(k): str(v) for k, v in s.metadata.items()}
                fname = meta.get("filename", "")
                cal_name = cal_name or meta.get("K4A_CALIBRATION_FILE", "")
                try:
                    attachments[fname] = bytes(s.data)
                except Exception as err:  # a damaged attachment
                    log.warning("%s: attachment %s unreadable: %s", path, fname, err)
                continue
            kind = _track_kind(s)
            cc = s.codec_context
            codec = cc.name if cc is not None else ""
            if kind is None or kind in tracks:
                others.append(f"{s.type} {s.metadata.get('title', '')!r} ({codec or 'no codec'})")
                continue
            pix = ""
            w = h = 0
            if s.type == "video" and cc is not None:
                pix = str(cc.pix_fmt or "")
                w, h = int(cc.width), int(cc.height)
            tracks[kind] = TrackInfo(kind, s.index, codec, pix, w, h,
                                     {str(k): str(v) for k, v in s.metadata.items()})
        k4a_tags = [k for k in tags if k.startswith("K4A_")]
        if not any(k in tracks for k in ("color", "depth", "ir")):
            found = ", ".join(others) or "none"
            raise KinectRecordingError(
                path, "not an Azure Kinect recording: no COLOR, DEPTH or IR track "
                f"(tracks found: {found}; K4A_* tags: {', '.join(k4a_tags) or 'none'})",
                setting="tracks",
                fix="This reader reads files written by k4arecorder or k4a_record; another "
                    "camera's file needs that camera's reader")
        if "K4A_START_OFFSET_NS" not in tags and not k4a_tags:
            raise KinectRecordingError(
                path, "not an Azure Kinect recording: it has no K4A_* tags (no "
                "K4A_START_OFFSET_NS), so device timestamps cannot be recovered",
                setting="K4A_START_OFFSET_NS",
                fix="This reader reads files written by k4arecorder or k4a_record")
        cal_name = cal_name or "calibration.json"
        attachment = attachments.get(cal_name)

        color_format = color_resolution = None
        if "color" in tracks:
            t = tracks["color"]
            mode = t.tags.get("K4A_COLOR_MODE", "")
            fmt_tag, _, res_tag = mode.partition("_")
            by_codec = {("mjpeg", ""): "MJPG"}.get((t.codec, ""))
            if by_codec is None and t.codec == "rawvideo":
                by_codec = {"nv12": "NV12", "yuyv422": "YUY2", "bgra": "BGRA32"}.get(
                    t.pixel_format)
            if by_codec is None:
                raise KinectRecordingError(
                    path, f"the COLOR track has codec {t.codec or 'unknown'} "
                    f"({t.pixel_format or 'no pixel format'}), which k4arecorder does not "
                    "write (MJPG, NV12, YUY2 or BGRA32)", setting="COLOR track",
                    fix="Re-record with k4arecorder --color-mode (MJPG is the default)")
            if fmt_tag and fmt_tag.replace("BGRA", "BGRA32") != by_codec and fmt_tag != by_codec:
                log.warning("%s: K4A_COLOR_MODE %s disagrees with the track's codec (%s); "
                            "the codec is used", path, mode, by_codec)
            color_format = by_codec
            color_resolution = res_tag or next(
                (r for r, (_w, hh) in COLOR_RESOLUTIONS_PX.items() if hh == t.height_px), None)
        depth_mode = None
        if "depth" in tracks:
            t = tracks["depth"]
            if t.codec != "rawvideo" or t.pixel_format != "gray16be":
                raise KinectRecordingError(
                    path, f"the DEPTH track is {t.codec}/{t.pixel_format}, not b16g "
                    "(16-bit big-endian)", setting="DEPTH track",
                    fix="This is not a depth track written by k4arecorder")
            depth_mode = t.tags.get("K4A_DEPTH_MODE") or next(
                (m for m, size in DEPTH_MODES_PX.items()
                 if size == (t.width_px, t.height_px)), None)
        ir_mode = None
        if "ir" in tracks:
            t = tracks["ir"]
            if t.codec != "rawvideo" or t.pixel_format != "gray16be":
                raise KinectRecordingError(
                    path, f"the IR track is {t.codec}/{t.pixel_format}, not b16g",
                    setting="IR track", fix="This is not an IR track written by k4arecorder")
            ir_mode = t.tags.get("K4A_IR_MODE", "ACTIVE")
            if depth_mode is None:
                depth_mode = "PASSIVE_IR" if ir_mode == "PASSIVE" else None

        fps = 0.0
        for kind in ("color", "depth", "ir"):
            if kind in tracks:
                s = container.streams[tracks[kind].stream_index]
                rate = s.average_rate or s.guessed_rate or s.base_rate
                if rate:
                    fps = float(rate)
                    break
        if fps <= 0:
            raise KinectRecordingError(
                path, "the image tracks have no frame rate (Matroska DefaultDuration)",
                setting="DefaultDuration", fix="The file's track headers are damaged")
        duration = container.duration  # in AV_TIME_BASE (us)
        start_offset_us = _tag_int(path, tags, "K4A_START_OFFSET_NS") // 1000
        info = RecordingInfo(
            path=path, file_size_bytes=path.stat().st_size, color_format=color_format,
            color_resolution=color_resolution, depth_mode=depth_mode, ir_mode=ir_mode,
            imu_enabled="imu" in tracks, fps=fps, frame_period_us=round(1e6 / fps),
            start_offset_us=start_offset_us,
            depth_delay_us=_tag_int(path, tags, "K4A_DEPTH_DELAY_NS") // 1000,
            subordinate_delay_us=_tag_int(path, tags, "K4A_SUBORDINATE_DELAY_NS") // 1000,
            wired_sync_mode=tags.get("K4A_WIRED_SYNC_MODE", "STANDALONE"),
            length_us=int(duration) if duration is not None else 0,
            serial_number=tags.get("K4A_DEVICE_SERIAL_NUMBER", ""),
            color_firmware=tags.get("K4A_COLOR_FIRMWARE_VERSION", ""),
            depth_firmware=tags.get("K4A_DEPTH_FIRMWARE_VERSION", ""),
            creation_time_utc=tags.get("creation_time", ""),
            calibration_file=cal_name, tracks=tracks, tags=tags)
        return info, attachment

    def _calibration_bytes(self, attachment: bytes | None,
                           override: bytes | str | Path | None) -> bytes:
        source = f"attachment {self.info.calibration_file}"
        if override is not None:
            if isinstance(override, Path) or (isinstance(override, str)
                                              and not override.lstrip().startswith("{")):
                source = str(override)
                try:
                    data = Path(override).read_bytes()
                except OSError as err:
                    raise KinectRecordingError(
                        self.path, f"the calibration file {override} cannot be read: "
                        f"{err.strerror or err}", setting="calibration_json",
                        fix="Give the JSON from k4a_device_get_raw_calibration") from err
            else:
                source = "the calibration_json argument"
                data = override.encode() if isinstance(override, str) else bytes(override)
        elif attachment is None:
            raise KinectRecordingError(
                self.path, f"no calibration: the file has no attachment "
                f"{self.info.calibration_file!r} (tag K4A_CALIBRATION_FILE), so no pixel can be "
                "mapped to 3-D (the SDK refuses such files too)",
                setting="calibration.json attachment",
                fix="Pass calibration_json= with the same device's calibration (pyk4a "
                    "calibration_raw, or k4a_device_get_raw_calibration), or re-record with "
                    "k4arecorder")
        else:
            data = attachment
        try:
            doc = json.loads(data.rstrip(b"\x00"))
            doc["CalibrationInformation"]["Cameras"]
        except (ValueError, KeyError, TypeError) as err:
            raise KinectRecordingError(
                self.path, f"the calibration ({source}) is not Azure Kinect calibration JSON "
                f"({type(err).__name__}: {err})", setting="calibration.json",
                fix="Give the JSON from k4a_device_get_raw_calibration") from err
        return data

    # -- calibration ----------------------------------------------------------------------------

    def calibration(self) -> KinectCalibration:
        """The geometry of this recording's cameras at its depth mode and colour resolution."""
        if self._calibration is None:
            from devices.kinect.calibration import KinectCalibration

            self._calibration = KinectCalibration.from_json(
                self.calibration_json, depth_mode=self.info.depth_mode or "NFOV_UNBINNED",
                color_resolution=self.info.color_resolution or "720P", source=str(self.path))
        return self._calibration

    # -- reading -----------------------------------------------------------------------------

    def frames(self, kinds: Iterable[str] | None = None) -> Iterator[Frame]:
        """Every frame and IMU sample in file order.

        Each call is a new pass over the file; :attr:`report` describes the last pass (final
        once the iterator is exhausted). Damaged or cut-off parts are skipped and reported,
        never raised.

        Parameters
        ----------
        kinds
            Only these of ``color``, ``depth``, ``ir``, ``imu`` (all when None).
        """
        wanted = set(kinds) if kinds is not None else set(_TRACK_NAMES)
        unknown = wanted - set(_TRACK_NAMES)
        if unknown:
            raise ValueError(f"unknown kinds {sorted(unknown)}; choose from "
                             f"{', '.join(_TRACK_NAMES)}")
        report = ReadReport(self.path)
        self.report = report
        by_index = {t.stream_index: k for k, t in self.info.tracks.items() if k in wanted}
        scanner = _Scanner(self.path, verify_crc=self.verify_crc)
        container = None
        completed = False
        try:
            container = self._open_container()
            streams = [container.streams[i] for i in by_index]
            scanner.advance_to(0)
            for packet in container.demux(streams):
                if packet.size == 0 or packet.stream.index not in by_index:
                    continue
                kind = by_index[packet.stream.index]
                pos = int(packet.pos) if packet.pos is not None and packet.pos >= 0 else -1
                if pos >= 0:
                    scanner.advance_to(pos)
                    damage = scanner.damage_at(pos)
                    if damage is not None and not self.keep_damaged:
                        report.skipped[kind] += 1
                        continue
                yield from self._frames_of(kind, packet, pos, report)
            completed = True
        except _av_error_types() as err:
            where = scanner.pos
            report.problems.append(f"demuxing stopped near byte {where} "
                                   f"({type(err).__name__}: {err})")
            completed = True
        finally:
            if container is not None:
                container.close()
            if completed:
                try:
                    scanner.finish()
                except OSError as err:
                    report.problems.append(f"checking the file failed: {err}")
                report.finished = True
            scanner.close()
            report.damage = list(scanner.damage)
            report.truncated_at_byte = scanner.truncated_at
            report.problems[:0] = [d.what for d in scanner.damage]
            if completed:
                (log.info if report.complete else log.warning)("%s", report.summary())

    def _frames_of(self, kind: str, packet: Any, pos: int, report: ReadReport
                   ) -> Iterator[Frame]:
        pts = packet.pts if packet.pts is not None else packet.dts
        if pts is None:
            report.skipped[kind] += 1
            report.problems.append(f"a {_TRACK_NAMES[kind]} block at byte {pos} has no time")
            return
        tb = packet.time_base or Fraction(1, 1000)
        track_ns = int(pts) * tb.numerator * 1_000_000_000 // tb.denominator
        track_us = track_ns // 1000
        device_us = (track_ns + self.info.start_offset_us * 1000) // 1000
        data = bytes(packet)
        info = self.info
        problem = ""
        frame: Frame | None = None
        if kind == "imu":
            try:
                samples = parse_imu_block(data, track_time_us=track_us, byte_offset=pos)
            except ValueError as err:
                problem = f"IMU block at byte {pos}: {err}"
            else:
                report.counts["imu"] += len(samples)
                report.last_track_time_us = max(report.last_track_time_us or 0, track_us)
                yield from samples
                return
        elif kind in ("depth", "ir"):
            t = info.tracks[kind]
            expected = t.width_px * t.height_px * 2
            if len(data) != expected:
                problem = (f"{_TRACK_NAMES[kind]} block at byte {pos} (track time {track_us} "
                           f"us) has {len(data)} bytes, not {t.width_px}x{t.height_px}x2 = "
                           f"{expected}")
            else:
                img = np.frombuffer(data, ">u2").reshape(t.height_px, t.width_px).astype(
                    np.uint16)
                frame = (DepthFrame(device_us, track_us, img, pos) if kind == "depth"
                         else IrFrame(device_us, track_us, img, pos))
        else:
            tc = info.tracks["color"]
            fmt = info.color_format or "MJPG"
            w, h = tc.width_px, tc.height_px
            raw_size = {"NV12": w * h * 3 // 2, "YUY2": w * h * 2, "BGRA32": w * h * 4}.get(fmt)
            if fmt == "MJPG":
                if not data.startswith(_JPEG_SOI):
                    problem = (f"COLOR block at byte {pos} (track time {track_us} us) is not "
                               "a JPEG (no start-of-image marker)")
                elif _JPEG_EOI not in data[-64:]:
                    report.problems.append(f"COLOR block at byte {pos} (track time {track_us} "
                                           "us): the JPEG has no end-of-image marker; "
                                           "delivered as recorded")
            elif raw_size is not None and len(data) != raw_size:
                problem = (f"COLOR block at byte {pos} (track time {track_us} us) has "
                           f"{len(data)} bytes, not {raw_size} for {fmt} {w}x{h}")
            if not problem:
                frame = ColorFrame(device_us, track_us, data, fmt, w, h, pos)
        if problem or frame is None:
            report.skipped[kind] += 1
            report.problems.append(problem)
            return
        report.counts[kind] += 1
        report.last_track_time_us = max(report.last_track_time_us or 0, track_us)
        yield frame

    def imu_samples(self) -> Iterator[ImuSample]:
        """The IMU samples in order (``k4a_playback_get_next_imu_sample``)."""
        for f in self.frames(["imu"]):
            if isinstance(f, ImuSample):
                yield f

    def captures(self) -> Iterator[Capture]:
        """Images grouped into captures, as ``k4a_playback_get_next_capture`` does.

        Images go into one capture when their times, depth and IR moved back by the depth
        delay, are within half a frame period of the capture's first image and its slot is
        free.
        """
        half_us = self.info.frame_period_us // 2
        delay_us = self.info.depth_delay_us
        slots: dict[str, Any] = {}
        sync_us: int | None = None
        for f in self.frames(["color", "depth", "ir"]):
            t = f.device_time_us - (delay_us if f.kind in ("depth", "ir") else 0)
            if sync_us is not None and (f.kind in slots or abs(t - sync_us) > half_us):
                yield Capture(slots.get("color"), slots.get("depth"), slots.get("ir"))
                slots, sync_us = {}, None
            if sync_us is None:
                sync_us = t
            slots[f.kind] = f
        if slots:
            yield Capture(slots.get("color"), slots.get("depth"), slots.get("ir"))

    # -- context manager ----------------------------------------------------------------------

    def close(self) -> None:
        """Nothing stays open between passes; kept for symmetry with ``with``."""

    def __enter__(self) -> KinectRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        i = self.info
        return (f"<KinectRecording {self.path.name} {i.color_format} {i.color_resolution} "
                f"{i.depth_mode} {i.fps:g} fps {i.length_us} us>")


def open_recording(path: str | Path, *, calibration_json: bytes | str | Path | None = None,
                   verify_crc: bool = True, keep_damaged: bool = False) -> KinectRecording:
    """Open an Azure Kinect recording (see :class:`KinectRecording`)."""
    return KinectRecording(path, calibration_json=calibration_json, verify_crc=verify_crc,
                           keep_damaged=keep_damaged)
