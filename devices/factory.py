"""The one place devices are built: a plugin's driver, or a recording played back as it.

``make_device`` is what the session, the benchmarks and the tests call with a rig's entry; a
``replay://`` URL gives a :class:`~devices.replay.ReplayDevice` standing for the recorded
plugin, every other URL the plugin's own class. Drivers never see ``replay://`` URLs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from devices.base import Device
from devices.registry import get_plugin
from devices.replay import ReplayDevice, is_replay_url

__all__ = ["make_device"]


def make_device(plugin: str | type[Device], name: str, url: str | None = None,
                settings: Mapping[str, Any] | None = None, *, sim: Any = None) -> Device:
    """Build the device of one rig entry.

    Parameters
    ----------
    plugin
        Registry name of the plugin (``ild1402``), or its class.
    name
        The rig's name for the device.
    url
        Transport URL; the plugin's ``default_url`` when None. ``replay://FILE.mcap...``
        plays a recording back as this device.
    settings
        The plugin's settings (validated against the plugin even for a replay).
    sim
        Shared simulation context handed to ``sim://`` emulators.

    Raises
    ------
    PluginNotFoundError, DeviceNotAvailableError
        From the registry, for an unknown plugin or one that does not import here.
    SettingsError, DeviceInitError
        From the device's constructor.
    """
    cls = get_plugin(plugin) if isinstance(plugin, str) else plugin
    if is_replay_url(url or cls.default_url):
        return ReplayDevice(name, str(url or cls.default_url), settings, recorded=cls, sim=sim)
    return cls(name, url, settings, sim=sim)
