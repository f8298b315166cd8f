"""Driver of the generic CAN-bus plugin (``can``): every frame, DBC-decoded signals, bus health.

URL
---
``can://INTERFACE/CHANNEL?bitrate=500000&data_bitrate=2000000&fd=0``

``INTERFACE`` is a python-can interface (socketcan, pcan, kvaser, vector, ixxat, gs_usb,
serial, slcan, virtual...; ``touchrig devices`` says whether the plugin can run here) and
``CHANNEL`` its channel (``can0``, ``PCAN_USBBUS1``, ``0``; a serial port keeps its leading
slash: ``can://slcan//dev/ttyACM0``). The bus is opened with python-can's configuration files
ignored, so the rig alone says how. Accepted options (anything else is refused, listing
these): see :data:`URL_OPTIONS`.

Streams
-------
``frames``
    Every frame received, in arrival order: arbitration id, extended flag, dlc (data length
    in bytes, as python-can gives it), data as hex, error/remote/FD flags, direction and
    channel (JSON Schema ``touchrig.CanFrame``). Irregular: no nominal rate.
``<Message>``
    One stream per decoded DBC message (``ForceSensor``): its signals in physical units
    (see :mod:`devices.can.dbc`), nominal rate from the DBC cycle time.
``status``
    Every ``status_interval_s``: the bus state as python-can reports it and running counts
    of frames, error frames, overruns, bus errors, bus-off, decode errors and frames of ids
    the DBC does not know.

Errors, error frames, overruns and bus-state changes are also events (:meth:`CanBus.pop_events`,
written to ``/session/events``): the first of a kind at once, then at most one per kind per
``status_interval_s`` carrying how many happened since (``count``) and in all (``total``).
Bus-off (an error frame or ``BusState.ERROR``) and an interface that keeps failing
(``max_consecutive_errors`` receive errors in a row: unplugged, link down) raise
:class:`~devices.errors.DeviceDisconnectedError`, after the frames already received, so the
session reconnects with backoff.

Time base
---------
``device_time_ns`` is python-can's ``Message.timestamp``. Interfaces whose adapter stamps
frames with its own clock (pcan, kvaser, vector, ixxat, neovi, etas, nixnet, nican, systec,
gs_usb, canalystii, usb2can, cantact, and serial with the adapter's 1 ms stamp) give
hardware time; python-can anchors it to UTC at open, but it runs at the adapter's rate. The
others stamp on the host: socketcan with the kernel's receive time (``SO_TIMESTAMPNS``),
virtual with ``time.time()`` when the sender called ``send()``, slcan, robotell,
seeedstudio, iscan and neousys with ``time.time()`` on receipt, udp_multicast with the
datagram's receive time, socketcand with the server's clock. Host-based times are flagged
``device_time_derived`` (and ``timestamp_source: host`` in ``status``); ``settings.timestamps``
overrides the table. A frame without a timestamp (0) gets ``time.time()``, also flagged.

Sequence numbers are per stream, counted by the plugin (gaps are frames lost after python-can
handed them over); a DBC rolling-counter signal named in ``sequence_signals`` gives a decoded
stream the sender's own count, so frames lost on the bus show as gaps too.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import re
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import can
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.can.dbc import DbcError, MessageDecoder, build_decoders, load_dbc
from devices.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceInitError,
    DeviceNotAvailableError,
    DeviceNotFoundError,
    SettingsError,
)
from devices.schemas import json_schema
from devices.urls import CAN_URL_OPTIONS, CanURL, CanURLError
from devices.urls import parse_can_url as _parse_can_url

log = logging.getLogger(__name__)

__all__ = ["INTERFACES", "URL_OPTIONS", "CanBus", "CanFilter", "CanSettings", "CanURL",
           "CanURLError", "InterfaceInfo", "parse_can_url"]


# -- interfaces ------------------------------------------------------------------------------


@dataclass(frozen=True)
class InterfaceInfo:
    """What touchrig knows of one python-can interface.

    Attributes
    ----------
    hardware_time
        True when ``Message.timestamp`` comes from the adapter's own clock.
    clock
        How the timestamp is made, for humans.
    needs
        What must be installed for the interface to open.
    """

    hardware_time: bool
    clock: str
    needs: str


_ON_RECEIPT = "time.time() on receipt in python-can (host clock)"
_SERIAL_PORT = "pyserial (installed) and the adapter on a serial port (`touchrig devices` " \
    "lists them)"

#: Timestamp source and requirements of the interfaces python-can ships.
INTERFACES: dict[str, InterfaceInfo] = {
    "socketcan": InterfaceInfo(False, "kernel receive time, SO_TIMESTAMPNS (host clock)",
                               "Linux with SocketCAN: the adapter's kernel module loaded and "
                               "the link up (`sudo ip link set can0 up type can bitrate "
                               "500000`)"),
    "pcan": InterfaceInfo(True, "PCAN adapter clock",
                          "the PEAK PCAN-Basic library (PCANBasic.dll on Windows, libpcanbasic "
                          "from peak-system.com on Linux and macOS); on Linux the peak_usb "
                          "kernel module with interface socketcan needs no library"),
    "kvaser": InterfaceInfo(True, "Kvaser adapter clock",
                            "Kvaser CANlib (Kvaser Drivers for Windows, linuxcan on Linux, "
                            "from kvaser.com)"),
    "vector": InterfaceInfo(True, "Vector adapter clock",
                            "the Vector XL Driver Library (vxlapi64.dll; Windows only) and "
                            "the Vector driver setup"),
    "ixxat": InterfaceInfo(True, "IXXAT adapter clock", "the IXXAT VCI driver from HMS"),
    "neovi": InterfaceInfo(True, "Intrepid adapter clock",
                           "`pip install python-ics` and the Intrepid neoVI driver"),
    "etas": InterfaceInfo(True, "ETAS adapter clock", "the ETAS BOA driver"),
    "nixnet": InterfaceInfo(True, "NI-XNET adapter clock",
                            "the NI-XNET driver and `pip install nixnet`"),
    "nican": InterfaceInfo(True, "NI-CAN adapter clock", "the NI-CAN driver (Windows)"),
    "systec": InterfaceInfo(True, "SYS TEC adapter clock (1 ms)",
                            "the SYS TEC USB-CANmodul driver (Windows)"),
    "gs_usb": InterfaceInfo(True, "adapter clock (candleLight/gs_usb, 1 us)",
                            "`pip install gs_usb` and USB access to the adapter (a udev rule "
                            "on Linux)"),
    "canalystii": InterfaceInfo(True, "adapter clock (100 us)", "`pip install canalystii`"),
    "usb2can": InterfaceInfo(True, "8devices adapter clock",
                             "the 8devices USB2CAN driver (usb2can.dll, Windows)"),
    "cantact": InterfaceInfo(True, "CANtact adapter clock", "`pip install cantact`"),
    "serial": InterfaceInfo(True, "the adapter's stamp in the serial frame (1 ms)",
                            _SERIAL_PORT),
    "virtual": InterfaceInfo(False, "time.time() when the sender called send() (host clock)",
                             "nothing: it is part of python-can"),
    "slcan": InterfaceInfo(False, _ON_RECEIPT, _SERIAL_PORT),
    "robotell": InterfaceInfo(False, _ON_RECEIPT, _SERIAL_PORT),
    "seeedstudio": InterfaceInfo(False, _ON_RECEIPT, _SERIAL_PORT),
    "iscan": InterfaceInfo(False, _ON_RECEIPT, "the ISCAN driver (Windows)"),
    "neousys": InterfaceInfo(False, _ON_RECEIPT, "the Neousys WDT_DIO driver"),
    "udp_multicast": InterfaceInfo(False, "kernel receive time of the datagram (host clock)",
                                   "`pip install msgpack`"),
    "socketcand": InterfaceInfo(False, "the socketcand server's clock (host clock)",
                                "a socketcand server reachable on the network"),
}
_UNKNOWN_INTERFACE = InterfaceInfo(False, "unknown (assumed host clock)",
                                   "the driver named in the interface's documentation")


def _interface_info(interface: str) -> InterfaceInfo:
    return INTERFACES.get(interface, _UNKNOWN_INTERFACE)


# -- URL -------------------------------------------------------------------------------------

#: URL options the plugin accepts: name -> (type, meaning); the grammar is in devices.urls.
URL_OPTIONS = CAN_URL_OPTIONS


def parse_can_url(url: str, *, device: str) -> CanURL:
    """Split and check a ``can://INTERFACE/CHANNEL?OPTIONS`` URL against python-can's
    interfaces (:func:`devices.urls.parse_can_url`).

    Raises
    ------
    CanURLError
        For another scheme, an unknown interface, a missing channel or a bad option.
    """
    return _parse_can_url(url, device=device, interfaces=can.VALID_INTERFACES,
                          library=f"python-can {can.__version__}")


# -- settings --------------------------------------------------------------------------------


def _as_int(value: Any) -> Any:
    """Accept ``0x100`` written as a string (YAML writes hex as int already)."""
    if isinstance(value, str):
        try:
            return int(value, 0)
        except ValueError:
            return value
    return value


_CanId = Annotated[int, BeforeValidator(_as_int), Field(ge=0, le=0x1FFFFFFF)]


class CanFilter(BaseModel):
    """One receive filter: a frame passes when ``id & can_mask == can_id & can_mask``.

    Attributes
    ----------
    can_id
        Identifier to match (``0x100``).
    can_mask
        Bits of the identifier that must match (``0x7FF``: all of an 11-bit id).
    extended
        Match only 29-bit (True) or only 11-bit (False) ids; both when left out.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    can_id: _CanId
    can_mask: _CanId = 0x1FFFFFFF
    extended: bool | None = None


