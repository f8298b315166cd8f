"""Transports chosen by URL: a driver is handed a URL, never a hard-coded port.

URL grammar (each scheme refuses options it does not know, listing the ones it accepts):

``serial:///dev/ttyUSB0?baudrate=115200&parity=N&stopbits=1&bytesize=8&rtscts=0&xonxoff=0``
    A serial port through pyserial. A bare path (``/dev/ttyUSB0``, ``/dev/pts/3``, ``COM3``)
    means the same with the plugin's defaults.
``tcp://HOST:PORT?connect_timeout_s=3&nodelay=1``
    A TCP byte stream (network bridges, serial servers).
``usb://VID:PID?serial=...&interface=0&configuration=1&ep_out=0x02&ep_in=0x86``
    Bulk endpoints through pyusb, with the libusb of the ``libusb-package`` wheel.
``sim://PLUGIN?OPTIONS``
    Starts the plugin's in-process emulator on a real pseudo-terminal or loopback socket and
    opens the driver's end of it; the options are the emulator's (``seed=1``...).
``replay://FILE.mcap?topic=/laser/distance&speed=1&loop=0``
    Re-publishes recorded messages as the device's samples (handled by :class:`Device`
    through :mod:`devices.replay`; listed here so that one parser knows every scheme).
``can://INTERFACE/CHANNEL?bitrate=500000``
    A python-can bus (socketcan, pcan, kvaser, vector, serial, virtual...), opened by the
    ``can`` plugin; its options are validated there.
``mem://NAME``
    The driver's end of an emulator's in-memory link (:mod:`devices.memlink`), which
    ``sim://`` hands out on a virtual time base (``touchrig simulate``).
``udp://BIND_HOST:PORT?rcvbuf_bytes=1048576``
    A UDP socket listening for datagrams (network bridges that send, such as the
    ``tactarray`` bridge), opened by the plugin.
"""

from __future__ import annotations

import abc
import contextlib
import errno
import importlib
import logging
import os
import re
import select
import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlsplit

from devices import memlink
from devices.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceIOError,
    DeviceNotAvailableError,
    DeviceNotFoundError,
    TransportURLError,
)

log = logging.getLogger(__name__)

__all__ = [
    "SCHEMES",
    "ParsedURL",
    "SerialTransport",
    "SimTransport",
    "TcpTransport",
    "Transport",
    "UsbTransport",
    "open_transport",
    "parse_url",
]

_SERIAL_OPTIONS = {"baudrate", "bytesize", "parity", "stopbits", "rtscts", "xonxoff", "exclusive"}
_TCP_OPTIONS = {"connect_timeout_s", "nodelay"}
_USB_OPTIONS = {"serial", "interface", "configuration", "ep_out", "ep_in", "timeout_ms"}
_REPLAY_OPTIONS = {"topic", "speed", "loop"}

#: Every scheme with the options it accepts (``sim`` options belong to each emulator).
SCHEMES: dict[str, set[str] | None] = {
    "serial": _SERIAL_OPTIONS,
    "tcp": _TCP_OPTIONS,
    "usb": _USB_OPTIONS,
    "sim": None,
    "replay": _REPLAY_OPTIONS,
    "can": None,  # can://INTERFACE/CHANNEL?...: opened by the can plugin through python-can
    "udp": {"rcvbuf_bytes"},  # udp://BIND_HOST:PORT: datagram bridges, opened by the plugin
    "mem": set(),  # mem://NAME: an emulator's in-memory link (devices.memlink)
}

_BARE_PATH = re.compile(r"^(/|\./|\.\./|COM\d+$|\\\\\.\\)")


@dataclass(frozen=True)
class ParsedURL:
    """A transport URL split into scheme, target and options."""

    url: str
    scheme: str
    target: str
    options: dict[str, list[str]] = field(default_factory=dict)

    def one(self, key: str, default: str | None = None) -> str | None:
        """The single value of option ``key`` (the last one if repeated)."""
        values = self.options.get(key)
        return values[-1] if values else default


