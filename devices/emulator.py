"""Base of every instrument emulator: a thread speaking the wire protocol over a real link.

An emulator is started by the ``sim://<plugin>?<options>`` transport. It creates the link,
a real OS pseudo-terminal (``link=pty``) or a loopback TCP socket (``link=tcp``), runs its
protocol loop on a thread, and returns the URL of the driver's end. The driver then opens
that end exactly as it would open the instrument. On a virtual time base
(:mod:`devices.timebase`, ``touchrig simulate``) the link is an in-memory pipe
(:mod:`devices.memlink`, ``mem://``) whatever ``link`` says, since OS I/O runs on real time;
the driver reads it through the same parser.

Emulators read the time, sleep and wait through :mod:`devices.timebase` only.

Physics and faults are URL options with one vocabulary across emulators: ``seed``;
``drift_ppm`` and ``offset_s`` (the instrument's clock); ``latency_ms``; ``burst_min_ms`` /
``burst_max_ms`` (USB-serial-like bursts, spaced uniformly between the two); ``drop_prob`` (a
whole sample, frame or record lost); ``drop_byte_prob`` / ``corrupt_byte_prob`` (bytes lost or
replaced on the line); ``<fault>_prob`` for an instrument's own faults (``duplicate_prob``,
``swap_prob``...); ``stall_after_s`` / ``fault_after_s`` for failures at a time.

An emulator samples the session's :class:`~devices.sim.scene.Scene` (``sim``), or a private
one of its own seed when it runs alone (:meth:`Emulator.own_scene`).

Pseudo-terminal links are published under a stable symlink (``.../ttySIM0``), so that a test
can pull the cable (:meth:`Emulator.unplug`) and plug it back (:meth:`Emulator.replug`) and
the driver reconnects to the same path, as it would to ``/dev/ttyUSB0``.
"""

from __future__ import annotations

import abc
import contextlib
import errno
import logging
import os
import select
import socket
import tempfile
import termios
import threading
import time
import tty
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from devices import memlink, timebase
from devices.errors import TransportURLError
from devices.memlink import LinkClosedError

if TYPE_CHECKING:
    from devices.sim.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["Emulator", "EmulatorLink", "EmulatorOptions", "LinkClosedError"]

_SPEEDS = {getattr(termios, name): int(name[1:]) for name in dir(termios)
           if name.startswith("B") and name[1:].isdigit()}


class EmulatorOptions(BaseModel):
    """Options common to every emulator (URL query parameters of ``sim://``)."""

    model_config = ConfigDict(extra="forbid")

    #: Seed of every random choice the emulator makes.
    seed: int = 0
    #: ``pty`` (a real pseudo-terminal) or ``tcp`` (a loopback socket).
    link: Literal["pty", "tcp"] = "pty"


