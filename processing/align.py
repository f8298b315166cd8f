"""Aligning two signals: dynamic time warping and the lag by cross-correlation.

Use these *after* the clock correction (:mod:`processing.sync`), as a residual or lag check
between instruments, not in place of it.

- :func:`dtw` wraps dtaidistance's C implementation (exact, optionally banded with a
  Sakoe-Chiba window and psi-relaxed ends; not an approximation like fastdtw). The distance
  is dtaidistance's: the square root of the sum of squared differences along the optimal
  path, ``sqrt(sum((a[i] - b[j])**2))``, not the sum of absolute differences of some other
  libraries (dtw-python's ``symmetric2``) and not normalised by the path length.
- :func:`lag` finds how much one signal is delayed against another by the normalised
  cross-correlation (FFT), refined to a fraction of a sample; :func:`xcorr_lag` is the same
  over given candidate lags.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from itertools import chain

import numpy as np

__all__ = ["Alignment", "Lag", "dtw", "lag", "lag_at_times", "pearson_at", "xcorr_lag", "zscore"]


class Alignment:
    """The optimal warping of ``a`` onto ``b``.

    Attributes
    ----------
    path
        ``(K, 2)`` int array of matched indices ``(i, j)``: ``a[i]`` with ``b[j]``, both
        non-decreasing from ``(0, 0)`` to the ends (or to the psi-relaxed ends); made from
        dtaidistance's list of pairs when first used.
    distance
        dtaidistance's DTW distance: ``sqrt`` of the summed squared differences along the
        path (units of the signals).
    a, b
        The two series as aligned (float64).
    """

    def __init__(self, path: Sequence[tuple[int, int]] | np.ndarray, distance: float,
                 a: np.ndarray, b: np.ndarray) -> None:
        self._path = path
        self.distance = distance
        self.a = a
        self.b = b

    def __repr__(self) -> str:
        return f"Alignment(distance={self.distance!r}, steps={len(self._path)})"

    @cached_property
    def path(self) -> np.ndarray:
        """``(K, 2)`` int64 array of matched indices."""
        p = self._path
        if isinstance(p, np.ndarray):
            return p.reshape(-1, 2).astype(np.int64)
        flat = np.fromiter(chain.from_iterable(p), dtype=np.int64, count=2 * len(p))
        return flat.reshape(-1, 2)

    @property
    def pairs(self) -> np.ndarray:
        """``(K, 2)`` float array: the matched values ``(a[i], b[j])`` along the path."""
        return np.column_stack([self.a[self.path[:, 0]], self.b[self.path[:, 1]]])

    def offsets(self) -> np.ndarray:
        """Per index ``i`` of ``a``, the median ``j - i`` it is matched with (samples; a
        positive value: ``b`` shows ``a[i]`` later)."""
        i, j = self.path[:, 0], self.path[:, 1]
        n = int(i.max()) + 1 if i.size else 0
        out = np.full(n, np.nan)
        order = np.argsort(i, kind="stable")
        i, d = i[order], (j - i)[order]
        starts = np.flatnonzero(np.r_[True, np.diff(i) != 0])
        ends = np.r_[starts[1:], i.size]
        for s, e in zip(starts, ends, strict=True):
            out[i[s]] = np.median(d[s:e])
        return out


def _c_args(a: np.ndarray, b: np.ndarray, window: int | None,
            psi: int | tuple[int, int, int, int] | None) -> tuple[np.ndarray, np.ndarray,
                                                                  dict[str, object]]:
    x = np.ascontiguousarray(a, dtype=np.double)
    y = np.ascontiguousarray(b, dtype=np.double)
    if x.ndim != 1 or y.ndim != 1:
        raise ValueError(f"dtw takes two 1-D series, not shapes {x.shape} and {y.shape}")
    if x.size == 0 or y.size == 0:
        raise ValueError("dtw needs two non-empty series")
    kw: dict[str, object] = {}
    if window is not None:
        kw["window"] = int(window)
    if psi is not None:
        kw["psi"] = psi
    return x, y, kw


def dtw(a: np.ndarray, b: np.ndarray, *, window: int | None = None,
        psi: int | tuple[int, int, int, int] | None = None) -> Alignment:
    """Exact DTW of two 1-D series with dtaidistance's C implementation.

    Parameters
    ----------
    a, b
        The series (any lengths).
    window
        Sakoe-Chiba band as dtaidistance defines it: only shifts smaller than this number of
        samples from the diagonal are allowed (None: unconstrained).
    psi
        Psi-relaxation: this many samples at the start and end of either series may be left
        unmatched at no cost (an int, or dtaidistance's ``(a_start, a_end, b_start, b_end)``).

    Returns
    -------
    Alignment
        The warping path, dtaidistance's distance (``sqrt`` of summed squared differences
        along the path) and the matched pairs. The path matrix is ``len(a) x len(b)``
        doubles: split long series (or use a ``window``) beyond a few tens of thousands.

    Raises
    ------
    ValueError
        For empty or multi-dimensional series.
    """
    from dtaidistance import dtw as dtai

    x, y, kw = _c_args(a, b, window, psi)
    path, dist = dtai.warping_path_fast(x, y, include_distance=True, **kw)
    return Alignment(path, float(dist), x, y)


def zscore(v: np.ndarray) -> np.ndarray:
    """``(v - mean) / std`` (zeros for a constant series)."""
    x = np.asarray(v, dtype=np.float64)
    s = x.std()
    return (x - x.mean()) / s if s > 0 else x * 0.0


def pearson_at(x: np.ndarray, y: np.ndarray, lag_samples: int) -> float:
    """Pearson correlation of ``y[j]`` and ``x[j - lag_samples]`` over their overlap."""
    lo, hi = max(0, lag_samples), min(len(y), len(x) + lag_samples)
    if hi - lo < 3:
        return 0.0
    u, v = y[lo:hi], x[lo - lag_samples:hi - lag_samples]
    su, sv = u.std(), v.std()
    return float(((u - u.mean()) * (v - v.mean())).mean() / (su * sv)) if su and sv else 0.0


def xcorr_lag(x: np.ndarray, y: np.ndarray, lags: np.ndarray) -> tuple[float, float]:
    """The lag ``L`` (samples, sub-sample) among ``lags`` at which ``y[j]`` best matches
    ``x[j - L]`` (``y`` is ``x`` delayed by ``L``).

    The cross-correlation (FFT) at each lag is normalised by the overlap, its peak refined
    by a parabola through the neighbours. Give z-scored series. Returns ``(L, Pearson r at
    the integer peak)``; ``(0, 0)`` when no lag is possible.
    """
    from scipy.signal import correlate

    full = correlate(y, x, mode="full", method="fft")  # index i <-> lag i - (len(x) - 1)
    overlap = correlate(np.ones(len(y)), np.ones(len(x)), mode="full", method="fft")
    lags = np.asarray(lags, dtype=np.int64)
    pos = lags + len(x) - 1
    ok = (pos >= 0) & (pos < len(full))
    pos = pos[ok]
    if not len(pos):
        return 0.0, 0.0
    c = full[pos] / np.maximum(overlap[pos], 1.0)
    i = int(np.argmax(c))
    best = int(lags[ok][i])
    return float(best + _vertex(c, i)), pearson_at(x, y, best)


def _vertex(c: np.ndarray, i: int) -> float:
    """Where, within half a step of ``i``, the parabola through ``c[i - 1:i + 2]`` peaks
    (0 at either end, or when a neighbour is missing or the three do not bend down)."""
    if not 0 < i < len(c) - 1:
        return 0.0
    y0, y1, y2 = c[i - 1], c[i], c[i + 1]
    den = y0 - 2 * y1 + y2
    if not (np.isfinite(y0) and np.isfinite(y2)) or den >= 0:
        return 0.0
    return float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))


@dataclass(frozen=True)
class Lag:
    """How much ``b`` is delayed against ``a``.

    Attributes
    ----------
    lag_s
        ``b(t) ~ a(t - lag_s)``: positive when ``b`` shows things later, s.
    lag_samples
        The same in samples (sub-sample).
    correlation
        Pearson r of the two at the integer lag.
    """

    lag_s: float
    lag_samples: float
    correlation: float


def lag(a: np.ndarray, b: np.ndarray, rate_hz: float, max_lag_s: float | None = None, *,
        min_overlap: float = 0.5) -> Lag:
    """The delay of ``b`` against ``a`` (both on the same regular grid) by cross-correlation.

    Parameters
    ----------
    a, b
        Series sampled at ``rate_hz`` on the same time base (NaNs are not allowed: resample
        gap-free stretches).
    rate_hz
        Their sampling rate, Hz.
    max_lag_s
        Largest delay searched either way, s (None: any that leaves ``min_overlap``).
    min_overlap
        Smallest overlap accepted, as a fraction of the shorter series.

    Raises
    ------
    ValueError
        When a series has NaNs or is shorter than 3 samples.
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.size < 3 or y.size < 3:
        raise ValueError(f"lag needs at least 3 samples each ({x.size} and {y.size})")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("lag: the series have NaNs; cross-correlate gap-free stretches")
    need = int(min_overlap * min(x.size, y.size))
    lags = np.arange(-(x.size - 1 - need), y.size - need)
    if max_lag_s is not None:
        lags = lags[np.abs(lags) <= max_lag_s * rate_hz]
    k, r = xcorr_lag(zscore(x), zscore(y), lags)
    return Lag(k / rate_hz, k, r)


