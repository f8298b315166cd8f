"""The ``azure-kinect`` plugin: contract on its emulator, the emulated camera's physics and
time, the pyk4a path against a fake pyk4a module, and a stalled camera in a real session."""

from __future__ import annotations

import itertools
import json
import sys
import textwrap
import time
import types
from enum import IntEnum
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
import pytest

from devices.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceInitError,
    DeviceNotAvailableError,
    DeviceNotFoundError,
    SettingsError,
)
from devices.kinect import emulator as kemu
from devices.kinect.device import AzureKinect
from tests.device_contract import DeviceContract


class TestAzureKinectContract(DeviceContract):
    """Every check of the device contract applies to the camera and runs unchanged.

    The camera runs at 15 fps with a generous rate tolerance (50 %): the emulator renders
    depth and colour on a shared 2-core machine while other test modules run, and a rate check
    must not fail because the machine is busy. 30 fps is measured by
    ``benchmarks/bench_camera.py``.
    """

    PLUGIN = "azure-kinect"
    URL = "sim://azure-kinect?seed=1"
    SETTINGS: ClassVar[dict[str, Any]] = {"fps": 15}
    RATE_TOLERANCE = 0.5


# -- the emulated camera ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def frames() -> dict[str, Any]:
    """One emulated camera (drift 20000 ppm, for a visible drift), 45 captures.

    A count, not a time: on a loaded host the renderer falls behind and a fixed 2.5 s gave 14
    captures (seen beside two busy loops)."""
    from devices.sim.scene import TrialSpec

    emu = kemu.KinectEmulator({"seed": 5, "drift_ppm": 20000}, device="cam")
    # a tap: the hand leaves its rest over the wrist, so both markers show
    emu.scene.begin_trial(TrialSpec(1, "tap", "medium", duration_s=4.0), at=emu.scene.now())
    k4a = emu.pyk4a()
    cfg = k4a.Config(color_format=k4a.ImageFormat.COLOR_MJPG, camera_fps=k4a.FPS.FPS_30)
    cam = k4a.PyK4A(cfg)
    cam.start()
    caps = []
    guard = time.monotonic() + 60
    while len(caps) < 45 and time.monotonic() < guard:
        try:
            caps.append(cam.get_capture(200))
        except k4a.K4ATimeoutException:
            continue
    run = emu.last_run
    calib = cam.calibration
    cam.stop()
    depth_cam, color_cam = emu.cameras(cfg)
    return {"emu": emu, "caps": caps, "run": run, "calib": calib, "k4a": k4a,
            "depth_cam": depth_cam, "color_cam": color_cam, "config": cfg}


def test_intrinsics_are_the_recordings(frames: dict[str, Any]) -> None:
    k4a, calib = frames["k4a"], frames["calib"]
    kd = calib.get_camera_matrix(k4a.CalibrationType.DEPTH)
    kc = calib.get_camera_matrix(k4a.CalibrationType.COLOR)
    np.testing.assert_allclose([kd[0, 0], kd[1, 1], kd[0, 2], kd[1, 2]],
                               [504.6076, 504.7325, 332.7811, 348.8297], atol=2e-4)
    np.testing.assert_allclose([kc[0, 0], kc[1, 1], kc[0, 2], kc[1, 2]],
                               [611.7953, 611.9270, 639.3043, 365.8529], atol=2e-4)
    # the published distortion projects like the renderer's camera (OpenCV's rational model)
    dcam = frames["depth_cam"]
    pts = np.array([[30.0, -40.0, 600.0], [-150.0, 120.0, 700.0], [200.0, 180.0, 650.0]])
    uv_cv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), kd,
                                 calib.get_distortion_coefficients(k4a.CalibrationType.DEPTH))
    np.testing.assert_allclose(uv_cv.reshape(-1, 2), dcam.project(pts), atol=1e-3)


def _arm_point(scene: Any, x: float, y: float) -> np.ndarray:
    return np.array([x, y, float(scene.arm.top_z(x, y))])


