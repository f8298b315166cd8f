"""The ``azure-kinect`` plugin: a live Azure Kinect DK (or Orbbec Femto) through pyk4a.

Install
-------
``pip install 'touchrig[kinect]'`` installs pyk4a (>= 1.5), which needs the Azure Kinect Sensor
SDK (``libk4a`` 1.4, with the depth engine) on the machine: on Windows the SDK installer, on
Ubuntu the ``libk4a1.4`` and ``libk4a1.4-dev`` packages from Microsoft's repository plus the udev
rule ``99-k4a.rules`` so that a normal user can open the camera. Without pyk4a, using a real
camera raises :class:`~devices.errors.DeviceNotAvailableError` saying so; the module itself
imports without it, and ``sim://azure-kinect`` needs none of it.

**Orbbec Femto Bolt / Femto Mega** cameras work through Orbbec's K4A wrapper
(``orbbec/OrbbecSDK-K4A-Wrapper``), a re-implementation of ``k4a.h`` on the Orbbec SDK: build or
install its ``libk4a`` in place of Microsoft's (put its libraries first on ``LD_LIBRARY_PATH``
or next to pyk4a's extension on Windows) and this plugin and pyk4a run unchanged. Its
calibration JSON and transformed depth may differ from Microsoft's (the wrapper's issue #61);
the raw JSON is attached to the session as the camera gave it, so processing can tell.

URLs
----
``usb://045e:097c``
    The first Azure Kinect attached (045e:097c is its depth camera; the default).
``usb://045e:097c?serial=000123456789``
    The camera with that serial number (printed under the camera, and by ``touchrig devices``
    when pyk4a is installed). Orbbec's wrapper enumerates its cameras the same way; any
    ``usb://VID:PID`` is accepted and only ``serial`` selects.
``sim://azure-kinect?seed=1&...``
    The camera emulator (:mod:`devices.kinect.emulator`): the virtual scene rendered with a
    real camera's calibration, behind the same pyk4a calls.

Streams
-------
``color``
    ``foxglove.CompressedImage`` (format ``jpeg``): the camera's MJPEG bytes as delivered, not
    decoded or re-encoded; with ``color_format: BGRA32`` a ``foxglove.RawImage`` ``bgra8``
    decoded by the SDK on the host. Frame ``<name>/color``.
``depth``
    ``foxglove.RawImage`` ``16UC1``, mm, 0 where invalid; in the depth camera's geometry (not
    registered to colour). Frame ``<name>/depth``.
``ir`` (``ir: true``, or ``depth_mode: PASSIVE_IR``)
    ``foxglove.RawImage`` ``16UC1`` active or passive IR brightness, frame ``<name>/depth``.
``calibration``
    ``foxglove.CameraCalibration``, one message per camera (frame ids as above, distortion
    model ``rational_polynomial``: the SDK's Brown-Conrady parameters in OpenCV's order) when
    the cameras start. The raw calibration JSON (``k4a_device_get_raw_calibration``, with the
    depth-to-colour extrinsics and the IMU) is attached to the session as
    ``<name>/calibration.json`` (:meth:`AzureKinect.calibration_files`).

Time
----
Each image keeps both of its timestamps: the **device timestamp** (µs, the middle of the
exposure on the camera's clock, which starts at 0 when the cameras start) becomes
``device_time_ns`` (MCAP ``publish_time``), and the SDK's **host timestamp** (ns, taken when the
image was received; pyk4a gives it on ``time.perf_counter_ns()``'s clock, which the driver
maps to ``time.monotonic_ns()``) becomes ``host_time_ns`` (MCAP ``log_time``). The SDK has no
frame counter: the sequence number is the frame index computed from the device timestamp
(``round((t - t_first) * fps)``), so a frame the camera exposed but the host never got is a
gap in ``sequence`` and is counted as a drop. A restart of the cameras continues the
numbering without a gap (no frame was exposed) and starts a new clock segment.

Sync
----
``wired_sync_mode`` STANDALONE, MASTER (needs a cable in Sync Out) or SUBORDINATE (needs one in
Sync In; start subordinates before the master), ``subordinate_delay_off_master_us`` (stagger
subordinates by 160 µs each so that their lasers do not interfere) and
``depth_delay_off_color_us`` are handed to the SDK unchanged. The jacks are checked before
starting, so a missing cable is an error naming the setting rather than a silent camera.

A camera that stops delivering
------------------------------
When no capture arrives for ``stall_timeout_s`` the driver raises
:class:`~devices.errors.DeviceDisconnectedError`. The session records a ``device_disconnected``
event, keeps the other devices recording and calls :meth:`AzureKinect.reconnect`, which
restarts the cameras and waits for a capture; when one comes, a ``device_reconnected`` event
with ``gap_s`` follows. In the file the gap is: no messages on the camera's topics between the
two events, the two events on ``/session/events``, a new segment of the camera's clock fit on
``/clock/<name>``, and ``reconnects`` in the session summary. A shorter outage (frames resume
within ``stall_timeout_s``) shows as a ``sequence`` gap, counted in ``dropped``.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from devices import timebase
from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceNotAvailableError,
    DeviceNotFoundError,
    DeviceTimeoutError,
    SettingsError,
    TransportURLError,
)
from devices.schemas import (
    ProtobufSchema,
    camera_calibration,
    compressed_image,
    protobuf_schema,
    raw_image,
)
from devices.transport import parse_url

log = logging.getLogger(__name__)

__all__ = ["AzureKinect", "AzureKinectSettings", "calibration_schema"]

#: USB ids of the Azure Kinect DK's parts (``touchrig devices`` matches them).
USB_IDS = ((0x045E, 0x097C, "Azure Kinect DK depth camera"),
           (0x045E, 0x097D, "Azure Kinect DK colour camera"),
           (0x045E, 0x097A, "Azure Kinect DK hub"))
_INSTALL = ("Install pyk4a with `pip install 'touchrig[kinect]'` and the Azure Kinect Sensor "
            "SDK 1.4 (Windows installer; on Ubuntu libk4a1.4 from Microsoft's repository and the "
            "99-k4a.rules udev rule), or Orbbec's K4A wrapper for a Femto camera. "
            "sim://azure-kinect runs without them")
_FRAME_HZ = {5: "FPS_5", 15: "FPS_15", 30: "FPS_30"}


class AzureKinectSettings(DeviceSettings):
    """Settings of ``azure-kinect`` (the SDK's ``k4a_device_configuration_t``)."""

    #: Colour resolution (``OFF`` turns the colour camera off).
    color_resolution: Literal["OFF", "720P", "1080P", "1440P", "1536P", "2160P", "3072P"] = \
        "720P"
    #: ``MJPG`` (the camera's own JPEG, written as delivered) or ``BGRA32`` (decoded by the
    #: SDK on the host, written raw: about 110 MB/s at 720p and 30 fps).
    color_format: Literal["MJPG", "BGRA32"] = "MJPG"
    #: Depth mode (``OFF``; ``PASSIVE_IR`` gives IR only).
    depth_mode: Literal["OFF", "NFOV_2X2BINNED", "NFOV_UNBINNED", "WFOV_2X2BINNED",
                        "WFOV_UNBINNED", "PASSIVE_IR"] = "NFOV_UNBINNED"
    #: Frame rate, Hz (WFOV unbinned and 3072p: 15 at most).
    fps: Literal[5, 15, 30] = 30
    #: Also publish the IR image of each depth frame.
    ir: bool = False
    #: Only deliver captures with both images (needs both cameras on).
    synchronized_images_only: bool = True
    #: Depth exposure relative to colour, µs (within one frame period).
    depth_delay_off_color_us: int = Field(0, ge=-200_000, le=200_000)
    #: ``STANDALONE``, ``MASTER`` or ``SUBORDINATE`` (multi-camera rigs on the sync jacks).
    wired_sync_mode: Literal["STANDALONE", "MASTER", "SUBORDINATE"] = "STANDALONE"
    #: Delay of a subordinate's exposure after the master's, µs (subordinate only).
    subordinate_delay_off_master_us: int = Field(0, ge=0, le=200_000)
    #: Turn off the white streaming LED on the front.
    disable_streaming_indicator: bool = False
    #: No capture for this long is a stalled camera: reported, then restarted, s.
    stall_timeout_s: float = Field(2.0, gt=0, le=60)


def calibration_schema() -> ProtobufSchema:
    """``foxglove.CameraCalibration`` whose messages carry their own ``frame_id``.

    The payload is :func:`devices.schemas.camera_calibration`'s plus ``frame_id``, so that
    one ``calibration`` stream describes both cameras.
    """
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    base = camera_calibration()

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        return base.build(p, ts, str(p.get("frame_id") or frame_id))

    return protobuf_schema(CameraCalibration, build)


def _import_pyk4a(device: str) -> Any:
    """The pyk4a module, or a DeviceNotAvailableError that says how to install it."""
    try:
        return importlib.import_module("pyk4a")
    except ImportError as err:
        raise DeviceNotAvailableError(
            device, f"pyk4a (the Azure Kinect SDK's Python binding) is not usable here: {err}",
            setting="plugin", fix=_INSTALL) from err


class _StreamState:
    """Sequence numbering of one image stream from its device timestamps."""

    __slots__ = ("base", "first_us", "last", "next")

    def __init__(self) -> None:
        self.first_us: int | None = None
        self.base = 0
        self.last = -1
        self.next = 0


class AzureKinect(Device):
    """Azure Kinect DK (and Orbbec Femto through Orbbec's K4A wrapper) via pyk4a.

    See the module docstring for installation, URLs, streams, timestamps and sync.
    """

    plugin: ClassVar[str] = "azure-kinect"
    Settings: ClassVar[type[DeviceSettings]] = AzureKinectSettings
    emulator: ClassVar[str | None] = "devices.kinect.emulator:KinectEmulator"
    default_url: ClassVar[str | None] = "usb://045e:097c"
    needs_transport: ClassVar[bool] = False
    usb_ids: ClassVar[tuple[tuple[int, int, str], ...]] = USB_IDS
    settings: AzureKinectSettings

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        self._color_schema: ProtobufSchema = (compressed_image("jpeg") if s.color_format == "MJPG"
                                              else raw_image("bgra8"))
        self._image_schema = raw_image()
        self._calib_schema = calibration_schema()
        self._k4a: Any = None
        self._cam: Any = None
        self._emulator: Any = None
        self._raw_calibration: str | None = None
        self._calibration: list[dict[str, Any]] = []
        self._streams: dict[str, _StreamState] = {}
        self._calib_seq = 0
        self._calib_due = False
        self._perf_offset_ns = 0
        self._last_capture_ns = 0
        self._host_clock_ok = True
        self.serial: str | None = None

    # -- settings ------------------------------------------------------------------------------

    @classmethod
    def validate_settings(cls, settings: Mapping[str, Any], *, device: str) -> Any:
        """Validate the settings, with the SDK's own rules across settings.

        Raises
        ------
        SettingsError
            Naming the setting, what was found and what the SDK accepts.
        """
        s: AzureKinectSettings = super().validate_settings(settings, device=device)
        period_us = 1e6 / s.fps

        def bad(setting: str, problem: str, fix: str) -> SettingsError:
            return SettingsError(device, problem, setting=f"settings.{setting}", fix=fix)

        if s.color_resolution == "OFF" and s.depth_mode == "OFF":
            raise bad("depth_mode", "both cameras are off (depth_mode and color_resolution "
                      "OFF)", "Turn on at least one camera")
        if s.fps == 30 and (s.depth_mode == "WFOV_UNBINNED" or s.color_resolution == "3072P"):
            raise bad("fps", f"30 fps is not available with depth_mode {s.depth_mode} and "
                      f"color_resolution {s.color_resolution}",
                      "Use fps: 15, or WFOV_2X2BINNED / a lower colour resolution")
        if s.synchronized_images_only and "OFF" in (s.color_resolution, s.depth_mode):
            raise bad("synchronized_images_only", "synchronized_images_only needs both cameras "
                      "on", "Set synchronized_images_only: false when a camera is off")
        if s.synchronized_images_only and s.depth_mode == "PASSIVE_IR":
            raise bad("synchronized_images_only", "PASSIVE_IR has no depth image to pair with "
                      "colour", "Set synchronized_images_only: false")
        if abs(s.depth_delay_off_color_us) >= period_us:
            raise bad("depth_delay_off_color_us", f"{s.depth_delay_off_color_us} µs is not "
                      f"within one frame period ({period_us:.0f} µs at {s.fps} fps)",
                      "Give a delay smaller than the frame period")
        if s.subordinate_delay_off_master_us and s.wired_sync_mode != "SUBORDINATE":
            raise bad("subordinate_delay_off_master_us", "a subordinate delay is only valid in "
                      f"SUBORDINATE mode (wired_sync_mode is {s.wired_sync_mode})",
                      "Set it to 0, or wired_sync_mode: SUBORDINATE")
        if s.subordinate_delay_off_master_us >= period_us:
            raise bad("subordinate_delay_off_master_us", f"{s.subordinate_delay_off_master_us} "
                      f"µs is not within one frame period ({period_us:.0f} µs)",
                      "Stagger subordinates by 160 µs each")
        if s.ir and s.depth_mode == "OFF":
            raise bad("ir", "the IR image comes with depth, and depth_mode is OFF",
                      "Choose a depth mode, or ir: false")
        return s

    @classmethod
    def available(cls) -> tuple[bool, str]:
        """Whether pyk4a (and the SDK under it) imports here."""
        try:
            module = importlib.import_module("pyk4a")
        except Exception as err:
            return False, f"pyk4a is not usable ({err}). {_INSTALL}"
        return True, f"pyk4a {getattr(module, '__version__', '')}".strip()

    # -- description ---------------------------------------------------------------------------

    def _has_ir(self) -> bool:
        s = self.settings
        return s.depth_mode == "PASSIVE_IR" or (s.ir and s.depth_mode != "OFF")

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        specs = []
        if s.color_resolution != "OFF":
            specs.append(StreamSpec(
                "color", self._color_schema, float(s.fps), {"data": s.color_format},
                frame_id=f"{self.name}/color",
                description=f"{s.color_resolution} {s.color_format} colour, as delivered"))
        if s.depth_mode not in {"OFF", "PASSIVE_IR"}:
            specs.append(StreamSpec("depth", self._image_schema, float(s.fps), {"data": "mm"},
                                    frame_id=f"{self.name}/depth",
                                    description=f"{s.depth_mode} depth, 16UC1 mm, 0 invalid"))
        if self._has_ir():
            specs.append(StreamSpec("ir", self._image_schema, float(s.fps),
                                    {"data": "counts"}, frame_id=f"{self.name}/depth",
                                    description="IR brightness, 16UC1"))
        specs.append(StreamSpec("calibration", self._calib_schema, None,
                                {"K": "px", "P": "px"}, frame_id=f"{self.name}/depth",
                                description="intrinsics of each camera at start"))
        return specs

    def clock_resolution_ns(self) -> int:
        """Device timestamps are whole microseconds."""
        return 1000

    def calibration_files(self) -> Mapping[str, bytes]:
        """The camera's raw calibration JSON, attached to the session file."""
        if self._raw_calibration is None:
            return {}
        return {"calibration.json": self._raw_calibration.encode()}

    # -- opening -------------------------------------------------------------------------------

    def _target(self) -> tuple[str, str | None, dict[str, str]]:
        """(``sim`` or ``usb``, serial, sim options) from the URL."""
        try:
            parsed = parse_url(self.url)
        except TransportURLError as err:
            raise DeviceNotFoundError(
                self.name, f"{self.url} is not a camera URL ({err})", setting="url",
                fix="Give usb://045e:097c, usb://045e:097c?serial=... or sim://azure-kinect; "
                "`touchrig devices` lists attached cameras") from err
        if parsed.scheme == "sim":
            if parsed.target != self.plugin:
                raise DeviceNotFoundError(
                    self.name, f"{self.url} names the emulator of '{parsed.target}'",
                    setting="url", fix="Give sim://azure-kinect")
            return "sim", None, {k: v[-1] for k, v in parsed.options.items()}
        if parsed.scheme == "usb":
            extra = sorted(set(parsed.options) - {"serial"})
            if extra:
                raise DeviceNotFoundError(
                    self.name, f"option(s) {', '.join(extra)} in {self.url} mean nothing to a "
                    "camera", setting="url", fix="Only ?serial=... selects an Azure Kinect")
            return "usb", parsed.one("serial"), {}
        raise DeviceNotFoundError(
            self.name, f"{self.url} is not an Azure Kinect URL (a {parsed.scheme} port)",
            setting="url", fix="An Azure Kinect is usb://045e:097c, optionally ?serial=..., or "
            "sim://azure-kinect for the emulator; `touchrig devices` lists attached cameras")

    def _config(self, k4a: Any) -> Any:
        s = self.settings
        return k4a.Config(
            color_resolution=getattr(k4a.ColorResolution, "OFF" if s.color_resolution == "OFF"
                                     else f"RES_{s.color_resolution}"),
            color_format=getattr(k4a.ImageFormat, f"COLOR_{s.color_format}"),
            depth_mode=getattr(k4a.DepthMode, s.depth_mode),
            camera_fps=getattr(k4a.FPS, _FRAME_HZ[s.fps]),
            synchronized_images_only=s.synchronized_images_only,
            depth_delay_off_color_usec=s.depth_delay_off_color_us,
            wired_sync_mode=getattr(k4a.WiredSyncMode, s.wired_sync_mode),
            subordinate_delay_off_master_usec=s.subordinate_delay_off_master_us,
            disable_streaming_indicator=s.disable_streaming_indicator,
        )

    def _open(self) -> None:
        kind, serial, options = self._target()
        if kind == "sim":
            from devices.kinect.emulator import KinectEmulator

            self._emulator = KinectEmulator(options, sim=self.sim, device=self.name)
            k4a = self._emulator.pyk4a()
        else:
            k4a = _import_pyk4a(self.name)
        self._k4a = k4a
        config = self._config(k4a)
        count = int(k4a.connected_device_count())
        if count <= 0:
            raise DeviceNotFoundError(
                self.name, "no Azure Kinect is attached (the SDK sees no camera)", setting="url",
                fix="Check the USB 3 cable and the camera's own power supply; on Linux install "
                "the 99-k4a.rules udev rule; `touchrig devices` lists attached USB devices")
        self._cam = self._open_camera(k4a, config, count, serial)
        cam = self._cam
        s = self.settings
        with contextlib.suppress(Exception):
            self.serial = str(cam.serial)
        jack_in, jack_out = self._jacks(cam)
        if s.wired_sync_mode == "SUBORDINATE" and jack_in is False:
            raise DeviceInitError(
                self.name, "SUBORDINATE mode but no cable in the camera's Sync In jack",
                setting="settings.wired_sync_mode",
                fix="Connect the master's Sync Out (or the previous subordinate's) to Sync In, "
                "or use wired_sync_mode: STANDALONE")
        if s.wired_sync_mode == "MASTER" and jack_out is False:
            raise DeviceInitError(
                self.name, "MASTER mode but no cable in the camera's Sync Out jack",
                setting="settings.wired_sync_mode",
                fix="Connect Sync Out to the first subordinate's Sync In, or use STANDALONE")
        try:
            self._raw_calibration = str(cam.calibration_raw)
            self._calibration = self._calibration_payloads(k4a, cam.calibration)
        except k4a.K4AException as err:
            raise DeviceInitError(self.name, f"cannot read the camera's calibration: {err}",
                                  setting="url", fix="Unplug and replug the camera") from err
        log.info("%s: Azure Kinect %s open (%s)", self.name, self.serial or "?", self.url)

    def _open_camera(self, k4a: Any, config: Any, count: int, serial: str | None) -> Any:
        """Open device ``0`` or the one whose serial is ``serial``."""
        seen = []
        for device_id in range(count if serial else 1):
            cam = k4a.PyK4A(config=config, device_id=device_id)
            try:
                cam.open()
            except k4a.K4AException as err:
                if serial:
                    seen.append(f"#{device_id}: cannot open ({err})")
                    continue
                raise DeviceInitError(
                    self.name, f"cannot open camera #{device_id}: {err}", setting="url",
                    fix="Is another program (k4aviewer, another recording) using it? Unplug "
                    "and replug the camera") from err
            if not serial:
                return cam
            got = str(getattr(cam, "serial", ""))
            if got == serial:
                return cam
            seen.append(got)
            with contextlib.suppress(Exception):
                cam.close()
        raise DeviceNotFoundError(
            self.name, f"no attached camera has serial {serial} (found: "
            f"{', '.join(seen) or 'none'})", setting="url",
            fix="Check the serial number under the camera; `touchrig devices` lists cameras")

    @staticmethod
    def _jacks(cam: Any) -> tuple[bool | None, bool | None]:
        try:
            jin, jout = cam.sync_jack_status
            return bool(jin), bool(jout)
        except Exception:  # an SDK or wrapper without jack detection
            return None, None

    def _calibration_payloads(self, k4a: Any, calib: Any) -> list[dict[str, Any]]:
        """``CameraCalibration`` payloads of the cameras that are on."""
        s = self.settings
        out = []
        cams = []
        if s.depth_mode != "OFF":
            w, h = _depth_size(s.depth_mode)
            cams.append(("depth", k4a.CalibrationType.DEPTH, w, h))
        if s.color_resolution != "OFF":
            w, h = _COLOR_SIZES[s.color_resolution]
            cams.append(("color", k4a.CalibrationType.COLOR, w, h))
        for frame, ctype, w, h in cams:
            k = np.asarray(calib.get_camera_matrix(ctype), dtype=float).reshape(3, 3)
            d = [float(v) for v in np.asarray(calib.get_distortion_coefficients(ctype))]
            p = np.zeros((3, 4))
            p[:, :3] = k
            out.append({"frame_id": f"{self.name}/{frame}", "width": w, "height": h,
                        "distortion_model": "rational_polynomial", "D": d,
                        "K": k.reshape(-1).tolist(), "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                        "P": p.reshape(-1).tolist()})
        return out

    # -- acquisition ---------------------------------------------------------------------------

    def _start(self) -> None:
        k4a, cam = self._k4a, self._cam
        self._perf_offset_ns = _perf_to_monotonic_ns()
        try:
            cam.start()
        except k4a.K4AException as err:
            raise DeviceInitError(
                self.name, f"the cameras did not start: {err}", setting="settings",
                fix="Check the settings against the SDK's modes, the USB 3 port and the power "
                "supply; in a sync chain start subordinates before the master") from err
        for st in self._streams.values():
            st.first_us = None
            st.base = st.next
        self._calib_due = True
        self._last_capture_ns = timebase.now_ns()

    def _stop(self) -> None:
        k4a, cam = self._k4a, self._cam
        if cam is None:
            return
        try:
            cam.stop()
        except k4a.K4AException as err:
            log.warning("%s: stopping the cameras: %s", self.name, err)

    def _close(self) -> None:
        cam = self._cam
        self._cam = None
        if cam is not None and getattr(cam, "opened", False):
            with contextlib.suppress(Exception):
                cam.close()
        self._emulator = None

    def reconnect(self) -> None:
        """Restart a stalled camera and wait for its first capture.

        Raises
        ------
        DeviceError
            When the camera cannot be restarted, or delivers nothing within
            ``stall_timeout_s``; the session retries with backoff.
        """
        if self._cam is None:
            raise DeviceInitError(self.name, "cannot reconnect a camera that was never opened")
        self._pending.clear()
        self._stop()
        self._start()
        self._state = "started"
        deadline = timebase.monotonic() + self.settings.stall_timeout_s
        while timebase.monotonic() < deadline:
            got = self._read_capture(min(0.2, max(0.0, deadline - timebase.monotonic())))
            if got:
                self._pending.extend(got)
                return
        self._stop()
        raise DeviceTimeoutError(
            self.name, f"the camera restarted but sent nothing within "
            f"{self.settings.stall_timeout_s:g} s", setting="settings.stall_timeout_s",
            fix="Check the USB 3 cable and the power supply; touchrig keeps retrying")

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        got = self._read_capture(timeout_s)
        if got:
            return got
        silent_s = (timebase.now_ns() - self._last_capture_ns) / 1e9
        if silent_s > self.settings.stall_timeout_s:
            raise DeviceDisconnectedError(
                self.name, f"no capture from the camera for {silent_s:.1f} s (it stopped "
                "delivering)", setting="settings.stall_timeout_s",
                fix="Check the USB 3 cable and power; touchrig restarts the cameras and "
                "records the gap")
        return ()

    def _read_capture(self, timeout_s: float) -> list[Sample]:
        k4a, cam = self._k4a, self._cam
        try:
            cap = cam.get_capture(timeout=max(0, int(timeout_s * 1000)))
        except k4a.K4ATimeoutException:
            return []
        except k4a.K4AException as err:
            raise DeviceDisconnectedError(
                self.name, f"the camera stopped delivering: {err}", setting="url",
                fix="Check the USB 3 cable and power; touchrig restarts the cameras") from err
        self._last_capture_ns = timebase.now_ns()
        return self._samples(cap)

    def _samples(self, cap: Any) -> list[Sample]:
        s = self.settings
        out: list[Sample] = []
        images: list[tuple[str, Any, int, int]] = []
        if s.color_resolution != "OFF":
            img = cap.color
            if img is not None:
                images.append(("color", img, int(cap.color_timestamp_usec),
                               int(cap.color_system_timestamp_nsec)))
        if s.depth_mode not in {"OFF", "PASSIVE_IR"}:
            img = cap.depth
            if img is not None:
                images.append(("depth", img, int(cap.depth_timestamp_usec),
                               int(cap.depth_system_timestamp_nsec)))
        if self._has_ir():
            img = cap.ir
            if img is not None:
                images.append(("ir", img, int(cap.ir_timestamp_usec),
                               int(cap.ir_system_timestamp_nsec)))
        if not images:
            return out
        if self._calib_due:
            _, _, ts_us, sys_ns = images[0]
            host = self._host_ns(sys_ns)
            for calib in self._calibration:
                out.append(Sample("calibration", self._calib_seq, ts_us * 1000, host,
                                  dict(calib)))
                self._calib_seq += 1
            self._calib_due = False
        for stream, img, ts_us, sys_ns in images:
            if stream == "color" and s.color_format == "MJPG":
                payload: Any = np.asarray(img, dtype=np.uint8).tobytes()
            else:
                payload = np.ascontiguousarray(img)
            out.append(Sample(stream, self._seq(stream, ts_us), ts_us * 1000,
                              self._host_ns(sys_ns), payload))
        return out

    def _seq(self, stream: str, ts_us: int) -> int:
        st = self._streams.get(stream)
        if st is None:
            st = self._streams[stream] = _StreamState()
        if st.first_us is None:
            st.first_us = ts_us
            st.base = st.next
        seq = st.base + round((ts_us - st.first_us) * self.settings.fps / 1e6)
        if seq <= st.last:
            seq = st.last + 1
        st.last = seq
        st.next = seq + 1
        return seq

    def _host_ns(self, system_ns: int) -> int:
        """The SDK's host timestamp on ``timebase.now_ns()``, or the arrival time."""
        now = timebase.now_ns()
        if system_ns > 0 and self._host_clock_ok:
            host = system_ns + self._perf_offset_ns
            if now - 5_000_000_000 < host <= now + 1_000_000:
                return host
            self._host_clock_ok = False
            log.warning("%s: the SDK's host timestamps are not on perf_counter's clock (off by "
                        "%.3f s); using arrival times", self.name, (host - now) / 1e9)
        return now


_COLOR_SIZES = {"720P": (1280, 720), "1080P": (1920, 1080), "1440P": (2560, 1440),
                "1536P": (2048, 1536), "2160P": (3840, 2160), "3072P": (4096, 3072)}
_DEPTH_SIZES = {"NFOV_2X2BINNED": (320, 288), "NFOV_UNBINNED": (640, 576),
                "WFOV_2X2BINNED": (512, 512), "WFOV_UNBINNED": (1024, 1024),
                "PASSIVE_IR": (1024, 1024)}


def _depth_size(mode: str) -> tuple[int, int]:
    return _DEPTH_SIZES[mode]


def _perf_to_monotonic_ns() -> int:
    """Offset (ns) from ``timebase.perf_counter_ns()`` to ``timebase.now_ns()`` (0 on Linux,
    where both read CLOCK_MONOTONIC)."""
    a = timebase.now_ns()
    p = timebase.perf_counter_ns()
    b = timebase.now_ns()
    return (a + b) // 2 - p
