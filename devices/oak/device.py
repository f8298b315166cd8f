"""The ``oak`` plugin: a Luxonis OAK camera (colour plus stereo depth) through depthai v3.

depthai is a dependency of touchrig (``depthai>=3.0``); the camera needs nothing else on
Windows and macOS. On Linux a normal user needs the udev rule for Movidius devices::

    echo 'SUBSYSTEM=="usb", ATTRS{idVendor}=="03e7", MODE="0666"' \\
        | sudo tee /etc/udev/rules.d/80-movidius.rules && sudo udevadm control --reload-rules

and a container needs ``-v /dev/bus/usb:/dev/bus/usb --device-cgroup-rule='c 189:* rmw'``.

Pipeline (depthai v3: ``dai.Pipeline(device)``, nodes built with ``build``, host queues from
``createOutputQueue``, no XLink nodes)::

    Camera CAM_A -- requestOutput(colour size, NV12 | BGR888i, fps) --+--> [VideoEncoder MJPEG]
                                                                      |      --> color
                                                                      '--> alignment target
    Camera CAM_B -- requestOutput(mono size, fps) --> StereoDepth.left
    Camera CAM_C -- requestOutput(mono size, fps) --> StereoDepth.right
    StereoDepth.depth (aligned to the colour output) --> depth

Depth is aligned to the colour output as depthai v3 does it per platform: on RVC2 (OAK-D,
OAK-D Pro...) the colour output is linked to ``StereoDepth.inputAlignTo``; on RVC4 an
``ImageAlign`` node warps the depth to it.

URLs
----
``usb://03e7:2485``
    The first OAK depthai finds (USB or PoE); the default.
``usb://03e7:2485?serial=18443010D116441200``
    The OAK with that device id (MxId; ``dai.Device.getAllAvailableDevices()`` lists them).
``tcp://192.168.1.44:11491``
    A PoE OAK at that address (the port is depthai's; only the host is used).

Streams
-------
``color``
    ``foxglove.CompressedImage`` ``jpeg``: the camera's on-device MJPEG, as delivered; with
    ``color_format: BGR`` a ``foxglove.RawImage`` ``bgr8``. Frame ``<name>/color``.
``depth``
    ``foxglove.RawImage`` ``16UC1`` in mm (0 invalid), aligned to the colour image: same size,
    same camera. Frame ``<name>/color``.
``timestamps/color``, ``timestamps/depth``
    Per frame (JSON ``touchrig.oak.FrameTime``, the same sequence number as the frame): the
    device timestamp and depthai's **host-synced** timestamp of that frame.
``calibration``
    ``foxglove.CameraCalibration`` of the colour camera at the output size (depth shares it),
    at start. The device's whole calibration (``CalibrationHandler.eepromToJson()``: every
    camera, extrinsics, stereo rectification) is attached as ``<name>/calibration.json``.

Time
----
``device_time_ns`` is the frame's ``getTimestampDevice()``: the camera's own monotonic clock,
as for every other instrument, fitted by the session against arrival. depthai also keeps the
device clock synchronised to the host's (within about 0.2 ms on USB, 0.5 ms on PoE):
``getTimestamp()``, on ``dai::Clock`` (``steady_clock``), mapped here to
``time.monotonic_ns()`` and recorded on ``timestamps/*`` (MCAP ``publish_time`` is the device
clock; processing can use either). ``host_time_ns`` is when the driver took the frame from
depthai's queue. Sequence numbers are the device's (``getSequenceNum()``): gaps are drops; a
restarted pipeline counts from 0 again (a new segment). Timestamps have µs resolution
(Python's ``timedelta``).

A camera that stops delivering for ``stall_timeout_s`` raises
:class:`~devices.errors.DeviceDisconnectedError`: the session records the gap and calls
:meth:`OakCamera.reconnect`, which reopens the device and rebuilds the pipeline.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import importlib
import json
import logging
import time
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceNotAvailableError,
    DeviceNotFoundError,
    SettingsError,
    TransportURLError,
)
from devices.schemas import (
    ProtobufSchema,
    camera_calibration,
    compressed_image,
    json_schema,
    raw_image,
)
from devices.urls import parse_url

log = logging.getLogger(__name__)

__all__ = ["OakCamera", "OakSettings"]

_NUM = {"type": "number"}
FRAME_TIME = json_schema("touchrig.oak.FrameTime", {
    "stream": {"type": "string", "description": "color or depth"},
    "seq": {"type": "integer", "description": "the device's sequence number"},
    "device_ns": {"type": "integer", "description": "getTimestampDevice(), device clock, ns"},
    "host_synced_ns": {"type": "integer",
                       "description": "getTimestamp() on the host's monotonic clock, ns"},
}, title="OAK frame timestamps: device clock and depthai's host-synced time")

_PRESETS = ("DEFAULT", "FAST_ACCURACY", "FAST_DENSITY", "HIGH_DETAIL", "ROBOTICS", "DENSITY",
            "ACCURACY", "FACE")
_FIX_NOT_FOUND = ("Check the cable (a USB 3 port) and the power; on Linux install the udev "
                  "rule for 03e7 (see the oak plugin's documentation), in a container pass "
                  "/dev/bus/usb; `touchrig devices` lists attached USB devices")


class OakSettings(DeviceSettings):
    """Settings of ``oak``."""

    #: Frame rate of colour and depth, Hz.
    fps: float = Field(30.0, gt=0, le=60)
    #: Colour output size, pixels (depth is aligned to it, at the same size).
    color_width: int = Field(1280, ge=64, le=4056)
    color_height: int = Field(720, ge=64, le=3040)
    #: ``MJPEG`` (encoded on the camera, written as delivered) or ``BGR`` (raw frames).
    color_format: Literal["MJPEG", "BGR"] = "MJPEG"
    #: MJPEG quality, 1-100.
    mjpeg_quality: int = Field(90, ge=1, le=100)
    #: Stereo depth (False: colour only).
    depth: bool = True
    #: Mono camera output size for stereo, pixels.
    mono_width: int = Field(640, ge=64, le=1920)
    mono_height: int = Field(400, ge=64, le=1200)
    #: depthai's StereoDepth preset.
    stereo_preset: Literal["DEFAULT", "FAST_ACCURACY", "FAST_DENSITY", "HIGH_DETAIL",
                           "ROBOTICS", "DENSITY", "ACCURACY", "FACE"] = "DEFAULT"
    #: Left-right consistency check (fewer wrong depths at occlusions).
    left_right_check: bool = True
    #: Sub-pixel disparity (finer depth far away; not with extended disparity).
    subpixel: bool = False
    #: Extended disparity (closer minimum distance; not with sub-pixel).
    extended_disparity: bool = False
    #: Frames depthai keeps per host queue before dropping the oldest.
    queue_size: int = Field(8, ge=1, le=64)
    #: No frame for this long is a stalled camera: reported, then reopened, s.
    stall_timeout_s: float = Field(2.0, gt=0, le=60)


def _ns(td: Any) -> int:
    """A ``datetime.timedelta`` in integer ns."""
    return int((td.days * 86_400 + td.seconds) * 1_000_000_000 + td.microseconds * 1000)


def _import_depthai(device: str) -> Any:
    try:
        return importlib.import_module("depthai")
    except ImportError as err:
        raise DeviceNotAvailableError(
            device, f"depthai is not importable: {err}", setting="plugin",
            fix="Install it with `pip install 'depthai>=3'` (a touchrig dependency)") from err


class OakCamera(Device):
    """A Luxonis OAK camera through depthai v3: colour plus stereo depth aligned to it.

    See the module docstring for the pipeline, URLs, streams and timestamps.
    """

    plugin: ClassVar[str] = "oak"
    Settings: ClassVar[type[DeviceSettings]] = OakSettings
    default_url: ClassVar[str | None] = "usb://03e7:2485"
    needs_transport: ClassVar[bool] = False
    usb_ids: ClassVar[tuple[tuple[int, int, str], ...]] = (
        (0x03E7, 0x2485, "Luxonis OAK (Myriad X, not booted)"),
        (0x03E7, 0xF63B, "Luxonis OAK (Myriad X, booted)"),
        (0x03E7, 0xF63D, "Luxonis OAK (bootloader)"),
    )
    settings: OakSettings

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        self._color_schema: ProtobufSchema = (compressed_image("jpeg")
                                              if s.color_format == "MJPEG"
                                              else raw_image("bgr8"))
        self._depth_schema = raw_image()
        self._calib_schema = camera_calibration()
        self._dai: Any = None
        self._device: Any = None
        self._pipeline: Any = None
        self._queues: dict[str, Any] = {}
        self._calibration: dict[str, Any] | None = None
        self._raw_calibration: bytes | None = None
        self._clock_offset_ns = 0
        self._calib_due = False
        self._calib_seq = 0
        self._last_frame_ns = 0
        self.device_id: str | None = None
        self.platform: str | None = None

    @classmethod
    def validate_settings(cls, settings: Mapping[str, Any], *, device: str) -> Any:
        """Validate the settings, with depthai's rules across settings.

        Raises
        ------
        SettingsError
            Naming the setting, what was found and what depthai accepts.
        """
        s: OakSettings = super().validate_settings(settings, device=device)
        if s.subpixel and s.extended_disparity:
            raise SettingsError(device, "subpixel and extended_disparity cannot both be on "
                                "(depthai refuses the combination)", setting="settings.subpixel",
                                fix="Turn one of them off")
        return s

    # -- description ---------------------------------------------------------------------------

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        frame = f"{self.name}/color"
        specs = [StreamSpec("color", self._color_schema, s.fps, {"data": s.color_format},
                            frame_id=frame,
                            description=f"{s.color_width}x{s.color_height} {s.color_format}")]
        if s.depth:
            specs.append(StreamSpec("depth", self._depth_schema, s.fps, {"data": "mm"},
                                    frame_id=frame,
                                    description="stereo depth aligned to colour, 16UC1 mm"))
        for image in ("color", "depth") if s.depth else ("color",):
            specs.append(StreamSpec(f"timestamps/{image}", FRAME_TIME, None,
                                    {"device_ns": "ns", "host_synced_ns": "ns"},
                                    description=f"device and host-synced time of each {image} "
                                    "frame"))
        specs.append(StreamSpec("calibration", self._calib_schema, None, {"K": "px"},
                                frame_id=frame, description="colour intrinsics at start"))
        return specs

    @classmethod
    def available(cls) -> tuple[bool, str]:
        """Whether depthai imports here."""
        try:
            dai = importlib.import_module("depthai")
        except Exception as err:
            return False, f"depthai is not importable ({err}); pip install 'depthai>=3'"
        return True, f"depthai {getattr(dai, '__version__', '')}".strip()

    def clock_resolution_ns(self) -> int:
        """depthai's timestamps reach Python as ``timedelta``: whole microseconds."""
        return 1000

    def calibration_files(self) -> Mapping[str, bytes]:
        """The device's calibration (``eepromToJson``), attached to the session file."""
        return {"calibration.json": self._raw_calibration} if self._raw_calibration else {}

    # -- opening -------------------------------------------------------------------------------

    def _target(self) -> tuple[str | None, str | None]:
        """(device id, IP address) from the URL; both None for the first OAK found."""
        try:
            parsed = parse_url(self.url)
        except TransportURLError as err:
            raise DeviceNotFoundError(self.name, f"{self.url} is not an OAK URL ({err})",
                                      setting="url", fix="Give usb://03e7:2485[?serial=MXID] "
                                      "or tcp://IP:11491; `touchrig devices` lists cameras") \
                from err
        if parsed.scheme == "usb":
            extra = sorted(set(parsed.options) - {"serial"})
            if extra:
                raise DeviceNotFoundError(
                    self.name, f"option(s) {', '.join(extra)} in {self.url} mean nothing to an "
                    "OAK", setting="url", fix="Only ?serial=<device id> selects an OAK")
            return parsed.one("serial"), None
        if parsed.scheme == "tcp":
            return None, parsed.target.rpartition(":")[0].strip("[]") or parsed.target
        raise DeviceNotFoundError(
            self.name, f"{self.url} is not an OAK URL (a {parsed.scheme} port)", setting="url",
            fix="An OAK is usb://03e7:2485, optionally ?serial=<device id>, or tcp://IP:11491 "
            "for PoE; `touchrig devices` lists attached cameras")

    def _find(self, dai: Any, device_id: str | None, ip: str | None) -> Any:
        """The ``DeviceInfo`` to open, or a DeviceNotFoundError that says what was seen."""
        infos = list(dai.Device.getAllAvailableDevices())
        if ip is not None:
            for info in infos:
                if getattr(info, "name", "") == ip:
                    return info
            return dai.DeviceInfo(ip)  # PoE discovery can miss it: connect by address
        if not infos:
            raise DeviceNotFoundError(
                self.name, "no OAK camera found (depthai's search over USB and the network "
                "saw none)", setting="url", fix=_FIX_NOT_FOUND)
        if device_id is None:
            return infos[0]
        for info in infos:
            if device_id in {getattr(info, "deviceId", None), getattr(info, "name", None)}:
                return info
        seen = ", ".join(str(getattr(i, "deviceId", "?")) for i in infos)
        raise DeviceNotFoundError(
            self.name, f"no OAK with device id {device_id} (found: {seen})", setting="url",
            fix="Check the id with dai.Device.getAllAvailableDevices() or `touchrig devices`")

    def _open(self) -> None:
        device_id, ip = self._target()
        dai = _import_depthai(self.name)
        self._dai = dai
        info = self._find(dai, device_id, ip)
        try:
            self._device = dai.Device(info)
        except RuntimeError as err:
            raise DeviceInitError(
                self.name, f"cannot open the OAK {getattr(info, 'deviceId', '') or ip}: {err}",
                setting="url", fix="Is another program using it? Unplug and replug it; "
                + _FIX_NOT_FOUND) from err
        dev = self._device
        with contextlib.suppress(Exception):
            self.device_id = str(dev.getDeviceId())
        with contextlib.suppress(Exception):
            self.platform = str(getattr(dev.getPlatform(), "name", dev.getPlatform()))
        try:
            calib = dev.readCalibration()
            self._calibration = self._calibration_payload(dai, calib)
            self._raw_calibration = json.dumps(calib.eepromToJson(), sort_keys=True,
                                               default=str).encode()
        except RuntimeError as err:
            raise DeviceInitError(self.name, f"cannot read the OAK's calibration: {err}",
                                  setting="url", fix="Unplug and replug the camera") from err
        log.info("%s: OAK %s (%s) open", self.name, self.device_id or "?", self.platform or "?")

    def _calibration_payload(self, dai: Any, calib: Any) -> dict[str, Any]:
        s = self.settings
        cam = dai.CameraBoardSocket.CAM_A
        k = np.asarray(calib.getCameraIntrinsics(cam, s.color_width, s.color_height),
                       dtype=float).reshape(3, 3)
        d = [float(v) for v in list(calib.getDistortionCoefficients(cam))[:8]]
        p = np.zeros((3, 4))
        p[:, :3] = k
        return {"width": s.color_width, "height": s.color_height,
                "distortion_model": "rational_polynomial", "D": d,
                "K": k.reshape(-1).tolist(), "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                "P": p.reshape(-1).tolist()}

    # -- the pipeline ----------------------------------------------------------------------

    def build_pipeline(self) -> tuple[Any, dict[str, Any]]:
        """Build (not start) the depthai pipeline on the open device.

        Returns
        -------
        pipeline, queues
            The ``dai.Pipeline`` and the host output queues by stream name.
        """
        dai, s = self._dai, self.settings
        pipeline = dai.Pipeline(self._device)
        size = (s.color_width, s.color_height)
        cam = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
        kind = dai.ImgFrame.Type.NV12 if s.color_format == "MJPEG" else dai.ImgFrame.Type.BGR888i
        color_out = cam.requestOutput(size, kind, dai.ImgResizeMode.CROP, s.fps)
        queues: dict[str, Any] = {}
        if s.color_format == "MJPEG":
            enc = pipeline.create(dai.node.VideoEncoder).build(
                color_out, frameRate=s.fps, profile=dai.VideoEncoderProperties.Profile.MJPEG,
                quality=s.mjpeg_quality)
            queues["color"] = enc.out.createOutputQueue(s.queue_size, False)
        else:
            queues["color"] = color_out.createOutputQueue(s.queue_size, False)
        if s.depth:
            mono = (s.mono_width, s.mono_height)
            left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
            right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
            stereo = pipeline.create(dai.node.StereoDepth)
            stereo.setDefaultProfilePreset(getattr(dai.node.StereoDepth.PresetMode,
                                                   s.stereo_preset))
            stereo.setLeftRightCheck(s.left_right_check)
            stereo.setSubpixel(s.subpixel)
            stereo.setExtendedDisparity(s.extended_disparity)
            left.requestOutput(mono, fps=s.fps).link(stereo.left)
            right.requestOutput(mono, fps=s.fps).link(stereo.right)
            if self._is_rvc4():
                align = pipeline.create(dai.node.ImageAlign)
                stereo.depth.link(align.input)
                color_out.link(align.inputAlignTo)
                depth_out = align.outputAligned
            else:
                color_out.link(stereo.inputAlignTo)
                depth_out = stereo.depth
            queues["depth"] = depth_out.createOutputQueue(s.queue_size, False)
        return pipeline, queues

    def _is_rvc4(self) -> bool:
        try:
            return bool(self._device.getPlatform() == self._dai.Platform.RVC4)
        except Exception:
            return False

    def _start(self) -> None:
        dai = self._dai
        try:
            self._pipeline, self._queues = self.build_pipeline()
            self._pipeline.start()
        except RuntimeError as err:
            raise DeviceInitError(
                self.name, f"the depthai pipeline did not start: {err}", setting="settings",
                fix="Check the sizes and fps against the camera's sensors, and that this OAK "
                "has stereo cameras (depth: false otherwise)") from err
        a = time.monotonic_ns()
        c = _ns(dai.Clock.now())
        b = time.monotonic_ns()
        self._clock_offset_ns = (a + b) // 2 - c
        self._calib_due = True
        self._last_frame_ns = time.monotonic_ns()

    def _stop(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        self._queues = {}
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError as err:
                log.warning("%s: stopping the pipeline: %s", self.name, err)

    def _close(self) -> None:
        self._stop()
        device, self._device = self._device, None
        if device is not None:
            with contextlib.suppress(Exception):
                device.close()

    def _reconnect(self) -> None:
        """Reopen the OAK and rebuild the pipeline after a stall or an unplug.

        Raises
        ------
        DeviceError
            While the camera is still gone; the session retries with backoff.
        """
        self._close()
        self._open()
        self._start()

    # -- reading ---------------------------------------------------------------------------

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        dai = self._dai
        queues = list(self._queues.items())
        try:
            if not any(q.has() for _, q in queues):
                dai.MessageQueue.waitAny([q for _, q in queues],
                                         dt.timedelta(seconds=max(0.0, timeout_s)))
            got = [(name, msg) for name, q in queues for msg in q.tryGetAll()]
        except RuntimeError as err:
            raise DeviceDisconnectedError(
                self.name, f"the OAK stopped delivering: {err}", setting="url",
                fix="Check the cable and power; touchrig reopens the camera") from err
        host = time.monotonic_ns()
        if not got:
            silent_s = (host - self._last_frame_ns) / 1e9
            if silent_s > self.settings.stall_timeout_s:
                raise DeviceDisconnectedError(
                    self.name, f"no frame from the OAK for {silent_s:.1f} s",
                    setting="settings.stall_timeout_s",
                    fix="Check the cable and power; touchrig reopens the camera and records "
                    "the gap")
            return ()
        self._last_frame_ns = host
        out: list[Sample] = []
        for name, msg in got:
            if msg is None:
                continue
            dev_ns = _ns(msg.getTimestampDevice())
            synced_ns = _ns(msg.getTimestamp()) + self._clock_offset_ns
            seq = int(msg.getSequenceNum())
            if self._calib_due and self._calibration is not None:
                out.append(Sample("calibration", self._calib_seq, dev_ns, host,
                                  dict(self._calibration)))
                self._calib_seq += 1
                self._calib_due = False
            if name == "color" and self.settings.color_format == "MJPEG":
                payload: Any = np.asarray(msg.getData(), dtype=np.uint8).tobytes()
            elif name == "color":
                payload = np.ascontiguousarray(msg.getCvFrame())
            else:
                payload = np.ascontiguousarray(msg.getFrame(), dtype=np.uint16)
            out.append(Sample(name, seq, dev_ns, host, payload))
            out.append(Sample(f"timestamps/{name}", seq, dev_ns, host, {
                "stream": name, "seq": seq, "device_ns": dev_ns, "host_synced_ns": synced_ns}))
        return out
