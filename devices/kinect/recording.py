"""``kinect-recording``: an Azure Kinect recording played as the camera of a rig.

The URL is the ``.mkv`` path (``/data/rec.mkv`` or ``file:///data/rec.mkv``); nothing is opened
through a transport. The recording's frames are published with their own device timestamps,
paced in real time (``speed: 1``), faster or slower, or as fast as possible (``speed: 0``),
optionally looping (each pass is shifted by the recording's length plus one frame period, so
device time keeps increasing).

Streams (topics ``/<device>/<stream>``):

- ``color``: ``foxglove.CompressedImage`` with the JPEG bytes as recorded (MJPG recordings);
  ``foxglove.RawImage`` ``yuyv`` / ``bgra8`` as recorded for YUY2 / BGRA32, NV12 converted to
  ``rgb8`` (Foxglove has no NV12); frame ``<device>_color``;
- ``depth``: ``foxglove.RawImage`` 16UC1, depth in mm; frame ``<device>_depth``;
- ``ir``: ``foxglove.RawImage`` 16UC1, infrared counts; frame ``<device>_depth``;
- ``imu``: ``touchrig.KinectImu`` (JSON): accelerometer m/s^2, gyroscope rad/s and their
  device timestamps in us (the temperature is not recorded: null);
- ``calibration``: ``foxglove.CameraCalibration``, one message per camera (frames
  ``<device>_depth`` and ``<device>_color``) at the recording's start.

The MCAP sequence of the image streams is the frame index (track time over the frame period),
so frames the recorder dropped show as gaps; the IMU's is a running count.

:func:`stream_specs` and :func:`recording_items` are shared with the importer
(:mod:`acquire.importers.kinect`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal
from urllib.parse import unquote, urlsplit

from pydantic import Field

from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import DeviceInitError, DeviceNotFoundError
from devices.kinect import mkv
from devices.kinect.frames import (
    ColorFrame,
    DepthFrame,
    ImuRun,
    ImuSample,
    IrFrame,
    KinectRecordingError,
    RecordingInfo,
)
from devices.schemas import Schema, camera_calibration, json_schema, protobuf_schema, raw_image

log = logging.getLogger(__name__)

__all__ = [
    "STREAMS",
    "Item",
    "KinectRecordingDevice",
    "KinectRecordingSettings",
    "recording_items",
    "recording_path",
    "stream_specs",
]

StreamName = Literal["color", "depth", "ir", "imu", "calibration"]
#: Every stream the plugin can publish.
STREAMS: tuple[StreamName, ...] = ("color", "depth", "ir", "imu", "calibration")

#: IMU sample rate of the Azure Kinect (LSM6DSM), Hz (samples delivered in batches at 208 Hz).
IMU_RATE_HZ = 1600.0


def recording_path(url: str, *, device: str = "kinect-recording") -> Path:
    """The file named by a ``kinect-recording`` URL (a path or ``file://`` URL).

    Raises
    ------
    DeviceInitError
        For another scheme or a ``file://`` URL with options.
    """
    if url.startswith("file://"):
        parts = urlsplit(url)
        if parts.query or parts.fragment:
            raise DeviceInitError(
                device, f"file:// takes no options (found {parts.query or parts.fragment!r} "
                f"in {url!r})", setting="url",
                fix="Pacing and looping are settings: settings: {speed: 0, loop: true}")
        return Path(unquote(parts.netloc + parts.path))
    scheme = urlsplit(url).scheme
    if scheme and len(scheme) > 1:  # a Windows drive letter is not a scheme
        raise DeviceInitError(
            device, f"URL {url!r} is not a recording path", setting="url",
            fix="Give the .mkv path (/data/rec.mkv) or file:///data/rec.mkv")
    return Path(url)


# -- schemas ------------------------------------------------------------------------------------


def _imu_schema() -> Schema:
    vec = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
    return json_schema("touchrig.KinectImu", {
        "acc_time_us": {"type": "integer", "description": "accelerometer device time, us"},
        "gyro_time_us": {"type": "integer", "description": "gyroscope device time, us"},
        "acc_mps2": {**vec, "description": "acceleration x, y, z in m/s^2, accelerometer "
                                           "frame"},
        "gyro_radps": {**vec, "description": "angular velocity x, y, z in rad/s, gyroscope "
                                             "frame"},
        "temperature_c": {"type": ["number", "null"],
                          "description": "IMU temperature in degC; null: not recorded"},
    }, title="Azure Kinect IMU sample")


def _raw_color_schema(fmt: str) -> Schema:
    """``foxglove.RawImage`` of a raw colour format, from :class:`ColorFrame` payloads."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    def build(frame: ColorFrame, ts: int, frame_id: str) -> Any:
        w, h = frame.width_px, frame.height_px
        if fmt == "NV12":
            data, enc, step = frame.to_rgb().tobytes(), "rgb8", 3 * w
        elif fmt == "YUY2":
            data, enc, step = frame.data, "yuyv", 2 * w
        else:
            data, enc, step = frame.data, "bgra8", 4 * w
        msg = RawImage(frame_id=frame_id, width=w, height=h, encoding=enc, step=step,
                       data=data)
        msg.timestamp.FromNanoseconds(ts)
        return msg

    return protobuf_schema(RawImage, build)


def _jpeg_schema() -> Schema:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    def build(frame: ColorFrame | bytes, ts: int, frame_id: str) -> Any:
        data = frame.data if isinstance(frame, ColorFrame) else bytes(frame)
        msg = CompressedImage(frame_id=frame_id, format="jpeg", data=data)
        msg.timestamp.FromNanoseconds(ts)
        return msg

    return protobuf_schema(CompressedImage, build)


def stream_specs(info: RecordingInfo, *, device: str,
                 streams: Iterable[str] = STREAMS) -> list[StreamSpec]:
    """The streams of a recording, as a device of rig name ``device`` publishes them."""
    wanted = list(dict.fromkeys(streams))
    specs: list[StreamSpec] = []
    fps = info.fps
    cam_d, cam_c = f"{device}_depth", f"{device}_color"
    if "color" in wanted and "color" in info.tracks:
        t = info.tracks["color"]
        fmt = info.color_format or "MJPG"
        schema = _jpeg_schema() if fmt == "MJPG" else _raw_color_schema(fmt)
        specs.append(StreamSpec(
            "color", schema, fps, {"data": "jpeg" if fmt == "MJPG" else "8-bit colour"},
            frame_id=cam_c, description=f"colour {fmt} {t.width_px}x{t.height_px}"
            + (" as recorded" if fmt != "NV12" else " converted to rgb8")))
    for kind, units, what in (("depth", "mm", "depth along the optical axis"),
                              ("ir", "counts", "infrared brightness")):
        if kind in wanted and kind in info.tracks:
            t = info.tracks[kind]
            specs.append(StreamSpec(kind, raw_image(), fps, {"data": units}, frame_id=cam_d,
                                    description=f"{what}, 16UC1 {t.width_px}x{t.height_px}"))
    if "imu" in wanted and "imu" in info.tracks:
        specs.append(StreamSpec(
            "imu", _imu_schema(), IMU_RATE_HZ,
            {"acc_mps2": "m/s^2", "gyro_radps": "rad/s", "acc_time_us": "us",
             "gyro_time_us": "us", "temperature_c": "degC"},
            frame_id=f"{device}_imu", description="accelerometer and gyroscope"))
    if "calibration" in wanted:
        specs.append(StreamSpec("calibration", camera_calibration(), None, {},
                                description=f"intrinsics of {cam_d} and {cam_c} (one "
                                            "message each, at the start)"))
    return specs


# -- items ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Item:
    """One message of a recording.

    Attributes
    ----------
    stream
        Stream name.
    seq
        MCAP sequence: the frame index for images, a running count for the IMU.
    device_time_us
        Device timestamp, us.
    track_time_us
        Time since the recording's start (device time minus the start offset), us.
    payload
        What the stream's schema encodes.
    frame_id
        The frame of the payload.
    """

    stream: str
    seq: int
    device_time_us: int
    track_time_us: int
    payload: Any
    frame_id: str


def _imu_payload(s: ImuSample) -> dict[str, Any]:
    return {"acc_time_us": s.acc_time_us, "gyro_time_us": s.gyro_time_us,
            "acc_mps2": list(s.acc_mps2), "gyro_radps": list(s.gyro_radps),
            "temperature_c": None}


def recording_items(rec: mkv.MkvRecording, *, device: str, streams: Iterable[str] = STREAMS,
                    imu_seq_start: int = 0, imu_runs: bool = False) -> Iterator[Item]:
    """The messages of one pass over a recording, in file order.

    The calibration (one message per camera) comes first, at the recording's start. With
    ``imu_runs``, an ``imu`` item may stand for several samples: its payload is then a
    :class:`devices.kinect.frames.ImuRun`, its ``seq`` and times the first sample's (the
    others' ``seq`` follow on).
    """
    wanted = set(streams)
    info = rec.info
    period = info.frame_period_us
    if "calibration" in wanted:
        cal = rec.calibration()
        for i, (cam, payload) in enumerate(cal.foxglove_calibrations().items()):
            yield Item("calibration", i, info.start_offset_us, 0, payload, f"{device}_{cam}")
    kinds = [k for k in ("color", "depth", "ir", "imu") if k in wanted and k in info.tracks]
    imu_seq = imu_seq_start
    for f in rec.frames(kinds, imu_runs=imu_runs):
        if isinstance(f, ImuSample):
            yield Item("imu", imu_seq, f.acc_time_us, f.acc_time_us - info.start_offset_us,
                       _imu_payload(f), f"{device}_imu")
            imu_seq += 1
            continue
        if isinstance(f, ImuRun):
            first_us = int(f.records["acc_timestamp_ns"][0]) // 1000
            yield Item("imu", imu_seq, first_us, first_us - info.start_offset_us, f,
                       f"{device}_imu")
            imu_seq += len(f)
            continue
        seq = round(f.track_time_us / period) if period > 0 else 0
        if isinstance(f, ColorFrame):
            yield Item("color", seq, f.device_time_us, f.track_time_us, f, f"{device}_color")
        elif isinstance(f, DepthFrame):
            yield Item("depth", seq, f.device_time_us, f.track_time_us, f.depth_mm,
                       f"{device}_depth")
        elif isinstance(f, IrFrame):
            yield Item("ir", seq, f.device_time_us, f.track_time_us, f.ir_counts,
                       f"{device}_depth")


# -- the device -------------------------------------------------------------------------------


class KinectRecordingSettings(DeviceSettings):
    """Settings of ``kinect-recording``."""

    #: Playback speed: 1 = real time, 2 = twice as fast, 0 = as fast as possible.
    speed: float = Field(1.0, ge=0.0, le=1000.0)
    #: Start again at the end (device time goes on increasing).
    loop: bool = False
    #: Streams to publish.
    streams: tuple[StreamName, ...] = STREAMS
    #: Publish frames of clusters that fail their CRC-32 instead of skipping them.
    keep_damaged: bool = False
    #: Check the file's CRC-32 elements while playing.
    verify_crc: bool = True
    #: Loop from memory when the file is at most this big, MB (0: always re-read the file).
    cache_mb: float = Field(256.0, ge=0.0)


class KinectRecordingDevice(Device):
    """An Azure Kinect recording (``k4arecorder`` MKV) played as a camera; no SDK needed.

    Device time is the recording's own device clock (microseconds); when looping, each pass
    adds the recording's length plus one frame period. The end of the recording, and any
    damage found in it, are reported as device events (``recording_end``,
    ``recording_damaged``).
    """

    plugin: ClassVar[str] = "kinect-recording"
    Settings: ClassVar[type[DeviceSettings]] = KinectRecordingSettings
    needs_transport: ClassVar[bool] = False
    settings: KinectRecordingSettings

    def __init__(self, name: str, url: str | None = None,
                 settings: Mapping[str, Any] | None = None, *, sim: Any = None) -> None:
        if not url:
            raise DeviceInitError(name, "plugin 'kinect-recording' needs the recording's path",
                                  setting="url",
                                  fix="Give url: /path/to/recording.mkv or file:///path/to/"
                                      "recording.mkv")
        super().__init__(name, url, settings, sim=sim)
        self.path = recording_path(self.url, device=name)
        self._rec: mkv.MkvRecording | None = None
        self._iter: Iterator[Item] | None = None
        self._next: Item | None = None
        self._cache: list[Item] | None = None
        self._caching = False
        self._pass = 0
        self._span_us = 0
        self._imu_seq = 0
        self._t0_wall: float | None = None
        self._t0_dev_us = 0
        self._events: list[dict[str, Any]] = []
        self._ended = False

    @classmethod
    def available(cls) -> tuple[bool, str]:
        try:
            import av  # noqa: F401
        except ImportError:
            return False, "PyAV is not installed (pip install av)"
        return True, "reads k4arecorder .mkv files with PyAV; no Azure Kinect SDK needed"

    def clock_resolution_ns(self) -> int:
        """Azure Kinect device timestamps are whole microseconds."""
        return 1000

    # -- the recording ------------------------------------------------------------------------

    def _recording(self) -> mkv.MkvRecording:
        if self._rec is None:
            if not self.path.exists():
                raise DeviceNotFoundError(
                    self.name, f"recording {self.path} does not exist", setting="url",
                    fix="Give the path of a .mkv written by k4arecorder (file:///path/rec.mkv "
                        "also works); `touchrig devices` shows whether this plugin can run")
            s = self.settings
            try:
                self._rec = mkv.MkvRecording(self.path, verify_crc=s.verify_crc,
                                             keep_damaged=s.keep_damaged)
            except KinectRecordingError as err:
                raise DeviceInitError(self.name, str(err), setting="url",
                                      fix=err.fix or "Give a .mkv written by k4arecorder"
                                      ) from err
            missing = [k for k in self.settings.streams
                       if k != "calibration" and k not in self._rec.info.tracks]
            if missing:
                raise DeviceInitError(
                    self.name, f"{self.path} has no {', '.join(missing)} track "
                    f"(it has {', '.join(self._rec.info.tracks)})", setting="settings.streams",
                    fix="Leave those streams out of settings.streams")
        return self._rec

    def _describe(self) -> list[StreamSpec]:
        return stream_specs(self._recording().info, device=self.name,
                            streams=self.settings.streams)

    def calibration_files(self) -> dict[str, bytes]:
        """The recording's calibration JSON, attached to the session file."""
        return {"calibration.json": self._recording().calibration_json}

    def pop_events(self) -> list[dict[str, Any]]:
        """End of the recording and damage found in it, since the last call."""
        out, self._events = self._events, []
        return out

    # -- life cycle --------------------------------------------------------------------------

    def _open(self) -> None:
        rec = self._recording()
        info = rec.info
        self._span_us = max(info.length_us, 0) + info.frame_period_us
        self._cache = None
        self._caching = self.settings.loop and info.file_size_bytes <= (
            self.settings.cache_mb * 1e6)
        self._pass = 0
        self._imu_seq = 0
        self._ended = False
        self._iter = self._items()
        self._next = None

    def _start(self) -> None:
        self._t0_wall = None

    def _stop(self) -> None:
        self._t0_wall = None

    def _close(self) -> None:
        self._iter = None
        self._next = None
        self._cache = None

    def _items(self) -> Iterator[Item]:
        rec = self._recording()
        streams = self.settings.streams
        while True:
            offset_us = self._pass * self._span_us
            if self._pass > 0 and self._cache is not None:
                source: Iterable[Item] = self._cache
            else:
                source = recording_items(rec, device=self.name, streams=streams)
            cache: list[Item] | None = [] if (self._caching and self._pass == 0) else None
            for item in source:
                if cache is not None:
                    cache.append(item)
                if item.stream == "calibration" and self._pass > 0:
                    continue
                yield self._shifted(item, offset_us)
            if self._pass == 0:
                rep = rec.report
                # a recorder that was killed leaves no Duration: use the last frame's time
                self._span_us = max(rec.info.length_us, rep.last_track_time_us or 0) + \
                    rec.info.frame_period_us
                if not rep.complete:
                    self._events.append({"kind": "recording_damaged", "file": str(self.path),
                                         "report": rep.summary()})
            if cache is not None:
                self._cache = cache
            if not self.settings.loop:
                return
            self._pass += 1

    def _shifted(self, item: Item, offset_us: int) -> Item:
        if item.stream == "imu":
            seq = self._imu_seq
            self._imu_seq += 1
        elif item.stream == "calibration":
            seq = item.seq
        else:
            period = self._recording().info.frame_period_us
            seq = round((item.track_time_us + offset_us) / period) if period else item.seq
        if offset_us == 0 and item.stream != "imu":
            return item
        return Item(item.stream, seq, item.device_time_us + offset_us,
                    item.track_time_us + offset_us, item.payload, item.frame_id)

    def _pull(self) -> Item | None:
        if self._iter is None:
            return None
        try:
            return next(self._iter)
        except StopIteration:
            self._iter = None
            if not self._ended:
                self._ended = True
                self._events.append({"kind": "recording_end", "file": str(self.path),
                                     "passes": str(self._pass + 1)})
                log.info("%s: end of recording %s", self.name, self.path)
            return None

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        item = self._next if self._next is not None else self._pull()
        self._next = None
        if item is None:
            time.sleep(timeout_s)
            return ()
        speed = self.settings.speed
        if speed > 0:
            now = time.monotonic()
            if self._t0_wall is None:
                self._t0_wall, self._t0_dev_us = now, item.device_time_us
            due = self._t0_wall + (item.device_time_us - self._t0_dev_us) / 1e6 / speed
            wait = due - now
            if wait > timeout_s:
                self._next = item
                time.sleep(timeout_s)
                return ()
            if wait > 0:
                time.sleep(wait)
        sample = Sample(item.stream, item.seq, item.device_time_us * 1000, time.monotonic_ns(),
                        item.payload)
        self._next = self._pull()  # look ahead, so the end is reported with the last sample
        return (sample,)

