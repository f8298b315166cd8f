"""Session time and per-stream clock models.

Host time is the monotonic clock of the time base (:func:`devices.timebase.now_ns`:
``time.monotonic_ns()``, or the virtual clock of a simulation) taken when a sample's bytes
arrive; the session anchors it to UTC once, at start (:class:`SessionClock`). Every stream
gets a :class:`ClockModel`:

    host = offset + (1 + skew) * device + delay,   delay >= 0

fitted online to the *lower envelope* of (device, host) points, the samples that arrived
with the least delay, rather than by least squares, which would absorb the mean transport
delay and be pulled by bursts. The fit is the line under every point that is closest to them
on average: the supporting line of their lower convex hull at the mean device time (the
linear-programming estimator of Moon, Skelly and Towsley). A constant minimum latency
remains and cannot be seen from timestamps alone.

The model is split into segments where the device clock goes backwards, where the relation
jumps by more than ``reset_threshold_s``, or after a silence longer than ``gap_s`` (a
reconnect); processing refits over the whole session. The estimator itself lives in
:mod:`devices.clockfit` (:class:`~devices.clockfit.ClockModel`, a module that imports
neither acquisition nor processing), so the drivers' arrival-time numbering
(:mod:`devices.derived_time`) and the offline refit (:mod:`processing.sync`) use the same one.
"""

from __future__ import annotations

from devices import timebase
from devices.clockfit import ClockEstimate, ClockModel

__all__ = ["ClockEstimate", "ClockModel", "SessionClock"]


class SessionClock:
    """The session's time base: host monotonic ns anchored once to UTC.

    ``to_session(host_ns)`` gives ns since the Unix epoch on the host's monotonic clock, so
    the session's times never jump when NTP steps the wall clock. Both clocks are the time
    base's (:mod:`devices.timebase`): on a virtual clock, the simulation's start in UTC.
    """

    def __init__(self) -> None:
        mono1 = timebase.now_ns()
        utc = timebase.utc_ns()
        mono2 = timebase.now_ns()
        self.monotonic_anchor_ns = (mono1 + mono2) // 2
        self.utc_anchor_ns = utc
        self.offset_ns = utc - self.monotonic_anchor_ns

    def to_session(self, host_ns: int) -> int:
        """Session time (UTC ns) of a host monotonic time."""
        return host_ns + self.offset_ns

    def now(self) -> int:
        """Session time now."""
        return timebase.now_ns() + self.offset_ns


