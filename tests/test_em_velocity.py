"""The EM tracker's velocity (`processing.validate.em_velocity`) against analytic derivatives:
a shake of 2 to 6 Hz kept, a still hand's position noise (the data sheet's 1.4 mm RMS in 3-D,
as the emulator draws it) averaged away."""

from __future__ import annotations

import numpy as np

from processing.validate import em_velocity


def _t_ns(seconds: float, rate_hz: float = 240.0) -> np.ndarray:
    return np.round(np.arange(0, seconds, 1 / rate_hz) * 1e9).astype(np.int64)


NOISE_PER_AXIS_MM = 1.4 / np.sqrt(3.0)


def test_a_shake_of_two_to_six_hertz_keeps_its_speed() -> None:
    t_ns = _t_ns(4.0)
    t = t_ns / 1e9
    f, amp = np.array([2.0, 4.0, 6.0]), np.array([6.0, 5.0, 4.0])  # mm, 15 mm in all
    x = (amp[:, None] * np.sin(2 * np.pi * f[:, None] * t)).sum(0)
    dx = (amp[:, None] * 2 * np.pi * f[:, None] * np.cos(2 * np.pi * f[:, None] * t)).sum(0)
    p = np.stack([x, 0.5 * x, np.zeros(t.size)], 1)
    true = np.abs(dx) * np.hypot(1.0, 0.5)
    rng = np.random.default_rng(7)
    v = em_velocity(t_ns, p + rng.normal(0, NOISE_PER_AXIS_MM, p.shape))
    inner = slice(60, -60)  # away from the ends of the recording
    err = np.abs(v["velocity_abs_mm_s"][inner] - true[inner]).mean()
    assert err < 0.1 * true.mean()  # order 2 over 0.1 s (the previous default) misses by 28 %
    lateral = np.abs(v["velocity_lateral_mm_s"][inner] - np.abs(dx[inner])).mean()
    assert lateral < 0.1 * np.abs(dx).mean()


def test_a_still_hand_reads_a_few_mm_per_s() -> None:
    t_ns = _t_ns(3.0)
    rng = np.random.default_rng(8)
    p = np.array([10.0, 200.0, 30.0]) + rng.normal(0, NOISE_PER_AXIS_MM, (t_ns.size, 3))
    v = em_velocity(t_ns, p)
    # the noise floor of the derivative: about 12 mm/s (0.8 mm per axis at 240 Hz)
    assert np.median(v["velocity_abs_mm_s"]) < 15.0


def test_too_few_samples_give_nan() -> None:
    v = em_velocity(_t_ns(0.01), np.zeros((3, 3)))
    assert all(np.isnan(a).all() for a in v.values())
