"""The virtual scene of a simulated rig, built from its ``scene`` section.

Kept apart from :mod:`acquire.simulation` so that the session can build a rig's scene (a
real-time ``record`` of ``sim://`` devices) without importing the virtual-time runner, which
imports the session.
"""

from __future__ import annotations

from typing import Any

from acquire.config import LoadedRig
from devices.registry import get_plugin

__all__ = ["scene_for", "simulated_devices"]


def simulated_devices(rig: LoadedRig) -> list[str]:
    """Names of the rig's devices served by the scene: a ``sim://`` URL, given or the
    plugin's default (the ``truth`` device's is ``sim://truth``)."""
    out = []
    for d in rig.config.devices:
        try:
            default = get_plugin(d.plugin).default_url
        except LookupError:  # the session reports an unknown plugin when it builds devices
            default = None
        url = d.url or default or ""
        if url.startswith("sim://"):
            out.append(d.name)
    return out


def scene_for(rig: LoadedRig) -> Any:
    """The virtual scene of a rig with a ``scene`` section (None otherwise)."""
    if rig.config.scene is None:
        return None
    from devices.sim.scene import Scene

    return Scene.from_config(rig.config.scene.model_dump(), devices=simulated_devices(rig))
