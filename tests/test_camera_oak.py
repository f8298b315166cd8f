"""The ``oak`` plugin: pipeline construction and streams against a fake depthai module, and
what the real depthai 3.12 does here, with no camera attached."""
# ruff: noqa: N803 - the fake keeps depthai's camelCase keyword names (maxSize, frameRate...)

from __future__ import annotations

import datetime as dt
import json
import sys
import time
import types
from enum import Enum
from typing import Any, ClassVar

import numpy as np
import pytest

from devices.errors import DeviceError, DeviceNotFoundError, SettingsError
from devices.oak.device import OakCamera
from tests.device_contract import DeviceContract

# -- a fake depthai -----------------------------------------------------------------------------


def _td(ns: int) -> dt.timedelta:
    return dt.timedelta(microseconds=ns // 1000)


CameraBoardSocket = Enum("CameraBoardSocket", "CAM_A CAM_B CAM_C")
Platform = Enum("Platform", "RVC2 RVC3 RVC4")
ImgResizeMode = Enum("ImgResizeMode", "CROP STRETCH LETTERBOX")
ImgType = Enum("ImgType", "NV12 BGR888i RAW16")
Profile = Enum("Profile", "H264_BASELINE MJPEG")
PresetMode = Enum("PresetMode", "DEFAULT FAST_ACCURACY FAST_DENSITY HIGH_DETAIL ROBOTICS "
                                "DENSITY ACCURACY FACE")


class _Frame:
    """An ImgFrame / EncodedFrame: data, timestamps, sequence number."""

    def __init__(self, seq: int, device_ns: int, synced_ns: int, data: Any) -> None:
        self.seq, self.device_ns, self.synced_ns, self.data = seq, device_ns, synced_ns, data

    def getSequenceNum(self) -> int:
        return self.seq

    def getTimestampDevice(self) -> dt.timedelta:
        return _td(self.device_ns)

    def getTimestamp(self) -> dt.timedelta:
        return _td(self.synced_ns)

    def getData(self) -> np.ndarray:
        return np.frombuffer(self.data, dtype=np.uint8)

    def getFrame(self) -> np.ndarray:
        return np.asarray(self.data)

    def getCvFrame(self) -> np.ndarray:
        return np.asarray(self.data)


#: What a live fake queue delivers, by output: MJPEG bytes, depth in mm, BGR colour.
_LIVE_DATA: dict[str, Any] = {
    "encoder.out": b"\xff\xd8 fake MJPEG \xff\xd9",
    "stereo.depth": np.full((720, 1280), 640, np.uint16),
    "align.outputAligned": np.full((720, 1280), 640, np.uint16),
}


def _fake_depthai(platform: str = "RVC2", devices: int = 1, live_fps: float | None = None
                  ) -> Any:
    """A depthai module stand-in; ``live_fps``: every output queue fills on its own at that
    rate (frame k at device time 5 s + k / fps), else the test pushes frames."""
    dai: Any = types.ModuleType("depthai")
    dai.__version__ = "3.12.0-fake"
    log: list[tuple[Any, ...]] = []
    dai.log = log
    dai.CameraBoardSocket, dai.Platform, dai.ImgResizeMode = CameraBoardSocket, Platform, \
        ImgResizeMode
    dai.ImgFrame = types.SimpleNamespace(Type=ImgType)
    dai.VideoEncoderProperties = types.SimpleNamespace(Profile=Profile)
    dai.Clock = types.SimpleNamespace(now=lambda: _td(time.monotonic_ns()))

    class DeviceInfo:
        def __init__(self, device_id: str = "", name: str = "") -> None:
            self.deviceId, self.name = device_id, name

    infos = [DeviceInfo(f"1844301{i}D1164412", f"1.1.{i}") for i in range(devices)]

    class Calibration:
        def getCameraIntrinsics(self, socket: Any, w: int, h: int) -> list[list[float]]:
            log.append(("intrinsics", socket.name, w, h))
            return [[1000.0 * w / 1920, 0, w / 2], [0, 1000.0 * w / 1920, h / 2], [0, 0, 1]]

        def getDistortionCoefficients(self, socket: Any) -> list[float]:
            return [0.5, -0.1, 0.001, 0.002, 0.01, 0.4, -0.05, 0.02, 0, 0, 0, 0, 0, 0]

        def eepromToJson(self) -> dict[str, Any]:
            return {"boardName": "OAK-D", "cameraData": [[0, {"width": 1920}]]}

    class Device:
        @staticmethod
        def getAllAvailableDevices() -> list[DeviceInfo]:
            log.append(("getAllAvailableDevices",))
            return list(infos)

        def __init__(self, info: DeviceInfo) -> None:
            log.append(("Device", info.deviceId))
            self.info = info
            self.closed = False

        def getDeviceId(self) -> str:
            return self.info.deviceId

        def getPlatform(self) -> Any:
            return dai.Platform[platform]

        def readCalibration(self) -> Calibration:
            return Calibration()

        def close(self) -> None:
            log.append(("close",))
            self.closed = True

    class Queue:
        def __init__(self, owner: str, size: int, blocking: bool) -> None:
            self.owner, self.size, self.blocking = owner, size, blocking
            self.items: list[Any] = []
            self.t0_ns = time.monotonic_ns()
            self.k = 0

        def _fill(self) -> None:
            if live_fps is None:
                return
            data = _LIVE_DATA.get(self.owner, np.zeros((720, 1280, 3), np.uint8))
            period_ns = round(1e9 / live_fps)
            while self.t0_ns + self.k * period_ns <= time.monotonic_ns():
                due = self.t0_ns + self.k * period_ns
                self.items.append(_Frame(self.k, 5_000_000_000 + self.k * period_ns, due, data))
                self.k += 1
            del self.items[:-self.size]

        def has(self) -> bool:
            self._fill()
            return bool(self.items)

        def tryGetAll(self) -> list[Any]:
            self._fill()
            out, self.items = self.items, []
            return out

    class MessageQueue:
        @staticmethod
        def waitAny(queues: list[Queue], timeout: dt.timedelta) -> bool:
            time.sleep(min(timeout.total_seconds(), 0.01))
            return any(q.has() for q in queues)

    class Output:
        def __init__(self, name: str) -> None:
            self.name = name
            self.queue: Queue | None = None

        def link(self, target: Input) -> None:
            log.append(("link", self.name, target.name))

        def createOutputQueue(self, maxSize: int = 16, blocking: bool = False) -> Queue:
            self.queue = Queue(self.name, maxSize, blocking)
            log.append(("queue", self.name, maxSize, blocking))
            return self.queue

    class Input:
        def __init__(self, name: str) -> None:
            self.name = name

    class Camera:
        def build(self, socket: Any) -> Camera:
            self.socket = socket.name
            return self

        def requestOutput(self, size: tuple[int, int], type: Any = None,
                          resizeMode: Any = None, fps: float | None = None) -> Output:
            log.append(("requestOutput", self.socket, tuple(size),
                        type.name if type else None, fps))
            return Output(f"{self.socket}.out{tuple(size)}")

    class StereoDepth:
        PresetMode = PresetMode

        def __init__(self) -> None:
            self.left, self.right = Input("stereo.left"), Input("stereo.right")
            self.inputAlignTo = Input("stereo.inputAlignTo")
            self.depth = Output("stereo.depth")

        def setDefaultProfilePreset(self, mode: Any) -> None:
            log.append(("preset", mode.name))

        def setLeftRightCheck(self, on: bool) -> None:
            log.append(("lr_check", on))

        def setSubpixel(self, on: bool) -> None:
            log.append(("subpixel", on))

        def setExtendedDisparity(self, on: bool) -> None:
            log.append(("extended", on))

    class VideoEncoder:
        def build(self, input: Output, frameRate: float = 30.0, profile: Any = None,
                  quality: int = 80) -> VideoEncoder:
            log.append(("encoder", input.name, frameRate, profile.name, quality))
            self.out = Output("encoder.out")
            return self

    class ImageAlign:
        def __init__(self) -> None:
            self.input, self.inputAlignTo = Input("align.input"), Input("align.inputAlignTo")
            self.outputAligned = Output("align.outputAligned")

    class Pipeline:
        def __init__(self, device: Device) -> None:
            log.append(("Pipeline", device.info.deviceId))
            self.device = device
            self.nodes: list[Any] = []
            dai.last_pipeline = self

        def create(self, cls: type) -> Any:
            node = cls()
            self.nodes.append(node)
            return node

        def start(self) -> None:
            log.append(("start",))

        def stop(self) -> None:
            log.append(("stop",))

        def queues(self) -> dict[str, Queue]:
            found: dict[str, Queue] = {}
            for n in self.nodes:
                for attr in ("out", "depth", "outputAligned"):
                    out = getattr(n, attr, None)
                    if isinstance(out, Output) and out.queue is not None:
                        found[out.name] = out.queue
            return found

    dai.DeviceInfo = lambda ip: DeviceInfo("", ip)
    dai.Device, dai.Pipeline, dai.MessageQueue = Device, Pipeline, MessageQueue
    dai.node = types.SimpleNamespace(Camera=Camera, StereoDepth=StereoDepth,
                                     VideoEncoder=VideoEncoder, ImageAlign=ImageAlign)
    return dai


# -- tests --------------------------------------------------------------------------------------


class TestOakContract(DeviceContract):
    """The shared contract on the fake depthai (no emulator, no camera): frames appear in the
    fake's queues at 15 fps, so this checks the driver's side of depthai, not an OAK."""

    PLUGIN = "oak"
    URL = "usb://03e7:2485"
    SETTINGS: ClassVar[dict[str, Any]] = {"fps": 15}
    RATE_TOLERANCE = 0.3

    @pytest.fixture(autouse=True)
    def _fake(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setitem(sys.modules, "depthai", _fake_depthai("RVC2", live_fps=15))


def test_pipeline_colour_mjpeg_and_depth_aligned_to_it(monkeypatch: pytest.MonkeyPatch) -> None:
    dai = _fake_depthai("RVC2")
    monkeypatch.setitem(sys.modules, "depthai", dai)
    cam = OakCamera("oak", None, {"fps": 25, "mjpeg_quality": 85, "stereo_preset": "ROBOTICS"})
    cam.open()
    cam.start()
    log = dai.log
    assert ("requestOutput", "CAM_A", (1280, 720), "NV12", 25.0) in log
    assert ("encoder", "CAM_A.out(1280, 720)", 25.0, "MJPEG", 85) in log
    assert ("requestOutput", "CAM_B", (640, 400), None, 25.0) in log
    assert ("requestOutput", "CAM_C", (640, 400), None, 25.0) in log
    assert ("link", "CAM_B.out(640, 400)", "stereo.left") in log
    assert ("link", "CAM_C.out(640, 400)", "stereo.right") in log
    assert ("link", "CAM_A.out(1280, 720)", "stereo.inputAlignTo") in log  # RVC2 alignment
    assert ("preset", "ROBOTICS") in log and ("lr_check", True) in log
    assert ("queue", "encoder.out", 8, False) in log and ("queue", "stereo.depth", 8, False) in log
    assert log.index(("start",)) > max(i for i, e in enumerate(log) if e[0] == "queue")
    assert ("intrinsics", "CAM_A", 1280, 720) in log
    assert json.loads(cam.calibration_files()["calibration.json"])["boardName"] == "OAK-D"
    cam.close()
    assert ("stop",) in log and ("close",) in log


def test_rvc4_aligns_with_an_image_align_node(monkeypatch: pytest.MonkeyPatch) -> None:
    dai = _fake_depthai("RVC4")
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with OakCamera("oak", None, {"color_format": "BGR"}) as cam:
        cam.start()
    log = dai.log
    assert ("requestOutput", "CAM_A", (1280, 720), "BGR888i", 30.0) in log
    assert not any(e[0] == "encoder" for e in log)
    assert ("link", "stereo.depth", "align.input") in log
    assert ("link", "CAM_A.out(1280, 720)", "align.inputAlignTo") in log
    assert ("queue", "align.outputAligned", 8, False) in log


def test_streams_carry_device_and_host_synced_time(monkeypatch: pytest.MonkeyPatch) -> None:
    dai = _fake_depthai("RVC2", devices=2)
    monkeypatch.setitem(sys.modules, "depthai", dai)
    cam = OakCamera("oak", "usb://03e7:2485?serial=18443011D1164412", {})
    cam.open()
    assert cam.device_id == "18443011D1164412"  # the second camera, by its id
    cam.start()
    queues = dai.last_pipeline.queues()
    now = time.monotonic_ns()
    jpeg = b"\xff\xd8 on-device MJPEG \xff\xd9"
    depth = np.full((720, 1280), 640, np.uint16)
    queues["encoder.out"].items += [_Frame(7, 5_000_000_000, now - 40_000_000, jpeg),
                                    _Frame(9, 5_066_667_000, now - 7_000_000, jpeg)]
    queues["stereo.depth"].items += [_Frame(7, 5_000_100_000, now - 39_000_000, depth)]
    got = []
    while (s := cam.read(0.05)) is not None:
        got.append(s)
    by: dict[str, list[Any]] = {}
    for s in got:
        by.setdefault(s.stream, []).append(s)
    calib = by["calibration"][0].payload
    assert calib["width"] == 1280 and calib["K"][0] == pytest.approx(1000 * 1280 / 1920)
    assert calib["D"] == [0.5, -0.1, 0.001, 0.002, 0.01, 0.4, -0.05, 0.02]
    assert [s.payload for s in by["color"]] == [jpeg, jpeg], "MJPEG as delivered"
    assert [s.seq for s in by["color"]] == [7, 9], "the device's sequence numbers"
    assert [s.device_time_ns for s in by["color"]] == [5_000_000_000, 5_066_667_000]
    assert by["depth"][0].payload.dtype == np.uint16 and by["depth"][0].seq == 7
    times = by["timestamps/color"]
    assert [t.seq for t in times] == [7, 9]
    assert abs(times[0].payload["host_synced_ns"] - (now - 40_000_000)) < 1_000_000
    assert times[0].payload["device_ns"] == 5_000_000_000
    assert by["timestamps/depth"][0].payload["host_synced_ns"] < now
    for s in got:
        assert abs(s.host_time_ns - time.monotonic_ns()) < 5e9
    cam.close()


def test_stall_and_url_errors_name_the_device(monkeypatch: pytest.MonkeyPatch) -> None:
    dai = _fake_depthai()
    monkeypatch.setitem(sys.modules, "depthai", dai)
    from devices.errors import DeviceDisconnectedError

    with OakCamera("oak", None, {"stall_timeout_s": 0.1}) as cam:
        cam.start()
        with pytest.raises(DeviceDisconnectedError, match=r"'oak'.*stall_timeout_s"):
            for _ in range(10):
                cam.read(0.05)
    with pytest.raises(DeviceNotFoundError, match=r"no OAK with device id X.*found: 1844"):
        OakCamera("oak", "usb://03e7:2485?serial=X", {}).open()
    with pytest.raises(DeviceNotFoundError, match="touchrig devices"):
        OakCamera("oak", "/dev/ttyUSB0", {}).open()
    with pytest.raises(SettingsError, match=r"settings\.subpixel"):
        OakCamera("oak", None, {"subpixel": True, "extended_disparity": True})
    cam = OakCamera("oak", "tcp://192.168.1.44:11491", {})
    cam.open()
    assert ("Device", "") in dai.log
    cam.close()


def test_no_device_attached_is_a_clear_error_with_the_real_depthai() -> None:
    """depthai 3.12 with no camera: ``getAllAvailableDevices()`` returns [] in about half a
    second (while ``dai.Pipeline()`` would search for 11 s and raise RuntimeError 'No
    available devices'); the plugin checks first and says what to do."""
    import depthai

    if depthai.Device.getAllAvailableDevices():
        pytest.skip("an OAK is attached to this machine")
    cam = OakCamera("oak", None, {})
    t0 = time.monotonic()
    with pytest.raises(DeviceNotFoundError) as info:
        cam.open()
    assert time.monotonic() - t0 < 5
    msg = str(info.value)
    assert "'oak'" in msg and "no OAK camera found" in msg and "udev" in msg
    assert "touchrig devices" in msg and "(setting: url)" in msg
    assert cam.state == "closed"
    ok, why = OakCamera.available()
    assert ok and "depthai 3" in why


def test_describe_needs_no_device() -> None:
    cam = OakCamera("oak", None, {"depth": False})
    assert [s.name for s in cam.describe()] == ["color", "timestamps/color", "calibration"]
    with pytest.raises(DeviceError, match="read\\(\\) while closed"):
        cam.read(0.01)
