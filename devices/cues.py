"""Trial cues: what a session tells the parts of a rig that act on trials.

A session runs a protocol of trials. Whatever must know when a trial starts and ends (the
virtual scene, whose toucher performs the trial's gesture; a stimulus device on a real rig)
implements :class:`TrialListener` and is handed to the session, which then knows nothing
of what the listener does with the cues.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

__all__ = ["TrialListener", "TrialSpec"]


@dataclass(frozen=True)
class TrialSpec:
    """One trial as cued: the gesture asked for and for how long.

    Attributes
    ----------
    index
        Trial number in the session's plan.
    gesture, level, direction
        What the toucher is asked to do (``stroke``, ``medium``, ``longitudinal``).
    duration_s
        How long the trial lasts, s (protocol seconds).
    params
        Gesture parameters from the rig (``{"fingers": "multi"}``).
    """

    index: int
    gesture: str
    level: str | None = None
    direction: str | None = None
    duration_s: float = 3.0
    params: Mapping[str, Any] | None = None


@runtime_checkable
class TrialListener(Protocol):
    """Told by the session about its trials, in order: ``prepare`` once, then
    ``begin_trial`` / ``end_trial`` around each trial."""

    def prepare(self, specs: Iterable[TrialSpec]) -> None:
        """The whole plan, before the first trial (a listener may script ahead)."""

    def begin_trial(self, spec: TrialSpec) -> Any:
        """A trial starts now."""

    def end_trial(self) -> None:
        """The current trial ends now."""