def lag_at_times(t_a_s: np.ndarray, a: np.ndarray, t_b_s: np.ndarray, b: np.ndarray,
                 max_lag_s: float, *, step_s: float = 0.001, min_samples: int = 30) -> Lag:
    """The delay of ``b`` against ``a``, each on its own times, with gaps (NaN) allowed.

    For every candidate lag ``d`` (``-max_lag_s`` to ``max_lag_s`` in ``step_s``), ``a`` is
    interpolated linearly at ``t_b - d`` and correlated (Pearson) with ``b`` over the samples
    where both are finite and ``t_b - d`` lies between two samples of ``a`` at most three of
    its median steps apart; the best lag is refined by a parabola through its neighbours. Use
    it for a constant latency between two instruments measuring the same motion at different
    rates (a 30 fps camera against a 240 Hz tracker).

    Parameters
    ----------
    t_a_s, a
        Times (s, increasing) and values of the reference.
    t_b_s, b
        Times (s, increasing) and values of the delayed series (same units as ``a``).
    max_lag_s
        Largest delay searched either way, s.
    step_s
        Step of the search, s.
    min_samples
        Fewest overlapping samples a candidate lag needs.

    Returns
    -------
    Lag
        ``lag_s`` (``b(t) ~ a(t - lag_s)``), ``lag_samples`` in ``b``'s median step, and the
        correlation at the best step.

    Raises
    ------
    ValueError
        When no candidate lag has ``min_samples`` overlapping finite samples, or a series is
        constant there.
    """
    ta, va = np.asarray(t_a_s, dtype=np.float64), np.asarray(a, dtype=np.float64)
    tb, vb = np.asarray(t_b_s, dtype=np.float64), np.asarray(b, dtype=np.float64)
    keep = np.isfinite(va) & np.isfinite(ta)
    ta, va = ta[keep], va[keep]
    keep = np.isfinite(vb) & np.isfinite(tb)
    tb, vb = tb[keep], vb[keep]
    if ta.size < 2 or tb.size < min_samples:
        raise ValueError(f"lag_at_times: {ta.size} and {tb.size} finite samples; need at "
                         f"least 2 and {min_samples}")
    longest = 3.0 * float(np.median(np.diff(ta)))
    lags = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)
    r = np.full(lags.size, np.nan)
    for k, d in enumerate(lags):
        q = tb - d
        i = np.searchsorted(ta, q)
        ok = (i > 0) & (i < ta.size)
        ok[ok] &= (ta[i[ok]] - ta[i[ok] - 1]) <= longest
        if np.count_nonzero(ok) < min_samples:
            continue
        x, y = np.interp(q[ok], ta, va), vb[ok]
        if np.ptp(x) > 0 and np.ptp(y) > 0:
            r[k] = float(np.corrcoef(x, y)[0, 1])
    if not np.any(np.isfinite(r)):
        raise ValueError("lag_at_times: no lag within the range has enough overlapping, "
                         "varying samples")
    k = int(np.nanargmax(r))
    lag_s = float(lags[k] + _vertex(r, k) * step_s)
    return Lag(lag_s, lag_s / float(np.median(np.diff(tb))) if tb.size > 1 else 0.0,
               float(r[k]))
