"""Offline clock refit of every stream of a session, and its error against the truth.

While recording, each stream's clock is fitted online (``acquire.clock.ClockModel``) from
the samples seen so far. Afterwards the whole session is known, so :func:`sync_session`
refits each stream once over all its samples, with the same lower-envelope estimator
(:mod:`processing.clockfit`):

- a stream is split into segments where its device clock goes backwards or jumps against
  the host by more than ``reset_threshold_s`` (a reset), where its sequence numbers restart,
  or after a host silence longer than ``gap_s`` (a reconnect);
- per segment: the fitted line ``session = offset + device + drift * (device - device0)``,
  i.e. the offset (session time minus device time at the segment's first sample, ms), the
  drift (ppm) and the residual (RMS of the arrivals above the line: transport delay and
  bursts, ms);
- dropped samples from gaps in the sequence numbers, as a table (stream, from, to, count,
  seconds);
- in a simulated session, the synchronization error of each stream: the refitted session
  time of every sample against the true one, computed from ``/truth/clock/<device>`` (the
  emulator's clock: ``device_s = offset_s + (1 + drift_ppm 1e-6) scene_s``) and the truth
  streams' own exact times (scene time in ``publish_time``, its session time in
  ``log_time``). The constant delivery latency the emulator declares (``latency_ms``) is
  reported separately and taken out of the error: timestamps alone cannot observe a
  constant latency (on a real rig it is calibrated, e.g. by correlating motion seen by two
  instruments), so the error is what remains after that calibration.

Nothing here writes to the session file.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from devices.sessionfile import (
    CH_DEVICE,
    CH_NOMINAL_RATE_HZ,
    CLOCK_PREFIX,
    EVENTS_TOPIC,
    LOG_TOPIC,
    TRUTH_PREFIX,
    truth_clock_topic,
)
from processing.clockfit import fit_lower_envelope
from processing.session import Session, open_session

log = logging.getLogger(__name__)

__all__ = ["Drop", "Segment", "SessionSync", "StreamSync", "TruthClock", "segment_bounds",
           "sync_session", "sync_stream"]

#: Default: a jump of the arrival-minus-device time larger than this is a clock reset, s.
RESET_THRESHOLD_S = 1.0
#: Default: a host silence longer than this starts a new segment, s.
GAP_S = 5.0
#: A stream with fewer samples than this takes its clock from the device's densest stream
#: that covers its device times (a lower envelope needs many arrivals to find the fast ones).
MIN_POINTS = 20


@dataclass(frozen=True)
class Segment:
    """One gap- and reset-free stretch of a stream and its clock fit.

    ``session_ns(device_ns) = device_ns + offset_ns + drift_ppm 1e-6 (device_ns -
    device_start_ns)``, with ``offset_ns`` at the segment's first device time.
    """

    start: int
    stop: int
    device_start_ns: int
    device_stop_ns: int
    offset_ns: float
    drift_ppm: float
    residual_ms_rms: float
    hull_points: int

    @property
    def n(self) -> int:
        """Samples in the segment."""
        return self.stop - self.start

    def to_session(self, device_ns: np.ndarray) -> np.ndarray:
        """Refitted session time (ns, float64) of device times of this segment."""
        dx = (np.asarray(device_ns, dtype=np.int64) - self.device_start_ns).astype(np.float64)
        return (self.device_start_ns + self.offset_ns) + dx * (1.0 + self.drift_ppm * 1e-6)

    def as_dict(self) -> dict[str, Any]:
        return {"start": self.start, "stop": self.stop, "n": self.n,
                "device_start_ns": self.device_start_ns, "device_stop_ns": self.device_stop_ns,
                "offset_ms": self.offset_ns / 1e6, "drift_ppm": self.drift_ppm,
                "residual_ms_rms": self.residual_ms_rms, "hull_points": self.hull_points}


@dataclass(frozen=True)
class Drop:
    """Samples lost between two received ones (a gap in the sequence numbers)."""

    topic: str
    from_seq: int
    to_seq: int
    count: int
    seconds: float
    t_ns: int

    def as_dict(self) -> dict[str, Any]:
        return {"stream": self.topic, "from": self.from_seq, "to": self.to_seq,
                "count": self.count, "seconds": self.seconds, "t_ns": self.t_ns}


@dataclass(frozen=True)
class TruthClock:
    """A simulated device's true clock: ``device_s = offset_s + (1 + drift_ppm 1e-6) t``."""

    offset_s: float
    drift_ppm: float
    latency_ms: float


