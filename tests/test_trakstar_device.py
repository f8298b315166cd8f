"""The trakstar driver against its emulator: the device contract, both record formats,
several sensors, POINT mode, poses against the scene's truth, the USB path, faults."""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.base import Device, Sample
from devices.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceNotFoundError,
    DeviceTimeoutError,
    SettingsError,
)
from devices.registry import get_plugin
from devices.sim.scene import Scene, TrialSpec
from devices.trakstar import protocol as p
from devices.trakstar.emulator import TrakStarEmulator, UsbStandIn
from tests.device_contract import DeviceContract, read_and_stop, read_for


class TestTrakStarContract(DeviceContract):
    def read_for(self, dev: Device, seconds: float) -> list[Sample]:
        return read_and_stop(dev, seconds)  # STREAM records are held ~1.5 s to be numbered

    PLUGIN = "trakstar"
    URL = "sim://trakstar?seed=1"
    SETTINGS: dict[str, Any] = {}
    RATE_TOLERANCE = 0.3  # other suites run concurrently on two cores


TrakStar = get_plugin("trakstar")
#: The contract keeps the unit's 600 ms auto-configuration; the other tests shorten it.
QUICK_EMULATOR = {"autoconfig_ms": 30}
QUICK_SETTINGS = {"autoconfig_wait_s": 0.05}


def quick(name: str, url: str, settings: dict[str, Any], **kw: Any) -> Any:
    """The driver with a short auto-configuration (emulator and driver alike)."""
    if url.startswith("sim://"):
        url += ("&" if "?" in url else "?") + "autoconfig_ms=30"
    return TrakStar(name, url, {**QUICK_SETTINGS, **settings}, **kw)



def by_stream(samples: list[Sample]) -> dict[str, list[Sample]]:
    out: dict[str, list[Sample]] = {}
    for s in samples:
        out.setdefault(s.stream, []).append(s)
    return out


@pytest.fixture
def scene() -> Scene:
    """A scene whose hand strokes along the forearm for the next 4 s."""
    sc = Scene(seed=3)
    sc.begin_trial(TrialSpec(0, "stroke", level="medium", direction="longitudinal",
                             duration_s=4.0))
    return sc


def scene_time(scene: Scene, device: str, seq: int, rate_hz: float) -> float:
    """Scene time of measurement ``seq`` from the clock the emulator registered."""
    c = scene.clocks[device]
    return (seq / rate_hz - c["offset_s"]) / (1.0 + c["drift_ppm"] * 1e-6)


def angle_deg(q1: Any, q2: Any) -> float:
    d = abs(float(np.dot(np.asarray(q1) / np.linalg.norm(q1), np.asarray(q2))))
    return 2 * math.degrees(math.acos(min(1.0, d)))


