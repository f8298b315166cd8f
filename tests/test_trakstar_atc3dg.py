"""The ATC3DG backend of trakstar through ctypes, on a fake library built from C at test time
(``tests/trakstar_fake/fake_atc3dg.c``), and the error when no library is installed."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from devices.base import Sample
from devices.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceNotAvailableError,
    SettingsError,
)
from devices.registry import get_plugin
from devices.trakstar import atc3dg
from devices.trakstar import protocol as p

FAKE_SOURCE = Path(__file__).parent / "trakstar_fake" / "fake_atc3dg.c"
TrakStar = get_plugin("trakstar")


def _compiler() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (gcc or cc) to build the fake ATC3DG library")
    return cc


@pytest.fixture(scope="module")
def fake_build(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Any]:
    out = tmp_path_factory.mktemp("atc3dg") / "libATC3DG.so"
    subprocess.run([_compiler(), "-std=c11", "-shared", "-fPIC", "-O1", "-o", str(out),
                    str(FAKE_SOURCE), "-lm"], check=True, capture_output=True)
    lib = ctypes.CDLL(str(out))
    for name in ("fake_rate", "fake_range", "fake_epoch0"):
        getattr(lib, name).restype = ctypes.c_double
    lib.fake_inject.argtypes = [ctypes.c_uint]
    return str(out), lib


@pytest.fixture
def fake(fake_build: tuple[str, Any]) -> Iterator[tuple[str, Any]]:
    """The fake library, reset to 4 sensor ports with sensors in ports 0 and 1."""
    path, lib = fake_build
    lib.fake_reset()
    yield path, lib
    lib.fake_reset()


def read_for(dev: Any, seconds: float) -> dict[str, list[Sample]]:
    out: dict[str, list[Sample]] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s = dev.read(0.1)
        if s is not None:
            out.setdefault(s.stream, []).append(s)
    return out


def expected(sensor: int, k: int, rate_hz: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The fake's pose of ``sensor`` at cycle ``k`` (see fake_atc3dg.c)."""
    t = k / rate_hz
    pos = (100 + 10 * sensor + 20 * math.sin(math.pi * t), -50 + 5 * sensor, 200 + 0.5 * sensor)
    q = p.angles_to_quaternion_xyzw(30 + sensor, -10, 5 * math.sin(math.pi * t))
    return pos, q


def test_streams_records_through_the_ctypes_path(fake: tuple[str, Any]) -> None:
    path, lib = fake
    settings = {"backend": "atc3dg", "library": path, "sensors": [1, 0], "rate_hz": 100,
                "scale_in": 72}
    with TrakStar("em", None, settings) as dev:
        # what the driver set through SetSystemParameter / SetSensorParameter
        assert (lib.fake_rate(), lib.fake_range(), lib.fake_metric()) == (100.0, 72.0, 1)
        assert lib.fake_transmitter() == 0
        assert [lib.fake_format(s) for s in range(4)] == [26] * 4  # DOUBLE_POSITION_ANGLES_TIME_Q
        assert dev.url == f"atc3dg:{path}" and dev.instrument["number_sensors"] == 4
        dev.start()
        got = read_for(dev, 1.0)
        epoch0 = lib.fake_epoch0()
    assert lib.fake_close_calls() == 1 and not lib.fake_initialized()
    assert len(got["pose"]) >= 60 and abs(len(got["pose"]) - len(got["pose2"])) <= 1
    assert got["transform"][0].payload["child"] == "transmitter"
    seqs = [s.seq for s in got["pose"]]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "one record per cycle, no gap"
    for stream, sensor in (("pose", 1), ("pose2", 0)):
        for s in got[stream]:
            assert not s.device_time_derived
            k = round((s.device_time_ns / 1e9 - epoch0) * 100)
            pos, q = expected(sensor, k, 100.0)
            assert s.payload["position_mm"] == pytest.approx(pos, abs=1e-6)
            assert s.payload["orientation_xyzw"] == pytest.approx(q, abs=1e-9)
    for st in got["status"]:
        k = round((st.device_time_ns / 1e9 - epoch0) * 100)
        entries = st.payload["sensors"]
        assert [e["sensor"] for e in entries] == [1, 0]
        assert [e["quality"] for e in entries] == [(7 * k + 1) % 1000, (7 * k) % 1000]
        assert all(e["status"] == [] for e in entries)


def test_point_mode_and_index_time(fake: tuple[str, Any]) -> None:
    path, _ = fake
    settings = {"backend": "atc3dg", "library": path, "mode": "point", "rate_hz": 50,
                "atc3dg_time": "index"}
    with TrakStar("em", None, settings) as dev:
        dev.start()
        poses = read_for(dev, 1.0)["pose"]
    assert 30 <= len(poses) <= 56
    assert all(s.device_time_derived and s.device_time_ns == round(s.seq * 1e9 / 50)
               for s in poses)
    seqs = [s.seq for s in poses]
    assert seqs == sorted(set(seqs))