@dataclass
class StreamSync:
    """The offline refit of one stream."""

    topic: str
    device: str
    n: int
    segments: list[Segment]
    residual_ms_rms: float
    drops: list[Drop] = field(default_factory=list)
    sync_error_ms_rms: float | None = None
    sync_error_ms_max: float | None = None
    #: The error's mean (a constant latency of the host path that the truth does not
    #: declare) and its RMS about that mean (what the clock fit itself gets wrong), ms.
    sync_error_ms_mean: float | None = None
    sync_error_ms_rms_about_mean: float | None = None
    latency_ms: float | None = None
    #: The stream whose fit was used (a sparse stream borrows its device's densest one).
    fit_from: str = ""
    #: Refitted session time of every sample, ns (float64).
    t_fit_ns: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def dropped(self) -> int:
        """Samples lost in gaps of the sequence numbers."""
        return sum(d.count for d in self.drops)

    @property
    def main(self) -> Segment | None:
        """The segment with the most samples."""
        return max(self.segments, key=lambda s: s.n) if self.segments else None

    def as_dict(self) -> dict[str, Any]:
        m = self.main
        out: dict[str, Any] = {
            "topic": self.topic, "device": self.device, "n": self.n,
            "segments": [s.as_dict() for s in self.segments],
            "offset_ms": m.offset_ns / 1e6 if m else None,
            "drift_ppm": m.drift_ppm if m else None,
            "residual_ms_rms": self.residual_ms_rms, "dropped": self.dropped,
            "drops": [d.as_dict() for d in self.drops],
            "fit_from": self.fit_from or self.topic,
        }
        if self.sync_error_ms_rms is not None:
            out["sync_error_ms_rms"] = self.sync_error_ms_rms
            out["sync_error_ms_max"] = self.sync_error_ms_max
            out["sync_error_ms_mean"] = self.sync_error_ms_mean
            out["sync_error_ms_rms_about_mean"] = self.sync_error_ms_rms_about_mean
            out["latency_ms"] = self.latency_ms
        return out


@dataclass
class SessionSync:
    """The offline refit of every device stream of a session."""

    path: Path
    streams: list[StreamSync]
    simulated: bool

    @property
    def drops(self) -> list[Drop]:
        """Every stream's drops in one table."""
        return [d for s in self.streams for d in s.drops]

    def as_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "simulated": self.simulated,
                "streams": [s.as_dict() for s in self.streams],
                "drops": [d.as_dict() for d in self.drops]}


def segment_bounds(log_ns: np.ndarray, pub_ns: np.ndarray, seq: np.ndarray | None = None, *,
                   reset_threshold_s: float = RESET_THRESHOLD_S,
                   gap_s: float = GAP_S) -> list[tuple[int, int]]:
    """``[start, stop)`` of the segments of a stream (arrays in arrival order).

    A segment ends where the device time goes backwards, where the sequence numbers go
    backwards (not by a 32-bit wrap), where the device time skips more than ``gap_s`` (a long
    gap in the data: a reconnect), or where arrival minus device time jumps by more than
    ``reset_threshold_s`` (a reset) or no sample arrives for ``gap_s``, *unless* the device
    went on as if nothing happened: the next sample's sequence number and device time
    continue from the last one's (one nominal step per sequence step, within half a step).
    A host that stalls and then delivers its backlog is a delay, not a reset.
    """
    n = log_ns.size
    if n == 0:
        return []
    dpub = np.diff(pub_ns)
    dlog = np.diff(log_ns)
    positive = dpub[dpub > 0]
    step = float(np.median(positive)) if positive.size else 0.0
    if seq is not None and seq.size == n and np.any(seq != seq[0]):
        dseq = np.diff(seq) % (1 << 32)
        restart = (np.diff(seq) < 0) & (dseq >= (1 << 31))
        k = np.where(dseq < (1 << 31), dseq, 0).astype(np.float64)
    else:
        restart = np.zeros(n - 1, dtype=bool)
        k = np.where(dpub > 0, np.round(dpub / step) if step else 0.0, 0.0)
    continuous = (k >= 1) & (np.abs(dpub - k * step) <= 0.5 * k * step)
    jump = np.abs(dlog - dpub) > reset_threshold_s * 1e9
    silence = dlog > gap_s * 1e9
    cut = (dpub < 0) | restart | (dpub > gap_s * 1e9) | ((jump | silence) & ~continuous)
    idx = np.flatnonzero(cut) + 1
    bounds = np.concatenate(([0], idx, [n]))
    return [(int(a), int(b)) for a, b in itertools.pairwise(bounds)]