def errors_against_truth(samples: list[Sample], scene: Scene, device: str, rate_hz: float,
                         offset_mm: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    pos_err, ang_err = [], []
    for s in samples:
        t = scene_time(scene, device, s.seq, rate_hz)
        pos, q = scene.em_sensor(t, offset_mm=offset_mm)
        pos_err.append(np.linalg.norm(np.asarray(s.payload["position_mm"]) - pos))
        ang_err.append(angle_deg(s.payload["orientation_xyzw"], q))
    return np.array(pos_err), np.array(ang_err)


# -- poses against the truth --------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["position_angles", "position_quaternion"])
def test_noise_free_poses_match_the_scene_in_both_formats(scene: Scene, fmt: str) -> None:
    name = f"em-{fmt}"
    with quick(name, "sim://trakstar?seed=2&noise_mm=0&noise_deg=0&drift_ppm=200",
               {"format": fmt, "rate_hz": 120}, sim=scene) as dev:
        dev.start()
        poses = by_stream(read_and_stop(dev, 0.8))["pose"]
    assert len(poses) > 40
    assert all(s.device_time_derived for s in poses)
    assert [s.device_time_ns for s in poses[:3]] == [round(s.seq * 1e9 / 120) for s in poses[:3]]
    pos_err, ang_err = errors_against_truth(poses, scene, name, 120.0)
    moved = np.ptp([s.payload["position_mm"] for s in poses], axis=0).max()
    assert moved > 10, "the hand moved during the read"
    assert pos_err.max() < 0.2, "only the 14-bit words (0.11 mm at 36 in) separate them"
    assert ang_err.max() < 0.1


def test_noise_is_the_set_rms(scene: Scene) -> None:
    """The emulator adds 1.4 mm and 0.5 deg RMS (NDI's trakSTAR data-sheet static accuracy;
    the figures are not in /work/shared/reference, so they are set here, not relied on).

    Each pose error is a 3-D Gaussian, so the mean square over N poses has a relative
    standard error of sqrt(2 / (3 N)) and its root half that: the bound is 5 of those.
    """
    url = "sim://trakstar?seed=4&noise_mm=1.4&noise_deg=0.5"
    with quick("em-noise", url, {"rate_hz": 200}, sim=scene) as dev:
        dev.start()
        poses = by_stream(read_and_stop(dev, 1.2))["pose"]
    pos_err, ang_err = errors_against_truth(poses, scene, "em-noise", 200.0)
    n = len(poses)
    assert n > 120
    rel = 5 * math.sqrt(2 / (3 * n)) / 2
    rms_mm = math.sqrt(float(np.mean(pos_err ** 2)))
    rms_deg = math.sqrt(float(np.mean(ang_err ** 2)))
    # the 14-bit words add 0.11 mm / 0.022 deg steps: under 0.04 mm / 0.01 deg RMS
    assert abs(rms_mm - 1.4) < 1.4 * rel + 0.04, f"position RMS {rms_mm:.3f} mm over {n}"
    assert abs(rms_deg - 0.5) < 0.5 * rel + 0.01, f"orientation RMS {rms_deg:.3f} deg over {n}"


def test_two_sensors_in_group_mode(scene: Scene) -> None:
    """Sensors 0 and 2 (sensor 1 is attached too and streams in the group: filtered out)."""
    url = "sim://trakstar?seed=5&noise_mm=0&noise_deg=0"
    with quick("em-two", url, {"sensors": [2, 0], "rate_hz": 100}, sim=scene) as dev:
        names = [s.name for s in dev.describe()]
        dev.start()
        got = by_stream(read_and_stop(dev, 0.8))
        emulator = dev.transport.emulator
    assert names == ["pose", "pose2", "status", "transform"]
    assert emulator.engine.group and emulator.engine.stream is None  # stopped on close
    first, second = got["pose"], got["pose2"]  # "pose" is the first listed: sensor 2
    assert len(first) > 50 and abs(len(first) - len(second)) <= 2
    err2, _ = errors_against_truth(first, scene, "em-two", 100.0, offset_mm=28.0)
    err0, _ = errors_against_truth(second, scene, "em-two", 100.0, offset_mm=8.0)
    assert err2.max() < 0.2 and err0.max() < 0.2
    common = {s.seq for s in first} & {s.seq for s in second}
    assert len(common) >= len(first) - 2, "both sensors are measured in the same cycles"
    status = got["status"]
    assert all(e["received"] for s in status[1:-1] for e in s.payload["sensors"])
    assert [e["stream"] for e in status[0].payload["sensors"]] == ["pose", "pose2"]


def test_point_mode_polls_at_the_rate_and_reads_the_error_code(scene: Scene) -> None:
    """Checked on what the unit answered, not on host timing: the scene time of each POINT
    is recorded where the emulator measures, so a loaded host changes nothing asserted."""
    url = "sim://trakstar?seed=6&noise_mm=0&noise_deg=0"
    with quick("em-point", url, {"mode": "point", "rate_hz": 50,
                                 "format": "position_angles", "sensors": [0, 1]},
               sim=scene) as dev:
        engine = dev.transport.emulator.engine
        answered: list[tuple[tuple[int, ...], float]] = []
        measure = engine._measure

        def recording(sensors: Any, times: Any) -> list[bytes]:
            answered.extend((tuple(sensors), float(t)) for t in times)
            return measure(sensors, times)

        engine._measure = recording
        dev.start()
        samples: list[Sample] = []
        deadline = time.monotonic() + 120  # a guard only: 20 cycles take 0.4 s unloaded
        while sum(s.stream == "status" for s in samples) < 20 and time.monotonic() < deadline:
            if (s := dev.read(0.1)) is not None:
                samples.append(s)
        got = by_stream(samples)
        commands = list(engine.stats.commands)
    poses, poses2, status = got["pose"], got["pose2"], got["status"]
    assert len(status) >= 20 and len(poses) == len(poses2) == len(status)
    # one POINT per sensor per cycle, each followed by the error code, and no STREAM
    assert p.STREAM not in commands and commands.count(p.POINT) == 2 * len(status)
    seqs = [s.seq for s in poses]
    assert seqs == sorted(set(seqs)) and [s.seq for s in poses2] == seqs
    assert all(s.device_time_ns == round(s.seq * 1e9 / 50) for s in poses)
    # the k-th answer for a sensor is its pose at the scene time the unit measured it
    # (noise off: only the 14-bit words, 0.11 mm at 36 in, separate them)
    for sensor, stream in ((0, poses), (1, poses2)):
        times = [t for sensors, t in answered if sensors == (sensor,)]
        assert len(times) == len(stream)
        for s, t in zip(stream, times, strict=True):
            pos, q = engine.truth(sensor, t)
            assert np.linalg.norm(np.asarray(s.payload["position_mm"]) - pos) < 0.2
            assert angle_deg(s.payload["orientation_xyzw"], q) < 0.1
    for st in status:
        assert [e["error_code"] for e in st.payload["sensors"]] == [0, 0]


def test_transform_stream_and_a_rotated_transmitter(scene: Scene) -> None:
    """The emulator's transmitter sits rotated and shifted in the arm frame; the driver is told
    the same pose: poses mapped through the published transform are the arm-frame truth."""
    tx = {"translation_mm": (-200.0, 50.0, -30.0), "euler_deg": (90.0, 0.0, 20.0)}
    url = ("sim://trakstar?seed=7&noise_mm=0&noise_deg=0&tx_x_mm=-200&tx_y_mm=50&tx_z_mm=-30"
           "&tx_azimuth_deg=90&tx_roll_deg=20")
    with quick("em-tx", url, {"transmitter_to_arm": tx, "rate_hz": 100}, sim=scene) as dev:
        dev.start()
        got = by_stream(read_and_stop(dev, 0.6))
    (transform,) = got["transform"]
    tp = transform.payload
    assert (tp["parent"], tp["child"]) == ("arm", "transmitter")
    assert tp["translation_mm"] == (-200.0, 50.0, -30.0)
    rot = Rotation.from_quat(tp["rotation_xyzw"])
    assert angle_deg(rot.as_quat(),
                     Rotation.from_euler("ZYX", [90, 0, 20], degrees=True).as_quat()) < 1e-6
    for s in got["pose"][:50]:
        t = scene_time(scene, "em-tx", s.seq, 100.0)
        pos_arm, q_arm = scene.em_sensor(t)
        mapped = rot.apply(s.payload["position_mm"]) + np.array(tp["translation_mm"])
        assert np.linalg.norm(mapped - pos_arm) < 0.2
        assert angle_deg((rot * Rotation.from_quat(s.payload["orientation_xyzw"])).as_quat(),
                         q_arm) < 0.1


def test_72_inch_scale_and_rate_as_applied() -> None:
    with quick("em72", "sim://trakstar?seed=8", {"scale_in": 72, "rate_hz": 103.3}) as dev:
        engine = dev.transport.emulator.engine
        assert engine.scale_in == 72
        assert dev.instrument["rate_hz"] == pytest.approx(103.3, abs=1 / 256)
        assert dev.resolved_settings()["instrument"]["model_id"] == "TRAKSTAR"


def test_oscillator_drift_shows_in_the_derived_device_time() -> None:
    url = "sim://trakstar?seed=9&drift_ppm=1000&burst_min_ms=0&burst_max_ms=0"
    with quick("em-drift", url, {"rate_hz": 200}) as dev:
        dev.start()
        poses = by_stream(read_and_stop(dev, 2.0))["pose"]
    # The lower envelope of arrival against device time, as the session fits it: a least-
    # squares slope over 2 s is pulled by a loaded host's scheduling delays (seen: 2763 ppm).
    from acquire.clock import ClockModel

    model = ClockModel()
    for s in poses:
        model.add(s.device_time_ns, s.host_time_ns)
    ppm = -model.estimate().skew_ppm  # host per device time is short by the drift
    # seen up to 113 ppm off beside two busy loops on a loaded two-core host
    assert 750 < ppm < 1250, f"the unit measured {ppm:.0f} ppm fast, expected about 1000"


# -- the USB path -------------------------------------------------------------------------


def test_usb_path_through_the_real_transport(monkeypatch: pytest.MonkeyPatch,
                                             scene: Scene) -> None:
    import usb.core

    standin = UsbStandIn({"seed": 10, "noise_mm": 0, "noise_deg": 0, **QUICK_EMULATOR},
                         sim=scene, device="em-usb")
    monkeypatch.setattr(usb.core, "find", standin.find)
    with quick("em-usb", "usb://04b4:1005", {"rate_hz": 150}, sim=scene) as dev:
        assert type(dev.transport).__name__ == "UsbTransport"
        assert standin.configuration == 1
        dev.start()
        poses = by_stream(read_for(dev, 2.5))["pose"]  # records are held ~1.5 s
        assert len(poses) > 150 * 0.6
        err, _ = errors_against_truth(poses, scene, "em-usb", 150.0)
        assert err.max() < 0.2
        standin.unplug()
        with pytest.raises(DeviceDisconnectedError, match="em-usb"):
            for _ in range(30):
                dev.read(0.1)
    with pytest.raises(DeviceNotFoundError, match="touchrig devices"):
        TrakStar("em-usb", "usb://04b4:1005", {}).open()  # still unplugged
    assert any(vid == 0x04B4 and pid == 0x1005 for vid, pid, _ in TrakStar.usb_ids)


# -- faults -------------------------------------------------------------------------------


def test_unplug_and_replug_on_the_same_path() -> None:
    with quick("em-plug", "sim://trakstar?seed=11", {"rate_hz": 100}) as dev:
        dev.start()
        assert dev.read(1.0) is not None
        emulator = dev.transport.emulator
        emulator.unplug()
        with pytest.raises(DeviceDisconnectedError, match="em-plug"):
            for _ in range(50):
                dev.read(0.1)
        with pytest.raises(DeviceNotFoundError, match="does not exist"):
            dev.reconnect()
        emulator.replug()
        dev.reconnect()
        got = by_stream(read_and_stop(dev, 0.5))
    assert len(got["pose"]) > 20
    assert got["transform"], "the transform is published again after a reconnect"


def test_wrong_baud_rate_is_a_bounded_error_naming_the_setting() -> None:
    dev = quick("em-baud", "sim://trakstar?baudrate=57600", {"reply_timeout_s": 0.5})
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeoutError) as info:
        dev.open()
    assert time.monotonic() - t0 < 4
    msg = str(info.value)
    assert "em-baud" in msg and "115200 baud" in msg and "baudrate" in msg
    assert dev.state == "closed"


