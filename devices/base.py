"""The device contract every plugin implements.

A device is handed a name (the rig's), a transport URL and validated settings. It describes
its streams before it reads (:meth:`Device.describe`), then goes through
``open -> start -> read* -> stop -> close``. The base class owns the state machine, the
timeout loop, the ``replay://`` path and the clean-up; a driver implements the ``_``-prefixed
hooks. ``close`` is idempotent and safe after a failed ``open``.
"""

from __future__ import annotations

import abc
import logging
import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

from pydantic import BaseModel, ConfigDict, ValidationError

from devices import timebase
from devices.errors import DeviceError, DeviceInitError, SettingsError, TouchrigError
from devices.schemas import Schema

log = logging.getLogger(__name__)

__all__ = [
    "Calibrated",
    "Device",
    "DeviceSettings",
    "HasEvents",
    "HasHardwareClock",
    "Sample",
    "StreamSpec",
]


class DeviceSettings(BaseModel):
    """Base of every plugin's settings model: unknown settings are refused."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class StreamSpec:
    """What a device will publish on one stream, declared before it reads.

    Attributes
    ----------
    name
        Stream name; the topic is ``/<device>/<name>``.
    schema
        How payloads are encoded (:mod:`devices.schemas`).
    rate_hz
        Nominal rate in Hz, or None for irregular streams (events, calibration).
    units
        Unit of each payload field (``{"distance_mm": "mm"}``).
    frame_id
        Coordinate frame the data are expressed in, if any.
    description
        One line for humans.
    """

    name: str
    schema: Schema
    rate_hz: float | None = None
    units: Mapping[str, str] = field(default_factory=dict)
    frame_id: str = ""
    description: str = ""


@dataclass(slots=True)
class Sample:
    """One reading of one stream.

    Attributes
    ----------
    stream
        Name of the :class:`StreamSpec` it belongs to.
    seq
        Per-stream sequence number from the device (gaps are drops).
    device_time_ns
        The instrument's own clock, in ns; when the instrument has none, the sample index over
        the nominal rate, with ``device_time_derived`` set.
    host_time_ns
        Host monotonic time (:func:`devices.timebase.now_ns`) when the bytes arrived.
    payload
        What the stream's schema encodes.
    device_time_derived
        True when ``device_time_ns`` was computed, not read from the instrument.
    """

    stream: str
    seq: int
    device_time_ns: int
    host_time_ns: int
    payload: Any
    device_time_derived: bool = False


@runtime_checkable
class HasHardwareClock(Protocol):
    """A device whose samples carry the instrument's own clock."""

    def clock_resolution_ns(self) -> int: ...


@runtime_checkable
class Calibrated(Protocol):
    """A device with calibration data to attach to the session file."""

    def calibration_files(self) -> Mapping[str, bytes]: ...


@runtime_checkable
class HasEvents(Protocol):
    """A device that reports its own events (reconnects, gaps, bus errors)."""

    def pop_events(self) -> list[dict[str, Any]]: ...