class CanSettings(DeviceSettings):
    """Settings of the ``can`` plugin."""

    #: DBC file of the bus; its messages become decoded streams. Raw frames only when None.
    dbc: str | None = None
    #: DBC messages to decode, by name; every message of the DBC when None.
    messages: list[str] | None = None
    #: Message name -> the signals to keep (every signal of a message not listed).
    signals: dict[str, list[str]] = Field(default_factory=dict)
    #: Message name -> its rolling-counter signal, whose unwrapped value is the sequence.
    sequence_signals: dict[str, str] = Field(default_factory=dict)
    #: Receive filters (python-can ``can_filters``); every frame when empty.
    filters: list[CanFilter] = Field(default_factory=list)
    #: Nominal bit rate, bit/s (or ``?bitrate=`` in the URL).
    bitrate: int | None = Field(None, gt=0, le=1_000_000)
    #: CAN FD data-phase bit rate, bit/s (or ``?data_bitrate=`` in the URL).
    data_bitrate: int | None = Field(None, gt=0, le=16_000_000)
    #: Open the bus in CAN FD mode (or ``?fd=1`` in the URL).
    fd: bool | None = None
    #: Where device time comes from: the interface table (auto), or forced.
    timestamps: Literal["auto", "hardware", "host"] = "auto"
    #: Period of the status stream and of aggregated error events, in s.
    status_interval_s: float = Field(1.0, ge=0.1, le=60)
    #: Receive errors in a row after which the interface counts as gone (disconnected).
    max_consecutive_errors: int = Field(5, ge=1, le=1000)

    @field_validator("dbc")
    @classmethod
    def _dbc_loads(cls, value: str | None) -> str | None:
        if value is not None:
            load_dbc(value)  # DbcError (a ValueError) names the file and the setting
        return value

    @model_validator(mode="after")
    def _selection_exists(self) -> CanSettings:
        if self.dbc is None:
            for key in ("messages", "signals", "sequence_signals"):
                if getattr(self, key):
                    raise DbcError(f"settings.{key} selects DBC messages, but no DBC file is "
                                   "given", setting=f"settings.{key}",
                                   fix="Give settings.dbc, the path of the bus's DBC file")
            return self
        build_decoders(load_dbc(self.dbc), path=self.dbc, messages=self.messages,
                       signals=self.signals, sequence_signals=self.sequence_signals)
        return self