def test_the_urls_baud_rate_wins() -> None:
    emulator = TrakStarEmulator({"baudrate": 57600, "seed": 12, **QUICK_EMULATOR},
                                device="em-57k")
    path = emulator.start()
    try:
        with quick("em-57k", f"serial://{path}?baudrate=57600", {"rate_hz": 60}) as dev:
            dev.start()
            assert by_stream(read_and_stop(dev, 0.5))["pose"]
    finally:
        emulator.stop()
    assert emulator.engine is not None and emulator.engine.stats.framing_errors == 0


def test_damaged_link_never_crashes_and_shows_gaps(scene: Scene) -> None:
    url = "sim://trakstar?seed=13&drop_byte_prob=0.003&corrupt_byte_prob=0.003&noise_mm=0"
    with quick("em-bad", url, {"rate_hz": 240, "sensors": [0, 1]}, sim=scene) as dev:
        dev.start()
        got = by_stream(read_and_stop(dev, 1.5))
        link = got["status"][-1].payload["link"]
    poses = got["pose"]
    seqs = [s.seq for s in poses]
    assert seqs == sorted(set(seqs))
    gaps = sum(b - a - 1 for a, b in itertools.pairwise(seqs))
    assert link["broken_records"] + link["implausible_records"] > 0 and gaps > 0
    for s in poses:
        q = np.asarray(s.payload["orientation_xyzw"])
        assert abs(np.linalg.norm(q) - 1) < 1e-9 and np.all(np.isfinite(s.payload["position_mm"]))
    err, _ = errors_against_truth(poses, scene, "em-bad", 240.0)
    # a corrupted data bit cannot be detected (no checksum), but most records are intact
    assert np.median(err) < 0.2 and np.mean(err < 0.2) > 0.9


