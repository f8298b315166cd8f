"""One error tree for every device, transport and plugin problem.

Every message names the device, the setting involved and what to do about it, so that a
technician reading a terminal (or an event in the session file) can act without the source.
"""

from __future__ import annotations

__all__ = [
    "DeviceDisconnectedError",
    "DeviceError",
    "DeviceIOError",
    "DeviceInitError",
    "DeviceNotAvailableError",
    "DeviceNotFoundError",
    "DeviceProtocolError",
    "DeviceTimeoutError",
    "PluginLoadError",
    "PluginNotFoundError",
    "SettingsError",
    "TouchrigError",
    "TransportURLError",
]


class TouchrigError(Exception):
    """Base of every error raised on purpose by touchrig."""


class DeviceError(TouchrigError):
    """A problem with one device.

    Parameters
    ----------
    device
        The rig's name for the device (``laser``, ``em``), or the plugin name when no rig
        name is known.
    problem
        What went wrong, in one sentence.
    setting
        The setting or URL part involved, if any (``url``, ``settings.rate_hz``).
    fix
        What the user should do.
    """

    def __init__(
        self, device: str, problem: str, *, setting: str | None = None, fix: str | None = None
    ) -> None:
        self.device = device
        self.problem = problem
        self.setting = setting
        self.fix = fix
        parts = [f"device '{device}': {problem}"]
        if setting:
            parts.append(f"(setting: {setting})")
        msg = " ".join(parts)
        if fix:
            msg += f". {fix}"
        super().__init__(msg)


class DeviceNotAvailableError(DeviceError, NotImplementedError):
    """The plugin cannot run on this machine (a vendor SDK or library is missing)."""


class PluginLoadError(DeviceNotAvailableError):
    """The plugin's module raised on import, or lacks the class its registration names: a
    broken plugin (not a missing SDK), reported when a rig names it."""


class DeviceInitError(DeviceError):
    """The device was found but could not be opened or configured."""


class DeviceNotFoundError(DeviceInitError):
    """The port, socket or USB device named in the URL does not exist."""


class DeviceIOError(DeviceError, OSError):
    """Reading from or writing to an open device failed."""


class DeviceDisconnectedError(DeviceIOError):
    """The device went away (cable pulled, peer closed its end)."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """The device did not answer within the allowed time."""


class DeviceProtocolError(DeviceError):
    """The device answered, but not in the expected protocol (wrong baud or mode?)."""


class SettingsError(DeviceError, ValueError):
    """A device setting has a value the device does not accept."""


class TransportURLError(TouchrigError, ValueError):
    """A transport URL is malformed, has an unknown scheme or an unknown option."""


class PluginNotFoundError(TouchrigError, LookupError):
    """No device plugin of that name is installed."""