class EmulatorLink:
    """The emulator's end of a link: non-blocking writes, reads with a timeout.

    A writer that outruns the reader loses bytes, as a UART does when the host stops
    reading; ``overflow_bytes`` counts them.
    """

    def __init__(self, fd: int, *, sock: socket.socket | None = None) -> None:
        self.fd = fd
        self.sock = sock
        os.set_blocking(fd, False)
        self.overflow_bytes = 0
        self.closed = False

    def write(self, data: bytes, *, timeout_s: float = 0.05) -> None:
        """Write ``data``; what the peer cannot take within ``timeout_s`` is dropped."""
        view = memoryview(data)
        deadline = time.monotonic() + timeout_s
        while view:
            if self.closed:
                raise LinkClosedError
            try:
                n = os.write(self.fd, view)
                view = view[n:]
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.overflow_bytes += len(view)
                    return
                select.select([], [self.fd], [], min(left, 0.01))
            except OSError as err:
                if err.errno in (errno.EIO, errno.EPIPE, errno.EBADF, errno.ECONNRESET):
                    raise LinkClosedError from err
                raise

    def read(self, max_bytes: int = 4096, timeout_s: float = 0.0) -> bytes:
        """Bytes from the driver, ``b""`` when none arrived within ``timeout_s``."""
        if self.closed:
            raise LinkClosedError
        try:
            ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError) as err:
            raise LinkClosedError from err
        if not ready:
            return b""
        try:
            data = os.read(self.fd, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as err:
            if err.errno == errno.EIO:  # pty: nobody has the slave open right now
                time.sleep(min(timeout_s, 0.01))
                return b""
            raise LinkClosedError from err
        if not data and self.sock is not None:
            raise LinkClosedError
        return data

    def host_baudrate(self) -> int | None:
        """The line speed the driver set on the pseudo-terminal (-1: not a standard one);
        None on a socket."""
        if self.sock is not None:
            return None
        try:
            speed = termios.tcgetattr(self.fd)[4]
        except (termios.error, OSError):
            return None
        return _SPEEDS.get(speed, -1)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.shutdown(socket.SHUT_RDWR)
            self.sock.close()
        else:
            with contextlib.suppress(OSError):
                os.close(self.fd)


class Emulator(abc.ABC):
    """An instrument emulator.

    Subclasses set ``plugin`` and ``Options`` and implement :meth:`serve`, the protocol loop,
    which runs until ``self.stopping`` is set, reading commands from and writing data to
    ``self.link``.

    Parameters
    ----------
    options
        The ``sim://`` URL query, validated against ``Options``.
    sim
        The shared simulation context (the virtual scene), when the session has one.
    device
        The rig's name of the device (for the scene's clock registry and messages).
    """

    plugin: ClassVar[str] = ""
    Options: ClassVar[type[EmulatorOptions]] = EmulatorOptions

    def __init__(self, options: Mapping[str, Any] | EmulatorOptions | None = None, *,
                 sim: Scene | None = None, device: str = "") -> None:
        if isinstance(options, EmulatorOptions):
            self.options = options
        else:
            self.options = self.parse_options(options or {})
        self.sim = sim
        #: The rig's name of the device this emulator stands in for.
        self.device = device or self.plugin
        self.stopping = timebase.Flag(f"{self.device} stopping")
        self.link: EmulatorLink | memlink.MemoryLinkEnd | None = None
        self._thread: threading.Thread | None = None
        self._tmpdir: tempfile.TemporaryDirectory[str] | None = None
        self._symlink: str | None = None
        self._listener: socket.socket | None = None
        self._plugged = timebase.Flag(f"{self.device} plugged")
        self._pipe_url: str | None = None
        self.driver_url = ""

    def own_scene(self, **private: Any) -> Scene:
        """The session's scene, or (running alone) a private one of this emulator's seed
        (``private``: its geometry options, such as ``spacing_mm``)."""
        if self.sim is not None:
            return self.sim
        from devices.sim.scene import Scene

        return Scene(seed=self.options.seed, devices=[self.device], **private)

    @classmethod
    def parse_options(cls, options: Mapping[str, Any]) -> EmulatorOptions:
        """Validate URL options, refusing unknown ones with the list of accepted ones."""
        try:
            return cls.Options.model_validate(dict(options))
        except ValidationError as err:
            first = err.errors()[0]
            key = ".".join(str(p) for p in first["loc"])
            accepted = ", ".join(sorted(cls.Options.model_fields))
            raise TransportURLError(
                f"sim://{cls.plugin}: option '{key}': {first['msg']} "
                f"(found {first.get('input')!r}); accepted options: {accepted}"
            ) from err

    # -- life cycle ----------------------------------------------------------------------

    @property
    def link_kind(self) -> str:
        """``pty``, ``tcp`` or ``memory`` (on a virtual time base)."""
        return "memory" if self._pipe_url is not None else str(self.options.link)

    def start(self) -> str:
        """Create the link, start the protocol thread, return the driver's URL."""
        if not timebase.current().real_io:
            self._pipe_url, pipe = memlink.register(f"{self.plugin}-{self.device}")
            self.link = memlink.MemoryLinkEnd(pipe)
            self.driver_url = self._pipe_url
            self._plugged.set()
        elif self.options.link == "pty":
            self._tmpdir = tempfile.TemporaryDirectory(prefix=f"touchrig-sim-{self.plugin}-")
            self._symlink = os.path.join(self._tmpdir.name, "ttySIM0")
            self._plug_pty()
            self.driver_url = self._symlink
        else:
            self._listener = socket.create_server(("127.0.0.1", 0))
            self._listener.settimeout(0.1)
            port = self._listener.getsockname()[1]
            self.driver_url = f"tcp://127.0.0.1:{port}"
            self._plugged.set()
        self._thread = timebase.start_thread(self._run, f"emulator-{self.plugin}-{self.device}")
        log.debug("emulator %s listening at %s", self.plugin, self.driver_url)
        return self.driver_url

    def stop(self) -> None:
        """Stop the protocol thread and remove the link. Idempotent."""
        self.stopping.set()
        self._plugged.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            timebase.join(self._thread, 5)
        if self.link is not None:
            self.link.close()
        if self._pipe_url is not None:
            memlink.unregister(self._pipe_url.removeprefix("mem://"))
        if self._slave_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._slave_fd)
            self._slave_fd = None
        if self._listener is not None:
            self._listener.close()
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    _slave_fd: int | None = None

    def _plug_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        if self._slave_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._slave_fd)
        # Keep a slave fd so that writes before the driver opens do not fail with EIO.
        self._slave_fd = slave
        assert self._symlink is not None
        tmp = self._symlink + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self._symlink)
        self.link = EmulatorLink(master)
        self._plugged.set()

    def unplug(self) -> None:
        """Pull the cable: close the emulator's end; the driver sees the port vanish."""
        self._plugged.clear()
        if self.link is not None:
            self.link.close()
        if self._slave_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._slave_fd)
            self._slave_fd = None
        if self._symlink is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._symlink)

    def replug(self) -> None:
        """Plug the cable back: the same path appears again, the instrument restarts."""
        if self.link_kind != "pty":
            raise NotImplementedError("replug is available on pty links")
        self._plug_pty()

    # -- thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        while not self.stopping.is_set():
            if self.link_kind == "tcp" and not self._accept():
                continue
            if not self._plugged.wait(0.05):
                continue
            try:
                self.serve()
            except LinkClosedError:
                log.debug("emulator %s: link closed", self.plugin)
            except Exception:
                log.exception("emulator %s failed", self.plugin)
                return
            if self.link_kind == "memory":
                return
            if self.link_kind == "tcp" and self.link is not None:
                self.link.close()
                self.link = None
            elif not self.stopping.is_set():
                # pty unplugged: wait until it is plugged back
                self._plugged.wait(0.1)

    def _accept(self) -> bool:
        if self.link is not None and not self.link.closed:
            return True
        assert self._listener is not None
        try:
            conn, _ = self._listener.accept()
        except (TimeoutError, OSError):
            return False
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.link = EmulatorLink(conn.fileno(), sock=conn)
        return True

    @abc.abstractmethod
    def serve(self) -> None:
        """The protocol loop: answer commands, send data, until ``self.stopping`` is set.

        Raise (or let through) :class:`LinkClosedError` when the link goes away.
        """

    def sleep_until(self, t_monotonic: float) -> bool:
        """Sleep until ``t_monotonic`` (s, :func:`devices.timebase.monotonic`); False when
        stopping was requested meanwhile."""
        left = t_monotonic - timebase.monotonic()
        if left > 0:
            return not self.stopping.wait(left)
        return not self.stopping.is_set()
