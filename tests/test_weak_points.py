"""Small weak points of issue 13: each input gets a message saying what it is."""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from acquire.store import SessionWriter
from devices.errors import DeviceInitError, DeviceProtocolError, TransportURLError
from devices.registry import get_plugin
from devices.replay import ReplaySource
from devices.schemas import event


@pytest.fixture
def session(tmp_path: Path) -> Path:
    path = tmp_path / "s.mcap"
    with SessionWriter(path) as w:
        w.add_channel("/laser/distance", event())
        w.write_topic("/laser/distance", {"metadata": {"kind": "x"}}, log_time_ns=1)
    return path


@pytest.mark.parametrize("speed", ["-1", "nan", "inf"])
def test_replay_refuses_a_speed_below_zero(session: Path, speed: str) -> None:
    with pytest.raises(TransportURLError, match="speed"):
        ReplaySource(f"replay://{session}?speed={speed}", device="laser")


def test_replay_of_a_file_that_is_not_mcap_says_so(tmp_path: Path) -> None:
    junk = tmp_path / "notes.mcap"
    junk.write_text("these are my notes, not a recording\n" * 20)
    with pytest.raises(DeviceInitError, match="not .*MCAP") as info:
        ReplaySource(f"replay://{junk}", device="laser")
    assert "Topics in the file: " not in str(info.value)


@pytest.fixture
def http_peer() -> Iterator[int]:
    """A TCP peer that speaks HTTP (a web server on the bridge's port)."""
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(5)

    def serve() -> None:
        try:
            conn, _ = srv.accept()
        except OSError:
            return
        with conn:  # no request comes: the server times it out, as web servers do
            conn.settimeout(0.2)
            with contextlib.suppress(TimeoutError):
                conn.recv(1024)
            conn.sendall(b"HTTP/1.1 408 Request Timeout\r\nContent-Length: 0\r\n\r\n")
            conn.settimeout(2)
            with contextlib.suppress(TimeoutError, OSError):
                conn.recv(1024)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield srv.getsockname()[1]
    srv.close()
    t.join(timeout=5)


def test_a_tcp_peer_speaking_http_is_said_to_send_other_bytes(http_peer: int) -> None:
    dev = get_plugin("tactarray")("mat", f"tcp://127.0.0.1:{http_peer}",
                                  {"first_frame_timeout_s": 0.5})
    try:
        with pytest.raises(DeviceProtocolError, match="bytes arrived") as info:
            dev.open()
            dev.start()
        assert "HTTP/1.1 408" in str(info.value)
    finally:
        dev.close()