# -- schemas ---------------------------------------------------------------------------------

_FRAME_SCHEMA = json_schema(
    "touchrig.CanFrame",
    {
        "arbitration_id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF,
                           "description": "CAN identifier, 11 or 29 bits (for error frames "
                           "the interface's error class)"},
        "is_extended_id": {"type": "boolean", "description": "29-bit identifier"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 64,
                "description": "data length, bytes (python-can's dlc)"},
        "data_hex": {"type": "string", "pattern": "^([0-9a-f]{2})*$",
                     "description": "data bytes as lower-case hex"},
        "is_error_frame": {"type": "boolean"},
        "is_remote_frame": {"type": "boolean"},
        "is_fd": {"type": "boolean", "description": "CAN FD frame"},
        "bitrate_switch": {"type": "boolean", "description": "CAN FD bit rate switch"},
        "error_state_indicator": {"type": "boolean", "description": "CAN FD ESI flag"},
        "is_rx": {"type": "boolean", "description": "received (false: sent by this host)"},
        "channel": {"type": "string", "description": "the interface's channel"},
    },
    title="One raw CAN frame as received",
)

_STATUS_COUNTS = ("frames", "error_frames", "overruns", "bus_errors", "bus_off",
                  "decode_errors", "unknown_id_frames")

_STATUS_SCHEMA = json_schema(
    "touchrig.CanStatus",
    {
        "state": {"type": "string", "enum": ["active", "passive", "error", "unknown"],
                  "description": "bus state as python-can reports it (error: bus-off; "
                  "interfaces without a state report active)"},
        "timestamp_source": {"type": "string", "enum": ["hardware", "host"]},
        "frames_per_s": {"type": "number", "description": "frames received since the last "
                         "status over the interval, 1/s"},
        **{k: {"type": "integer", "minimum": 0, "description": f"{k.replace('_', ' ')} since "
               "open (running count)"} for k in _STATUS_COUNTS},
    },
    title="CAN bus health",
)

