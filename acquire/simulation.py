"""The simulated side of a rig: its virtual scene, and recording it on virtual time.

:func:`scene_for` builds a rig's scene from its ``scene`` section. The session hands the
scene to its devices (their ``sim://`` emulators sample it, the ``truth`` device records
it) and tells it about the trials (:class:`~devices.cues.TrialListener`); nothing else in
the session knows it exists.

:func:`simulate` (``touchrig simulate``) records a rig whose every device the scene serves on
a :class:`~devices.timebase.VirtualTime`: the same session, devices, drivers and parsers as
``touchrig record``, on a clock that advances only when every participant waits, so every
frame and sample is produced and recorded however slow the machine, and a seed and a start
time give the same messages on any machine.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from acquire.config import LoadedRig
from acquire.recorder import SessionError, SessionResult
from devices import timebase
from devices.base import Device
from devices.registry import get_plugin
from devices.timebase import SimulationStalledError, VirtualTime

log = logging.getLogger(__name__)

__all__ = ["SimulationRun", "scene_for", "simulate", "simulated_devices",
           "unsimulated_devices"]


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


@dataclass
class SimulationRun:
    """What :func:`simulate` produced.

    Attributes
    ----------
    result
        The session's result (its file, failures, statuses).
    virtual_s
        Virtual seconds recorded.
    wall_s
        Wall-clock seconds it took.
    error
        Why the simulation stopped early (a participant that cannot go on), or None.
    """

    result: SessionResult
    virtual_s: float
    wall_s: float
    error: SimulationStalledError | None = None

    @property
    def ratio(self) -> float:
        """Wall seconds per virtual second."""
        return self.wall_s / self.virtual_s if self.virtual_s > 0 else float("inf")


def unsimulated_devices(rig: LoadedRig) -> list[str]:
    """The rig's devices that a simulation cannot run (not served by the scene)."""
    simulated = set(simulated_devices(rig))
    return [d.name for d in rig.config.devices if d.name not in simulated]


def simulate(rig: LoadedRig, *, out_dir: str | Path | None = None,
             duration_s: float | None = None, seed: int | None = None,
             start_utc: dt.datetime | None = None, watchdog_s: float = 120.0,
             path: Path | None = None, devices: list[Device] | None = None) -> SimulationRun:
    """Record a simulated rig on virtual time (see :mod:`devices.timebase`).

    Every device must be served by the scene (``sim://`` or ``truth``). Trials run unattended
    (as with ``record --auto``).

    Parameters
    ----------
    rig
        A validated rig whose devices are all simulated.
    out_dir, path
        Where the session file goes (as for ``record``).
    duration_s
        Stop after this many virtual seconds.
    seed
        The scene's seed (overrides ``scene.seed``).
    start_utc
        UTC at the virtual session's start (default: now). With the same rig and seed, the
        same start gives the same messages.
    watchdog_s
        Wall seconds a participant may run without waiting before the simulation fails.
    devices
        Pre-built devices (tests), built on the virtual clock by the session when None.

    Raises
    ------
    SessionError
        When the rig cannot be simulated (exit code 2) or the session could not start.
    """
    from acquire.session import Session

    missing = unsimulated_devices(rig)
    if missing:
        raise SessionError(
            f"{rig.path or rig.config.name}: cannot simulate this rig: device(s) "
            f"{', '.join(missing)} are not simulated. Give them a sim:// URL, or record the "
            "rig in real time with `touchrig record`", exit_code=2)
    if seed is not None and rig.config.scene is not None:
        rig = replace(rig, config=rig.config.model_copy(update={
            "scene": rig.config.scene.model_copy(update={"seed": seed})}))
    start = start_utc or dt.datetime.now(dt.UTC)
    session: list[Session] = []

    def failed(err: SimulationStalledError) -> None:
        if session:
            session[0].request_stop(f"simulation stalled: {err}")

    clock = VirtualTime(round(start.timestamp() * 1e9), watchdog_s=watchdog_s,
                        on_failure=failed)
    wall0 = time.monotonic()
    with timebase.use(clock, participant="trial runner"):
        s = Session(rig, out_dir=out_dir, duration_s=duration_s, auto=True, path=path,
                    devices=devices)
        session.append(s)
        t0 = timebase.now_ns()
        result = s.run()
        virtual_s = (timebase.now_ns() - t0) / 1e9
    wall_s = time.monotonic() - wall0
    log.info("simulated %.3f s in %.3f s of wall time (%.2f wall s per virtual s)", virtual_s,
             wall_s, wall_s / virtual_s if virtual_s else float("inf"))
    return SimulationRun(result, virtual_s, wall_s, clock.error)
