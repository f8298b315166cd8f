"""Where time comes from: the host's monotonic clock, or a virtual clock for simulations.

Every part of a recording that reads the time, sleeps or waits for bytes (emulators, links,
drivers' host stamps, the scene, the session) goes through this module, so one recording
can run on either of two time bases:

- :class:`RealTime` (the default): ``time.monotonic_ns()``, ``time.sleep`` and thread
  conditions; nothing changes against calling them directly.
- :class:`VirtualTime` (``touchrig simulate``): a conservative discrete-event clock over
  threads. The threads that take part (*participants*: emulator loops, device readers, the
  trial runner) run one at a time, holding a token; the clock advances only when every
  participant waits for a future time or for a :class:`Signal`, and then jumps to the
  earliest deadline. Whatever runs outside a wait (rendering a frame, parsing bytes) takes
  no virtual time, so a slow or busy machine records exactly what a fast one does.
  Participants that wait at the same instant resume in the order they started waiting, so
  a run is deterministic. A simulation that cannot go on (every participant waits with no
  deadline) or a participant that does not yield for ``watchdog_s`` of wall time fails the
  clock with a :class:`SimulationStalledError` naming the participant; the clock then runs
  on real time from that instant so that the session can still stop and close its file
  (a wait without a timeout raises the error then).

The module depends on the standard library only.

Functions
---------
``now_ns()``, ``monotonic()``, ``perf_counter_ns()``, ``utc_ns()``, ``sleep(s)``,
``sleep_until_ns(t)``, ``start_thread(...)``, ``join(thread, timeout)``; :class:`Signal`
(wait for a predicate with a timeout, e.g. bytes in a buffer) and :class:`Flag` (an
``threading.Event`` on the current time base).
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import math
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

__all__ = [
    "Flag",
    "RealTime",
    "Signal",
    "SimulationStalledError",
    "TimeBase",
    "VirtualTime",
    "current",
    "join",
    "monotonic",
    "now_ns",
    "perf_counter_ns",
    "sleep",
    "sleep_until_ns",
    "start_thread",
    "use",
    "utc_ns",
]

#: Virtual monotonic time at the start of a simulation (ns): arbitrary but fixed, so that
#: two runs give the same host times.
VIRTUAL_EPOCH_NS = 1_000_000_000_000


class SimulationStalledError(RuntimeError):
    """A simulation could not make progress (names the participant)."""


class Signal:
    """Something a thread can wait for: a predicate over shared state, with a timeout.

    Whoever changes the state calls :meth:`notify`. On real time this is a
    ``threading.Condition``; on virtual time the clock wakes the waiters in order.
    """

    def __init__(self, name: str = "") -> None:
        self.name = name
        self._cond = threading.Condition()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float | None) -> bool:
        """Wait until ``predicate()`` is true or ``timeout_s`` (on the current time base)
        has passed; returns the predicate's last value."""
        return _CURRENT.wait_for(self, predicate, timeout_s)

    def notify(self) -> None:
        """Wake the threads waiting on this signal (they re-check their predicate)."""
        _CURRENT.notify(self)


class Flag:
    """A ``threading.Event`` whose :meth:`wait` runs on the current time base."""

    def __init__(self, name: str = "") -> None:
        self._set = False
        self._signal = Signal(name)

    def is_set(self) -> bool:
        return self._set

    def set(self) -> None:
        self._set = True
        self._signal.notify()

    def clear(self) -> None:
        self._set = False

    def wait(self, timeout_s: float | None = None) -> bool:
        """True once set; False when ``timeout_s`` passed first."""
        if self._set:
            return True
        return self._signal.wait_for(self.is_set, timeout_s)


class TimeBase:
    """Interface of a time base (see the module docstring)."""

    #: ``real`` or ``virtual`` (the session file's ``time_base``).
    kind = "real"
    #: Whether a producer may wait for a slow consumer (a queue never drops on this time
    #: base, since waiting costs no time).
    lossless = False
    #: Whether OS I/O (pseudo-terminals, sockets) can be used: it runs on real time.
    real_io = True

    def now_ns(self) -> int:
        raise NotImplementedError

    def utc_ns(self) -> int:
        raise NotImplementedError

    def perf_counter_ns(self) -> int:
        raise NotImplementedError

    def sleep(self, seconds: float) -> None:
        raise NotImplementedError

    def wait_for(self, signal: Signal, predicate: Callable[[], bool],
                 timeout_s: float | None) -> bool:
        raise NotImplementedError

    def notify(self, signal: Signal) -> None:
        raise NotImplementedError

    def start_thread(self, target: Callable[..., Any], name: str, args: tuple[Any, ...] = ()) \
            -> threading.Thread:
        raise NotImplementedError

    def join(self, thread: threading.Thread, timeout_s: float | None) -> None:
        raise NotImplementedError


