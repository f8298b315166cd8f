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
:mod:`processing.clockfit` (:class:`~processing.clockfit.LowerEnvelope`), so the offline
refit (:mod:`processing.sync`) uses the same one.
"""

from __future__ import annotations

from dataclasses import dataclass

from devices import timebase
from processing.clockfit import LowerEnvelope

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


@dataclass(frozen=True)
class ClockEstimate:
    """The current fit of one stream's clock.

    Attributes
    ----------
    offset_ns
        Host time (monotonic ns) at device time ``device_ref_ns``.
    skew_ppm
        Rate error of the device clock against the host's, in parts per million
        (positive: the device clock runs slow, host time passes faster).
    device_ref_ns
        Device time the offset refers to (the segment's first).
    points
        Samples in the current segment.
    hull_points
        Vertices of the lower hull (the minimum-delay samples).
    segment
        Segment number (0 first; increases at resets and gaps).
    last_delay_ns
        Delay of the latest sample above the fitted line (transport and buffering), ns.
    """

    offset_ns: int
    skew_ppm: float
    device_ref_ns: int
    points: int
    hull_points: int
    segment: int
    last_delay_ns: int


class ClockModel:
    """Online lower-envelope estimate of offset and drift for one stream.

    Parameters
    ----------
    reset_threshold_s
        A sample whose host time departs from the fit by more than this (either way)
        starts a new segment (a clock reset).
    gap_s
        Host silence after which a new segment starts (a reconnect).
    """

    def __init__(self, reset_threshold_s: float = 1.0, gap_s: float = 5.0) -> None:
        self.reset_threshold_ns = reset_threshold_s * 1e9
        self.gap_ns = gap_s * 1e9
        self.segment = -1
        self._start_segment()

    def _start_segment(self) -> None:
        self.segment += 1
        self._x0: int | None = None
        self._y0 = 0
        self._env = LowerEnvelope()  # x: device ns from x0, y: host ns from y0
        self._last_x = float("-inf")
        self._last_y = 0.0
        self._last_delay = 0.0

    def add(self, device_ns: int, host_ns: int) -> None:
        """Add one (device time, host arrival time) pair, in ns."""
        if self._x0 is None:
            self._x0, self._y0 = device_ns, host_ns
        x = float(device_ns - self._x0)
        y = float(host_ns - self._y0)
        if self._env.n:
            predicted = self._predict(x)
            if (x < self._last_x or abs(y - predicted) > self.reset_threshold_ns
                    or y - self._last_y > self.gap_ns):
                self._start_segment()
                self.add(device_ns, host_ns)
                return
        self._env.add(x, y)
        self._last_x, self._last_y = x, y
        self._last_delay = max(0.0, y - self._predict(x))

    def _predict(self, x: float) -> float:
        return self._env.predict(x)

    def to_host(self, device_ns: int) -> int:
        """Estimated host monotonic time (ns) at which a sample of device time was taken."""
        if self._x0 is None:
            return device_ns
        return self._y0 + round(self._predict(float(device_ns - self._x0)))

    def estimate(self) -> ClockEstimate:
        """The current fit."""
        a, b = self._env.fit()
        return ClockEstimate(
            offset_ns=self._y0 + round(a),
            skew_ppm=(b - 1.0) * 1e6,
            device_ref_ns=self._x0 or 0,
            points=self._env.n,
            hull_points=len(self._env.hx),
            segment=self.segment,
            last_delay_ns=round(self._last_delay),
        )
