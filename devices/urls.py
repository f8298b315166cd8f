"""Transport URLs: one parser for every scheme, with no dependency but the error tree.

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
    Re-publishes recorded messages as the device's samples (:mod:`devices.replay`, built by
    :func:`devices.factory.make_device`).
``can://INTERFACE/CHANNEL?bitrate=500000``
    A python-can bus (socketcan, pcan, kvaser, vector, serial, virtual...), opened by the
    ``can`` plugin; :func:`parse_can_url` checks its grammar and options.
``udp://BIND_HOST:PORT?rcvbuf_bytes=1048576``
    A UDP socket listening for datagrams (network bridges that send, such as the
    ``tactarray`` bridge), opened by the plugin.
``mem://NAME``
    The driver's end of an emulator's in-memory link (:mod:`devices.memlink`), which
    ``sim://`` hands out on a virtual time base (``touchrig simulate``).

Opening a URL is :mod:`devices.transport`'s job; this module only splits and checks them, so
that every layer (config checks, the device factory, drivers, replay) can parse a URL without
importing a transport, a driver or the registry.
"""

from __future__ import annotations

import re
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlsplit

from devices.errors import SettingsError, TransportURLError

__all__ = [
    "CAN_URL_OPTIONS",
    "SCHEMES",
    "CanURL",
    "CanURLError",
    "ParsedURL",
    "parse_can_url",
    "parse_url",
    "scheme_of",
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
    "can": None,  # can://INTERFACE/CHANNEL?...: checked by parse_can_url (errors name the device)
    "udp": {"rcvbuf_bytes"},  # udp://BIND_HOST:PORT: datagram bridges, opened by the plugin
    "mem": set(),  # mem://NAME: an emulator's in-memory link (devices.memlink, virtual time)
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


def scheme_of(url: str) -> str:
    """The scheme of a URL (``serial`` for a bare device path), without checking options.

    Raises
    ------
    TransportURLError
        For an unknown scheme.
    """
    return parse_url(url).scheme


#: Options of ``can://`` URLs: name -> (type, meaning).
CAN_URL_OPTIONS: dict[str, tuple[str, str]] = {
    "bitrate": ("int", "nominal bit rate, bit/s"),
    "data_bitrate": ("int", "CAN FD data-phase bit rate, bit/s"),
    "fd": ("flag", "1: open the bus in CAN FD mode"),
    "serial": ("int", "serial number of the adapter to open (kvaser, vector)"),
    "app_name": ("str", "Vector application name (vector)"),
    "tty_baudrate": ("int", "serial line speed of an slcan adapter, baud"),
    "baudrate": ("int", "serial line speed of a `serial` interface adapter, baud"),
}
_SERIAL_LIKE = {"serial", "slcan", "robotell", "seeedstudio"}


class CanURLError(TransportURLError, SettingsError):
    """A ``can://`` URL the plugin refuses: a transport URL error that names the device.

    Both a :class:`~devices.errors.TransportURLError` (what every scheme raises for an
    unknown option) and a :class:`~devices.errors.SettingsError` (so the session reports it
    as a device that cannot be created, naming the device and ``url``).
    """


@dataclass(frozen=True)
class CanURL:
    """A parsed ``can://`` URL.

    Attributes
    ----------
    interface
        python-can interface name.
    channel
        The interface's channel.
    options
        Typed URL options, as keyword arguments of ``can.Bus``.
    """

    interface: str
    channel: str
    options: dict[str, Any]


def _url_error(device: str, url: str, problem: str) -> CanURLError:
    accepted = ", ".join(sorted(CAN_URL_OPTIONS))
    return CanURLError(
        device, f"{problem} in {url!r}", setting="url",
        fix=f"Write can://INTERFACE/CHANNEL?OPTIONS, e.g. can://socketcan/can0?bitrate=500000 "
        f"or can://pcan/PCAN_USBBUS1; accepted options: {accepted}")


def parse_can_url(url: str, *, device: str, interfaces: Collection[str],
                  library: str = "python-can") -> CanURL:
    """Split and check a ``can://INTERFACE/CHANNEL?OPTIONS`` URL.

    Parameters
    ----------
    url
        The URL.
    device
        The rig's device name, for error messages.
    interfaces
        The interface names the CAN library accepts (python-can's ``VALID_INTERFACES``).
    library
        The library and its version, for the message listing ``interfaces``.

    Raises
    ------
    CanURLError
        For another scheme, an unknown interface (listing ``interfaces``), a missing channel,
        an unknown option (listing the accepted ones) or a value of the wrong type.
    """
    try:
        parsed = parse_url(url)
    except TransportURLError as err:
        raise _url_error(device, url, str(err)) from err
    if parsed.scheme != "can":
        raise _url_error(device, url, f"the can plugin opens can:// URLs, not "
                         f"{parsed.scheme}://")
    interface, _, channel = parsed.target.partition("/")
    interface = interface.lower()
    valid = sorted(interfaces)
    if interface not in valid:
        raise CanURLError(
            device, f"{library.split(maxsplit=1)[0]} has no interface '{interface}' (in {url!r})",
            setting="url (interface)",
            fix=f"Interfaces of {library}: {', '.join(valid)}")
    if interface in _SERIAL_LIKE and channel.startswith("dev/"):
        channel = "/" + channel
    if not channel:
        raise _url_error(device, url, f"no channel after can://{interface}/")
    unknown = sorted(set(parsed.options) - set(CAN_URL_OPTIONS))
    if unknown:
        raise _url_error(device, url, f"can:// does not accept option(s) {', '.join(unknown)}")
    options = {key: _can_option(key, values[-1], device=device, url=url)
               for key, values in parsed.options.items()}
    return CanURL(interface, channel, options)


def _can_option(key: str, value: str, *, device: str, url: str) -> Any:
    """The typed value of one ``can://`` option."""
    kind = CAN_URL_OPTIONS[key][0]
    if kind == "int":
        try:
            number = int(value, 0)
        except ValueError:
            raise _url_error(device, url, f"option {key}={value!r} must be an integer "
                             f"({CAN_URL_OPTIONS[key][1]})") from None
        if number <= 0:
            raise _url_error(device, url, f"option {key}={value!r} must be positive")
        return number
    if kind == "flag":
        if value.lower() not in {"0", "1", "true", "false", "yes", "no", "on", "off"}:
            raise _url_error(device, url, f"option {key}={value!r} must be 0 or 1")
        return value.lower() in {"1", "true", "yes", "on"}
    return value
