"""The trial runner: cues a rig's protocol, one trial after another, while a recorder records.

The runner owns the protocol's timeline: it cues each trial (or runs it timed with
``auto``), tells the :class:`~devices.cues.TrialListener` s (the virtual scene on a simulated
rig) when a trial begins and ends, writes ``trial_start`` / ``trial_stop`` and operator notes
as events, and asks the recorder to stop at the end of the protocol or at ``duration_s``. It
waits on :mod:`devices.timebase`, so the same protocol runs on real or virtual time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from acquire.config import RigConfig
from acquire.protocol import Trial, cue_text, plan_trials
from devices import timebase
from devices.cues import TrialListener, TrialSpec
from devices.sessionfile import EV_TRIAL_START, EV_TRIAL_STOP

__all__ = ["Operator", "Recording", "TrialRunner", "trial_spec"]


class Operator(Protocol):
    """Who answers the cues: the terminal, or a test."""

    def say(self, text: str) -> None:
        """Show a line to the operator."""

    def ask(self, text: str) -> str | None:
        """Show a prompt and return the line typed (None when input has ended)."""


class Recording(Protocol):
    """What the runner needs of the recorder."""

    stopped_by: str
    stopping: timebase.Flag

    def event(self, kind: str, *, start_ns: int | None = None, end_ns: int | None = None,
              **metadata: Any) -> None:
        """Queue an event for ``/session/events``."""

    def request_stop(self, reason: str) -> None:
        """Ask the recording to stop."""

    def session_now_ns(self) -> int:
        """Session time now (UTC ns)."""


class NoStopRuleError(RuntimeError):
    """Nothing says when a protocol-less, unattended recording stops."""


def trial_spec(trial: Trial, duration_s: float) -> TrialSpec:
    """The cue a listener gets for ``trial``."""
    return TrialSpec(trial.index, trial.gesture, trial.level, trial.direction, duration_s,
                     dict(trial.params))


class TrialRunner:
    """Runs the protocol of ``cfg`` against ``recording``.

    Parameters
    ----------
    cfg
        The rig.
    recording
        The recorder (events, stop).
    auto
        Trials timed and unattended (operator-paced ones last ``auto_duration_s``).
    operator
        Answers cues when not ``auto``.
    duration_s
        Stop after this many seconds of the time base, whatever the protocol.
    listeners
        Told about every trial.
    time_scale
        Seconds of the time base per protocol second (a scene running twice as fast as
        real time: 0.5).
    """

    def __init__(self, cfg: RigConfig, recording: Recording, *, auto: bool = False,
                 operator: Operator | None = None, duration_s: float | None = None,
                 listeners: Sequence[TrialListener] = (), time_scale: float = 1.0) -> None:
        self.cfg = cfg
        self.rec = recording
        self.auto = auto
        self.operator = operator
        self.duration_s = duration_s
        self.listeners = list(listeners)
        self.time_scale = time_scale
        self._deadline: float | None = None

    # -- waiting ---------------------------------------------------------------------------

    def wait(self, seconds: float, on_tick: Callable[[], None] | None = None) -> bool:
        """Wait on the time base, ticking about every 0.5 s; False when the recording was
        asked to stop or the duration was reached."""
        end = timebase.monotonic() + seconds
        while True:
            left = end - timebase.monotonic()
            if self._deadline is not None:
                left = min(left, self._deadline - timebase.monotonic())
            if left <= 0:
                return not self.rec.stopping.is_set() and not self._past_deadline()
            if self.rec.stopping.wait(min(left, 0.5)):
                return False
            if on_tick:
                on_tick()

    def _past_deadline(self) -> bool:
        if self._deadline is not None and timebase.monotonic() >= self._deadline:
            self.rec.request_stop(f"duration of {self.duration_s:g} s reached")
            return True
        return False

    def _trial_duration(self, trial: Trial) -> float | None:
        if trial.duration_s is None and self.auto:
            assert self.cfg.protocol is not None
            return self.cfg.protocol.auto_duration_s
        return trial.duration_s

    # -- the protocol ------------------------------------------------------------------------

    def run(self, on_tick: Callable[[], None] | None = None) -> None:
        """Run every trial (or free-run without a protocol); ends with a stop request.

        Raises
        ------
        NoStopRuleError
            No protocol, no duration, not auto and no operator.
        """
        self._deadline = (timebase.monotonic() + self.duration_s) if self.duration_s else None
        trials = plan_trials(self.cfg.protocol)
        specs = [trial_spec(t, self._trial_duration(t) or 30.0) for t in trials]
        for listener in self.listeners:
            listener.prepare(specs)
        if not trials:
            if self._deadline is not None or self.auto:
                if self._deadline is None:
                    self.duration_s = 10.0
                    self._deadline = timebase.monotonic() + 10.0
                self.wait(float("inf"), on_tick)
            else:
                self._interactive_free_run()
            self.rec.request_stop(self.rec.stopped_by or "end")
            return
        for trial in trials:
            if self.rec.stopping.is_set() or self._past_deadline():
                break
            if not self._run_trial(trial, len(trials), on_tick):
                break
        else:
            self.rec.request_stop("protocol complete")

    def _ask(self, text: str) -> str | None:
        assert self.operator is not None
        return self.operator.ask(text)

    def _interactive_free_run(self) -> None:
        if self.operator is None:
            raise NoStopRuleError("no protocol, no --duration and no operator: nothing says "
                                  "when to stop. Give --duration or --auto")
        while not self.rec.stopping.is_set():
            line = self._ask("Recording. Type a note and Enter to add it; Enter alone stops.")
            if not line or not line.strip():
                self.rec.request_stop("operator")
                return
            self.rec.event("note", text=line.strip())

    def _cue(self, trial: Trial, total: int) -> bool:
        """Show the cue; False when the operator stopped the session."""
        cue = cue_text(trial, total)
        if self.auto or self.operator is None:
            if self.operator is not None:
                self.operator.say(cue.split(" — ")[0])
            return True
        while True:
            line = self._ask(cue + " (a note + Enter adds it; q + Enter stops)")
            if line is None or line.strip().lower() == "q":
                self.rec.request_stop("operator")
                return False
            if not line.strip():
                return True
            self.rec.event("note", text=line.strip(), trial=trial.index)

    def _run_trial(self, trial: Trial, total: int, on_tick: Callable[[], None] | None) -> bool:
        if not self._cue(trial, total):
            return False
        duration = self._trial_duration(trial)
        spec = trial_spec(trial, duration or 30.0)
        for listener in self.listeners:
            listener.begin_trial(spec)
        start = self.rec.session_now_ns()
        meta = trial.as_metadata()
        self.rec.event(EV_TRIAL_START, start_ns=start, end_ns=start, **meta)
        if duration is not None:
            completed = self.wait(duration * self.time_scale, on_tick)
        else:
            completed = self._ask(f"{trial.label}: recording — Enter to stop") is not None
        for listener in self.listeners:
            listener.end_trial()
        stop = self.rec.session_now_ns()
        self.rec.event(EV_TRIAL_STOP, start_ns=start, end_ns=stop,
                       completed="yes" if completed else "no", **meta)
        if not completed:
            return False
        if trial.rest_s:
            return self.wait(trial.rest_s * self.time_scale, on_tick)
        return True
