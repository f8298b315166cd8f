"""Generic CAN-bus plugin (``can``): every frame of any python-can interface, DBC-decoded.

See :mod:`devices.can.device` for the URL, settings, streams and time base, and
:mod:`devices.can.dbc` for how DBC messages become typed streams.
"""

from __future__ import annotations

from devices.can.device import CanBus, CanFilter, CanSettings, CanURLError

__all__ = ["CanBus", "CanFilter", "CanSettings", "CanURLError"]
