"""In-memory byte links between an emulator and its driver, on the current time base.

A :class:`MemoryPipe` is a duplex byte link with two ends: the emulator's
(:class:`MemoryLinkEnd`, with :class:`devices.emulator.EmulatorLink`'s methods) and the
driver's, opened by URL (``mem://NAME``) as a transport. Bytes are delivered when they are
written: the emulator models latency, bursts and drops by *when* it writes, on the time base
(:mod:`devices.timebase`). Waiting for bytes is a :class:`~devices.timebase.Signal`, so on a
virtual clock a driver that waits for bytes takes no wall time and a link cannot be
outrun: writes never overflow.

The driver's end also keeps the line settings it asked for (``baudrate``), which the emulator
reads as it would read the pseudo-terminal's termios settings.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Mapping
from typing import Any

from devices.timebase import Signal

__all__ = ["LinkClosedError", "MemoryLinkClosedError", "MemoryLinkEnd", "MemoryPipe", "lookup",
           "register", "unregister"]


class LinkClosedError(Exception):
    """The emulator's end of the link was closed (unplugged or stopping)."""


class MemoryLinkClosedError(Exception):
    """The driver's end sees the link closed."""


class _Buffer:
    def __init__(self, name: str) -> None:
        self.data = bytearray()
        self.lock = threading.Lock()
        self.signal = Signal(name)

    def put(self, data: bytes) -> None:
        with self.lock:
            self.data += data
        self.signal.notify()

    def take(self, max_bytes: int) -> bytes:
        with self.lock:
            out = bytes(self.data[:max_bytes])
            del self.data[:max_bytes]
        return out


class MemoryPipe:
    """A duplex byte link: ``to_driver`` and ``to_emulator`` buffers and a closed flag."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.to_driver = _Buffer(f"bytes for the driver of {name}")
        self.to_emulator = _Buffer(f"bytes for the emulator of {name}")
        self.closed = False
        #: line settings of the driver's end (``baudrate``...), None until it opens
        self.host_settings: dict[str, Any] | None = None

    def close(self) -> None:
        self.closed = True
        self.to_driver.signal.notify()
        self.to_emulator.signal.notify()

    @staticmethod
    def _read(buf: _Buffer, pipe: MemoryPipe, max_bytes: int, timeout_s: float) -> bytes:
        if not buf.data and timeout_s > 0:
            buf.signal.wait_for(lambda: bool(buf.data) or pipe.closed, timeout_s)
        return buf.take(max_bytes)

    def driver_read(self, max_bytes: int, timeout_s: float) -> bytes:
        """Bytes for the driver, ``b""`` when none came within ``timeout_s``."""
        if self.closed and not self.to_driver.data:
            raise MemoryLinkClosedError(self.name)
        return self._read(self.to_driver, self, max_bytes, timeout_s)

    def driver_write(self, data: bytes) -> None:
        if self.closed:
            raise MemoryLinkClosedError(self.name)
        self.to_emulator.put(bytes(data))


class MemoryLinkEnd:
    """The emulator's end of a :class:`MemoryPipe`, with ``EmulatorLink``'s interface."""

    def __init__(self, pipe: MemoryPipe) -> None:
        self.pipe = pipe
        self.overflow_bytes = 0
        self.fd = -1
        self.sock = None

    @property
    def closed(self) -> bool:
        return self.pipe.closed

    @property
    def host_settings(self) -> Mapping[str, Any] | None:
        """The driver's line settings (None before it opened its end)."""
        return self.pipe.host_settings

    def host_baudrate(self) -> int | None:
        """The line speed the driver asked for (None: it set none)."""
        settings = self.pipe.host_settings or {}
        baud = settings.get("baudrate")
        return None if baud is None else int(baud)

    def write(self, data: bytes, *, timeout_s: float = 0.05) -> None:
        """Deliver ``data`` to the driver now (never overflows)."""
        if self.pipe.closed:
            raise LinkClosedError
        self.pipe.to_driver.put(bytes(data))

    def read(self, max_bytes: int = 4096, timeout_s: float = 0.0) -> bytes:
        """Bytes from the driver, ``b""`` when none arrived within ``timeout_s``."""
        if self.pipe.closed:
            raise LinkClosedError
        data = MemoryPipe._read(self.pipe.to_emulator, self.pipe, max_bytes, timeout_s)
        if self.pipe.closed and not data:
            raise LinkClosedError
        return data

    def close(self) -> None:
        self.pipe.close()


_PIPES: dict[str, MemoryPipe] = {}
_NAMES = itertools.count()
_LOCK = threading.Lock()


def register(label: str) -> tuple[str, MemoryPipe]:
    """A new pipe and the ``mem://`` URL of its driver's end."""
    with _LOCK:
        name = f"{label}-{next(_NAMES)}"
        pipe = MemoryPipe(name)
        _PIPES[name] = pipe
    return f"mem://{name}", pipe


def lookup(name: str) -> MemoryPipe | None:
    """The pipe registered as ``name`` (the target of a ``mem://`` URL)."""
    with _LOCK:
        return _PIPES.get(name)


def unregister(name: str) -> None:
    """Forget a pipe (when its emulator stops)."""
    with _LOCK:
        _PIPES.pop(name, None)
