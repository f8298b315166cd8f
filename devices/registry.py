"""Plugin registry: a lazy built-in table merged with the ``touchrig.devices`` entry points.

A lab adds an instrument without forking touchrig by publishing a package with::

    [project.entry-points."touchrig.devices"]
    my-force-sensor = "mylab_touchrig.force:ForceSensor"

Nothing is imported until a plugin is asked for, so a missing vendor SDK only matters to the
rig that uses that device.
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

from devices.errors import DeviceNotAvailableError, PluginLoadError, PluginNotFoundError

if TYPE_CHECKING:
    from devices.base import Device

log = logging.getLogger(__name__)

__all__ = ["BUILTIN", "ENTRY_POINT_GROUP", "PluginInfo", "get_plugin", "iter_plugins",
           "plugin_names"]

ENTRY_POINT_GROUP = "touchrig.devices"

#: Built-in plugins: name -> "module:Class".
BUILTIN: dict[str, str] = {
    "sim-signal": "devices.simsignal.device:SimSignal",
    "truth": "devices.sim.truth:Truth",
    "ild1402": "devices.ild1402.device:ILD1402",
    "trakstar": "devices.trakstar.device:TrakStar",
    "can": "devices.can.device:CanBus",
    "tactarray": "devices.tactarray.device:TactArray",
    "kinect-recording": "devices.kinect.recording:KinectRecordingDevice",
    "azure-kinect": "devices.kinect.device:AzureKinect",
    "oak": "devices.oak.device:OakCamera",
}


def _table() -> dict[str, tuple[str, str]]:
    """name -> (target, origin), built-ins first; an entry point cannot shadow a built-in."""
    table = {name: (target, "built-in") for name, target in BUILTIN.items()}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in table:
            log.warning("plugin %s from %s ignored: a built-in plugin has that name",
                        ep.name, ep.value)
            continue
        dist = getattr(ep, "dist", None)
        table[ep.name] = (ep.value, f"entry point ({dist.name if dist else 'unknown'})")
    return table


def plugin_names() -> list[str]:
    """Names of every installed plugin, sorted."""
    return sorted(_table())


def get_plugin(name: str) -> type[Device]:
    """The Device class of plugin ``name``, imported on first use.

    Raises
    ------
    PluginNotFoundError
        No plugin of that name; the message lists the installed ones.
    DeviceNotAvailableError
        The plugin's module does not import here (a missing SDK, say).
    PluginLoadError
        The plugin's module raised something else on import, or lacks the class (a broken
        plugin; a :class:`DeviceNotAvailableError` too).
    """
    table = _table()
    if name not in table:
        raise PluginNotFoundError(
            f"no device plugin named '{name}'; installed plugins: {', '.join(sorted(table))}. "
            "A lab plugin registers under the entry-point group 'touchrig.devices'."
        )
    target, origin = table[name]
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise DeviceNotAvailableError(
            name, f"plugin module {module_name} does not import: {err}",
            fix="Install the plugin's extra or SDK (see `touchrig devices`)",
        ) from err
    except Exception as err:  # a plugin's import may raise anything (python-can does this too)
        raise PluginLoadError(
            name, f"plugin module {module_name} ({origin}) failed on import: "
            f"{type(err).__name__}: {err}",
            fix="The plugin is broken: fix or reinstall it, or remove it from the rig",
        ) from err
    try:
        cls: type[Device] = getattr(module, attr)
    except Exception as err:
        raise PluginLoadError(
            name, f"plugin module {module_name} ({origin}) has no class {attr!r}",
            fix="The plugin's registration names a class its module lacks: fix or "
            "reinstall the plugin",
        ) from err
    return cls


@dataclass(frozen=True)
class PluginInfo:
    """What ``touchrig devices`` shows of a plugin."""

    name: str
    target: str
    origin: str
    available: bool
    reason: str
    usb_ids: tuple[tuple[int, int, str], ...] = ()
    has_emulator: bool = False


def iter_plugins() -> list[PluginInfo]:
    """Every plugin with whether it can run on this machine, and why not."""
    out = []
    for name, (target, origin) in sorted(_table().items()):
        try:
            cls = get_plugin(name)
            ok, reason = cls.available()
            out.append(PluginInfo(name, target, origin, ok, reason, tuple(cls.usb_ids),
                                  bool(cls.emulator)))
        except Exception as err:
            out.append(PluginInfo(name, target, origin, False, str(err)))
    return out
