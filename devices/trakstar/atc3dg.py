"""The vendor's ATC3DG library (libATC3DG.so / ATC3DG64.DLL) through ctypes.

NDI's 3D Guidance driver ships the ATC3DG API, which talks to the tracker over its own
(proprietary) USB protocol. This backend drives it when it is installed (``backend:
atc3dg``); names, enums and structures follow ``ATC3DG.h`` (as quoted by [PYTRAK]
``lindemann09/pytrak`` and the public header of ATC3DGm 33.0.14.8):

- ``InitializeBIRDSystem``, ``GetBIRDSystemConfiguration``, ``GetSensorConfiguration``;
- ``SetSystemParameter``: ``SELECT_TRANSMITTER`` (short), ``MEASUREMENT_RATE`` (double, Hz),
  ``MAXIMUM_RANGE`` (double, inches), ``METRIC`` (int: positions in mm);
- ``SetSensorParameter(id, DATA_FORMAT, &DOUBLE_POSITION_ANGLES_TIME_Q, 4)``;
- ``GetSynchronousRecord`` (one record per measurement cycle, the old STREAM) and
  ``GetAsynchronousRecord`` (the last cycle's, the old POINT), with ``ALL_SENSORS`` (0xFFFF)
  filling one 64-byte ``DOUBLE_POSITION_ANGLES_TIME_Q_RECORD`` per sensor of the system;
- ``GetSensorStatus``, ``GetErrorText``, ``CloseBIRDSystem``.

The record is x, y, z (mm with METRIC), azimuth, elevation, roll (degrees) and time as
doubles, then a USHORT quality, padded to 64 bytes. Every call returns an error word: bits 31
to 26 the E(rror), W(arning), X (transmitter), R (sensor), B (bird hardware) and M flags, bits
16 to 19 the device address, the low 16 bits the code (0 to 67).

``DOUBLE_POSITION_ANGLES_TIME_Q`` is 26 in the header's ``DATA_FORMAT_TYPE`` enum (counted
from ``NO_FORMAT_SELECTED = 0``); devices.md quotes 25, which is ``DOUBLE_QUATERNIONS_TIME_Q``
(a 48-byte record). Not confirmed: the record time's epoch (pytrak's use implies epoch
seconds) and the meaning of the quality number; the driver keeps the time's use a setting.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from devices.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceIOError,
    DeviceNotAvailableError,
    SettingsError,
)

log = logging.getLogger(__name__)

__all__ = [
    "ALL_SENSORS",
    "LIBRARY_NAMES",
    "RECORD_BYTES",
    "SENSOR_STATUS_BITS",
    "Atc3dgTracker",
    "DataFormat",
    "ErrorWord",
    "Record",
    "SensorParameter",
    "SystemParameter",
    "decode_error",
    "find_library",
]

#: Sensor id that reads every sensor at once.
ALL_SENSORS = 0xFFFF
#: Bytes of one DOUBLE_POSITION_ANGLES_TIME_Q record.
RECORD_BYTES = 64
#: Library file names tried in the usual places, by platform.
LIBRARY_NAMES: dict[str, tuple[str, ...]] = {
    "linux": ("libATC3DG.so", "libATC3DG64.so", "ATC3DGlib64.so", "libatc3dg.so",
              "/usr/lib64/ATC3DGlib64.so", "/usr/lib/ATC3DGlib32.so",
              "/usr/local/lib/libATC3DG.so", "/usr/lib/libATC3DG.so"),
    "win32": ("ATC3DG64.DLL", "ATC3DG.DLL"),
    "darwin": ("libATC3DG.dylib",),
}


class SystemParameter(IntEnum):
    """``SYSTEM_PARAMETER_TYPE``."""

    SELECT_TRANSMITTER = 0
    POWER_LINE_FREQUENCY = 1
    AGC_MODE = 2
    MEASUREMENT_RATE = 3
    MAXIMUM_RANGE = 4
    METRIC = 5
    VITAL_PRODUCT_DATA = 6
    POST_ERROR = 7
    DIAGNOSTIC_TEST = 8
    REPORT_RATE = 9
    COMMUNICATIONS_MEDIA = 10
    LOGGING = 11
    RESET = 12
    AUTOCONFIG = 13


class SensorParameter(IntEnum):
    """``SENSOR_PARAMETER_TYPE`` (the first ones)."""

    DATA_FORMAT = 0
    ANGLE_ALIGN = 1
    HEMISPHERE = 2


class DataFormat(IntEnum):
    """``DATA_FORMAT_TYPE``: the formats of one header group, counted from 0."""

    NO_FORMAT_SELECTED = 0
    DOUBLE_POSITION_ANGLES = 12
    DOUBLE_POSITION_TIME_Q = 22
    DOUBLE_ANGLES_TIME_Q = 23
    DOUBLE_MATRIX_TIME_Q = 24
    DOUBLE_QUATERNIONS_TIME_Q = 25
    DOUBLE_POSITION_ANGLES_TIME_Q = 26


#: ``GetSensorStatus`` bits (``DEVICE STATUS ERROR BIT DEFINITIONS``).
SENSOR_STATUS_BITS: dict[int, str] = {
    0x0001: "GLOBAL_ERROR", 0x0002: "NOT_ATTACHED", 0x0004: "SATURATED",
    0x0008: "BAD_EEPROM", 0x0010: "HARDWARE", 0x0020: "NON_EXISTENT",
    0x0040: "UNINITIALIZED", 0x0080: "NO_TRANSMITTER_RUNNING", 0x0100: "BAD_12V",
    0x0200: "CPU_TIMEOUT", 0x0400: "INVALID_DEVICE", 0x0800: "NO_TRANSMITTER_ATTACHED",
    0x1000: "OUT_OF_MOTIONBOX", 0x2000: "ALGORITHM_INITIALIZING",
}

_LOST_CONNECTION = 65
_NO_DEVICES_FOUND = 14
_VERBOSE_MESSAGE = 1


class DoublePositionAnglesTimeQRecord(ctypes.Structure):
    """``DOUBLE_POSITION_ANGLES_TIME_Q_RECORD`` (64 bytes with the compiler's padding)."""

    _fields_ = [("x", ctypes.c_double), ("y", ctypes.c_double), ("z", ctypes.c_double),
                ("a", ctypes.c_double), ("e", ctypes.c_double), ("r", ctypes.c_double),
                ("time", ctypes.c_double), ("quality", ctypes.c_ushort)]


assert ctypes.sizeof(DoublePositionAnglesTimeQRecord) == RECORD_BYTES


class SystemConfiguration(ctypes.Structure):
    """``SYSTEM_CONFIGURATION``; ``reportRate`` is in pytrak's header, not in ATC3DGm's (the
    buffer is the larger of the two)."""

    _fields_ = [("measurementRate", ctypes.c_double), ("powerLineFrequency", ctypes.c_double),
                ("maximumRange", ctypes.c_double), ("agcMode", ctypes.c_int),
                ("numberBoards", ctypes.c_int), ("numberSensors", ctypes.c_int),
                ("numberTransmitters", ctypes.c_int), ("transmitterIDRunning", ctypes.c_int),
                ("metric", ctypes.c_int), ("reportRate", ctypes.c_ushort)]


class SensorConfiguration(ctypes.Structure):
    """``SENSOR_CONFIGURATION``."""

    _fields_ = [("serialNumber", ctypes.c_ulong), ("boardNumber", ctypes.c_ushort),
                ("channelNumber", ctypes.c_ushort), ("type", ctypes.c_int),
                ("attached", ctypes.c_int)]


@dataclass(frozen=True)
class ErrorWord:
    """A decoded ATC3DG return word.

    Attributes
    ----------
    word
        The raw 32-bit value.
    code
        ``BIRD_ERROR_CODES`` value (0: success).
    address
        Index of the device the message is about (0 for system messages).
    error, warning, transmitter, sensor, bird, more
        The E, W, X, R, B and M flags.
    """

    word: int
    code: int
    address: int
    error: bool
    warning: bool
    transmitter: bool
    sensor: bool
    bird: bool
    more: bool

    @property
    def ok(self) -> bool:
        """No error and no warning."""
        return self.word == 0

    def flags(self) -> str:
        """The set flags, ``"E W R"``."""
        names = ("E", "W", "X", "R", "B", "M")
        vals = (self.error, self.warning, self.transmitter, self.sensor, self.bird, self.more)
        return " ".join(n for n, v in zip(names, vals, strict=True) if v) or "none"


def decode_error(word: int) -> ErrorWord:
    """Split an ATC3DG return word into its code, address and flags."""
    w = word & 0xFFFFFFFF
    return ErrorWord(w, w & 0xFFFF, (w >> 16) & 0xF, bool(w & 0x80000000),
                     bool(w & 0x40000000), bool(w & 0x20000000), bool(w & 0x10000000),
                     bool(w & 0x08000000), bool(w & 0x04000000))


@dataclass(frozen=True)
class Record:
    """One sensor's record of one cycle."""

    sensor: int
    position_mm: tuple[float, float, float]
    angles_deg: tuple[float, float, float]
    time_s: float
    quality: int
    status: int


def find_library(path: str | None, *, device: str) -> str:
    """The ATC3DG library to load: ``path`` if given, else the first one found.

    Raises
    ------
    DeviceNotAvailableError
        When none is found, naming what to install and where.
    """
    install = ("Install NDI's 3D Guidance driver and its ATC3DG API (libATC3DG.so on Linux, "
               "with the ATC daemon running; ATC3DG64.DLL on Windows), or give its path as "
               "settings.library; or use backend: bird, which needs no vendor library")
    if path:
        if os.path.isfile(path):
            return path
        raise DeviceNotAvailableError(device, f"the ATC3DG library {path} does not exist",
                                      setting="settings.library", fix=install)
    key = "win32" if sys.platform.startswith("win") else \
        "darwin" if sys.platform == "darwin" else "linux"
    candidates = list(LIBRARY_NAMES[key])
    found = ctypes.util.find_library("ATC3DG") or ctypes.util.find_library("ATC3DG64")
    if found:
        candidates.insert(0, found)
    for name in candidates:
        if os.path.isabs(name):
            if os.path.isfile(name):
                return name
            continue
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return name
    raise DeviceNotAvailableError(
        device, "the vendor's ATC3DG library is not installed (looked for "
        + ", ".join(candidates) + ")", setting="settings.backend", fix=install)


def library_status() -> str:
    """Where the ATC3DG library is, for ``touchrig devices``."""
    try:
        return f"ATC3DG library at {find_library(None, device='trakstar')}"
    except DeviceNotAvailableError:
        return "ATC3DG library not installed (only backend: atc3dg needs it)"


class _Api:
    """The library's functions, typed as in ATC3DG.h."""

    def __init__(self, path: str, device: str) -> None:
        try:
            lib = ctypes.CDLL(path)
        except OSError as err:
            raise DeviceNotAvailableError(
                device, f"cannot load the ATC3DG library {path}: {err}",
                setting="settings.library",
                fix="Check that it matches this Python (64-bit) and that its dependencies "
                "(libusb on Linux) are installed") from err
        self.path = path
        c_int, c_ushort, c_void_p, c_char_p = (ctypes.c_int, ctypes.c_ushort, ctypes.c_void_p,
                                              ctypes.c_char_p)
        self.InitializeBIRDSystem = self._bind(lib, "InitializeBIRDSystem", [], device)
        self.GetBIRDSystemConfiguration = self._bind(
            lib, "GetBIRDSystemConfiguration", [ctypes.POINTER(SystemConfiguration)], device)
        self.GetSensorConfiguration = self._bind(
            lib, "GetSensorConfiguration", [c_ushort, ctypes.POINTER(SensorConfiguration)],
            device)
        self.SetSystemParameter = self._bind(lib, "SetSystemParameter",
                                             [c_int, c_void_p, c_int], device)
        self.SetSensorParameter = self._bind(lib, "SetSensorParameter",
                                             [c_ushort, c_int, c_void_p, c_int], device)
        self.GetSynchronousRecord = self._bind(lib, "GetSynchronousRecord",
                                               [c_ushort, c_void_p, c_int], device)
        self.GetAsynchronousRecord = self._bind(lib, "GetAsynchronousRecord",
                                                [c_ushort, c_void_p, c_int], device)
        self.GetErrorText = self._bind(lib, "GetErrorText", [c_int, c_char_p, c_int, c_int],
                                       device)
        self.CloseBIRDSystem = self._bind(lib, "CloseBIRDSystem", [], device)
        self.GetSensorStatus = self._bind(lib, "GetSensorStatus", [c_ushort], device,
                                          restype=ctypes.c_ulong, required=False)

    @staticmethod
    def _bind(lib: Any, name: str, argtypes: list[Any], device: str, *,
              restype: Any = ctypes.c_int, required: bool = True) -> Any:
        for symbol in (name, "_" + name):
            fn = getattr(lib, symbol, None)
            if fn is not None:
                fn.argtypes = argtypes
                fn.restype = restype
                return fn
        if not required:
            return None
        raise DeviceNotAvailableError(
            device, f"{lib._name} has no function {name}: is it the ATC3DG library?",
            setting="settings.library", fix="Point settings.library at libATC3DG.so or "
            "ATC3DG64.DLL from NDI's 3D Guidance driver")


class Atc3dgTracker:
    """A 3D Guidance system through the ATC3DG library.

    It stands where a transport stands for the Bird backend: :class:`~devices.base.Device`
    closes it (``CloseBIRDSystem``) and reopens it on reconnect (a fresh
    ``InitializeBIRDSystem``).

    Parameters
    ----------
    device
        The rig's name of the device, for messages.
    library
        Path of the library; None searches the usual places.
    """

    def __init__(self, device: str, library: str | None = None) -> None:
        self.device = device
        path = find_library(library, device=device)
        self.api = _Api(path, device)
        self.url = f"atc3dg:{path}"
        self.initialized = False
        self.config = SystemConfiguration()
        self.sensors: tuple[int, ...] = ()
        self._buf: Any = None

    # -- errors --------------------------------------------------------------------------

    def error_text(self, word: int) -> str:
        """``GetErrorText`` of an error word (verbose)."""
        buf = ctypes.create_string_buffer(512)
        w = int(word) & 0xFFFFFFFF
        try:
            self.api.GetErrorText(w - (1 << 32) if w & 0x80000000 else w, buf, len(buf),
                                  _VERBOSE_MESSAGE)
        except Exception as err:  # a text is a nicety; the code is still reported
            return f"(GetErrorText failed: {err})"
        return buf.value.decode("ascii", "replace").strip()

    def check(self, word: int, call: str, *, setting: str | None = None,
              during_init: bool = False) -> ErrorWord:
        """Raise for an error word with the E flag (or any non-zero word during
        initialisation); return warnings."""
        e = decode_error(word)
        if e.ok or (e.warning and not e.error and not during_init):
            if not e.ok:
                log.warning("%s: %s warned: %s (code %d, address %d)", self.device, call,
                            self.error_text(e.word), e.code, e.address)
            return e
        text = f"{call} failed: {self.error_text(e.word)} (code {e.code}, address " \
            f"{e.address}, flags {e.flags()})"
        if e.code in (_LOST_CONNECTION, _NO_DEVICES_FOUND) and not during_init:
            raise DeviceDisconnectedError(self.device, text, fix="Check the USB cable and "
                                          "power; touchrig reconnects when it comes back")
        if during_init:
            raise DeviceInitError(self.device, text, setting=setting,
                                  fix="Check that the tracker is on, its transmitter and "
                                  "sensors are plugged in, and no other program uses it")
        raise DeviceIOError(self.device, text, setting=setting,
                            fix="Check the tracker; the other devices keep recording")

    # -- life cycle ----------------------------------------------------------------------

    def initialize(self) -> None:
        """``InitializeBIRDSystem`` (once) and read the system configuration."""
        if not self.initialized:
            log.info("%s: InitializeBIRDSystem through %s", self.device, self.api.path)
            self.check(self.api.InitializeBIRDSystem(), "InitializeBIRDSystem",
                       setting="settings.backend", during_init=True)
            self.initialized = True
        self.read_configuration()

    def read_configuration(self) -> SystemConfiguration:
        """``GetBIRDSystemConfiguration``."""
        cfg = SystemConfiguration()
        self.check(self.api.GetBIRDSystemConfiguration(ctypes.byref(cfg)),
                   "GetBIRDSystemConfiguration", during_init=True)
        self.config = cfg
        return cfg

    def _set_system(self, param: SystemParameter, value: Any, setting: str) -> None:
        self.check(self.api.SetSystemParameter(int(param), ctypes.byref(value),
                                               ctypes.sizeof(value)),
                   f"SetSystemParameter({param.name})", setting=setting, during_init=True)

    def configure(self, *, rate_hz: float, scale_in: int, sensors: Sequence[int]) -> None:
        """Select transmitter 0, set rate, range and mm, and the record format of each
        sensor.

        Raises
        ------
        SettingsError
            When a configured sensor does not exist or is not attached.
        """
        self._set_system(SystemParameter.SELECT_TRANSMITTER, ctypes.c_short(0),
                         "settings.backend")
        self._set_system(SystemParameter.MEASUREMENT_RATE, ctypes.c_double(rate_hz),
                         "settings.rate_hz")
        self._set_system(SystemParameter.MAXIMUM_RANGE, ctypes.c_double(float(scale_in)),
                         "settings.scale_in")
        self._set_system(SystemParameter.METRIC, ctypes.c_int(1), "settings.backend")
        cfg = self.read_configuration()
        n = int(cfg.numberSensors)
        for s in sensors:
            if s >= n:
                raise SettingsError(self.device, f"sensor {s} does not exist: the system has "
                                    f"{n} sensor port(s), 0..{n - 1}",
                                    setting="settings.sensors",
                                    fix="List the ports the sensors are plugged into")
            sc = SensorConfiguration()
            self.check(self.api.GetSensorConfiguration(s, ctypes.byref(sc)),
                       f"GetSensorConfiguration({s})", setting="settings.sensors",
                       during_init=True)
            if not sc.attached:
                raise SettingsError(self.device, f"no sensor is plugged into port {s}",
                                    setting="settings.sensors",
                                    fix="Plug the sensor in or remove it from settings.sensors")
        fmt = ctypes.c_int(int(DataFormat.DOUBLE_POSITION_ANGLES_TIME_Q))
        for s in range(n):
            self.check(self.api.SetSensorParameter(s, int(SensorParameter.DATA_FORMAT),
                                                   ctypes.byref(fmt), ctypes.sizeof(fmt)),
                       f"SetSensorParameter({s}, DATA_FORMAT)", during_init=True)
        self.sensors = tuple(sensors)
        self._buf = (DoublePositionAnglesTimeQRecord * max(1, n))()
        log.info("%s: ATC3DG at %.2f Hz, %.0f in, %d sensor port(s)", self.device,
                 cfg.measurementRate, cfg.maximumRange, n)

    def read(self, *, synchronous: bool) -> tuple[list[Record], ErrorWord]:
        """One record per configured sensor: the next cycle's (``synchronous``, blocks up to
        one measurement period) or the last cycle's."""
        if self._buf is None:
            raise DeviceIOError(self.device, "read before configure",
                                fix="open the device first")
        fn = self.api.GetSynchronousRecord if synchronous else self.api.GetAsynchronousRecord
        name = "GetSynchronousRecord" if synchronous else "GetAsynchronousRecord"
        e = self.check(fn(ALL_SENSORS, ctypes.byref(self._buf), ctypes.sizeof(self._buf)),
                       name)
        out = []
        for s in self.sensors:
            r = self._buf[s]
            status = int(self.api.GetSensorStatus(s)) if self.api.GetSensorStatus else 0
            out.append(Record(s, (r.x, r.y, r.z), (r.a, r.e, r.r), float(r.time),
                              int(r.quality), status))
        return out, e

    def close(self) -> None:
        """``CloseBIRDSystem``; idempotent."""
        if self.initialized:
            self.initialized = False
            word = self.api.CloseBIRDSystem()
            if word:
                log.warning("%s: CloseBIRDSystem: %s", self.device, self.error_text(word))

    def reopen(self) -> None:
        """Close and initialise again (after a lost connection)."""
        self.close()
        self.initialize()


def status_names(status: int) -> list[str]:
    """Names of the bits set in a ``GetSensorStatus`` value."""
    return [name for bit, name in SENSOR_STATUS_BITS.items() if status & bit]
