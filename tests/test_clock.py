"""The lower-envelope clock model against a simulated device clock with bursty delivery."""

from __future__ import annotations

import numpy as np

from acquire.clock import ClockModel, SessionClock


def simulate(seconds: float = 60.0, rate_hz: float = 500.0, skew_ppm: float = 40.0,
             seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Device times, host arrival times and true host acquisition times, in ns.

    Delivery is USB-serial-like: samples wait for the next 1 to 16 ms burst, plus a
    0.2 ms minimum latency and rare long stalls.
    """
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    device = (np.arange(n) / rate_hz * 1e9).astype(np.int64) + 5_000_000_000
    true_host = 1_000_000_000_000 + ((device - device[0]) * (1 + skew_ppm * 1e-6)).astype(
        np.int64)
    burst_ms = rng.uniform(1, 16)
    arrival = np.empty(n, dtype=np.int64)
    t_burst = true_host[0]
    for i, t in enumerate(true_host):
        while t_burst < t:
            t_burst += int(rng.uniform(1, 16) * 1e6) if burst_ms else 0
        arrival[i] = t_burst + 200_000
    stalls = rng.random(n) < 0.002
    arrival[stalls] += (rng.exponential(50, stalls.sum()) * 1e6).astype(np.int64)
    arrival = np.maximum.accumulate(arrival)
    return device, arrival, true_host


def test_lower_envelope_recovers_skew_and_acquisition_times() -> None:
    device, arrival, true_host = simulate()
    model = ClockModel()
    for d, h in zip(device, arrival, strict=True):
        model.add(int(d), int(h))
    est = model.estimate()
    assert abs(est.skew_ppm - 40.0) < 2.0, est
    mapped = np.array([model.to_host(int(d)) for d in device])
    err_ms = (mapped - true_host) / 1e6
    # only the constant 0.2 ms minimum latency (unobservable) and a small slope error remain
    assert abs(np.median(err_ms) - 0.2) < 0.3
    assert np.max(np.abs(err_ms)) < 1.0
    # least squares on the same points absorbs the mean delay and is pulled by the stalls
    b, a = np.polyfit(device - device[0], arrival - arrival[0], 1)
    ls_err_ms = (a + b * (device - device[0]) + arrival[0] - true_host) / 1e6
    assert np.median(ls_err_ms) > 3 * np.median(err_ms)


def test_model_never_places_a_sample_after_its_arrival() -> None:
    device, arrival, _ = simulate(seconds=10, seed=3)
    model = ClockModel()
    for d, h in zip(device, arrival, strict=True):
        model.add(int(d), int(h))
    mapped = np.array([model.to_host(int(d)) for d in device])
    assert np.all(mapped <= arrival + 1)


def test_clock_reset_starts_a_new_segment() -> None:
    model = ClockModel()
    for k in range(1000):
        model.add(k * 1_000_000, 10**12 + k * 1_000_000 + 300_000)
    assert model.estimate().segment == 0
    # the device restarts its clock at zero
    for k in range(100):
        model.add(k * 1_000_000, 10**12 + 2_000_000_000 + k * 1_000_000)
    est = model.estimate()
    assert est.segment == 1 and est.points == 100
    assert model.to_host(50_000_000) == 10**12 + 2_050_000_000


def test_session_clock_is_utc_anchored_monotonic() -> None:
    import time

    c = SessionClock()
    assert abs(c.now() - time.time_ns()) < 50_000_000
    a = c.to_session(time.monotonic_ns())
    b = c.now()
    assert b >= a