def parse_url(url: str) -> ParsedURL:
    """Split a transport URL and check its scheme and options.

    Raises
    ------
    TransportURLError
        For an unknown scheme or an option the scheme does not accept.
    """
    if _BARE_PATH.match(url):
        return ParsedURL(url, "serial", url, {})
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in SCHEMES:
        raise TransportURLError(
            f"unknown transport scheme in {url!r}; accepted: "
            + ", ".join(f"{s}://" for s in SCHEMES)
            + ", or a bare device path such as /dev/ttyUSB0"
        )
    if scheme == "serial":
        target = parts.path or parts.netloc
    elif scheme in {"replay", "can"}:
        target = parts.netloc + parts.path
    else:
        target = parts.netloc
    options = parse_qs(parts.query, keep_blank_values=True)
    accepted = SCHEMES[scheme]
    if accepted is not None:
        unknown = sorted(set(options) - accepted)
        if unknown:
            raise TransportURLError(
                f"{scheme}:// does not accept option(s) {', '.join(unknown)} in {url!r}; "
                f"accepted: {', '.join(sorted(accepted))}"
            )
    if not target:
        raise TransportURLError(f"{url!r} names no {'plugin' if scheme == 'sim' else 'target'}")
    return ParsedURL(url, scheme, target, options)


def _flag(value: str | None, *, url: str, key: str) -> bool:
    if value is None:
        return False
    v = value.lower()
    if v in {"1", "true", "yes", "on"}:
        return True
    if v in {"0", "false", "no", "off", ""}:
        return False
    raise TransportURLError(f"option {key}={value!r} in {url!r} must be 0 or 1")


def _number(value: str, *, url: str, key: str, kind: type = int) -> Any:
    try:
        return kind(int(value, 0) if kind is int else value)
    except ValueError:
        raise TransportURLError(
            f"option {key}={value!r} in {url!r} must be a {kind.__name__}"
        ) from None


class Transport(abc.ABC):
    """A byte stream to an instrument.

    ``read`` returns what arrived within the timeout (``b""`` for none) and raises
    :class:`DeviceDisconnectedError` when the peer went away.
    """

    def __init__(self, url: str, device: str) -> None:
        self.url = url
        self.device = device

    @abc.abstractmethod
    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        """Bytes that arrived within ``timeout_s``."""

    @abc.abstractmethod
    def write(self, data: bytes) -> None:
        """Send ``data``."""

    def flush_input(self) -> None:
        """Discard bytes waiting to be read."""
        while self.read(65536, 0.0):
            pass

    @abc.abstractmethod
    def close(self) -> None:
        """Release the port; idempotent."""

    def reopen(self) -> None:
        """Open again after a disconnect (same URL)."""
        raise DeviceInitError(self.device, f"{self.url} cannot be reopened")

    def set_baudrate(self, baudrate: int) -> None:
        """Change the line speed (serial transports only)."""
        raise DeviceInitError(self.device, f"{self.url} has no baud rate", setting="url")


class _FdTransport(Transport):
    """Reads with select + os.read on a POSIX file descriptor."""

    fd: int | None = None

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        if self.fd is None:
            raise DeviceDisconnectedError(self.device, f"{self.url} is closed")
        try:
            ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
            if not ready:
                return b""
            data = os.read(self.fd, max_bytes)
        except OSError as err:
            raise DeviceDisconnectedError(
                self.device, f"{self.url} went away ({err.strerror})",
                fix="Check the cable; touchrig reconnects when the port comes back",
            ) from err
        if not data:
            raise DeviceDisconnectedError(self.device, f"{self.url} reached end of file")
        return data