def _drops(topic: str, log_ns: np.ndarray, pub_ns: np.ndarray, seq: np.ndarray,
           a: int, b: int, nominal_hz: float | None) -> list[Drop]:
    if b - a < 2:
        return []
    s = seq[a:b]
    d = np.diff(s) % (1 << 32)  # a 32-bit wrap is not a drop
    gaps = np.flatnonzero((d > 1) & (d < (1 << 31)))
    if gaps.size == 0:
        return []
    dp = np.diff(pub_ns[a:b])
    steps = dp[d == 1]
    period_s = float(np.median(steps)) / 1e9 if steps.size else (
        1.0 / nominal_hz if nominal_hz else math.nan)
    return [Drop(topic, int(s[i]), int(s[i + 1]), int(d[i] - 1), float((d[i] - 1) * period_s),
                 int(log_ns[a + i])) for i in gaps]


def sync_stream(topic: str, log_ns: np.ndarray, pub_ns: np.ndarray, seq: np.ndarray, *,
                device: str = "", nominal_hz: float | None = None,
                reset_threshold_s: float = RESET_THRESHOLD_S,
                gap_s: float = GAP_S) -> StreamSync:
    """Refit one stream's clock from its arrival and device times (ns arrays).

    Parameters
    ----------
    topic, device
        Names for the report.
    log_ns, pub_ns, seq
        Arrival on session time, device time and sequence number of each sample, in
        arrival order (a :meth:`Session.times` triple).
    nominal_hz
        The nominal rate, for the duration of drops when the device time cannot tell.
    """
    segs: list[Segment] = []
    drops: list[Drop] = []
    t_fit = np.empty(log_ns.size, dtype=np.float64)
    sq_sum = 0.0
    for a, b in segment_bounds(log_ns, pub_ns, seq, reset_threshold_s=reset_threshold_s,
                               gap_s=gap_s):
        x0, y0 = int(pub_ns[a]), int(log_ns[a])
        x = (pub_ns[a:b] - x0).astype(np.float64)
        y = (log_ns[a:b] - y0).astype(np.float64)
        f = fit_lower_envelope(x, y)
        fitted = f.a + f.b * x
        delay = y - fitted
        sq_sum += float(np.dot(delay, delay))
        segs.append(Segment(a, b, x0, int(pub_ns[b - 1]), float(y0 - x0) + f.a, (f.b - 1.0) * 1e6,
                            float(np.sqrt(np.mean(delay * delay))) / 1e6, f.hull_points))
        t_fit[a:b] = y0 + fitted
        drops += _drops(topic, log_ns, pub_ns, seq, a, b, nominal_hz)
    n = int(log_ns.size)
    resid = math.sqrt(sq_sum / n) / 1e6 if n else math.nan
    return StreamSync(topic, device, n, segs, resid, drops, t_fit_ns=t_fit)


# -- truth ----------------------------------------------------------------------------------


def _scene_to_session(session: Session) -> tuple[float, float] | None:
    """``(c, k)``: session ns = c + k scene ns, from a truth stream's exact times."""
    for topic in session.topics:
        if not topic.startswith(TRUTH_PREFIX) or topic.startswith(TRUTH_PREFIX + "clock/"):
            continue
        lt, pt, _ = session.times(topic)
        if lt.size >= 2 and pt[-1] > pt[0]:
            x = (pt - pt[0]).astype(np.float64)
            y = (lt - lt[0]).astype(np.float64)
            k, c = np.polyfit(x, y, 1)
            return float(lt[0]) + float(c) - float(k) * float(pt[0]), float(k)
    return None


def _truth_clocks(session: Session, device: str) -> list[tuple[int, TruthClock]]:
    """Every distinct registered clock of a device, with the log time it first appeared."""
    topic = truth_clock_topic(device)
    if topic not in session.topics:
        return []
    out: list[tuple[int, TruthClock]] = []
    seen: set[tuple[float, float]] = set()
    for t, msg in session.messages(topic):
        if not isinstance(msg, dict) or not msg.get("registered", True):
            continue
        key = (float(msg["offset_s"]), float(msg["drift_ppm"]))
        if key not in seen:
            seen.add(key)
            out.append((t, TruthClock(key[0], key[1], float(msg.get("latency_ms", 0.0)))))
    return out


