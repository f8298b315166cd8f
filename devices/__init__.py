"""touchrig device plugins: the contract, the registry, transports and the instruments.

This package knows instruments and nothing of sessions or files. Its names are loaded lazily
(PEP 562), so that importing a pure helper of it (``devices.sessionfile``,
``devices.kinect.calibration``) does not load the device contract and the transports: processing
imports those helpers and must not load a driver.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from devices.base import Device, DeviceSettings, Sample, StreamSpec
    from devices.errors import DeviceError
    from devices.factory import make_device
    from devices.registry import get_plugin, plugin_names

__all__ = ["Device", "DeviceError", "DeviceSettings", "Sample", "StreamSpec", "get_plugin",
           "make_device", "plugin_names"]

_WHERE = {"Device": "devices.base", "DeviceSettings": "devices.base", "Sample": "devices.base",
          "StreamSpec": "devices.base", "DeviceError": "devices.errors",
          "make_device": "devices.factory", "get_plugin": "devices.registry",
          "plugin_names": "devices.registry"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'devices' has no attribute {name!r}")