class SerialTransport(_FdTransport):
    """A serial port (or pseudo-terminal) through pyserial."""

    def __init__(self, url: str, device: str, path: str, settings: Mapping[str, Any]) -> None:
        super().__init__(url, device)
        self.path = path
        self.settings = dict(settings)
        self._serial: Any = None
        self._open()

    def _open(self) -> None:
        import serial

        if not os.path.exists(self.path) and not self.path.upper().startswith("COM"):
            raise DeviceNotFoundError(
                self.device,
                f"serial port {self.path} does not exist",
                setting="url",
                fix="Check the cable and power, then run `touchrig devices` to list attached "
                "ports",
            )
        try:
            self._serial = serial.Serial(self.path, timeout=0, write_timeout=2, **self.settings)
        except (serial.SerialException, ValueError) as err:
            raise DeviceInitError(
                self.device, f"cannot open serial port {self.path}: {err}", setting="url",
                fix="Is another program using it? Is your user in the dialout group?",
            ) from err
        try:
            self.fd = self._serial.fileno()
        except Exception:  # non-POSIX: fall back to pyserial reads
            self.fd = None

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        if self.fd is not None:
            return super().read(max_bytes, timeout_s)
        if self._serial is None:
            raise DeviceDisconnectedError(self.device, f"{self.url} is closed")
        self._serial.timeout = timeout_s
        return bytes(self._serial.read(max(1, min(max_bytes, self._serial.in_waiting or 1))))

    def write(self, data: bytes) -> None:
        if self._serial is None:
            raise DeviceDisconnectedError(self.device, f"{self.url} is closed")
        try:
            self._serial.write(data)
        except Exception as err:
            raise DeviceDisconnectedError(self.device, f"write to {self.url} failed: {err}") \
                from err

    def set_baudrate(self, baudrate: int) -> None:
        self._serial.baudrate = baudrate
        self.settings["baudrate"] = baudrate

    def set_rts(self, level: bool) -> bool:
        """Drive the RTS line; False where the port has none (a pseudo-terminal)."""
        try:
            self._serial.rts = level
        except (OSError, ValueError):
            return False
        return True

    def close(self) -> None:
        if self._serial is not None:
            with contextlib.suppress(Exception):
                self._serial.close()
        self._serial = None
        self.fd = None

    def reopen(self) -> None:
        self.close()
        self._open()


class TcpTransport(_FdTransport):
    """A TCP byte stream."""

    def __init__(self, url: str, device: str, host: str, port: int, connect_timeout_s: float,
                 nodelay: bool) -> None:
        super().__init__(url, device)
        self.host, self.port = host, port
        self.connect_timeout_s = connect_timeout_s
        self.nodelay = nodelay
        self._sock: socket.socket | None = None
        self._open()

    def _open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), self.connect_timeout_s)
        except OSError as err:
            raise DeviceNotFoundError(
                self.device, f"cannot connect to {self.host}:{self.port} ({err})",
                setting="url", fix="Is the sender running and the address right?",
            ) from err
        if self.nodelay:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(True)
        self._sock = sock
        self.fd = sock.fileno()

    def write(self, data: bytes) -> None:
        if self._sock is None:
            raise DeviceDisconnectedError(self.device, f"{self.url} is closed")
        try:
            self._sock.sendall(data)
        except OSError as err:
            raise DeviceDisconnectedError(self.device, f"{self.url}: {err}") from err

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
            self._sock.close()
        self._sock = None
        self.fd = None

    def reopen(self) -> None:
        self.close()
        self._open()


def load_libusb() -> str:
    """Load the libusb shipped by ``libusb-package`` globally; return its path.

    pyusb's backend and open3d (which links ``libusb-1.0.so.0``) both find it afterwards,
    with nothing installed by apt.
    """
    import ctypes

    import libusb_package

    path = str(libusb_package.get_library_path())
    ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
    return path