class Device(abc.ABC):
    """Base class of every device plugin.

    Parameters
    ----------
    name
        The rig's name for this device; topics are ``/<name>/<stream>``.
    url
        Transport URL (see :mod:`devices.transport`); the plugin's ``default_url`` when None.
    settings
        Plugin settings, validated against ``Settings``.
    sim
        Shared simulation context handed to ``sim://`` emulators (the virtual scene).

    Raises
    ------
    SettingsError
        When a setting is unknown or has a value the plugin does not accept.
    """

    #: Registry name of the plugin (``ild1402``).
    plugin: ClassVar[str] = ""
    #: Settings model (a :class:`DeviceSettings` subclass).
    Settings: ClassVar[type[DeviceSettings]] = DeviceSettings
    #: ``module:Class`` of the emulator that ``sim://<plugin>`` starts, if any.
    emulator: ClassVar[str | None] = None
    #: URL used when the rig gives none.
    default_url: ClassVar[str | None] = None
    #: False for devices that read no transport (the scene's truth).
    needs_transport: ClassVar[bool] = True
    #: (vendor id, product id, label) of USB devices this plugin drives.
    usb_ids: ClassVar[tuple[tuple[int, int, str], ...]] = ()

    def __init__(
        self,
        name: str,
        url: str | None = None,
        settings: Mapping[str, Any] | None = None,
        *,
        sim: Any = None,
    ) -> None:
        self.name = name
        resolved = url or self.default_url
        if not resolved:
            raise DeviceInitError(
                name,
                f"plugin '{self.plugin}' needs a URL",
                setting="url",
                fix="Give url: serial:///dev/ttyUSB0, tcp://host:port or sim://" + self.plugin,
            )
        self.url: str = resolved
        self.settings = self.validate_settings(settings or {}, device=name)
        self.sim = sim
        self.transport: Any = None
        self._replay: Any = None
        self._pending: deque[Sample] = deque()
        self._state = "closed"
        self._ever_opened = False

    # -- class-level information -------------------------------------------------------

    @classmethod
    def validate_settings(cls, settings: Mapping[str, Any], *, device: str) -> Any:
        """Validate ``settings`` against the plugin's model.

        Raises
        ------
        SettingsError
            Naming the first bad setting, what was found and what is allowed.
        """
        try:
            return cls.Settings.model_validate(dict(settings))
        except ValidationError as err:
            first = err.errors()[0]
            key = ".".join(str(p) for p in first["loc"])
            allowed = ", ".join(cls.Settings.model_fields) or "none"
            raise SettingsError(
                device,
                f"{first['msg']} (found {first.get('input')!r})",
                setting=f"settings.{key}",
                fix=f"Settings of plugin '{cls.plugin}': {allowed}",
            ) from err

    def serial_defaults(self) -> dict[str, Any]:
        """pyserial settings used on serial ports unless the URL overrides them.

        Drivers override this to take the line speed from their settings
        (``{"baudrate": self.settings.baudrate}``); a URL's ``?baudrate=`` still wins.
        """
        return {}

    @classmethod
    def available(cls) -> tuple[bool, str]:
        """Whether the plugin can run on this machine, and why not."""
        return True, "pure Python"

    # -- description -------------------------------------------------------------------

    def describe(self) -> list[StreamSpec]:
        """The streams this device will publish, before it reads anything."""
        if self.url.startswith("replay://"):
            if self._replay is None:
                from devices.replay import ReplaySource

                self._replay = ReplaySource(self.url, device=self.name)
            return list(self._replay.specs)
        return self._describe()

    @abc.abstractmethod
    def _describe(self) -> list[StreamSpec]:
        """Driver hook: the streams, from the settings."""

    def resolved_settings(self) -> dict[str, Any]:
        """Settings as applied, for the session metadata."""
        return dict(self.settings.model_dump(mode="json"))

    # -- life cycle --------------------------------------------------------------------

    @property
    def state(self) -> str:
        """``closed``, ``open`` or ``started``."""
        return self._state

    def open(self) -> None:
        """Open the transport and configure the instrument.

        Raises
        ------
        DeviceError
            Any failure, naming the device and what to change; the device is left closed.
        """
        if self._state != "closed":
            return
        self._ever_opened = True
        try:
            if self.url.startswith("replay://"):
                self.describe()
                self._replay.open()
            elif not self.needs_transport:
                self._open()
            else:
                from devices.transport import open_transport

                self.transport = open_transport(
                    self.url, device=self.name, plugin=self.plugin, sim=self.sim,
                    serial_defaults=self.serial_defaults(),
                )
                self._open()
        except BaseException as err:
            self._safe_close()
            if isinstance(err, TouchrigError | KeyboardInterrupt):
                raise
            raise DeviceInitError(self.name, f"could not open {self.url}: {err}") from err
        self._state = "open"
        log.debug("%s: open on %s", self.name, self.url)

    def start(self) -> None:
        """Start acquisition; samples become readable."""
        if self._state == "closed":
            self.open()
        if self._state == "started":
            return
        if self._replay is not None:
            self._replay.start()
        else:
            self._start()
        self._state = "started"

    def read(self, timeout_s: float = 0.1) -> Sample | None:
        """Return the next sample, or None when none arrived within ``timeout_s``.

        Raises
        ------
        DeviceIOError
            When the device failed or went away (``DeviceDisconnectedError``).
        """
        if self._pending:
            return self._pending.popleft()
        if self._state != "started":
            raise DeviceError(self.name, f"read() while {self._state}", fix="call start() first")
        deadline = timebase.monotonic() + timeout_s
        while True:
            remaining = max(0.0, deadline - timebase.monotonic())
            if self._replay is not None:
                got: Sequence[Sample] = self._replay.read(remaining)
            else:
                got = self._read_internal(remaining)
            if got:
                self._pending.extend(got)
                return self._pending.popleft()
            if timebase.monotonic() >= deadline:
                return None

    def reconnect(self) -> None:
        """Reopen the transport after a disconnect, configure and restart the instrument.

        Raises
        ------
        DeviceError
            When the port is still gone; the caller retries with backoff.
        """
        if self.transport is None:
            raise DeviceInitError(self.name, "cannot reconnect a device that was never opened")
        self._pending.clear()
        self.transport.reopen()
        self._open()
        self._start()
        self._state = "started"

    def stop(self) -> None:
        """Stop acquisition; the device stays open."""
        if self._state != "started":
            return
        try:
            if self._replay is None:
                self._stop()
        finally:
            self._state = "open"

    def close(self) -> None:
        """Stop if needed and release the transport. Safe to call twice or after a failed open."""
        if self._state == "started":
            try:
                self.stop()
            except Exception as err:  # close must not raise because stop did
                log.warning("%s: stop during close failed: %s", self.name, err)
        self._safe_close()

    def _safe_close(self) -> None:
        try:
            if self._state != "closed" or self.transport is not None:
                try:
                    self._close()
                except Exception as err:
                    log.warning("%s: driver close failed: %s", self.name, err)
        finally:
            if self.transport is not None:
                try:
                    self.transport.close()
                except Exception as err:
                    log.warning("%s: transport close failed: %s", self.name, err)
                self.transport = None
            if self._replay is not None:
                self._replay.close()
            self._pending.clear()
            self._state = "closed"

    # -- driver hooks ------------------------------------------------------------------

    def _open(self) -> None:  # noqa: B027 - optional hook
        """Driver hook: configure the instrument over ``self.transport``."""

    def _start(self) -> None:  # noqa: B027 - optional hook
        """Driver hook: start the instrument's output."""

    def _stop(self) -> None:  # noqa: B027 - optional hook
        """Driver hook: stop the instrument's output."""

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Driver hook: release driver state (the transport is closed by the base)."""

    @abc.abstractmethod
    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        """Driver hook: samples that arrived within ``timeout_s`` (may be empty)."""

    # -- context manager ---------------------------------------------------------------

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_state", "closed") != "closed":
            warnings.warn(
                f"device '{self.name}' was not closed", ResourceWarning, stacklevel=2
            )

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} {self.url} {self._state}>"
