"""resample: known answers (amplitude, phase, aliasing, gaps, flags)."""

from __future__ import annotations

import numpy as np
import pytest

from processing.resample import gap_segments, resample

FS = 1500.0


def grid(fs: float, seconds: float, t0_s: float = 0.0) -> np.ndarray:
    return np.round((t0_s + np.arange(int(seconds * fs)) / fs) * 1e9).astype(np.int64)


def test_slow_sine_keeps_amplitude_and_phase() -> None:
    t = grid(FS, 10.0)
    f = 2.0
    x = 3.0 * np.sin(2 * np.pi * f * t / 1e9)
    ref = grid(30.0, 9.0, 0.5) + 7_123_457  # camera frames, not on the source grid
    y = resample(t, x, ref)
    # least-squares fit of a sin + b cos at 2 Hz: amplitude and phase of the result
    w = 2 * np.pi * f * ref / 1e9
    a, b = np.linalg.lstsq(np.column_stack([np.sin(w), np.cos(w)]), y, rcond=None)[0]
    amplitude = np.hypot(a, b)
    phase_ms = np.arctan2(b, a) / (2 * np.pi * f) * 1e3
    assert abs(amplitude - 3.0) < 0.003 * 3.0  # within 0.3 %
    assert abs(phase_ms) < 0.1  # zero phase: within 0.1 ms
    assert np.max(np.abs(y - 3.0 * np.sin(w))) < 0.01


def test_100_hz_component_does_not_survive_to_30_hz() -> None:
    t = grid(FS, 8.0)
    slow = np.sin(2 * np.pi * 1.0 * t / 1e9)
    x = slow + np.sin(2 * np.pi * 100.0 * t / 1e9)
    ref = grid(30.0, 7.0, 0.5) + 3_000_000
    expected = np.sin(2 * np.pi * 1.0 * ref / 1e9)
    y = resample(t, x, ref)
    assert np.max(np.abs(y - expected)) < 0.01
    # interpolation alone folds the 100 Hz component (aliasing to 10 Hz) into the result
    naive = resample(t, x, ref, antialias=False)
    assert np.max(np.abs(naive - expected)) > 0.5


def test_240_hz_source_also_filtered() -> None:
    t = grid(240.0, 8.0)
    x = np.sin(2 * np.pi * 1.5 * t / 1e9) + 0.5 * np.sin(2 * np.pi * 50.0 * t / 1e9)
    ref = grid(30.0, 7.0, 0.5)
    y = resample(t, x, ref)
    assert np.max(np.abs(y - np.sin(2 * np.pi * 1.5 * ref / 1e9))) < 0.01


def test_gap_stays_nan_and_is_not_filtered_across() -> None:
    t = grid(FS, 6.0)
    keep = (t < 2.0e9) | (t >= 2.5e9)  # 0.5 s lost
    t, x = t[keep], np.ones(keep.sum()) * 5.0
    ref = grid(30.0, 6.0)
    y = resample(t, x, ref)
    last, first = t[t < 2.0e9][-1], t[t >= 2.5e9][0]
    half = 0.5e9 / FS
    inside = (ref > last + half) & (ref < first - half)
    assert inside.sum() == 15 and np.all(np.isnan(y[inside]))
    outside = ~inside & (ref <= t[-1])
    assert np.allclose(y[outside], 5.0)  # a constant stays constant up to the gap's edges


def test_outside_the_source_is_nan() -> None:
    t = grid(FS, 2.0, 1.0)
    y = resample(t, np.zeros(t.size), np.array([0, int(1.5e9), int(3.5e9)]))
    assert np.isnan(y[0]) and y[1] == 0.0 and np.isnan(y[2])


def test_nan_values_are_gaps() -> None:
    t = grid(FS, 3.0)
    x = np.full(t.size, 2.0)
    x[1500:1800] = np.nan
    y = resample(t, x, grid(30.0, 3.0))
    assert np.isnan(y[31:35]).all() and np.allclose(y[:29], 2.0)


def test_nearest_for_flags_and_vectors() -> None:
    t = grid(100.0, 2.0)
    flag = (np.arange(t.size) >= 73).astype(float)  # switches at 0.73 s
    ref = np.array([int(0.724e9), int(0.726e9), int(1.2e9)])
    assert list(resample(t, flag, ref, kind="nearest")) == [0.0, 1.0, 1.0]
    vec = np.column_stack([np.arange(t.size), -np.arange(t.size)]).astype(float)
    got = resample(t, vec, np.array([int(0.5e9)]), kind="nearest")
    assert got.shape == (1, 2) and list(got[0]) == [50.0, -50.0]
    lin = resample(t, vec, np.array([int(0.505e9)]), antialias=False)
    assert np.allclose(lin, [[50.5, -50.5]])


def test_gap_segments_default_and_bad_kind() -> None:
    t = np.array([0, 10, 20, 30, 50, 60], dtype=np.int64)
    assert gap_segments(t) == [(0, 4), (4, 6)]
    assert gap_segments(t, max_gap_s=25e-9) == [(0, 6)]
    with pytest.raises(ValueError, match="kind"):
        resample(t, np.zeros(6), t, kind="cubic")