def test_depth_matches_the_arm_surface(frames: dict[str, Any]) -> None:
    """A forearm pixel's depth is the camera z of the arm surface point, within the noise."""
    emu, cap = frames["emu"], frames["caps"][10]
    scene, dcam = emu.scene, frames["depth_cam"]
    clean = emu.renderer.render_frame(cap.depth_scene_time_s, dcam, colour=False)
    checked = 0
    for x, y in [(0.0, 15.0), (8.0, 30.0), (-6.0, 60.0), (0.0, 230.0), (5.0, 240.0)]:
        p_cam = scene.placement.arm_to_camera(_arm_point(scene, x, y))
        u, v = np.rint(dcam.project(p_cam)).astype(int)
        assert clean.label is not None
        if clean.label[v, u] != 1:  # under the hand right now
            continue
        patch = cap.depth[v - 1:v + 2, u - 1:u + 2].astype(float)
        patch = patch[patch > 0]
        sigma = float(kemu.depth_noise_sigma_mm(float(p_cam[2]), 1.0))
        assert len(patch) >= 6
        assert abs(np.median(patch) - p_cam[2]) <= 2.0 + 2 * sigma, (x, y)
        checked += 1
    assert checked >= 3
    assert cap.depth.dtype == np.uint16 and cap.depth.shape == (576, 640)


