"""processing.align: DTW as dtaidistance defines it, and the lag of a delayed copy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dtaidistance import dtw as dtai

from processing.align import dtw, lag


def bumps(n: int, seed: int = 0) -> np.ndarray:
    """Smooth, distinct bumps (touches) on a flat baseline."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)
    x = np.zeros(n)
    for c in rng.uniform(20, n - 20, 12):
        x += rng.uniform(0.5, 2.0) * np.exp(-0.5 * ((t - c) / rng.uniform(2, 6)) ** 2)
    return x


def test_distance_by_hand() -> None:
    # (0,0) (1,0): (0 - 1)^2 + (2 - 1)^2 = 2
    assert dtw(np.array([0.0, 2.0]), np.array([1.0])).distance == pytest.approx(math.sqrt(2))
    # a repeated sample costs nothing: the path takes it twice
    al = dtw(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 1.0, 2.0]))
    assert al.distance == 0.0
    assert al.path.tolist() == [[0, 0], [1, 1], [1, 2], [2, 3]]
    assert al.pairs.tolist() == [[0, 0], [1, 1], [1, 1], [2, 2]]
    # not the sum of absolute differences: sqrt(1^2 + 2^2)
    assert dtw(np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 5.0])).distance == \
        pytest.approx(math.sqrt(1 + 4))


@pytest.mark.parametrize("kw", [{}, {"window": 10}, {"psi": 5}, {"window": 25, "psi": 3}])
def test_distance_equals_dtaidistance_called_directly(kw: dict[str, int]) -> None:
    a, b = bumps(400, 1), bumps(380, 2)
    got = dtw(a, b, **kw).distance
    assert got == dtai.distance_fast(a, b, **kw)
    assert got == pytest.approx(dtai.distance(a, b, **kw), rel=1e-12)


def test_a_delayed_copy_is_recovered_by_the_path_and_by_lag() -> None:
    rate = 100.0
    a = bumps(1200, 3)
    d = 7
    b = np.concatenate([np.zeros(d), a[:-d]])  # b shows everything 7 samples later
    al = dtw(a, b, window=30)
    off = al.offsets()
    moving = np.abs(np.gradient(a)) > 0.02
    assert np.median(off[moving]) == d
    got = lag(a, b, rate, max_lag_s=1.0)
    assert got.lag_samples == pytest.approx(d, abs=0.05)
    assert got.lag_s == pytest.approx(d / rate, abs=0.5e-3) and got.correlation > 0.99
    assert lag(b, a, rate, 1.0).lag_samples == pytest.approx(-d, abs=0.05)


def test_lag_is_sub_sample() -> None:
    rate = 50.0
    t = np.arange(2000) / rate
    f = lambda s: np.sin(2 * np.pi * 0.7 * s) + 0.5 * np.sin(2 * np.pi * 1.9 * s + 1)  # noqa: E731
    got = lag(f(t), f(t - 0.05), rate, max_lag_s=0.5)  # 2.5 samples
    assert got.lag_s == pytest.approx(0.05, abs=0.004)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        dtw(np.array([]), np.array([1.0]))
    with pytest.raises(ValueError, match="NaN"):
        lag(np.array([1.0, np.nan, 2.0, 3.0]), np.ones(4), 10.0)
