"""The device contract every plugin implements.

A device is handed a name (the rig's), a transport URL and validated settings. It describes
its streams before it reads (:meth:`Device.describe`), then goes through
``open -> start -> read* -> stop -> close``. The base class owns the state machine, the
timeout loop, reconnection and the clean-up; a driver implements the ``_``-prefixed hooks.
``close`` is idempotent and safe after a failed ``open``. A recording played back as a device
(``replay://``) is a device of its own (:mod:`devices.replay`), built by
:func:`devices.factory.make_device`; drivers never see such URLs.
"""

from __future__ import annotations

import abc
import importlib
import logging
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Protocol, Self, TypeVar, runtime_checkable

from pydantic import BaseModel, ConfigDict, ValidationError

from devices import timebase
from devices.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceInitError,
    SettingsError,
    TouchrigError,
)
from devices.schemas import Schema
from devices.transport import Transport, open_transport
from devices.urls import parse_url

log = logging.getLogger(__name__)

#: A driver's decoded frame type (protocol frames before they become samples).
F = TypeVar("F")

__all__ = [
    "Calibrated",
    "Device",
    "DeviceSettings",
    "HasEvents",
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
    device_time_derived
        True when the stream's ``device_time_ns`` is not the instrument's clock but computed
        (the sample index over the nominal rate, or the host's receive time); recorded in the
        channel metadata of the session file.
    """

    name: str
    schema: Schema
    rate_hz: float | None = None
    units: Mapping[str, str] = field(default_factory=dict)
    frame_id: str = ""
    description: str = ""
    device_time_derived: bool = False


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
        self._transport: Transport | None = None
        self._pending: deque[Sample] = deque()
        # decoded frames that arrived with a command reply, and when (see _keep_early)
        self._early: list[Any] = []
        self._early_host_ns = 0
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

    @classmethod
    def emulator_class(cls) -> type[Any] | None:
        """The class that ``sim://<plugin>`` starts (imported from :attr:`emulator`), if any.

        Raises
        ------
        DeviceNotAvailableError
            When the emulator's module does not import.
        """
        if not cls.emulator:
            return None
        module, _, name = cls.emulator.partition(":")
        try:
            found: type[Any] = getattr(importlib.import_module(module), name)
        except Exception as err:
            from devices.errors import DeviceNotAvailableError

            raise DeviceNotAvailableError(
                cls.plugin, f"the emulator {cls.emulator} does not load: {err}",
                setting="url", fix="Use the instrument's own URL, or repair the plugin") \
                from err
        return found

    # -- the transport -----------------------------------------------------------------

    @property
    def transport(self) -> Transport:
        """The transport the base opened from the URL (a driver without one may set its own).

        Raises
        ------
        DeviceDisconnectedError
            When none is open (before ``open``, after ``close``, or a plugin without one).
        """
        if self._transport is None:
            raise DeviceDisconnectedError(self.name, f"{self.url} is not open",
                                          fix="open() the device first")
        return self._transport

    @transport.setter
    def transport(self, value: Transport | None) -> None:
        self._transport = value

    @property
    def has_transport(self) -> bool:
        """Whether a transport is open."""
        return self._transport is not None

    # -- description -------------------------------------------------------------------

    def describe(self) -> list[StreamSpec]:
        """The streams this device will publish, before it reads anything."""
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
            if self.needs_transport:
                sim = parse_url(self.url).scheme == "sim"
                self.transport = open_transport(
                    self.url, device=self.name, plugin=self.plugin,
                    emulator=self.emulator_class() if sim else None, sim=self.sim,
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
            got = self._read_internal(remaining)
            if got:
                self._pending.extend(got)
                return self._pending.popleft()
            if timebase.monotonic() >= deadline:
                return None

    def reconnect(self) -> None:
        """Reconnect after a disconnect or a stall and restart acquisition.

        What reconnecting means is the driver's :meth:`_reconnect`; samples and frames held
        from before are dropped first.

        Raises
        ------
        DeviceError
            When the device is still gone; the caller retries with backoff.
        """
        if not self._ever_opened:
            raise DeviceInitError(self.name, "cannot reconnect a device that was never opened")
        self._pending.clear()
        self._early = []
        self._reconnect()
        self._state = "started"

    def stop(self) -> None:
        """Stop acquisition; the device stays open."""
        if self._state != "started":
            return
        try:
            self._stop()
        finally:
            self._early = []  # frames kept from this run do not belong to the next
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
            if self._state != "closed" or self._transport is not None:
                try:
                    self._close()
                except Exception as err:
                    log.warning("%s: driver close failed: %s", self.name, err)
        finally:
            if self._transport is not None:
                try:
                    self._transport.close()
                except Exception as err:
                    log.warning("%s: transport close failed: %s", self.name, err)
                self._transport = None
            self._pending.clear()
            self._early = []
            self._state = "closed"

    # -- helpers for drivers -----------------------------------------------------------

    def _hold(self, samples: Iterable[Sample]) -> None:
        """Publish ``samples`` before anything read next (the first capture after a restart,
        a transform the driver states itself)."""
        self._pending.extend(samples)

    def _keep_early(self, frames: Sequence[Any], host_ns: int | None = None) -> None:
        """Keep decoded frames that arrived with a command reply (the first data after a
        ``START``): they belong to the run that follows, and :meth:`_early_or_read` returns
        them before reading again.

        Parameters
        ----------
        frames
            The driver's decoded frames, in arrival order.
        host_ns
            When their bytes arrived (``timebase.now_ns()``); now when None.
        """
        self._early = list(frames)
        self._early_host_ns = timebase.now_ns() if host_ns is None else host_ns

    def _early_or_read(self, timeout_s: float, parse: Callable[[bytes], Sequence[F]],
                       max_bytes: int = 1 << 20) -> tuple[Sequence[F], int] | None:
        """The frames kept by :meth:`_keep_early`, else those ``parse`` makes of what the
        transport delivers within ``timeout_s``.

        Returns
        -------
        (frames, host_ns) or None
            The frames with the arrival time of their bytes (``timebase.now_ns()``); None
            when no byte arrived.
        """
        if self._early:
            frames: Sequence[F] = self._early
            self._early = []
            return frames, self._early_host_ns
        data = self.transport.read(max_bytes, timeout_s)
        host_ns = timebase.now_ns()
        if not data:
            return None
        return parse(data), host_ns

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

    def _reconnect(self) -> None:
        """Driver hook of :meth:`reconnect`: reopen the transport, configure and restart.

        Drivers without a transport (a bus, a camera SDK) override it.

        Raises
        ------
        DeviceError
            When the device is still gone.
        """
        if self._transport is None:
            raise DeviceInitError(self.name, "cannot reconnect: the transport is closed")
        self._transport.reopen()
        self._open()
        self._start()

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