def _documented_sigma_mm(z_mm: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """The emulator's documented noise model, written out: (0.5 + z_m^2) / sqrt(max(cos, 1/4))
    mm (a modelling choice of the emulator, not an Azure Kinect figure)."""
    z_m = np.asarray(z_mm, dtype=float) / 1000.0
    return (0.5 + z_m ** 2) / np.sqrt(np.maximum(np.asarray(cos, dtype=float), 0.25))


def test_depth_noise_grows_with_distance_and_matches_the_model(frames: dict[str, Any]) -> None:
    z = np.array([500.0, 1000.0, 2000.0, 3860.0], dtype=np.float32)
    s = kemu.depth_noise_sigma_mm(z, np.ones(4, np.float32))
    # by hand: 0.5 + 0.25, 0.5 + 1, 0.5 + 4, 0.5 + 3.86^2 = 15.3996 mm
    np.testing.assert_allclose(s, [0.75, 1.5, 4.5, 15.3996], rtol=1e-5)
    # grazing at cos 0.3: divided by sqrt(0.3); below cos 0.25, by 0.5
    assert kemu.depth_noise_sigma_mm(z[:1], 0.3)[0] == pytest.approx(0.75 / np.sqrt(0.3),
                                                                     rel=1e-5)
    assert kemu.depth_noise_sigma_mm(z[:1], 0.1)[0] == pytest.approx(1.5, rel=1e-5)
    # the emulated residual on the cushion has that standard deviation
    emu, cap = frames["emu"], frames["caps"][5]
    clean = emu.renderer.render_frame(cap.depth_scene_time_s, frames["depth_cam"],
                                      colour=False)
    ok = (clean.label == 2) & (cap.depth > 0)
    resid = cap.depth[ok].astype(float) - clean.z_mm[ok]
    # + 1/12 mm^2: the depth is rounded to whole mm
    expect = np.sqrt(np.mean(_documented_sigma_mm(clean.z_mm[ok],
                                                   clean.cos_incidence[ok]) ** 2) + 1 / 12)
    assert abs(resid.std() / expect - 1) < 0.15
    assert abs(resid.mean()) < 0.2


def test_depth_is_invalid_at_grazing_angles_and_edges(frames: dict[str, Any]) -> None:
    emu, cap = frames["emu"], frames["caps"][8]
    clean = emu.renderer.render_frame(cap.depth_scene_time_s, frames["depth_cam"],
                                      colour=False)
    hit = clean.z_mm > 0
    grazing = hit & (clean.cos_incidence < np.cos(np.radians(80)))
    assert grazing.sum() > 50  # the flanks of the forearm and fingers
    assert np.all(cap.depth[grazing] == 0)
    z = clean.z_mm
    step = np.zeros_like(hit)
    step[:, 1:] |= np.abs(np.diff(z, axis=1)) > 20
    step[:, :-1] |= np.abs(np.diff(z, axis=1)) > 20
    edge = step & hit
    assert edge.sum() > 100  # the hand's outline over the arm and the cushion
    assert np.all(cap.depth[edge] == 0)
    near = hit & (clean.z_mm < 500)  # NFOV unbinned starts at 0.5 m
    assert near.sum() > 100 and np.all(cap.depth[near] == 0)
    facing = hit & ~step & (clean.cos_incidence > 0.5) & ~near
    assert (cap.depth[facing] > 0).mean() > 0.99


def _decode(cap: Any) -> np.ndarray:
    data = np.asarray(cap.color, dtype=np.uint8)
    assert data[:2].tobytes() == b"\xff\xd8" and data[-2:].tobytes() == b"\xff\xd9"
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
    assert bgr is not None
    return np.ascontiguousarray(bgr[..., ::-1])  # RGB


def test_mjpeg_decodes_to_the_rendered_colour(frames: dict[str, Any]) -> None:
    cap = frames["caps"][12]
    rgb = _decode(cap)
    assert rgb.shape == (720, 1280, 3)
    err = rgb.astype(float) - cap.rendered_rgb
    psnr = 10 * np.log10(255 ** 2 / np.mean(err ** 2))
    assert np.abs(err).mean() < 4 and psnr > 32
    assert 20_000 < len(cap.color) < 400_000  # a realistic MJPEG frame (bytes)


def test_markers_are_visible_in_colour(frames: dict[str, Any]) -> None:
    """Where the colour camera sees them, the paper's markers are in the decoded MJPEG."""
    emu, ccam = frames["emu"], frames["color_cam"]
    seen = {"hand": 0, "arm": 0}
    for cap in frames["caps"][::6]:
        rgb = _decode(cap).astype(int)
        centres = emu.renderer.markers(cap.scene_time_s)
        labels = emu.renderer.render_frame(cap.scene_time_s, ccam, colour=False).label
        for name, surface, (ch, others) in (("hand", 3, (2, (0, 1))), ("arm", 1, (1, (0, 2)))):
            u, v = np.rint(ccam.project(centres[name])).astype(int)
            if np.any(labels[v - 3:v + 4, u - 3:u + 4] != surface):
                continue  # hidden, or at the hand's edge (the hand over the arm marker)
            px = np.median(rgb[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3), axis=0)
            assert all(px[ch] > px[o] + 80 for o in others), (name, px)
            seen[name] += 1
    assert seen["hand"] >= 3 and seen["arm"] >= 3, seen


def test_device_timestamps_step_by_the_frame_period_with_the_drift(
        frames: dict[str, Any]) -> None:
    caps, run, emu = frames["caps"], frames["run"], frames["emu"]
    assert len(caps) > 30
    ts = np.array([c.color_timestamp_usec for c in caps], dtype=float)
    k = np.array([c.frame_index for c in caps])
    # exact multiples of the period of the device's own clock, mid-exposure
    np.testing.assert_allclose(ts - ts[0], (k - k[0]) * 1e6 / 30, atol=1.0)
    assert np.all(np.diff(ts) > 0)
    # the truth: device = (1 + drift) (t - t_start), registered with the scene
    t = np.array([c.scene_time_s for c in caps])
    np.testing.assert_allclose(ts / 1e6, 1.02 * (t - run.t_on), atol=2e-6)
    info = emu.scene.clocks["cam"]
    assert info["drift_ppm"] == 20000 and info["offset_s"] == pytest.approx(-1.02 * run.t_on)
    # seen from the host: the lower envelope of arrival against device time has that slope
    from acquire.clock import ClockModel

    model = ClockModel()
    for c in caps:
        model.add(c.color_timestamp_usec * 1000, c.color_system_timestamp_nsec)
    est = model.estimate()
    # About 40 frames over 1.5 s, each rendered in 20-30 ms on a shared machine: a 30 ms
    # spread of delivery over 1.5 s is a 2 % slope error, as large as the drift itself. So
    # the host side only shows the sign and order of a 2 % clock error (the device side is
    # checked exactly above; the clock model has its own tests in tests/test_clock.py).
    # Measured beside two busy loops: -39748 ppm for the true -20000.
    assert -80_000 < est.skew_ppm < -4_000


# -- the driver on the emulator ------------------------------------------------------------


def test_driver_streams_sequence_numbers_and_calibration() -> None:
    dev = AzureKinect("kinect", "sim://azure-kinect?seed=2&drop_prob=0.2", {"fps": 15})
    with dev:
        dev.start()
        files = dev.calibration_files()
        got: list[Any] = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            s = dev.read(0.1)
            if s is not None:
                got.append(s)
    raw = json.loads(files["calibration.json"])
    assert raw["CalibrationInformation"]["Metadata"]["SerialId"] == "001514394512"
    calib = [s.payload for s in got if s.stream == "calibration"]
    assert [c["frame_id"] for c in calib] == ["kinect/depth", "kinect/color"]
    assert (calib[0]["width"], calib[0]["height"]) == (640, 576)
    assert calib[1]["K"][0] == pytest.approx(611.7953, abs=1e-3)
    color = [s for s in got if s.stream == "color"]
    depth = [s for s in got if s.stream == "depth"]
    assert len(color) > 10 and len(depth) > 10
    assert isinstance(color[0].payload, bytes) and color[0].payload[:2] == b"\xff\xd8"
    # dropped frames are sequence gaps: seq is the frame index of the device timestamp
    seqs = [s.seq for s in color]
    assert seqs == sorted(seqs) and max(np.diff(seqs)) > 1
    for a, b in itertools.pairwise(color):
        dt_frames = (b.device_time_ns - a.device_time_ns) / (1e9 / 15)
        assert abs(dt_frames - (b.seq - a.seq)) < 1e-3
    for s in color:
        assert abs(s.host_time_ns - time.monotonic_ns()) < 10e9


def test_settings_follow_the_sdks_rules() -> None:
    with pytest.raises(SettingsError, match=r"settings\.fps.*15"):
        AzureKinect("k", "sim://azure-kinect", {"depth_mode": "WFOV_UNBINNED", "fps": 30})
    with pytest.raises(SettingsError, match="synchronized_images_only"):
        AzureKinect("k", "sim://azure-kinect", {"color_resolution": "OFF"})
    with pytest.raises(SettingsError, match="subordinate_delay_off_master_us"):
        AzureKinect("k", "sim://azure-kinect", {"subordinate_delay_off_master_us": 160})
    with pytest.raises(SettingsError, match="depth_delay_off_color_us"):
        AzureKinect("k", "sim://azure-kinect", {"fps": 30, "depth_delay_off_color_us": 40000})
    dev = AzureKinect("k", "sim://azure-kinect", {"color_resolution": "OFF",
                                                   "synchronized_images_only": False,
                                                   "ir": True})
    assert [s.name for s in dev.describe()] == ["depth", "ir", "calibration"]


def test_subordinate_needs_a_cable_in_sync_in() -> None:
    dev = AzureKinect("k", "sim://azure-kinect?seed=1",
                      {"wired_sync_mode": "SUBORDINATE", "subordinate_delay_off_master_us": 160})
    with pytest.raises(DeviceInitError, match=r"Sync In.*wired_sync_mode"):
        dev.open()
    assert dev.state == "closed"
    dev = AzureKinect("k", "sim://azure-kinect?seed=1&cameras=0")
    with pytest.raises(DeviceNotFoundError, match="no Azure Kinect is attached"):
        dev.open()


# -- the pyk4a path, against a fake pyk4a module ----------------------------------------------


class ColorResolution(IntEnum):
    OFF, RES_720P, RES_1080P, RES_1440P, RES_1536P, RES_2160P, RES_3072P = range(7)


class ImageFormat(IntEnum):
    COLOR_MJPG, COLOR_NV12, COLOR_YUY2, COLOR_BGRA32 = range(4)


class DepthMode(IntEnum):
    OFF, NFOV_2X2BINNED, NFOV_UNBINNED, WFOV_2X2BINNED, WFOV_UNBINNED, PASSIVE_IR = range(6)


class FPS(IntEnum):
    FPS_5, FPS_15, FPS_30 = range(3)


class WiredSyncMode(IntEnum):
    STANDALONE, MASTER, SUBORDINATE = range(3)


class CalibrationType(IntEnum):
    DEPTH, COLOR, GYRO, ACCEL = range(4)


def _fake_pyk4a(cameras: list[dict[str, Any]]) -> Any:
    """A module with the pyk4a names the driver calls, recording what it is asked."""
    m: Any = types.ModuleType("pyk4a")
    m.__version__ = "1.5.0"
    m.ColorResolution, m.ImageFormat, m.DepthMode = ColorResolution, ImageFormat, DepthMode
    m.FPS, m.WiredSyncMode, m.CalibrationType = FPS, WiredSyncMode, CalibrationType

    class K4AException(Exception):  # noqa: N818 - pyk4a's name
        pass

    class K4ATimeoutException(K4AException):
        pass

    m.K4AException, m.K4ATimeoutException = K4AException, K4ATimeoutException
    m.calls = []

    class Config:
        def __init__(self, **kwargs: Any) -> None:
            self.kwargs = kwargs
            m.calls.append(("Config", kwargs))

    class Calibration:
        def get_camera_matrix(self, camera: Any) -> np.ndarray:
            f = 500.0 if camera == m.CalibrationType.DEPTH else 600.0
            return np.array([[f, 0, 320], [0, f, 288], [0, 0, 1]])

        def get_distortion_coefficients(self, camera: Any) -> np.ndarray:
            return np.array([0.1, -0.01, 0.001, 0.002, 0.0, 0.05, 0.0, 0.0])

    class PyK4A:
        def __init__(self, config: Any = None, device_id: int = 0) -> None:
            self.spec = cameras[device_id]
            self.device_id = device_id
            self.opened = False
            m.calls.append(("PyK4A", device_id, config))

        def open(self) -> None:
            m.calls.append(("open", self.device_id))
            self.opened = True

        def close(self) -> None:
            m.calls.append(("close", self.device_id))
            self.opened = False

        def start(self) -> None:
            m.calls.append(("start", self.device_id))
            self.opened = True

        def stop(self) -> None:
            m.calls.append(("stop", self.device_id))
            self.opened = False

        @property
        def serial(self) -> str:
            return str(self.spec["serial"])

        @property
        def sync_jack_status(self) -> tuple[bool, bool]:
            jacks: tuple[bool, bool] = self.spec.get("jacks", (False, False))
            return jacks

        @property
        def calibration_raw(self) -> str:
            return '{"CalibrationInformation": {"fake": true}}'

        @property
        def calibration(self) -> Calibration:
            return Calibration()

        def get_capture(self, timeout: int = -1) -> Any:
            m.calls.append(("get_capture", timeout))
            script = self.spec["captures"]
            if not script:
                raise K4ATimeoutException()
            item = script.pop(0)
            if isinstance(item, BaseException):
                raise item
            return item

    m.Config, m.PyK4A = Config, PyK4A
    m.connected_device_count = lambda: len(cameras)
    return m


JPEG = b"\xff\xd8\xff\xe0 camera's own bytes \xff\xd9"


def _capture(ts_us: int, sys_ns: int, depth_value: int) -> types.SimpleNamespace:
    return types.SimpleNamespace(
        color=np.frombuffer(JPEG, dtype=np.uint8), color_timestamp_usec=ts_us,
        color_system_timestamp_nsec=sys_ns, depth=np.full((576, 640), depth_value, np.uint16),
        depth_timestamp_usec=ts_us + 100, depth_system_timestamp_nsec=sys_ns + 1000,
        ir=None, ir_timestamp_usec=0, ir_system_timestamp_nsec=0)


def test_pyk4a_path_configures_selects_and_streams(monkeypatch: pytest.MonkeyPatch) -> None:
    now = time.perf_counter_ns()
    period = round(1e6 / 15)
    caps = [_capture(800_222, now - 30_000_000, 700),
            _capture(800_222 + period, now - 20_000_000, 701),
            _capture(800_222 + 3 * period, now - 10_000_000, 702)]  # two frames lost
    fake = _fake_pyk4a([{"serial": "000111", "captures": []},
                        {"serial": "000222", "captures": list(caps), "jacks": (False, True)}])
    monkeypatch.setitem(sys.modules, "pyk4a", fake)
    dev = AzureKinect("kinect", "usb://045e:097c?serial=000222",
                      {"fps": 15, "wired_sync_mode": "MASTER", "depth_delay_off_color_us": 100,
                       "disable_streaming_indicator": True})
    dev.open()
    cfg = next(c[1] for c in fake.calls if c[0] == "Config")
    assert cfg == {"color_resolution": fake.ColorResolution.RES_720P,
                   "color_format": fake.ImageFormat.COLOR_MJPG,
                   "depth_mode": fake.DepthMode.NFOV_UNBINNED,
                   "camera_fps": fake.FPS.FPS_15,
                   "synchronized_images_only": True, "depth_delay_off_color_usec": 100,
                   "wired_sync_mode": fake.WiredSyncMode.MASTER,
                   "subordinate_delay_off_master_usec": 0, "disable_streaming_indicator": True}
    # the first camera was opened, found to be the wrong one and closed
    assert ("open", 0) in fake.calls and ("close", 0) in fake.calls
    assert dev.serial == "000222"
    dev.start()
    assert dev.calibration_files() == {
        "calibration.json": b'{"CalibrationInformation": {"fake": true}}'}
    got = [dev.read(0.05) for _ in range(8)]
    samples = [s for s in got if s is not None]
    by = {name: [s for s in samples if s.stream == name] for name in ("calibration", "color",
                                                                      "depth")}
    assert [c.payload["K"][0] for c in by["calibration"]] == [500.0, 600.0]
    assert by["calibration"][0].payload["D"] == [0.1, -0.01, 0.001, 0.002, 0.0, 0.05, 0.0, 0.0]
    assert [s.payload for s in by["color"]] == [JPEG] * 3, "MJPEG bytes as delivered"
    assert [int(s.payload[0, 0]) for s in by["depth"]] == [700, 701, 702]
    assert [s.seq for s in by["color"]] == [0, 1, 3]
    assert [s.device_time_ns for s in by["color"]] == [c.color_timestamp_usec * 1000
                                                      for c in caps]
    assert [s.device_time_ns for s in by["depth"]] == [c.depth_timestamp_usec * 1000
                                                      for c in caps]
    offset = time.monotonic_ns() - time.perf_counter_ns()
    for s, c in zip(by["color"], caps, strict=True):
        assert abs(s.host_time_ns - (c.color_system_timestamp_nsec + offset)) < 2_000_000
    dev.close()
    assert ("stop", 1) in fake.calls


def test_pyk4a_errors_name_the_device_and_the_fix(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _fake_pyk4a([{"serial": "1", "captures": []}])
    monkeypatch.setitem(sys.modules, "pyk4a", fake)
    dev = AzureKinect("kinect", "usb://045e:097c?serial=999", {})
    with pytest.raises(DeviceNotFoundError, match=r"kinect.*serial 999.*found: 1"):
        dev.open()
    # a camera that stops answering, then one whose SDK reports a failure
    dev = AzureKinect("kinect", "usb://045e:097c", {"stall_timeout_s": 0.2})
    with dev:
        dev.start()
        with pytest.raises(DeviceDisconnectedError, match=r"stall_timeout_s.*restarts"):
            for _ in range(10):
                dev.read(0.05)
    fake2 = _fake_pyk4a([{"serial": "1", "captures": [fake.K4AException("USB")]}])
    fake2.K4AException = fake.K4AException
    monkeypatch.setitem(sys.modules, "pyk4a", fake2)
    dev = AzureKinect("kinect", "usb://045e:097c", {})
    with dev:
        dev.start()
        with pytest.raises(DeviceDisconnectedError, match="stopped delivering: USB"):
            dev.read(0.05)
    with pytest.raises(DeviceNotFoundError, match="touchrig devices"):
        AzureKinect("kinect", "tcp://10.0.0.1:9000", {}).open()


def test_missing_pyk4a_is_a_clear_error_when_used(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyk4a", None)  # import pyk4a raises ImportError
    dev = AzureKinect("kinect", None, {})  # constructing and describing need no SDK
    assert [s.name for s in dev.describe()] == ["color", "depth", "calibration"]
    with pytest.raises(DeviceNotAvailableError) as info:
        dev.open()
    msg = str(info.value)
    assert "kinect" in msg and "pyk4a" in msg and "pip install 'touchrig[kinect]'" in msg
    assert "Sensor SDK" in msg and "sim://azure-kinect" in msg
    ok, why = AzureKinect.available()
    assert not ok and "touchrig[kinect]" in why
    assert dev.state == "closed"


# -- a camera that stalls, in a real session -----------------------------------------------


def test_a_stalled_camera_is_a_gap_in_the_session(tmp_path: Path) -> None:
    from acquire.config import parse_rig
    from acquire.session import Session
    from processing.load import read_messages, scan

    rig = parse_rig(textwrap.dedent("""
        name: stall
        session: {flush_interval_s: 0.2}
        scene: {seed: 3}
        devices:
          - name: kinect
            plugin: azure-kinect
            url: sim://azure-kinect?seed=3&stall_after_s=1.0&stall_for_s=1.5
            settings: {fps: 15, stall_timeout_s: 0.5}
          - name: sig
            plugin: sim-signal
            url: sim://sim-signal?seed=1
            settings: {rate_hz: 200}
        """))
    res = Session(rig, out_dir=tmp_path, duration_s=5.0, auto=True).run()
    summary = scan(res.path)
    kinds = [(e["kind"], e.get("device")) for e in summary.events]
    assert ("device_disconnected", "kinect") in kinds
    assert ("device_reconnected", "kinect") in kinds
    gap = next(e for e in summary.events if e["kind"] == "device_reconnected")
    assert 1.0 < float(gap["gap_s"]) < 3.0
    log = [m.log_time_ns for m in read_messages(res.path, ["/kinect/color"], decode=False)]
    steps = np.diff(log) / 1e9
    assert steps.max() > 1.2 and (np.array(log) > log[int(np.argmax(steps))]).sum() > 5
    sig = [m.log_time_ns for m in read_messages(res.path, ["/sig/signal"], decode=False)]
    assert np.diff(sig).max() / 1e9 < 0.5, "the other device kept recording"
    assert "kinect/calibration.json" in summary.attachments
    streams = {s.topic: s for s in summary.streams}
    assert streams["/kinect/calibration"].count >= 4  # at start and at the restart
    assert res.statuses[0].reconnects >= 1


def test_error_messages_name_the_device() -> None:
    with pytest.raises(DeviceError, match="'cam'.*sim://azure-kinect"):
        AzureKinect("cam", "sim://other-plugin", {}).open()


def test_per_frame_rendering_equals_casting_every_pixel() -> None:
    """The renderer's shortcut (cached background, the hand's box cast coarse to fine, the
    last hand reused while it rests) gives the image a full cast of every pixel gives."""
    from devices.sim.render import CameraModel, Renderer
    from devices.sim.scene import Scene, TrialSpec

    scene = Scene(seed=4)
    scene.begin_trial(TrialSpec(0, "tap", "high", duration_s=3.0), at=0.0)
    r = Renderer(scene)
    cam = CameraModel(320, 288, 252.3, 252.4, 166.1, 174.2,
                      (0.548, -0.021, 2e-5, -7e-5, -0.0027, 0.89, 0.086, -0.014))
    for t in (0.0, 0.0, 0.8, 1.4, 2.2):
        fast = r.render_frame(t, cam)
        verts, faces = r.hand_mesh(t)
        bg = r._background(cam)
        t_hit, which, _ = r._cast([r._arm, r._cushion, (verts, faces)], bg.origin,
                                  bg.dirs.reshape(-1, 3))
        z = np.where(which >= 0, np.where(which >= 0, t_hit, 0) * bg.dir_z.reshape(-1), 0)
        assert fast.z_mm is not None and fast.label is not None
        np.testing.assert_allclose(fast.z_mm, z.reshape(cam.height, cam.width), atol=0.01)
        assert np.array_equal(fast.label == 3, (which == 2).reshape(cam.height, cam.width))