# socketcan error-frame layout (linux/can/error.h), also used for frames sent on a virtual bus
_ERR_CLASSES = {0x001: "tx_timeout", 0x002: "lost_arbitration", 0x004: "controller",
                0x008: "protocol", 0x010: "transceiver", 0x020: "no_ack", 0x040: "bus_off",
                0x080: "bus_error", 0x100: "restarted", 0x200: "counters"}
_ERR_BUSOFF = 0x040
_ERR_CRTL = 0x004
_CRTL_OVERFLOW = 0x01 | 0x02  # CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW
_SOCKETCAN_ERROR_LAYOUT = {"socketcan", "virtual"}


# -- the device ------------------------------------------------------------------------------


class CanBus(Device):
    """Any python-can bus: every frame, DBC-decoded signals, bus health and error events.

    See the module docstring for the URL, streams, events and time base.
    """

    plugin: ClassVar[str] = "can"
    Settings: ClassVar[type[DeviceSettings]] = CanSettings
    needs_transport: ClassVar[bool] = False
    settings: CanSettings

    def __init__(
        self,
        name: str,
        url: str | None = None,
        settings: Mapping[str, Any] | None = None,
        *,
        sim: Any = None,
    ) -> None:
        if not url:
            raise DeviceInitError(
                name, "plugin 'can' needs a URL naming the bus", setting="url",
                fix="Give url: can://socketcan/can0, can://pcan/PCAN_USBBUS1?bitrate=500000, "
                "can://kvaser/0, can://vector/0 or can://virtual/NAME")
        super().__init__(name, url, settings, sim=sim)
        s = self.settings
        self._lock = threading.Lock()
        self._events: list[dict[str, Any]] = []
        self._bus: can.BusABC | None = None
        self._failure: DeviceError | None = None
        self._dbc_bytes = b""
        self._decoders: dict[tuple[int, bool], MessageDecoder] = {}
        if s.dbc is not None:
            self._dbc_bytes = Path(s.dbc).read_bytes()
            for d in build_decoders(load_dbc(s.dbc), path=s.dbc, messages=s.messages,
                                    signals=s.signals, sequence_signals=s.sequence_signals):
                self._decoders[(d.frame_id, d.is_extended)] = d
        self.bus_url = parse_can_url(self.url, device=name)
        self._kwargs: dict[str, Any] = self._bus_kwargs(self.bus_url)
        info = _interface_info(self.bus_url.interface)
        hardware = info.hardware_time if s.timestamps == "auto" else s.timestamps == "hardware"
        #: ``hardware`` or ``host``: where ``device_time_ns`` comes from.
        self.timestamp_source = "hardware" if hardware else "host"
        self._seq: dict[str, int] = {}
        self._counts = dict.fromkeys(_STATUS_COUNTS, 0)
        self._pending_events: dict[str, dict[str, Any]] = {}
        self._last_event_s: dict[str, float] = {}
        self._consecutive_errors = 0
        self._state_name = "unknown"
        self._next_status_s = 0.0
        self._last_status_s = 0.0
        self._frames_at_status = 0

    # -- settings and description --------------------------------------------------------

    @classmethod
    def validate_settings(cls, settings: Mapping[str, Any], *, device: str) -> Any:
        """Validate ``settings``; DBC problems name the file, the setting and the fix.

        Raises
        ------
        SettingsError
            For an unknown or bad setting, or a DBC file that is missing, invalid or lacks a
            selected message or signal.
        """
        try:
            return cls.Settings.model_validate(dict(settings))
        except ValidationError as err:
            for e in err.errors():
                cause = (e.get("ctx") or {}).get("error")
                if isinstance(cause, DbcError):
                    raise SettingsError(device, cause.problem, setting=cause.setting,
                                        fix=cause.fix) from err
        return super().validate_settings(settings, device=device)

    @classmethod
    def available(cls) -> tuple[bool, str]:
        """python-can is a dependency; DBC decoding needs cantools."""
        try:
            import cantools

            dbc = f"cantools {cantools.__version__} for DBC decoding"
        except ImportError:
            dbc = "DBC decoding needs `pip install cantools`"
        return True, (f"python-can {can.__version__} ({dbc}); each interface needs its own "
                      "driver (virtual needs none; socketcan needs a Linux CAN link)")

    def _bus_kwargs(self, bus_url: CanURL) -> dict[str, Any]:
        s = self.settings
        kwargs = dict(bus_url.options)
        for key in ("bitrate", "data_bitrate", "fd"):
            mine = getattr(s, key)
            if mine is None:
                continue
            if key in kwargs and kwargs[key] != mine:
                raise SettingsError(
                    self.name, f"{key} is {kwargs[key]} in the URL but {mine} in the settings",
                    setting=f"settings.{key}", fix=f"Give {key} in one place only")
            kwargs[key] = mine
        if s.filters:
            kwargs["can_filters"] = [
                {"can_id": f.can_id, "can_mask": f.can_mask,
                 **({} if f.extended is None else {"extended": f.extended})}
                for f in s.filters]
        return kwargs

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        info = _interface_info(self.bus_url.interface)
        where = f"{self.bus_url.interface} {self.bus_url.channel}"
        host = self.timestamp_source == "host"  # frames stamped by the host, not the adapter
        specs = [StreamSpec(
            "frames", _FRAME_SCHEMA, None,
            {"arbitration_id": "", "dlc": "bytes", "data_hex": "hex"},
            description=f"every frame on {where}; device time: {info.clock}",
            device_time_derived=host)]
        for d in self._decoders.values():
            specs.append(StreamSpec(
                d.stream, d.schema, d.rate_hz, d.units,
                description=f"{d.message.name} decoded with {Path(s.dbc or '').name}",
                device_time_derived=host))
        specs.append(StreamSpec(
            "status", _STATUS_SCHEMA, 1.0 / s.status_interval_s,
            {"frames_per_s": "1/s", **dict.fromkeys(_STATUS_COUNTS, "count")},
            description=f"bus state and error counts of {where}", device_time_derived=True))
        return specs

    def resolved_settings(self) -> dict[str, Any]:
        """Settings as applied, with the bus as opened and the DBC's digest."""
        out = super().resolved_settings()
        out["applied"] = {
            "interface": self.bus_url.interface, "channel": self.bus_url.channel,
            "bus_options": {k: v for k, v in self._kwargs.items() if k != "can_filters"},
            "timestamp_source": self.timestamp_source,
            "clock": _interface_info(self.bus_url.interface).clock,
            "dbc_sha256": hashlib.sha256(self._dbc_bytes).hexdigest() if self._dbc_bytes
            else "",
        }
        return out

    def calibration_files(self) -> dict[str, bytes]:
        """The DBC file, attached to the session so that frames can be decoded again."""
        if self.settings.dbc is None:
            return {}
        return {Path(self.settings.dbc).name: self._dbc_bytes}

    # -- life cycle ------------------------------------------------------------------------

    def _open(self) -> None:
        u = self.bus_url
        info = _interface_info(u.interface)
        try:
            bus = can.Bus(channel=u.channel, interface=u.interface, ignore_config=True,
                          **self._kwargs)
        except Exception as err:
            raise self._open_error(err, info) from err
        self._bus = bus
        self._consecutive_errors = 0
        self._failure = None
        self._state_name = "unknown"
        log.info("%s: opened %s channel %s (%s); device time: %s", self.name, u.interface,
                 u.channel, getattr(bus, "channel_info", ""), info.clock)

    def _open_error(self, err: Exception, info: InterfaceInfo) -> DeviceError:
        u = self.bus_url
        what = f"python-can interface '{u.interface}' channel '{u.channel}'"
        setting = f"url (interface '{u.interface}')"
        code = _errno_of(err)
        text = str(err) or type(err).__name__
        if isinstance(err, NameError):  # python-can's ctypes wrappers when the library is absent
            text = f"its driver library did not load ({text})"
        needs = f"The '{u.interface}' interface needs {info.needs}"
        if isinstance(err, can.CanInterfaceNotImplementedError | ImportError | NameError) or \
                code in {errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT} or \
                (isinstance(err, OSError) and code is None and
                 re.search(r"librar|\.dll|\.so\b|not found", text, re.IGNORECASE)):
            return DeviceNotAvailableError(
                self.name, f"{what} cannot run on this machine: {text}", setting=setting,
                fix=f"{needs}. `touchrig devices` shows what this machine can run")
        if code in {errno.ENOENT, errno.ENODEV, errno.ENXIO, errno.ENETDOWN}:
            return DeviceNotFoundError(
                self.name, f"{what} does not exist or is down: {text}", setting="url (channel)",
                fix="Check the adapter's cable and power and the channel name (`touchrig "
                "devices` lists serial ports; `ip link` lists socketcan links, which must be "
                "up)")
        if code in {errno.EACCES, errno.EPERM}:
            return DeviceInitError(
                self.name, f"no permission to open {what}: {text}", setting="url (channel)",
                fix="Add your user to the dialout group or give it a udev rule for the adapter")
        if code == errno.EBUSY:
            return DeviceInitError(self.name, f"{what} is in use: {text}",
                                   setting="url (channel)",
                                   fix="Close the other program using the adapter")
        if isinstance(err, ValueError | TypeError):
            return SettingsError(
                self.name, f"{what} refused the bus options {self._kwargs}: {text}",
                setting="url (options)",
                fix=f"Accepted URL options: {', '.join(sorted(URL_OPTIONS))}; check the "
                "interface's documentation for the values it supports")
        return DeviceInitError(
            self.name, f"cannot open {what}: {text}", setting=setting,
            fix=f"Is the adapter attached and the channel right? {needs}. `touchrig devices` "
            "shows what this machine can run")

    def _start(self) -> None:
        bus = self._require_bus()
        discarded = 0
        with contextlib.suppress(can.CanError, OSError):
            while discarded < 1_000_000 and bus.recv(0.0) is not None:
                discarded += 1
        if discarded:
            log.debug("%s: discarded %d frames received before start", self.name, discarded)
        now = time.monotonic()
        self._next_status_s = now  # the first status comes with the start
        self._last_status_s = now
        self._frames_at_status = self._counts["frames"]

    def _stop(self) -> None:
        self._flush_events(force=True)

    def _close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as err:
                log.warning("%s: shutting down %s failed: %s", self.name, self.bus_url.interface,
                            err)

    def _reconnect(self) -> None:
        """Reopen the bus after bus-off or a lost interface and restart acquisition.

        Sequence numbers continue from before the gap.

        Raises
        ------
        DeviceError
            When the interface still cannot be opened; the session retries with backoff.
        """
        self._close()
        self._open()
        self._start()

    def _require_bus(self) -> can.BusABC:
        if self._bus is None:
            raise DeviceDisconnectedError(
                self.name, f"the bus {self.bus_url.interface} {self.bus_url.channel} is closed",
                setting="url", fix="touchrig reconnects when the interface comes back")
        return self._bus

    # -- reading ---------------------------------------------------------------------------

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure
        bus = self._require_bus()
        out: list[Sample] = []
        now = time.monotonic()
        if now >= self._next_status_s:
            out.append(self._status_sample(bus))
            if self._failure is not None:
                return out
        wait = 0.0 if out else max(0.0, min(timeout_s, self._next_status_s - now))
        msg = self._recv(bus, wait)
        n = 0
        while msg is not None:
            self._frame(msg, out)
            n += 1
            if n >= 1024 or self._failure is not None:
                break
            msg = self._recv(bus, 0.0)
        if self._failure is not None and not out:
            failure, self._failure = self._failure, None
            raise failure
        return out

    def _recv(self, bus: can.BusABC, timeout_s: float) -> can.Message | None:
        try:
            msg = bus.recv(timeout_s)
        except (can.CanError, OSError) as err:
            self._consecutive_errors += 1
            self._counts["bus_errors"] += 1
            text = str(err) or type(err).__name__
            if re.search(r"overrun|overflow", text, re.IGNORECASE):
                self._counts["overruns"] += 1
                self._event("can_overrun", source="driver", error=text,
                            total=self._counts["overruns"])
            self._event("can_bus_error", error=text, error_type=type(err).__name__,
                        total=self._counts["bus_errors"])
            log.warning("%s: receive error %d in a row on %s: %s", self.name,
                        self._consecutive_errors, self.bus_url.interface, text)
            if self._consecutive_errors >= self.settings.max_consecutive_errors:
                self._flush_events(force=True)
                self._failure = DeviceDisconnectedError(
                    self.name, f"{self.bus_url.interface} channel {self.bus_url.channel} "
                    f"failed {self._consecutive_errors} receives in a row (last: {text})",
                    setting="url", fix="Check the adapter's cable and power; touchrig "
                    "reconnects when it comes back")
            else:
                time.sleep(min(timeout_s, 0.01))
            return None
        self._consecutive_errors = 0
        return msg

    def _next(self, stream: str) -> int:
        seq = self._seq.get(stream, 0)
        self._seq[stream] = seq + 1
        return seq

    def _frame(self, msg: can.Message, out: list[Sample]) -> None:
        host_ns = time.monotonic_ns()
        ts = float(msg.timestamp or 0.0)
        if ts > 0:
            dev_ns = round(ts * 1e9)
            derived = self.timestamp_source == "host"
        else:
            dev_ns = time.time_ns()
            derived = True
        data = bytes(msg.data or b"")
        c = self._counts
        c["frames"] += 1
        frame_seq = self._next("frames")
        out.append(Sample("frames", frame_seq, dev_ns, host_ns, {
            "arbitration_id": int(msg.arbitration_id),
            "is_extended_id": bool(msg.is_extended_id),
            "dlc": int(msg.dlc),
            "data_hex": data.hex(),
            "is_error_frame": bool(msg.is_error_frame),
            "is_remote_frame": bool(msg.is_remote_frame),
            "is_fd": bool(msg.is_fd),
            "bitrate_switch": bool(msg.bitrate_switch),
            "error_state_indicator": bool(msg.error_state_indicator),
            "is_rx": bool(msg.is_rx),
            "channel": str(msg.channel if msg.channel is not None else self.bus_url.channel),
        }, derived))
        if msg.is_error_frame:
            self._error_frame(msg, data)
            return
        if msg.is_remote_frame or not self._decoders:
            return
        dec = self._decoders.get((int(msg.arbitration_id), bool(msg.is_extended_id)))
        if dec is None:
            c["unknown_id_frames"] += 1
            return
        try:
            values = dec.decode(data)
        except ValueError as err:
            c["decode_errors"] += 1
            self._event("can_decode_error", message=dec.message.name,
                        arbitration_id=f"0x{msg.arbitration_id:X}", data_hex=data.hex(),
                        error=str(err), total=c["decode_errors"])
            return
        seq = dec.next_seq(values)
        out.append(Sample(dec.stream, seq, dev_ns, host_ns,
                          {"frame_seq": frame_seq, **values}, derived))

    def _error_frame(self, msg: can.Message, data: bytes) -> None:
        c = self._counts
        c["error_frames"] += 1
        ident = int(msg.arbitration_id)
        if self.bus_url.interface in _SOCKETCAN_ERROR_LAYOUT:
            classes = [name for bit, name in _ERR_CLASSES.items() if ident & bit]
            overrun = bool(ident & _ERR_CRTL) and len(data) > 1 and bool(data[1] & _CRTL_OVERFLOW)
            bus_off = bool(ident & _ERR_BUSOFF)
        else:
            classes, overrun, bus_off = [], False, False
        self._event("can_error_frame", arbitration_id=f"0x{ident:X}", data_hex=data.hex(),
                    classes=",".join(classes) or "unspecified", total=c["error_frames"])
        if overrun:
            c["overruns"] += 1
            self._event("can_overrun", source="error frame", total=c["overruns"])
        if bus_off:
            self._bus_off("error frame")

    def _bus_off(self, source: str) -> None:
        self._counts["bus_off"] += 1
        self._event("can_bus_off", immediate=True, source=source, total=self._counts["bus_off"])
        self._flush_events(force=True)
        self._failure = DeviceDisconnectedError(
            self.name, f"{self.bus_url.interface} channel {self.bus_url.channel} went bus-off "
            f"({source})", setting="url",
            fix="Check bit rate, termination and wiring; touchrig reopens the bus")

    def _status_sample(self, bus: can.BusABC) -> Sample:
        now = time.monotonic()
        try:
            state = bus.state
            name = {can.BusState.ACTIVE: "active", can.BusState.PASSIVE: "passive",
                    can.BusState.ERROR: "error"}.get(state, "unknown")
        except Exception:  # interfaces may raise anything for an unsupported query
            name = "unknown"
        if name != self._state_name:
            if self._state_name != "unknown" or name != "active":
                self._event("can_bus_state", immediate=True, previous=self._state_name,
                            state=name)
            self._state_name = name
            if name == "error":
                self._bus_off("bus state ERROR")
        span = now - self._last_status_s
        frames = self._counts["frames"]
        rate = (frames - self._frames_at_status) / span if span > 0 else 0.0
        self._last_status_s, self._frames_at_status = now, frames
        interval = self.settings.status_interval_s
        self._next_status_s = max(self._next_status_s + interval, now + interval / 2)
        self._flush_events(force=False)
        host_ns = time.monotonic_ns()
        return Sample("status", self._next("status"), host_ns, host_ns, {
            "state": name, "timestamp_source": self.timestamp_source,
            "frames_per_s": round(rate, 3), **self._counts}, True)

    # -- events ----------------------------------------------------------------------------

    def _event(self, kind: str, *, immediate: bool = False, **details: Any) -> None:
        """Report an event; repeats of a kind are folded into one per status interval."""
        now = time.monotonic()
        pending = self._pending_events.get(kind)
        count = (pending["count"] if pending else 0) + 1
        entry = {"kind": kind, "count": count, **details}
        last = self._last_event_s.get(kind)
        if immediate or last is None or now - last >= self.settings.status_interval_s:
            self._pending_events.pop(kind, None)
            self._last_event_s[kind] = now
            self._emit(entry)
        else:
            self._pending_events[kind] = entry

    def _flush_events(self, *, force: bool) -> None:
        now = time.monotonic()
        for kind in list(self._pending_events):
            if force or now - self._last_event_s.get(kind, 0.0) >= \
                    self.settings.status_interval_s:
                self._last_event_s[kind] = now
                self._emit(self._pending_events.pop(kind))

    def _emit(self, entry: dict[str, Any]) -> None:
        log.info("%s: %s", self.name, ", ".join(f"{k}={v}" for k, v in entry.items()))
        with self._lock:
            self._events.append(entry)

    def pop_events(self) -> list[dict[str, Any]]:
        """Events since the last call (``kind`` plus details; see the module docstring)."""
        with self._lock:
            out, self._events = self._events, []
        return out

    @property
    def counts(self) -> dict[str, int]:
        """Running counts of frames, errors, overruns, bus-off and decode errors."""
        return dict(self._counts)


def _errno_of(err: BaseException) -> int | None:
    """The OS error number behind a python-can error, if one can be found."""
    seen: BaseException | None = err
    for _ in range(4):
        if seen is None:
            break
        if isinstance(seen, OSError) and isinstance(seen.errno, int):
            return seen.errno
        seen = seen.__cause__ or seen.__context__
    m = re.search(r"\[Errno (\d+)\]", str(err))
    return int(m.group(1)) if m else None