def test_refused_commands_read_back_error_6() -> None:
    with quick("em-err", "sim://trakstar?seed=14", {}) as dev:
        t = dev.transport
        for cmd in (bytes([p.Format.MATRIX]), b"s\x00\x00", p.examine(p.Param.BIRD_STATUS)):
            t.write(cmd)
            t.write(p.examine(p.Param.ERROR_CODE))
            assert dev._read_exact(1, "error") == b"\x06"
            t.write(p.examine(p.Param.ERROR_CODE))
            assert dev._read_exact(1, "error") == b"\x00", "reading the code clears it"


def test_absent_sensor_and_transmitter_are_refused_at_open() -> None:
    with pytest.raises(SettingsError) as info:
        quick("em-1s", "sim://trakstar?attached_sensors=1", {"sensors": [0, 1]}).open()
    msg = str(info.value)
    assert "em-1s" in msg and "settings.sensors" in msg and "port(s) 1" in msg
    with pytest.raises(DeviceError, match="no transmitter"):
        quick("em-tx0", "sim://trakstar?transmitter=0", {}).open()


@pytest.mark.parametrize(("settings", "key"), [
    ({"rate_hz": 10}, "settings.rate_hz"),
    ({"rate_hz": 300}, "settings.rate_hz"),
    ({"format": "matrix"}, "settings.format"),
    ({"scale_in": 48}, "settings.scale_in"),
    ({"sensors": []}, "settings.sensors"),
    ({"sensors": [0, 0]}, "settings.sensors"),
    ({"sensors": [14]}, "settings.sensors"),
    ({"mode": "burst"}, "settings.mode"),
    ({"transmitter_to_arm": {"rotation_xyzw": (0, 0, 0, 1), "euler_deg": (0, 0, 0)}},
     "settings.transmitter_to_arm"),
    ({"transmitter_to_arm": {"rotation_xyzw": (0, 0, 0, 0)}}, "settings.transmitter_to_arm"),
    ({"transmitter_to_arm": {"shift_mm": 1}}, "settings.transmitter_to_arm.shift_mm"),
    ({"backend": "pyusb"}, "settings.backend"),
])
def test_wrong_settings_are_refused_with_clear_messages(settings: dict[str, Any],
                                                        key: str) -> None:
    with pytest.raises(SettingsError) as info:
        TrakStar("em-bad", "sim://trakstar", settings)
    msg = str(info.value)
    assert "em-bad" in msg and key in msg and "rate_hz" in msg  # the allowed settings


