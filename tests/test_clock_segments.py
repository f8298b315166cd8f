"""Where the clock model splits (a long silence, a jump) and a wall-clock step mid-session.

The expectations are worked from the simulated device here, not read from the model: a device
on a 1 kHz clock that is exactly the host's plus a constant 0.3 ms latency, so the fitted line
is known in closed form.
"""

from __future__ import annotations

import itertools
import textwrap
import time
from pathlib import Path

import pytest

from acquire.clock import ClockModel, SessionClock
from acquire.config import parse_rig
from acquire.session import Session
from processing.load import read_messages

MS = 1_000_000
HOST0 = 10**12
LATENCY_NS = 300_000


def _feed(model: ClockModel, device_ms: range, host_offset_ns: int) -> None:
    """Samples at device time k ms arriving at HOST0 + host_offset_ns + k ms + latency."""
    for k in device_ms:
        model.add(k * MS, HOST0 + host_offset_ns + k * MS + LATENCY_NS)


def test_a_silence_longer_than_gap_s_starts_a_new_segment() -> None:
    model = ClockModel(reset_threshold_s=1.0, gap_s=5.0)
    _feed(model, range(0, 2000), 0)
    assert model.estimate().segment == 0
    # 6 s of silence; the device clock ran on, so the relation itself did not move:
    # only the silence can split here
    _feed(model, range(8000, 8100), 0)
    est = model.estimate()
    assert est.segment == 1 and est.points == 100
    assert est.device_ref_ns == 8000 * MS
    assert model.to_host(8050 * MS) == HOST0 + 8050 * MS + LATENCY_NS


def test_a_silence_shorter_than_gap_s_keeps_the_segment() -> None:
    model = ClockModel(reset_threshold_s=1.0, gap_s=5.0)
    _feed(model, range(0, 2000), 0)
    _feed(model, range(6000, 6100), 0)  # 4 s of silence
    est = model.estimate()
    assert est.segment == 0 and est.points == 2100


def test_a_jump_beyond_reset_threshold_starts_a_new_segment() -> None:
    model = ClockModel(reset_threshold_s=1.0, gap_s=5.0)
    _feed(model, range(0, 2000), 0)
    # the device clock steps 3 s forward while samples keep arriving every ms: no silence,
    # no backwards step; the host relation departs from the fit by 3 s
    for k in range(2000, 2200):
        model.add((k + 3000) * MS, HOST0 + k * MS + LATENCY_NS)
    est = model.estimate()
    assert est.segment == 1 and est.points == 200
    assert model.to_host(5100 * MS) == HOST0 + 2100 * MS + LATENCY_NS


def test_a_jump_within_reset_threshold_keeps_the_segment() -> None:
    model = ClockModel(reset_threshold_s=1.0, gap_s=5.0)
    _feed(model, range(0, 2000), 0)
    # a 0.5 s late burst (a stall): above the line by less than the threshold
    model.add(2000 * MS, HOST0 + 2500 * MS)
    assert model.estimate().segment == 0


def test_a_wall_clock_step_does_not_move_session_time(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = SessionClock()
    mono0 = time.monotonic_ns()
    before = clock.now()
    real_time_ns, real_time = time.time_ns, time.time
    step_ns = 3600 * 10**9  # NTP steps the wall clock one hour forward
    monkeypatch.setattr(time, "time_ns", lambda: real_time_ns() + step_ns)
    monkeypatch.setattr(time, "time", lambda: real_time() + step_ns / 1e9)
    after = clock.now()
    elapsed = time.monotonic_ns() - mono0
    assert 0 <= after - before <= elapsed
    assert clock.to_session(mono0) == mono0 + clock.offset_ns


RIG = textwrap.dedent("""
    name: ntp
    session: {flush_interval_s: 0.2}
    devices:
      - name: a
        plugin: sim-signal
        url: sim://sim-signal?seed=1
        settings: {rate_hz: 200, frame_rate_hz: 0}
""")


def test_a_wall_clock_step_during_a_session_leaves_its_times_continuous(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """time.time/time_ns step an hour forward 0.5 s into a 2 s session; monotonic runs on."""
    real_time_ns, real_time = time.time_ns, time.time
    step_ns = 3600 * 10**9
    stepped: list[int] = []

    def step(sess: Session) -> None:
        if not stepped and sess.clock.now() - sess.clock.utc_anchor_ns > 500 * MS:
            stepped.append(time.monotonic_ns())
            monkeypatch.setattr(time, "time_ns", lambda: real_time_ns() + step_ns)
            monkeypatch.setattr(time, "time", lambda: real_time() + step_ns / 1e9)

    mono_start = time.monotonic_ns()
    res = Session(parse_rig(RIG), out_dir=tmp_path, duration_s=2.0).run(on_tick=step)
    mono_end = time.monotonic_ns()
    monkeypatch.undo()
    assert stepped and res.path is not None
    times = [m.log_time_ns for m in read_messages(res.path, decode=False)]
    anchor = min(times)
    # every record (samples, events, clock fits) lies within the run's monotonic span
    assert max(times) - anchor <= mono_end - mono_start
    samples = list(read_messages(res.path, ["/a/signal"], decode=False))
    gaps = [b.log_time_ns - a.log_time_ns for a, b in itertools.pairwise(samples)]
    assert max(gaps) < 1_000 * MS
