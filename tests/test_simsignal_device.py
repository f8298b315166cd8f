"""sim-signal passes the device contract over both emulator links."""

from __future__ import annotations

import itertools
import time

import pytest

from devices.errors import DeviceIOError, DeviceTimeoutError
from devices.registry import get_plugin
from tests.device_contract import DeviceContract


class TestSimSignalTcp(DeviceContract):
    PLUGIN = "sim-signal"
    URL = "sim://sim-signal?seed=3&link=tcp"
    SETTINGS = {"rate_hz": 1500, "frame_rate_hz": 30, "frame_width": 64, "frame_height": 48}


class TestSimSignalPty(DeviceContract):
    PLUGIN = "sim-signal"
    URL = "sim://sim-signal?seed=4&link=pty"
    SETTINGS = {"rate_hz": 1000, "channels": 2}


def test_emulator_drops_show_as_sequence_gaps_and_nothing_else_is_lost() -> None:
    cls = get_plugin("sim-signal")
    with cls("s", "sim://sim-signal?seed=5&drop_prob=0.02", {"rate_hz": 2000}) as dev:
        dev.start()
        samples = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            if (s := dev.read(0.1)) is not None:
                samples.append(s)
        emulator = dev.transport.emulator
        emulator.streaming = False  # the source stops; what is in flight is still read
        time.sleep(0.1)
        while (s := dev.read(0.2)) is not None:
            samples.append(s)
        sent, dropped = emulator.sent[0], emulator.dropped[0]
    seqs = [s.seq for s in samples]
    gaps = sum(b - a - 1 for a, b in itertools.pairwise(seqs))
    assert len(samples) == sent, "every sample the source sent was read"
    assert dropped > 10
    # the source's losses are exactly the gaps (up to a loss at either end of the run)
    assert dropped - 2 <= gaps <= dropped


def test_device_clock_drifts_as_configured() -> None:
    from acquire.clock import ClockModel

    cls = get_plugin("sim-signal")
    model = ClockModel()
    with cls("s", "sim://sim-signal?drift_ppm=500&burst_max_ms=0&drop_prob=0", {"rate_hz": 500}) \
            as dev:
        dev.start()
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            if (s := dev.read(0.1)) is not None:
                model.add(s.device_time_ns, s.host_time_ns)
    # the lower envelope, as the session fits it (two end points alone carry the host's
    # scheduling jitter); host time per device time is short by the drift
    ppm = -model.estimate().skew_ppm
    assert 200 < ppm < 800, f"device clock ran {ppm:.0f} ppm fast, expected about 500"


def test_fault_reported_by_the_source_raises_an_error_naming_the_device() -> None:
    cls = get_plugin("sim-signal")
    with cls("faulty", "sim://sim-signal?fault_after_s=0.3", {"rate_hz": 200}) as dev:
        dev.start()
        with pytest.raises(DeviceIOError, match="faulty.*overheated"):
            end = time.monotonic() + 3
            while time.monotonic() < end:
                dev.read(0.1)


def test_wrong_port_gives_a_bounded_timeout_naming_the_setting() -> None:
    """A peer that never answers (here: a TCP server that says nothing)."""
    import socket

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    cls = get_plugin("sim-signal")
    dev = cls("mute", f"tcp://127.0.0.1:{port}", {"reply_timeout_s": 0.5})
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeoutError) as info:
        dev.open()
    assert time.monotonic() - t0 < 3
    assert "mute" in str(info.value) and "url" in str(info.value)
    assert dev.state == "closed"
    server.close()


def test_unplug_and_replug_on_the_same_path() -> None:
    cls = get_plugin("sim-signal")
    from devices.errors import DeviceDisconnectedError, DeviceNotFoundError

    with cls("s", "sim://sim-signal?link=pty", {"rate_hz": 500}) as dev:
        dev.start()
        assert dev.read(1.0) is not None
        emulator = dev.transport.emulator
        emulator.unplug()
        with pytest.raises(DeviceDisconnectedError):
            for _ in range(50):
                dev.read(0.1)
        with pytest.raises(DeviceNotFoundError, match="does not exist"):
            dev.reconnect()
        emulator.replug()
        dev.reconnect()
        got = [dev.read(0.5) for _ in range(5)]
        assert any(g is not None for g in got)