class RealTime(TimeBase):
    """The host's clocks and threads, unchanged."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def utc_ns(self) -> int:
        return time.time_ns()

    def perf_counter_ns(self) -> int:
        return time.perf_counter_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def wait_for(self, signal: Signal, predicate: Callable[[], bool],
                 timeout_s: float | None) -> bool:
        with signal._cond:
            return signal._cond.wait_for(predicate, timeout_s)

    def notify(self, signal: Signal) -> None:
        with signal._cond:
            signal._cond.notify_all()

    def start_thread(self, target: Callable[..., Any], name: str, args: tuple[Any, ...] = ()) \
            -> threading.Thread:
        t = threading.Thread(target=target, name=name, args=args, daemon=True)
        t.start()
        return t

    def join(self, thread: threading.Thread, timeout_s: float | None) -> None:
        thread.join(timeout_s)


@dataclass(eq=False)
class _Part:
    """One participant thread of a virtual clock."""

    name: str
    go: threading.Event = field(default_factory=threading.Event)
    signal: Signal | None = None
    deadline_ns: int | None = None
    #: the thread has ended (its exit signal is set)
    ended: bool = False
    exit: Signal = field(default_factory=Signal)
    ticket: int = 0
    ident: int = 0


class VirtualTime(TimeBase):
    """A discrete-event clock over participant threads (see the module docstring).

    Parameters
    ----------
    start_utc_ns
        UTC (ns since the epoch) at virtual time 0 of the simulation.
    watchdog_s
        Wall seconds a participant may run without waiting before the simulation fails.
    on_failure
        Called once (from whichever thread notices) with the error when the clock fails.
    """

    kind = "virtual"
    lossless = True
    real_io = False

    def __init__(self, start_utc_ns: int, *, watchdog_s: float = 120.0,
                 on_failure: Callable[[SimulationStalledError], None] | None = None) -> None:
        self.start_utc_ns = start_utc_ns
        self.watchdog_s = watchdog_s
        self.on_failure = on_failure
        self._lock = threading.Lock()
        self._now = VIRTUAL_EPOCH_NS
        self._parts: dict[int, _Part] = {}
        self._holder: _Part | None = None
        self._held_since = time.monotonic()
        self._ready: deque[_Part] = deque()
        self._timed: list[tuple[int, int, _Part]] = []
        self._tickets = itertools.count()
        self._waiting: dict[int, list[_Part]] = {}  # id(signal) -> parts waiting on it
        self.error: SimulationStalledError | None = None
        self._failed_at_ns = 0
        self._failed_wall = 0.0
        self._watchdog: threading.Thread | None = None
        self._closed = threading.Event()

    # -- clocks ----------------------------------------------------------------------------

    def now_ns(self) -> int:
        if self.error is not None:
            return self._failed_at_ns + int((time.monotonic() - self._failed_wall) * 1e9)
        return self._now

    def utc_ns(self) -> int:
        return self.start_utc_ns + (self.now_ns() - VIRTUAL_EPOCH_NS)

    def perf_counter_ns(self) -> int:
        return self.now_ns()

    def sleep(self, seconds: float) -> None:
        self.wait_for(_NEVER, _false, max(0.0, seconds))

    # -- participants ----------------------------------------------------------------------

    def enter(self, name: str) -> None:
        """Make the calling thread the first participant (it holds the token)."""
        with self._lock:
            part = _Part(name, ident=threading.get_ident())
            self._parts[part.ident] = part
            self._holder = part
            self._held_since = time.monotonic()
        self._watchdog = threading.Thread(target=self._watch, name="virtual-time-watchdog",
                                          daemon=True)
        self._watchdog.start()

    def leave(self) -> None:
        """The calling thread stops taking part (the others go on)."""
        with self._lock:
            part = self._parts.pop(threading.get_ident(), None)
            if part is not None and self._holder is part:
                self._dispatch()
        self._closed.set()

    def participants(self) -> list[str]:
        """Names of the threads taking part now."""
        with self._lock:
            return [p.name for p in self._parts.values()]

    def start_thread(self, target: Callable[..., Any], name: str, args: tuple[Any, ...] = ()) \
            -> threading.Thread:
        part = _Part(name)
        ready = threading.Event()

        def run() -> None:
            with self._lock:
                part.ident = threading.get_ident()
                self._parts[part.ident] = part
            ready.set()
            self._await_token(part)
            try:
                target(*args)
            finally:
                with self._lock:
                    self._parts.pop(threading.get_ident(), None)
                    part.ended = True
                    self._wake_waiters(part.exit)
                    if self._holder is part:
                        self._dispatch()
                with part.exit._cond:  # joiners waiting on real time (a failed clock)
                    part.exit._cond.notify_all()

        with self._lock:
            part.ticket = next(self._tickets)
            self._ready.append(part)
            if self._holder is None and self.error is None:
                self._dispatch()
        t = threading.Thread(target=run, name=name, daemon=True)
        t.start()
        ready.wait()
        return t

    def join(self, thread: threading.Thread, timeout_s: float | None) -> None:
        with self._lock:
            part = self._parts.get(thread.ident or -1)
        if part is None or self._me() is None:
            thread.join(timeout_s if self.error is None else min(timeout_s or 1.0, 1.0))
            return
        self.wait_for(part.exit, lambda: part.ended, timeout_s)
        if self.error is not None:
            thread.join(min(timeout_s or 1.0, 1.0))

    def _me(self) -> _Part | None:
        return self._parts.get(threading.get_ident())

    # -- waiting ---------------------------------------------------------------------------

    def wait_for(self, signal: Signal, predicate: Callable[[], bool],
                 timeout_s: float | None) -> bool:
        if predicate():
            return True
        deadline: int | None = None
        with self._lock:
            part = self._me()
            if self.error is None and part is not None:
                # rounded up: a sleep until a float time reaches it, and any positive wait
                # lets time pass
                deadline = None if timeout_s is None else \
                    self._now + max(0, math.ceil(timeout_s * 1e9))
                while True:
                    if predicate():
                        return True
                    if deadline is not None and self._now >= deadline:
                        return False
                    self._block(part, signal, deadline)
                    self._dispatch()
                    self._lock.release()
                    try:
                        self._await_token(part)
                    finally:
                        self._lock.acquire()
                    if self.error is not None:
                        break
                timeout_s = None if deadline is None else (deadline - self.now_ns()) / 1e9
            elif self.error is None and self._parts:
                # a thread outside the simulation waits on its time: a bug, name it
                raise SimulationStalledError(
                    f"thread {threading.current_thread().name!r} waits on virtual time but "
                    "does not take part in the simulation; start it with "
                    "devices.timebase.start_thread")
        # outside the clock: after it failed (real time from then on), or no participants
        if self.error is not None and timeout_s is None:
            raise self.error  # nothing will ever come: the simulation cannot go on
        with signal._cond:
            return signal._cond.wait_for(predicate, None if timeout_s is None
                                         else max(0.0, timeout_s))

    def notify(self, signal: Signal) -> None:
        with self._lock:
            self._wake_waiters(signal)
            if self._holder is None and self.error is None and self._parts:
                self._dispatch()
        with signal._cond:
            signal._cond.notify_all()

    def _block(self, part: _Part, signal: Signal, deadline: int | None) -> None:
        part.signal = signal
        part.deadline_ns = deadline
        part.ticket = next(self._tickets)
        part.go.clear()
        if signal is not _NEVER:
            self._waiting.setdefault(id(signal), []).append(part)
        if deadline is not None:
            heapq.heappush(self._timed, (deadline, part.ticket, part))
        if self._holder is part:
            self._holder = None

    def _unblock(self, part: _Part) -> None:
        if part.signal is not None and part.signal is not _NEVER:
            waiters = self._waiting.get(id(part.signal))
            if waiters is not None:
                with contextlib.suppress(ValueError):
                    waiters.remove(part)
                if not waiters:
                    del self._waiting[id(part.signal)]
        part.signal = None
        part.deadline_ns = None  # its heap entry is now stale
        self._ready.append(part)

    def _wake_waiters(self, signal: Signal) -> None:
        for part in list(self._waiting.get(id(signal), ())):
            self._unblock(part)

    def _dispatch(self) -> None:
        """Hand the token to the next runnable participant (lock held), advancing time
        when every participant waits."""
        if self.error is not None:
            return
        while not self._ready:
            while self._timed and (self._timed[0][2].deadline_ns != self._timed[0][0]
                                   or self._timed[0][2].ticket != self._timed[0][1]):
                heapq.heappop(self._timed)  # stale: woken by a signal meanwhile
            if not self._timed:
                if not self._parts:
                    self._holder = None
                    return
                waits = ", ".join(f"{p.name} (waits for {p.signal.name or 'a signal'})"
                                  if p.signal is not None else p.name
                                  for p in self._parts.values())
                self._fail(f"the simulation cannot make progress: every participant waits "
                           f"for something no other participant will do, with no timeout: "
                           f"{waits}")
                return
            deadline, _, part = heapq.heappop(self._timed)
            self._now = max(self._now, deadline)
            self._unblock(part)
        part = self._ready.popleft()
        self._holder = part
        self._held_since = time.monotonic()
        part.go.set()

    def _await_token(self, part: _Part) -> None:
        while not part.go.wait(0.5):
            if self.error is not None:
                return

    # -- failure ---------------------------------------------------------------------------

    def _fail(self, message: str) -> None:
        """Fail the clock (lock held): every thread runs on real time from now on."""
        if self.error is not None:
            return
        self.error = SimulationStalledError(message)
        self._failed_at_ns = self._now
        self._failed_wall = time.monotonic()
        log.error("%s", message)
        for part in self._parts.values():
            part.go.set()
        if self.on_failure is not None:
            threading.Thread(target=self.on_failure, args=(self.error,), daemon=True,
                             name="virtual-time-failure").start()

    def _watch(self) -> None:
        while not self._closed.wait(min(1.0, self.watchdog_s / 4)):
            with self._lock:
                if self.error is not None or self._holder is None:
                    continue
                held = time.monotonic() - self._held_since
                if held > self.watchdog_s:
                    self._fail(
                        f"participant {self._holder.name!r} has run for {held:.0f} s of wall "
                        f"time without waiting (at virtual time "
                        f"{(self._now - VIRTUAL_EPOCH_NS) / 1e9:.3f} s): it is blocked outside "
                        f"the virtual clock or computing without end, in "
                        f"{_where(self._holder.ident)}")


def _false() -> bool:
    return False


def _where(ident: int) -> str:
    """The innermost frames of a thread, for a stall message."""
    frame = sys._current_frames().get(ident)
    if frame is None:
        return "(thread gone)"
    return " <- ".join(f"{s.name} ({s.filename}:{s.lineno})"
                       for s in reversed(traceback.extract_stack(frame)[-4:]))


_NEVER = Signal("time")
_REAL = RealTime()
_CURRENT: TimeBase = _REAL


def current() -> TimeBase:
    """The time base in use."""
    return _CURRENT


@contextlib.contextmanager
def use(tb: TimeBase, participant: str = "main") -> Iterator[TimeBase]:
    """Run the block on time base ``tb`` (process-wide); on a :class:`VirtualTime`, the
    calling thread is its first participant, named ``participant``."""
    global _CURRENT  # noqa: PLW0603 - one time base per process, by design
    if _CURRENT is not _REAL:
        raise RuntimeError("a time base is already in use in this process")
    _CURRENT = tb
    if isinstance(tb, VirtualTime):
        tb.enter(participant)
    try:
        yield tb
    finally:
        if isinstance(tb, VirtualTime):
            tb.leave()
        _CURRENT = _REAL


def now_ns() -> int:
    """Monotonic time now, ns (``time.monotonic_ns()`` on real time)."""
    return _CURRENT.now_ns()


def monotonic() -> float:
    """Monotonic time now, s (``time.monotonic()`` on real time)."""
    return _CURRENT.now_ns() / 1e9


def perf_counter_ns() -> int:
    """``time.perf_counter_ns()`` on real time; the virtual monotonic time otherwise."""
    return _CURRENT.perf_counter_ns()


def utc_ns() -> int:
    """UTC now, ns since the epoch (``time.time_ns()`` on real time)."""
    return _CURRENT.utc_ns()


def sleep(seconds: float) -> None:
    """Sleep on the current time base."""
    _CURRENT.sleep(seconds)


def sleep_until_ns(t_ns: int) -> None:
    """Sleep until monotonic time ``t_ns``."""
    left = t_ns - _CURRENT.now_ns()
    if left > 0:
        _CURRENT.sleep(left / 1e9)


def start_thread(target: Callable[..., Any], name: str, args: tuple[Any, ...] = ()) \
        -> threading.Thread:
    """Start a daemon thread that takes part in the current time base."""
    return _CURRENT.start_thread(target, name, args)


def join(thread: threading.Thread, timeout_s: float | None = None) -> None:
    """Wait for a thread started by :func:`start_thread` to end."""
    _CURRENT.join(thread, timeout_s)
