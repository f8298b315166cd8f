"""Serial ports are opened exclusively, and a non-tty "port" is named for what it is
(issue 13 defect 4 and a weak point)."""

from __future__ import annotations

import os
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from devices.errors import DeviceInitError
from devices.transport import SerialTransport


@pytest.fixture
def pty_slave() -> Iterator[str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        yield os.ttyname(slave)
    finally:
        os.close(slave)
        os.close(master)


def test_a_port_cannot_be_opened_twice_and_the_holder_is_named(pty_slave: str) -> None:
    first = SerialTransport(f"serial://{pty_slave}", "laser", pty_slave, {"baudrate": 115200})
    try:
        with pytest.raises(DeviceInitError) as info:
            SerialTransport(f"serial://{pty_slave}", "laser2", pty_slave, {"baudrate": 115200})
        msg = str(info.value)
        assert "in use" in msg and f"pid {os.getpid()}" in msg, msg
    finally:
        first.close()
    again = SerialTransport(f"serial://{pty_slave}", "laser2", pty_slave, {})  # freed
    again.close()


@pytest.mark.parametrize("which", ["dev_null", "regular_file"])
def test_a_non_tty_is_not_a_serial_port(which: str, tmp_path: Path) -> None:
    path = "/dev/null"
    if which == "regular_file":
        path = str(tmp_path / "notes.txt")
        Path(path).write_text("hello\n")
    with pytest.raises(DeviceInitError) as info:
        SerialTransport(f"serial://{path}", "laser", path, {"baudrate": 115200})
    msg = str(info.value)
    assert "not a serial port" in msg and "dialout" not in msg, msg