def test_absent_sensors_are_refused_naming_the_setting(fake: tuple[str, Any]) -> None:
    path, lib = fake
    lib.fake_set_attached(1)
    with pytest.raises(SettingsError, match=r"settings\.sensors.*") as info:
        TrakStar("em", None, {"backend": "atc3dg", "library": path, "sensors": [0, 1]}).open()
    assert "no sensor is plugged into port 1" in str(info.value)
    with pytest.raises(SettingsError, match="4 sensor port"):
        TrakStar("em", None, {"backend": "atc3dg", "library": path, "sensors": [5]}).open()
    assert lib.fake_close_calls() == 2, "a failed open closes the system"


def test_warnings_keep_reading_and_reach_the_status(fake: tuple[str, Any]) -> None:
    path, lib = fake
    with TrakStar("em", None, {"backend": "atc3dg", "library": path, "sensors": [0, 1],
                               "rate_hz": 100}) as dev:
        dev.start()
        read_for(dev, 0.2)
        # a WARNING about sensor 1 (R flag, address 1): sensor saturated
        lib.fake_inject(0x40000000 | 0x10000000 | (1 << 16) | 54)
        got = read_for(dev, 0.3)
    flagged = [e for st in got["status"] for e in st.payload["sensors"] if e["error"]]
    assert len(flagged) == 1 and flagged[0]["sensor"] == 1
    assert "54" in flagged[0]["error"] and "W R" in flagged[0]["error"]
    assert len(got["pose"]) > 15


def test_error_words_are_decoded_with_get_error_text(fake: tuple[str, Any]) -> None:
    e = atc3dg.decode_error(0x80000000 | 65)
    assert (e.code, e.address, e.error, e.warning, e.flags()) == (65, 0, True, False, "E")
    w = atc3dg.decode_error(0x40000000 | 0x10000000 | (3 << 16) | 54)
    assert (w.code, w.address, w.flags()) == (54, 3, "W R")
    assert atc3dg.decode_error(0).ok
    tracker = atc3dg.Atc3dgTracker("em", fake[0])
    assert tracker.error_text(0x80000000 | 65) == "fake ATC3DG ERROR: USB connection has been lost"
    with pytest.raises(DeviceError, match="InitializeBIRDSystem not called"):
        tracker.read_configuration()  # before InitializeBIRDSystem


def test_lost_connection_raises_disconnected_and_reconnect_recovers(
        fake: tuple[str, Any]) -> None:
    path, lib = fake
    with TrakStar("em-usb", None, {"backend": "atc3dg", "library": path, "rate_hz": 100}) as dev:
        dev.start()
        assert read_for(dev, 0.2)["pose"]
        lib.fake_set_lost(1)
        with pytest.raises(DeviceDisconnectedError, match="em-usb.*USB connection has been lost"):
            for _ in range(20):
                dev.read(0.1)
        with pytest.raises(DeviceError):
            dev.reconnect()  # still lost
        lib.fake_set_lost(0)
        dev.reconnect()
        assert read_for(dev, 0.3)["pose"]
    assert lib.fake_init_calls() == 2


def test_absent_library_names_what_to_install(tmp_path: Path) -> None:
    dev = TrakStar("em", None, {"backend": "atc3dg", "library": str(tmp_path / "libATC3DG.so")})
    with pytest.raises(DeviceNotAvailableError) as info:
        dev.open()
    msg = str(info.value)
    assert "em" in msg and "settings.library" in msg and "does not exist" in msg
    assert "Install NDI's 3D Guidance driver" in msg and "ATC3DG64.DLL" in msg
    assert "backend: bird" in msg
    assert dev.state == "closed"


def test_default_search_without_a_library() -> None:
    try:
        found = atc3dg.find_library(None, device="em")
    except DeviceNotAvailableError as err:
        assert "settings.backend" in str(err) and "libATC3DG.so" in str(err)
        assert "not installed" in atc3dg.library_status()
        ok, why = TrakStar.available()
        assert ok and "ATC3DG library not installed" in why
    else:
        pytest.skip(f"a real ATC3DG library is installed here: {found}")


def test_a_library_without_the_api_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "other.c"
    src.write_text("int other_function(void) { return 1; }\n")
    lib = tmp_path / "libother.so"
    subprocess.run([_compiler(), "-shared", "-fPIC", "-o", str(lib), str(src)], check=True,
                   capture_output=True)
    with pytest.raises(DeviceNotAvailableError, match="no function InitializeBIRDSystem"):
        TrakStar("em", None, {"backend": "atc3dg", "library": str(lib)}).open()