def test_unknown_emulator_options_are_refused() -> None:
    from devices.errors import TransportURLError

    with pytest.raises(TransportURLError, match="accepted options: .*noise_mm"):
        TrakStar("em", "sim://trakstar?noise=1", {}).open()


# -- the emulator's protocol engine, on a synthetic clock --------------------------------------


def engine(**options: Any) -> Any:
    from devices.trakstar.emulator import BirdEngine, TrakStarOptions

    opts = TrakStarOptions(**{"noise_mm": 0, "noise_deg": 0, "drift_ppm": 0,
                              "burst_min_ms": 0, "burst_max_ms": 0, **options})
    return BirdEngine(opts, Scene(seed=1), "engine")


def test_engine_paces_stream_records_at_the_rate_and_drift() -> None:
    eng = engine(drift_ppm=1000)
    eng.receive(p.change(p.Param.MEASUREMENT_RATE, p.encode_rate(100)) + p.stream(0), 10.0)
    assert len(eng.pump(10.0)) == 12  # measurement 0 at STREAM, POSITION/ANGLES
    # 0.5 s later the unit, 1000 ppm fast, has measured 50.05 periods
    assert len(eng.pump(10.5)) == 50 * 12
    assert eng.next_event_s(10.5) == pytest.approx(10.0 + 51 / 100 / 1.001)
    eng.receive(p.stream_stop(), 10.6)
    assert eng.pump(11.0) == b"" and eng.stream is None


