"""Sample index of an instrument without a counter, decided from arrival times.

The ILD1402's data words and the trakSTAR's STREAM records carry no sample counter: a value
lost whole (a serial buffer overrun while the host was not reading) leaves no trace in the
bytes, and a stray byte looks like a broken value although nothing is missing. Both drivers
derive device time as ``index / rate``, so either mistake shifts every later timestamp.

:class:`ArrivalIndexer` numbers the values from what cannot be faked: time. A value cannot
arrive before it was measured, so with the stream's clock fitted to the *lower envelope* of
(device time, arrival) points (:class:`devices.clockfit.ClockModel`), the arrivals of a correctly
numbered stream lie on or above the line. When ``L`` values were lost, every later arrival
lies at least ``L`` periods above it, for good; a mere delay (a stalled reader, a USB burst)
passes. So:

- the parser's own count stands first (a broken word costs a value where it broke);
- batches are held back ``hold_s`` (1.5 s); a gap is declared when every batch over at
  least ``confirm_s`` (1 s, longer than a busy host delays its reads) arrived ``L >= 1``
  periods later than the least delay before it (the envelope, not one batch); the index and
  the derived device time advance by ``L`` from there on, ``dropped`` counts them and a
  ``samples_lost`` event says where and how many;
- the reverse: when the values after a parser break arrive *before* they could have been
  measured, the break lost nothing (a stray byte): its count is undone
  (``phantom_breaks``);
- where in a burst the gap lies cannot be told from arrival times (the burst arrived at once):
  it is put at the parser's break when there is one; after a reader stall, after the first
  read that ended it (a full buffer keeps its oldest bytes: the instrument's values are lost
  while the buffer is full, and new ones follow the bytes read first); otherwise at the first
  late batch.

Resolution: a loss is seen when it is at least about one period; the fit's own uncertainty is
the spread of the least delays (USB-serial bursts do not matter: the last value of each burst
is fresh).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from devices.clockfit import ClockModel

__all__ = ["EV_SAMPLES_LOST", "ArrivalIndexer"]

T = TypeVar("T")

#: Event kind of a gap found from arrival times.
EV_SAMPLES_LOST = "samples_lost"
#: A silence between reads longer than this (and than 20 periods) is a reader stall, s.
_STALL_S = 0.05
#: Periods by which a whole window must be late before a gap is declared: one lost value
#: shows as 1; less is the spread of the least delay (a few unlucky batches).
_MIN_EXCESS = 0.9
#: Periods by which a window must be early before a parser break is undone (the break is
#: evidence of its own, so less is needed).
_MIN_EARLY = 0.6
#: Least host time between two decisions, ns (a decision looks at every held batch).
_DECIDE_EVERY_NS = 50_000_000
#: Arrivals before a gap that set the floor it is measured from, s.
_REFERENCE_S = 1.0
#: The clock model's rate is used once it has seen this much, s.
_SKEW_AFTER_S = 20.0


@dataclass
class _Batch(Generic[T]):
    items: list[T]
    rel: list[int]  # index of each item less ``first`` (non-decreasing, from 0)
    first: int      # provisional index of items[0] (corrections so far included)
    host_ns: int
    breaks: list[int]  # [values the parser counted lost before items[0]], or []


class ArrivalIndexer(Generic[T]):
    """Number the values of a counterless stream; see the module docstring.

    Parameters
    ----------
    rate_hz
        Values per second the instrument sends (its output rate).
    hold_s
        How long values are held before they are released with their final index, s.
    confirm_s
        Arrivals after a gap that must all be late before the gap is declared, s.
    stream
        Name of the stream, for events.
    """

    def __init__(self, rate_hz: float, *, hold_s: float = 1.5, confirm_s: float = 1.0,
                 stream: str = "") -> None:
        if not rate_hz > 0 or not math.isfinite(rate_hz):
            raise ValueError(f"rate {rate_hz!r} Hz: a positive finite rate is needed")
        if not 0 < confirm_s < hold_s:
            raise ValueError("confirm_s must be positive and shorter than hold_s")
        self.period_ns = 1e9 / rate_hz
        self.hold_ns = int(hold_s * 1e9)
        self.confirm_ns = int(confirm_s * 1e9)
        self.stream = stream
        #: Values declared lost from arrival times.
        self.dropped = 0
        #: Values the parser counted lost (broken words), trusted as they are.
        self.parser_dropped = 0
        #: Parser breaks that did not explain a gap found from arrival times.
        self.phantom_breaks = 0
        self._events: list[dict[str, Any]] = []
        self.reset()

    def reset(self) -> None:
        """Forget everything held and start counting at 0 (a new acquisition)."""
        self._pending: deque[_Batch[T]] = deque()
        self._next = 0              # provisional index of the next value pushed
        self._last_parser: int | None = None
        self._model = ClockModel(reset_threshold_s=1e6, gap_s=1e6)
        self._fitted_ns = 0         # host time span of the values the model has seen
        self._first_host: int | None = None
        self._last_release_host: int | None = None
        self._released: deque[tuple[int, int]] = deque()  # (host ns, last index) released
        self._scale = 1.0
        self._decided_ns = -(1 << 62)

    # -- input -----------------------------------------------------------------------------

    def push(self, values: Sequence[tuple[int, T]], host_ns: int) -> None:
        """Add the values one read returned, with the parser's own index of each.

        ``values`` are (parser index, item); the parser's index only says where it saw a
        break (a jump of more than one); it never decides a count.
        """
        if not values:
            return
        if self._first_host is None:
            self._first_host = host_ns
        run: list[T] = []
        rel: list[int] = []
        jump = 0
        cont = False
        for pidx, item in values:
            last = self._last_parser
            gap = pidx - last - 1 if last is not None else 0
            if gap > 0 and run:  # a break: the values after it start a new batch
                self._append(run, rel, host_ns, jump, cont=cont)
                run, rel = [], []
            if gap > 0:
                jump = gap
            if not run:
                # several items of one index (a trakSTAR cycle's sensors) may straddle reads
                cont = last is not None and pidx == last
                rel.append(0)
            else:
                rel.append(rel[-1] + (pidx != last))
            run.append(item)
            self._last_parser = pidx
        self._append(run, rel, host_ns, jump, cont=cont)
        self._decide()

    def _append(self, items: list[T], rel: list[int], host_ns: int, parser_gap: int, *,
                cont: bool) -> None:
        """Hold a run of values; ``parser_gap``: values the parser counted lost before it;
        ``cont``: its first item has the index of the previous run's last."""
        self._next += parser_gap
        self.parser_dropped += parser_gap
        first = self._next - 1 if cont else self._next
        self._pending.append(_Batch(items, rel, first, host_ns,
                                    [parser_gap] if parser_gap else []))
        self._next = first + rel[-1] + 1

    def pop_ready(self, now_ns: int, *, flush: bool = False) -> list[tuple[int, T]]:
        """Values whose index is final: (index, item), in order.

        Parameters
        ----------
        now_ns
            Host monotonic time now; batches older than ``hold_s`` are released.
        flush
            Release everything (stopping): gaps not yet confirmed are not declared.
        """
        out: list[tuple[int, T]] = []
        pending = self._pending
        while pending and (flush or now_ns - pending[0].host_ns >= self.hold_ns):
            b = pending.popleft()
            out.extend((b.first + r, item) for r, item in zip(b.rel, b.items, strict=True))
            last = b.first + b.rel[-1]
            self._model.add(round(last * self.period_ns), b.host_ns)
            assert self._first_host is not None
            self._fitted_ns = b.host_ns - self._first_host
            self._last_release_host = b.host_ns
            released = self._released
            released.append((b.host_ns, last))
            while released and b.host_ns - released[0][0] > _REFERENCE_S * 1e9:
                released.popleft()
        return out

    def pop_events(self) -> list[dict[str, Any]]:
        """Gap events since the last call (``kind`` ``samples_lost``)."""
        out, self._events = self._events, []
        return out

    # -- deciding ----------------------------------------------------------------------------

    def _lateness(self, b: _Batch[T]) -> float:
        """Arrival of the batch's newest value less its device time, in periods.

        Only differences of it matter (a loss raises it for good); the clock model's rate
        is used once it has seen ``_SKEW_AFTER_S`` of arrivals, before that the nominal
        rate (a young fit's rate is noisier than any oscillator's error).
        """
        last = b.first + b.rel[-1]
        return (b.host_ns - self._scale * last * self.period_ns) / self.period_ns

    def _decide(self) -> None:
        pending = self._pending
        if len(pending) < 2 or pending[-1].host_ns - self._decided_ns < _DECIDE_EVERY_NS:
            return
        self._decided_ns = pending[-1].host_ns
        if self._fitted_ns >= _SKEW_AFTER_S * 1e9:
            self._scale = 1.0 + self._model.estimate().skew_ppm * 1e-6
        late = [self._lateness(b) for b in pending]
        released = [self._lateness_of(h, i) for h, i in self._released]
        self._undo_phantom(late, released)
        newest = pending[-1].host_ns
        # the window: the newest batches spanning at least confirm_s
        w0 = max((i for i, b in enumerate(pending) if newest - b.host_ns >= self.confirm_ns),
                 default=-1)
        if w0 < 0:
            return
        # the floor before: the least lateness of the batches older than the window
        before = late[:w0] + released
        oldest = self._released[0][0] if self._released else pending[0].host_ns
        if not before or pending[w0].host_ns - oldest < _REFERENCE_S * 1e9:
            return
        floor = min(before)
        # every batch of the newest confirm_s late by L periods more: a gap before them
        excess = min(late[w0:]) - floor
        if excess < _MIN_EXCESS:
            return
        lost = math.floor(excess + 0.5)
        # a batch less late than that comes before the gap (a burst whose newest values were
        # lost arrives late too, but less)
        start = 1 + max((i for i, x in enumerate(late) if x - floor < lost - 0.5),
                        default=-1)
        if start + 1 >= len(pending) \
                or math.floor(min(late[start + 1:]) - floor + 0.5) != lost:
            return  # the batches right after the gap do not all show it yet: wait
        batch, pos = self._place(start)
        self._declare(batch, pos, lost)

    def _undo_phantom(self, late: list[float], released: list[float]) -> None:
        """Values after a parser break arrived before they could have been measured (by
        the lost values it counted): the break lost nothing. Undo its count. Needs
        ``_REFERENCE_S`` of arrivals before the break (none in the stream's first second)."""
        pending = self._pending
        newest = pending[-1].host_ns
        oldest = self._released[0][0] if self._released else pending[0].host_ns
        for i, b in enumerate(pending):
            if not b.breaks or newest - b.host_ns < self.confirm_ns / 2:
                continue
            if b.host_ns - oldest < _REFERENCE_S * 1e9:
                continue  # too little before it to know the floor (the stream's start)
            before = late[:i] + released
            after = math.floor(min(late[i:]) - min(before) + 0.5)
            if after < 0 and min(late[i:]) - min(before) <= -_MIN_EARLY:
                undo = min(-after, b.breaks[0])
                b.breaks = []
                for k in range(i, len(pending)):
                    pending[k].first -= undo
                    late[k] += undo
                self._next -= undo
                self.parser_dropped -= undo
                self.phantom_breaks += 1

    def _lateness_of(self, host_ns: int, last: int) -> float:
        return (host_ns - self._scale * last * self.period_ns) / self.period_ns

    def _place(self, start: int) -> tuple[int, int]:
        """Where a gap lies in the late batches from ``start`` on: (batch, position)."""
        pending = self._pending
        prev_host = (pending[start - 1].host_ns if start > 0 else self._last_release_host)
        # the parser saw a break among the first late batches: there
        for i in range(start, min(len(pending), start + 3)):
            if pending[i].breaks:
                return i, 0
        if prev_host is not None and pending[start].host_ns - prev_host > max(
                _STALL_S * 1e9, 20 * self.period_ns):
            # the reader was stalled: its first read got the buffer's oldest bytes, and the
            # instrument could send again only once that read made room
            return start, len(pending[start].items)
        return start, 0

    def _declare(self, batch: int, pos: int, lost: int) -> None:
        """Advance every index from value ``pos`` of held batch ``batch`` on by ``lost``."""
        pending = self._pending
        b = pending[batch]
        if 0 < pos < len(b.items):  # split the batch at the gap
            cut = b.rel[pos]
            tail: _Batch[T] = _Batch(b.items[pos:], [r - cut for r in b.rel[pos:]],
                                     b.first + cut, b.host_ns, [])
            b.items, b.rel = b.items[:pos], b.rel[:pos]
            batch += 1
            pending.insert(batch, tail)
        elif pos >= len(b.items):
            batch += 1
        at = (pending[batch].first if batch < len(pending) else self._next) + lost
        for k in range(batch, len(pending)):
            pending[k].first += lost
        self._next += lost
        self.dropped += lost
        self._events.append({
            "kind": EV_SAMPLES_LOST, "stream": self.stream, "count": lost, "at_seq": at,
            "evidence": "arrival times: every value after it arrived late by the lost "
                        "values' periods"})