class UsbTransport(Transport):
    """Bulk endpoints of a USB device through pyusb."""

    def __init__(self, url: str, device: str, vid: int, pid: int, options: ParsedURL, *,
                 find: Any = None) -> None:
        super().__init__(url, device)
        self._args = (vid, pid, options, find)
        try:
            import libusb_package
            import usb.core
        except ImportError as err:  # pragma: no cover - both are dependencies
            raise DeviceNotAvailableError(device, f"pyusb is not importable: {err}") from err
        backend = libusb_package.get_libusb1_backend()
        serial = options.one("serial")
        kwargs: dict[str, Any] = {"idVendor": vid, "idProduct": pid, "backend": backend}
        if serial:
            kwargs["serial_number"] = serial
        # ``find``: an emulator's pyusb stand-in (sim://PLUGIN?link=usb), else pyusb's own
        dev = (find or usb.core.find)(**kwargs)
        if dev is None:
            raise DeviceNotFoundError(
                device, f"no USB device {vid:04x}:{pid:04x}"
                + (f" with serial {serial}" if serial else "") + " is attached",
                setting="url", fix="Check the cable and run `touchrig devices`",
            )
        self._dev: Any = dev
        self.interface = _number(options.one("interface", "0") or "0", url=url, key="interface")
        configuration = _number(options.one("configuration", "1") or "1", url=url,
                                key="configuration")
        self.ep_out = _number(options.one("ep_out", "0x02") or "0x02", url=url, key="ep_out")
        self.ep_in = _number(options.one("ep_in", "0x86") or "0x86", url=url, key="ep_in")
        self.timeout_ms = _number(options.one("timeout_ms", "1000") or "1000", url=url,
                                  key="timeout_ms")
        try:
            with contextlib.suppress(NotImplementedError, usb.core.USBError):
                if dev.is_kernel_driver_active(self.interface):
                    dev.detach_kernel_driver(self.interface)
            dev.set_configuration(configuration)
        except usb.core.USBError as err:
            raise DeviceInitError(
                device, f"cannot configure USB {vid:04x}:{pid:04x}: {err}",
                fix="On Linux, add a udev rule giving your user access to the device",
            ) from err

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        import usb.core

        if self._dev is None:
            raise DeviceDisconnectedError(self.device, f"{self.url} is closed")
        try:
            data = self._dev.read(self.ep_in, max_bytes, timeout=max(1, int(timeout_s * 1000)))
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as err:
            if err.errno in (errno.ETIMEDOUT,):
                return b""
            raise DeviceDisconnectedError(self.device, f"{self.url}: {err}") from err
        return bytes(data)

    def write(self, data: bytes) -> None:
        import usb.core

        try:
            self._dev.write(self.ep_out, data, timeout=self.timeout_ms)
        except usb.core.USBError as err:
            raise DeviceIOError(self.device, f"USB write to {self.url} failed: {err}") from err

    def close(self) -> None:
        if self._dev is not None:
            import usb.util

            with contextlib.suppress(Exception):
                usb.util.dispose_resources(self._dev)
        self._dev = None

    def reopen(self) -> None:
        """Find the device again (after it was unplugged) and claim its endpoints."""
        self.close()
        vid, pid, options, find = self._args
        UsbTransport.__init__(self, self.url, self.device, vid, pid, options, find=find)


class MemoryTransport(Transport):
    """The driver's end of an emulator's in-memory link (``mem://NAME``)."""

    def __init__(self, url: str, device: str, name: str, settings: Mapping[str, Any]) -> None:
        super().__init__(url, device)
        pipe = memlink.lookup(name)
        if pipe is None:
            raise DeviceNotFoundError(device, f"no in-memory link {url}", setting="url",
                                      fix="mem:// links are made by sim:// emulators")
        self.pipe = pipe
        pipe.host_settings = dict(settings)

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        try:
            return self.pipe.driver_read(max_bytes, timeout_s)
        except memlink.MemoryLinkClosedError as err:
            raise DeviceDisconnectedError(self.device, f"{self.url} was closed") from err

    def write(self, data: bytes) -> None:
        try:
            self.pipe.driver_write(data)
        except memlink.MemoryLinkClosedError as err:
            raise DeviceDisconnectedError(self.device, f"{self.url} was closed") from err

    def set_baudrate(self, baudrate: int) -> None:
        assert self.pipe.host_settings is not None
        self.pipe.host_settings["baudrate"] = baudrate

    def close(self) -> None:
        pass  # the emulator owns the pipe

    def reopen(self) -> None:
        if self.pipe.closed:
            raise DeviceNotFoundError(self.device, f"{self.url} is closed")


class SimTransport(Transport):
    """A running emulator and the driver's end of its link; closing stops the emulator."""

    def __init__(self, url: str, device: str, emulator: Any, inner: Transport) -> None:
        super().__init__(url, device)
        self.emulator = emulator
        self.inner = inner

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        return self.inner.read(max_bytes, timeout_s)

    def write(self, data: bytes) -> None:
        self.inner.write(data)

    def set_baudrate(self, baudrate: int) -> None:
        self.inner.set_baudrate(baudrate)

    def reopen(self) -> None:
        self.inner.reopen()

    def close(self) -> None:
        try:
            self.inner.close()
        finally:
            self.emulator.stop()


