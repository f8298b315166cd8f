"""Transport URLs: grammar, refusals with the accepted lists, missing ports."""

from __future__ import annotations

import socket

import pytest

from devices.errors import DeviceNotFoundError, TransportURLError
from devices.transport import open_transport
from devices.urls import parse_url


@pytest.mark.parametrize(("url", "scheme", "target", "options"), [
    ("serial:///dev/ttyUSB0?baudrate=115200", "serial", "/dev/ttyUSB0", {"baudrate": ["115200"]}),
    ("/dev/pts/3", "serial", "/dev/pts/3", {}),
    ("COM3", "serial", "COM3", {}),
    ("tcp://127.0.0.1:5000", "tcp", "127.0.0.1:5000", {}),
    ("usb://04b4:1005?interface=0", "usb", "04b4:1005", {"interface": ["0"]}),
    ("sim://ild1402?seed=1", "sim", "ild1402", {"seed": ["1"]}),
    ("replay://sessions/a.mcap?topic=/laser/distance&topic=/em/pose", "replay",
     "sessions/a.mcap", {"topic": ["/laser/distance", "/em/pose"]}),
    ("replay:///abs/a.mcap", "replay", "/abs/a.mcap", {}),
])
def test_parse(url, scheme, target, options) -> None:
    p = parse_url(url)
    assert (p.scheme, p.target, p.options) == (scheme, target, options)


def test_unknown_scheme_lists_the_accepted_ones() -> None:
    with pytest.raises(TransportURLError) as info:
        parse_url("bluetooth://aa:bb")
    msg = str(info.value)
    for s in ("serial://", "tcp://", "usb://", "sim://", "replay://", "/dev/ttyUSB0"):
        assert s in msg


def test_unknown_option_lists_the_accepted_ones() -> None:
    with pytest.raises(TransportURLError) as info:
        parse_url("serial:///dev/ttyUSB0?baud=9600")
    msg = str(info.value)
    assert "baud" in msg and "baudrate" in msg and "parity" in msg


def test_bad_option_value() -> None:
    with pytest.raises(TransportURLError, match="parity"):
        open_transport("serial:///dev/null?parity=X", device="d")
    with pytest.raises(TransportURLError, match="baudrate"):
        open_transport("serial:///dev/null?baudrate=fast", device="d")


def test_missing_serial_port_names_it_and_points_at_touchrig_devices() -> None:
    with pytest.raises(DeviceNotFoundError) as info:
        open_transport("/dev/ttyUSB97", device="laser")
    msg = str(info.value)
    assert "laser" in msg and "/dev/ttyUSB97" in msg and "touchrig devices" in msg


def test_tcp_refused_names_the_address() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(DeviceNotFoundError, match=f"127.0.0.1:{port}"):
        open_transport(f"tcp://127.0.0.1:{port}?connect_timeout_s=0.5", device="mat")


def test_tcp_round_trip() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    t = open_transport(f"tcp://127.0.0.1:{port}", device="d")
    conn, _ = server.accept()
    conn.sendall(b"hello")
    assert t.read(100, 1.0) == b"hello"
    t.write(b"back")
    assert conn.recv(10) == b"back"
    assert t.read(100, 0.05) == b""
    t.close()
    t.close()
    server.close()


def test_missing_usb_device_is_a_clear_error() -> None:
    with pytest.raises(DeviceNotFoundError, match="04b4:1005"):
        open_transport("usb://04b4:1005", device="em")


def test_sim_names_the_plugin_asking_and_needs_its_emulator() -> None:
    from devices.simsignal.emulator import SimSignalEmulator

    with pytest.raises(TransportURLError, match="'d'.*emulator of 'no-such-instrument'.*"
                       "sim://sim-signal"):
        open_transport("sim://no-such-instrument", device="d", plugin="sim-signal",
                       emulator=SimSignalEmulator)
    with pytest.raises(TransportURLError, match="'truth' has no emulator"):
        open_transport("sim://truth", device="d", plugin="truth")


def test_pty_emulator_link_is_a_real_terminal() -> None:
    import os

    from devices.simsignal.emulator import SimSignalEmulator

    t = open_transport("sim://sim-signal?link=pty", device="d", plugin="sim-signal",
                       emulator=SimSignalEmulator)
    try:
        path = t.emulator.driver_url
        assert os.path.islink(path)
        assert os.ttyname(t.inner.fd).startswith("/dev/pts/")
    finally:
        t.close()
    assert not os.path.exists(path), "closing the transport stops the emulator and its link"
