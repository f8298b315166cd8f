"""The virtual clock (devices.timebase.VirtualTime) and the in-memory links, on their own."""

from __future__ import annotations

import threading

import pytest

from devices import memlink, timebase
from devices.timebase import VIRTUAL_EPOCH_NS, Signal, SimulationStalledError, VirtualTime
from devices.transport import open_transport

START_UTC_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


def test_an_hour_of_sleep_takes_no_wall_time_and_lands_exactly() -> None:
    clock = VirtualTime(START_UTC_NS, watchdog_s=30)
    with timebase.use(clock):
        timebase.sleep(3600.0)
        assert timebase.now_ns() == VIRTUAL_EPOCH_NS + 3600 * 10**9
        assert timebase.utc_ns() == START_UTC_NS + 3600 * 10**9
        timebase.sleep_until_ns(VIRTUAL_EPOCH_NS + 3600 * 10**9 + 7)
        assert timebase.now_ns() == VIRTUAL_EPOCH_NS + 3600 * 10**9 + 7
    assert clock.error is None
    assert timebase.current() is not clock  # back on real time


def test_participants_run_one_at_a_time_in_a_fixed_order() -> None:
    """Three threads wake at the same instants; they resume in the order they began to wait,
    and each sees the instant it asked for."""
    log: list[tuple[str, int]] = []

    def worker(name: str, period_ns: int) -> None:
        for _ in range(4):
            timebase.sleep(period_ns / 1e9)
            log.append((name, timebase.now_ns() - VIRTUAL_EPOCH_NS))

    clock = VirtualTime(START_UTC_NS, watchdog_s=30)
    with timebase.use(clock):
        threads = [timebase.start_thread(worker, n, (n, p)) for n, p in
                   (("a", 2_000), ("b", 1_000), ("c", 2_000))]
        for t in threads:
            timebase.join(t, 10)
    assert log == [("b", 1000), ("a", 2000), ("c", 2000), ("b", 2000), ("b", 3000),
                   ("a", 4000), ("c", 4000), ("b", 4000), ("a", 6000), ("c", 6000),
                   ("a", 8000), ("c", 8000)]


def test_a_signal_wakes_a_waiter_at_the_instant_it_is_notified() -> None:
    box: list[int] = []
    sig = Signal("box")
    seen: list[int] = []

    def consumer() -> None:
        while len(seen) < 3:
            if sig.wait_for(lambda: bool(box), 10.0):
                seen.append(timebase.now_ns() - VIRTUAL_EPOCH_NS)
                box.clear()

    clock = VirtualTime(START_UTC_NS, watchdog_s=30)
    with timebase.use(clock):
        t = timebase.start_thread(consumer, "consumer")
        for delay_s in (0.25, 1.5, 0.001):
            timebase.sleep(delay_s)
            box.append(1)
            sig.notify()
        timebase.join(t, 10)
    assert seen == [250_000_000, 1_750_000_000, 1_751_000_000]


def test_waiting_forever_on_each_other_is_an_error_naming_the_participants() -> None:
    never_a, never_b = Signal("bytes from the laser"), Signal("a reply from the camera")
    errors: list[SimulationStalledError] = []
    clock = VirtualTime(START_UTC_NS, watchdog_s=30, on_failure=errors.append)
    raised: list[BaseException] = []

    def reader() -> None:
        try:
            never_b.wait_for(lambda: False, None)
        except SimulationStalledError as err:
            raised.append(err)

    with timebase.use(clock, participant="trial runner"):
        t = timebase.start_thread(reader, "read-kinect")
        with pytest.raises(SimulationStalledError):
            never_a.wait_for(lambda: False, None)
        timebase.join(t, 2)
    assert raised and errors and raised[0] is clock.error
    assert clock.error is not None
    msg = str(clock.error)
    assert "cannot make progress" in msg
    assert "trial runner (waits for bytes from the laser)" in msg
    assert "read-kinect (waits for a reply from the camera)" in msg


def test_a_participant_that_never_yields_is_named_by_the_watchdog() -> None:
    outside = threading.Event()

    def stuck() -> None:
        timebase.sleep(0.5)
        outside.wait(3.0)  # blocked outside the virtual clock

    clock = VirtualTime(START_UTC_NS, watchdog_s=0.5)
    with timebase.use(clock):
        t = timebase.start_thread(stuck, "read-stuck")
        timebase.sleep(10.0)  # cannot finish while read-stuck holds the clock
        outside.set()
        timebase.join(t, 5)
    assert clock.error is not None
    assert "participant 'read-stuck' has run for" in str(clock.error)
    assert "at virtual time 0.500 s" in str(clock.error)
    assert "stuck" in str(clock.error)  # the frame it is stuck in


def test_a_thread_outside_the_simulation_may_not_wait_on_its_time() -> None:
    caught: list[BaseException] = []

    def rogue() -> None:
        try:
            timebase.sleep(1.0)
        except SimulationStalledError as err:
            caught.append(err)

    with timebase.use(VirtualTime(START_UTC_NS, watchdog_s=30)):
        t = threading.Thread(target=rogue, name="rogue")
        t.start()
        t.join(5)
    assert caught and "'rogue'" in str(caught[0])


def test_memory_link_carries_bytes_both_ways_on_virtual_time() -> None:
    url, pipe = memlink.register("test")
    emulator_end = memlink.MemoryLinkEnd(pipe)
    got: list[tuple[bytes, int]] = []

    def emulator() -> None:
        cmd = emulator_end.read(64, 5.0)
        timebase.sleep(0.002)  # the instrument answers 2 ms later
        emulator_end.write(b"ACK:" + cmd)

    with timebase.use(VirtualTime(START_UTC_NS, watchdog_s=30)):
        t = timebase.start_thread(emulator, "emulator")
        tr = open_transport(url, device="dev", serial_defaults={"baudrate": 115200})
        assert emulator_end.host_baudrate() == 115200
        tr.write(b"GET")
        t0 = timebase.now_ns()
        data = tr.read(64, 1.0)
        got.append((data, timebase.now_ns() - t0))
        assert tr.read(64, 0.5) == b""  # nothing more: half a second passes
        timebase.join(t, 5)
        pipe.close()
        with pytest.raises(Exception, match="closed"):
            tr.read(64, 0.1)
    memlink.unregister(url.removeprefix("mem://"))
    assert got == [(b"ACK:GET", 2_000_000)]
