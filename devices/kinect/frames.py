"""What an Azure Kinect recording holds: its configuration, frames, captures and read report.

The types the MKV reader (:mod:`devices.kinect.mkv`) delivers, with their units, and
:class:`KinectRecordingError`, the one error of reading a recording. Depth and IR images are
``(height, width)`` uint16 arrays in native byte order; colour frames carry the bytes as
recorded; IMU samples the device's own timestamps.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from devices.errors import TouchrigError

__all__ = [
    "COLOR_RESOLUTIONS_PX",
    "DEPTH_MODES_PX",
    "IMU_RECORD",
    "TRACK_NAMES",
    "Capture",
    "ColorFrame",
    "Damage",
    "DepthFrame",
    "Frame",
    "ImuRun",
    "ImuSample",
    "IrFrame",
    "Kind",
    "KinectRecordingError",
    "ReadReport",
    "RecordingInfo",
    "TrackInfo",
    "parse_imu_block",
]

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


#: Kind of frame -> the track's name in the file.
TRACK_NAMES = {"color": "COLOR", "depth": "DEPTH", "ir": "IR", "imu": "IMU"}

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
    track_number
        The Matroska ``TrackNumber`` its blocks carry (0 when the ``Tracks`` element could
        not be walked).
    """

    kind: str
    stream_index: int
    codec: str
    pixel_format: str
    width_px: int
    height_px: int
    tags: Mapping[str, str]
    track_number: int = 0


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
        The bytes recorded: a JPEG for MJPG (not re-encoded), the raw planes otherwise (a
        copy out of the reader's cluster buffer).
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
        measurement. The reader converts the recorded big-endian pixels once into a buffer it
        reuses only after every reference to this array (and its views) is gone.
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


class ImuSample(NamedTuple):
    """One IMU sample (``k4a_imu_sample_t``).

    A named tuple rather than a dataclass like the images: a recording holds 1 600 samples a
    second, and a named tuple costs a quarter of a frozen dataclass to make. It is immutable;
    fields are read by name.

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


@dataclass(frozen=True, slots=True)
class ImuRun:
    """Consecutive IMU samples of a file as arrays, in place of one :class:`ImuSample` each.

    ``MkvRecording.frames(imu_runs=True)`` gives these for k4arecorder's one-sample IMU
    blocks between two images: 1 600 samples a second are a quarter of an import's Python
    as tuples.

    Attributes
    ----------
    records
        (n,) :data:`IMU_RECORD` records as recorded (timestamps in ns of device time).
    track_time_us
        (n,) int64 block times in the file, in microseconds.
    byte_offset
        (n,) int64 byte offsets of the Matroska blocks in the file.
    """

    records: np.ndarray
    track_time_us: np.ndarray
    byte_offset: np.ndarray
    kind: Literal["imu"] = "imu"

    def __len__(self) -> int:
        return len(self.records)

    @property
    def acc_time_us(self) -> np.ndarray:
        """(n,) int64 accelerometer device timestamps, us (as :class:`ImuSample` has them)."""
        return (self.records["acc_timestamp_ns"] // 1000).astype(np.int64)

    @property
    def gyro_time_us(self) -> np.ndarray:
        """(n,) int64 gyroscope device timestamps, us."""
        return (self.records["gyro_timestamp_ns"] // 1000).astype(np.int64)

    def samples(self) -> list[ImuSample]:
        """The same samples as :class:`ImuSample` s (temperature NaN)."""
        nan = float("nan")
        r = self.records
        return [ImuSample(a, g, tuple(acc), tuple(gyro), nan, t, pos)
                for a, g, acc, gyro, t, pos in zip(
                    self.acc_time_us.tolist(), self.gyro_time_us.tolist(),
                    r["acc_mps2"].tolist(), r["gyro_radps"].tolist(),
                    self.track_time_us.tolist(), self.byte_offset.tolist(), strict=True)]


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
        Time in the file of the latest frame delivered, in microseconds (set when the pass
        ends or is stopped).
    finished
        False while the pass is running or when the caller stopped early.
    """

    path: Path
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(TRACK_NAMES, 0))
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(TRACK_NAMES, 0))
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


_IMU_STRUCT = struct.Struct("<Q3fQ3f")


def parse_imu_block(data: bytes | memoryview, *, track_time_us: int = 0,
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
    nan = float("nan")
    new = tuple.__new__
    return [new(ImuSample, (acc_ns // 1000, gyro_ns // 1000, (ax, ay, az), (gx, gy, gz), nan,
                            track_time_us, byte_offset, "imu"))
            for acc_ns, ax, ay, az, gyro_ns, gx, gy, gz in _IMU_STRUCT.iter_unpack(data)]