def _serial_settings(parsed: ParsedURL, defaults: Mapping[str, Any]) -> dict[str, Any]:
    settings = dict(defaults)
    url = parsed.url
    if (v := parsed.one("baudrate")) is not None:
        settings["baudrate"] = _number(v, url=url, key="baudrate")
    if (v := parsed.one("bytesize")) is not None:
        settings["bytesize"] = _number(v, url=url, key="bytesize")
    if (v := parsed.one("parity")) is not None:
        if v.upper() not in {"N", "E", "O", "M", "S"}:
            raise TransportURLError(f"parity={v!r} in {url!r}: use N, E, O, M or S")
        settings["parity"] = v.upper()
    if (v := parsed.one("stopbits")) is not None:
        settings["stopbits"] = _number(v, url=url, key="stopbits", kind=float)
    for key in ("rtscts", "xonxoff", "exclusive"):
        if (v := parsed.one(key)) is not None:
            settings[key] = _flag(v, url=url, key=key)
    return settings


def emulator_class(plugin: str) -> Any:
    """The emulator class of a plugin, for ``sim://`` URLs."""
    from devices.registry import get_plugin

    cls = get_plugin(plugin)
    if not cls.emulator:
        raise TransportURLError(f"plugin '{plugin}' has no emulator; sim://{plugin} is not "
                                "available")
    module, _, name = cls.emulator.partition(":")
    return getattr(importlib.import_module(module), name)


def open_transport(
    url: str,
    *,
    device: str,
    plugin: str = "",
    sim: Any = None,
    serial_defaults: Mapping[str, Any] | None = None,
    connect_timeout_s: float = 5.0,
) -> Transport:
    """Open the transport a URL names.

    Parameters
    ----------
    url
        See the module docstring.
    device
        The rig's device name, for error messages.
    plugin
        The plugin asking; ``sim://`` URLs must name it (or another plugin's emulator).
    sim
        Simulation context handed to an emulator.
    serial_defaults
        pyserial settings used unless the URL overrides them (``{"baudrate": 115200}``).
    connect_timeout_s
        How long a ``sim://`` or ``tcp://`` peer may take to accept, in s.

    Raises
    ------
    TransportURLError
        Malformed URL, unknown scheme or option.
    DeviceNotFoundError
        The port, host or USB device does not exist.
    """
    parsed = parse_url(url)
    if parsed.scheme == "serial":
        return SerialTransport(url, device, parsed.target,
                               _serial_settings(parsed, serial_defaults or {}))
    if parsed.scheme == "tcp":
        host, _, port = parsed.target.rpartition(":")
        if not host or not port.isdigit():
            raise TransportURLError(f"{url!r}: expected tcp://HOST:PORT")
        timeout = float(parsed.one("connect_timeout_s") or connect_timeout_s)
        nodelay = _flag(parsed.one("nodelay", "1"), url=url, key="nodelay")
        return TcpTransport(url, device, host.strip("[]"), int(port), timeout, nodelay)
    if parsed.scheme == "usb":
        m = re.fullmatch(r"([0-9a-fA-F]{4}):([0-9a-fA-F]{4})", parsed.target)
        if not m:
            raise TransportURLError(f"{url!r}: expected usb://VID:PID in hex, e.g. usb://04b4:1005")
        return UsbTransport(url, device, int(m.group(1), 16), int(m.group(2), 16), parsed)
    if parsed.scheme == "mem":
        return MemoryTransport(url, device, parsed.target, serial_defaults or {})
    if parsed.scheme == "sim":
        cls = emulator_class(parsed.target)
        options = {k: v[-1] for k, v in parsed.options.items()}
        if options.get("link") == "usb" and hasattr(cls, "usb_stand_in"):
            # the emulator's pyusb look-alike, opened through the real USB transport
            del options["link"]
            standin = cls.usb_stand_in(options, sim=sim, device=device)
            return UsbTransport(url, device, standin.idVendor, standin.idProduct,
                                ParsedURL(url, "usb", "", {}), find=standin.find)
        emulator = cls(options, sim=sim, device=device)
        driver_url = emulator.start()
        try:
            inner = _connect_retry(driver_url, device, serial_defaults, connect_timeout_s)
        except BaseException:
            emulator.stop()
            raise
        return SimTransport(url, device, emulator, inner)
    raise TransportURLError(f"{url!r}: {parsed.scheme}:// is opened by the device, not here")


def _connect_retry(url: str, device: str, serial_defaults: Mapping[str, Any] | None,
                   timeout_s: float) -> Transport:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return open_transport(url, device=device, serial_defaults=serial_defaults,
                                  connect_timeout_s=timeout_s)
        except DeviceNotFoundError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)
