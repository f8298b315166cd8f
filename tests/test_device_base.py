"""The base class's seams: reconnect as a template, frames kept from a command reply, the
transport property, and the factory building a replay device for ``replay://``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import pytest

from devices.base import Device, Sample, StreamSpec
from devices.errors import DeviceDisconnectedError, DeviceInitError, SettingsError
from devices.factory import make_device
from devices.replay import ReplayDevice
from devices.schemas import json_schema
from devices.transport import Transport

SCHEMA = json_schema("test.Value", {"v": {"type": "integer"}})


class FakeTransport(Transport):
    """Hands out the byte strings it was given, one per read."""

    def __init__(self, chunks: list[bytes]) -> None:
        super().__init__("fake://", "dut")
        self.chunks = chunks
        self.reopened = 0

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass

    def reopen(self) -> None:
        self.reopened += 1


class Counter(Device):
    """A driver whose frames are the bytes' values; ``_start`` keeps two early frames."""

    plugin: ClassVar[str] = "counter"
    needs_transport: ClassVar[bool] = False

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.calls: list[str] = []

    def _describe(self) -> list[StreamSpec]:
        return [StreamSpec("value", SCHEMA, 10.0)]

    def _open(self) -> None:
        self.calls.append("open")

    def _start(self) -> None:
        self.calls.append("start")
        self._keep_early([100, 101], host_ns=42)

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        got = self._early_or_read(timeout_s, list)
        if got is None:
            return ()
        frames, host_ns = got
        return [Sample("value", v, v, host_ns, {"v": v}) for v in frames]


def test_reconnect_before_open_is_refused() -> None:
    with pytest.raises(DeviceInitError, match="never opened"):
        Counter("dut", "x://").reconnect()


def test_frames_kept_from_a_reply_come_first_then_the_transport() -> None:
    dev = Counter("dut", "x://")
    dev.open()
    dev.transport = FakeTransport([b"\x01\x02"])
    dev.start()
    got = [dev.read(0.0) for _ in range(4)]
    assert [(s.seq, s.host_time_ns) for s in got[:2] if s] == [(100, 42), (101, 42)]
    assert [s.seq for s in got[2:] if s] == [1, 2]  # the bytes 0x01 0x02, parsed
    assert dev.read(0.0) is None
    dev.close()


def test_reconnect_runs_the_hook_and_drops_what_was_held() -> None:
    dev = Counter("dut", "x://")
    transport = FakeTransport([])
    dev.open()
    dev.transport = transport
    dev.start()
    dev._hold([Sample("value", 7, 7, 0, {"v": 7})])
    dev.reconnect()
    # the default hook: reopen the transport, configure, start again
    assert transport.reopened == 1 and dev.calls == ["open", "start", "open", "start"]
    assert dev.state == "started"
    assert dev.read(0.0).seq == 100  # the held sample 7 was dropped; the new run's frames
    dev.close()


def test_the_transport_of_a_closed_device_is_a_clear_error() -> None:
    dev = Counter("dut", "x://")
    assert not dev.has_transport
    with pytest.raises(DeviceDisconnectedError, match="'dut'.*not open"):
        _ = dev.transport


def test_the_factory_builds_a_replay_device_with_the_plugins_settings(tmp_path: Path) -> None:
    from devices.simsignal.device import SimSignal

    url = f"replay://{tmp_path / 'none.mcap'}"
    dev = make_device("sim-signal", "a", url, {"rate_hz": 50})
    assert isinstance(dev, ReplayDevice) and dev.recorded is SimSignal
    assert dev.resolved_settings()["rate_hz"] == 50
    with pytest.raises(SettingsError, match="rate_hz"):
        make_device("sim-signal", "a", url, {"no_such_setting": 1})
    assert type(make_device("sim-signal", "a", "sim://sim-signal")) is SimSignal
