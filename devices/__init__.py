"""touchrig device plugins: the contract, the registry, transports and the instruments.

This package knows instruments and nothing of sessions or files.
"""

from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import DeviceError
from devices.factory import make_device
from devices.registry import get_plugin, plugin_names

__all__ = ["Device", "DeviceError", "DeviceSettings", "Sample", "StreamSpec", "get_plugin",
           "make_device", "plugin_names"]