def _true_session_ns(pub_ns: np.ndarray, clock: TruthClock,
                     scene: tuple[float, float]) -> np.ndarray:
    c, k = scene
    scene_ns = (pub_ns.astype(np.float64) - clock.offset_s * 1e9) / (
        1.0 + clock.drift_ppm * 1e-6)
    return c + k * scene_ns


def _compare_truth(st: StreamSync, pub_ns: np.ndarray,
                   clocks: list[tuple[int, TruthClock]], scene: tuple[float, float]) -> None:
    """Fill in the sync error of a stream; each segment against the device's true clock that
    explains it (a restarted emulator registers a new one)."""
    err = np.full(st.n, np.nan)
    latency = math.nan
    for seg in st.segments:
        best: tuple[float, np.ndarray, float] | None = None
        for _, clock in clocks:
            true = _true_session_ns(pub_ns[seg.start:seg.stop], clock, scene)
            e = (st.t_fit_ns[seg.start:seg.stop] - clock.latency_ms * 1e6 - true) / 1e6
            score = float(np.median(np.abs(e)))
            if best is None or score < best[0]:
                best = (score, e, clock.latency_ms)
        if best is not None:
            err[seg.start:seg.stop] = best[1]
            latency = best[2]
    ok = np.isfinite(err)
    if ok.any():
        st.sync_error_ms_rms = float(np.sqrt(np.mean(err[ok] ** 2)))
        st.sync_error_ms_max = float(np.max(np.abs(err[ok])))
        st.sync_error_ms_mean = float(np.mean(err[ok]))
        st.sync_error_ms_rms_about_mean = float(np.std(err[ok]))
        st.latency_ms = latency


# -- a session ------------------------------------------------------------------------------


def _device_topics(session: Session) -> list[str]:
    out = []
    for topic in session.topics:
        if topic in {EVENTS_TOPIC, LOG_TOPIC} or topic.startswith(CLOCK_PREFIX) \
                or topic.startswith(TRUTH_PREFIX):
            continue
        if session.channel_metadata(topic).get(CH_DEVICE):
            out.append(topic)
    return out


def sync_session(path: str | Path | Session, *, reset_threshold_s: float = RESET_THRESHOLD_S,
                 gap_s: float = GAP_S) -> SessionSync:
    """Refit every device stream of a session; in a simulated one, measure the sync error.

    Parameters
    ----------
    path
        The session file (finalized, killed or recovered; only read), or an open Session.
    reset_threshold_s, gap_s
        Segmentation (see :func:`segment_bounds`).
    """
    session = path if isinstance(path, Session) else open_session(path)
    scene = _scene_to_session(session)
    out: list[tuple[StreamSync, np.ndarray]] = []
    for topic in _device_topics(session):
        lt, pt, seq = session.times(topic)
        if lt.size == 0:
            continue
        meta = session.channel_metadata(topic)
        nominal = meta.get(CH_NOMINAL_RATE_HZ, "")
        device = meta.get(CH_DEVICE, "")
        st = sync_stream(topic, lt, pt, seq, device=device,
                         nominal_hz=float(nominal) if nominal else None,
                         reset_threshold_s=reset_threshold_s, gap_s=gap_s)
        out.append((st, pt))
    _borrow_sparse(out)
    if scene is not None:
        for st, pt in out:
            clocks = _truth_clocks(session, st.device)
            if clocks:
                _compare_truth(st, pt, clocks, scene)
    return SessionSync(session.path, [st for st, _ in out], scene is not None)


def _borrow_sparse(streams: list[tuple[StreamSync, np.ndarray]]) -> None:
    """Give each sparse stream the fit of its device's densest stream, where that stream has
    a segment covering all of the sparse one's device times (same device clock)."""
    for st, pt in streams:
        if st.n >= MIN_POINTS or not st.device or pt.size == 0:
            continue
        donors = [(o, opt) for o, opt in streams if o.device == st.device and o.n >= MIN_POINTS]
        for donor, _ in sorted(donors, key=lambda d: -d[0].n):
            seg = next((g for g in donor.segments
                        if g.device_start_ns <= pt.min() and pt.max() <= g.device_stop_ns),
                       None)
            if seg is None:
                continue
            st.t_fit_ns = seg.to_session(pt)
            st.segments = [Segment(0, st.n, seg.device_start_ns, seg.device_stop_ns,
                                   seg.offset_ns, seg.drift_ppm, seg.residual_ms_rms,
                                   seg.hull_points)]
            st.fit_from = donor.topic
            break