def test_engine_is_deaf_during_auto_configuration() -> None:
    eng = engine(autoconfig_ms=600)
    eng.receive(p.change(p.Param.FBB_AUTO_CONFIG, b"\x01"), 0.0)
    eng.receive(p.examine(p.Param.MODEL_ID), 0.59)
    assert eng.pump(0.59) == b""
    eng.receive(p.examine(p.Param.MODEL_ID), 0.61)
    assert eng.pump(0.61) == b"TRAKSTAR  "


@pytest.mark.parametrize(("options", "commands", "code"), [
    ({}, bytes([p.SLEEP]) + p.point(0), 9),          # asleep: not initialised
    ({"attached_sensors": 1}, p.point(1), 13),       # nothing in that port
    ({"transmitter": False}, p.stream(), 29),        # no transmitter
    ({}, p.change(p.Param.MEASUREMENT_RATE, p.encode_rate(10)), 6),  # below 20 Hz
    ({}, bytes([p.Format.POSITION_MATRIX]), 6),      # a format not emulated
    ({}, b"\x00", 6),                                # no command at all
])
def test_engine_refusals_read_back_as_error_codes(options: dict[str, Any], commands: bytes,
                                                  code: int) -> None:
    eng = engine(**options)
    eng.receive(commands, 0.0)
    assert eng.pump(0.0) == b"", "a refused command has no answer"
    eng.receive(p.examine(p.Param.ERROR_CODE), 0.0)
    assert eng.pump(0.0) == bytes([code])
    if code == 9:
        eng.receive(bytes([p.RUN]) + p.point(0), 0.0)
        assert len(eng.pump(0.0)) == 12


def test_every_3d_guidance_unit_is_recognised_under_both_vendor_ids() -> None:
    """Issue 13: public trakSTAR code (ATC3DGTracker's PointATC3DG.h) uses vendor 0x21E2
    (Ascension) with products 4099 medSAFE, 4101 trakSTAR and 0x1008 driveBAY2, beside the
    Cypress 0x04B4 seen with lsusb."""
    ids = {(vid, pid): label for vid, pid, label in TrakStar.usb_ids}
    for vid in (0x04B4, 0x21E2):
        assert "trakSTAR" in ids[(vid, 4101)]
        assert "medSAFE" in ids[(vid, 4099)]
        assert "driveBAY2" in ids[(vid, 0x1008)]
