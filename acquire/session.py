"""Recording sessions: a rig's recorder and its trial runner, on one time base.

A :class:`Session` is a :class:`~acquire.recorder.Recorder` (devices, readers, the writer,
the file) that runs a :class:`~acquire.trialrunner.TrialRunner` (the protocol's trials) on
the calling thread between :meth:`~acquire.recorder.Recorder.start` and
:meth:`~acquire.recorder.Recorder.stop`:

1. resolve and create the session file, write metadata, register every stream;
2. open and start devices in rig order (a failure rolls back and raises
   :class:`SessionError`, the file finalized with the failure as an event);
3. read each device on its own thread while one writer thread writes;
4. cue the trials (or run them timed with ``auto``), telling the rig's
   :class:`~devices.cues.TrialListener` s (a simulated rig's scene) when each begins and ends;
5. stop on the end of the protocol, ``duration_s``, Ctrl-C or a store failure, and finalize.

The session knows no simulation: a simulated rig's scene is built by
:func:`acquire.simulation.scene_for` and handed to the devices and to the trial runner as a
listener. Whether the session runs on real time or on a virtual clock is the time base's
business (:mod:`devices.timebase`; ``touchrig simulate``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from acquire.config import LoadedRig
from acquire.recorder import (
    DeviceStatus,
    Recorder,
    SessionError,
    SessionResult,
    StreamStatus,
    resolve_output,
)
from acquire.trialrunner import NoStopRuleError, Operator, TrialRunner
from devices.base import Device
from devices.cues import TrialListener

log = logging.getLogger(__name__)

__all__ = ["DeviceStatus", "Operator", "Session", "SessionError", "SessionResult",
           "StreamStatus", "resolve_output"]


class Session(Recorder):
    """One recording of a rig: its devices and its protocol.

    Parameters
    ----------
    rig
        A validated rig.
    out_dir
        Output folder (overrides ``session.output``).
    duration_s
        Stop after this many seconds, whatever the protocol.
    auto
        Run trials timed and unattended (operator-paced ones last ``auto_duration_s``).
    operator
        Answers cues when not ``auto``.
    sim
        Context handed to the devices (a simulated rig's scene); built from the rig's
        ``scene`` section by :func:`acquire.simulation.scene_for` when None. A context that
        is a :class:`~devices.cues.TrialListener` is told about the trials.
    listeners
        More trial listeners.
    devices
        Pre-built devices (tests); built from the rig when None.
    path
        The session file (from the rig's template when None).
    """

    def __init__(
        self,
        rig: LoadedRig,
        *,
        out_dir: str | Path | None = None,
        duration_s: float | None = None,
        auto: bool = False,
        operator: Operator | None = None,
        sim: Any = None,
        listeners: Sequence[TrialListener] = (),
        devices: list[Device] | None = None,
        path: Path | None = None,
    ) -> None:
        if sim is None:
            from acquire.simulation import scene_for

            sim = scene_for(rig)
        super().__init__(rig, out_dir=out_dir, sim=sim, devices=devices, path=path)
        self.duration_s = duration_s
        self.auto = auto
        self.operator = operator
        every = [*([sim] if isinstance(sim, TrialListener) else []), *listeners]
        #: seconds of the time base per protocol second (a scene running faster than real
        #: time shortens the trials)
        speed = float(getattr(sim, "speed", 1.0)) if sim is not None else 1.0
        self.runner = TrialRunner(self.cfg, self, auto=auto, operator=operator,
                                  duration_s=duration_s, listeners=every,
                                  time_scale=1.0 / speed)

    def run(self, on_tick: Callable[[Session], None] | None = None) -> SessionResult:
        """Record the session; see the module docstring.

        Parameters
        ----------
        on_tick
            Called about every 0.5 s from the calling thread while recording (live status).

        Raises
        ------
        SessionError
            When the devices could not start or the file could not be written.
        KeyboardInterrupt
            Never: Ctrl-C stops the session cleanly and is reported in ``stopped_by``.
        """
        self.start()
        try:
            self.runner.run(None if on_tick is None else lambda: on_tick(self))
        except KeyboardInterrupt:
            self.request_stop("interrupted (Ctrl-C)")
        except NoStopRuleError as err:
            self.request_stop("no stop rule")
            self.stop()
            raise SessionError(str(err), path=self.path) from err
        except BaseException:
            self.request_stop("error")
            self.stop()
            raise
        return self.stop()
