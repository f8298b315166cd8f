"""The lower-envelope clock estimator, shared by the online model and the offline refit.

A device stamps samples with its own clock and the host stamps their arrival:

    host = a + b * device + delay,   delay >= 0

Least squares would absorb the mean transport delay and be pulled by bursts. The estimator
here fits the *lower envelope* instead, the samples that arrived with the least delay: of all
lines under every point it takes the one closest to them on average, which is the edge of
their lower convex hull over the mean device time (the linear-programming estimator of Moon,
Skelly and Towsley, INFOCOM '99; Zhang, Liu and Xia, INFOCOM '02). Delay spikes only lift
points above the hull, so they cannot move it. The constant minimum latency stays in ``a``:
timestamps alone cannot see it.

:class:`LowerEnvelope` keeps the hull online, one point at a time (``acquire.clock.ClockModel``
uses it while recording); :func:`fit_lower_envelope` does the same fit for whole arrays
(:mod:`processing.sync`). Both return the same line for the same points.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

__all__ = ["EnvelopeFit", "LowerEnvelope", "fit_drift", "fit_lower_envelope", "lower_hull"]


@dataclass(frozen=True)
class EnvelopeFit:
    """A fitted line ``y = a + b * x`` with the points it was fitted to.

    Attributes
    ----------
    a, b
        Intercept (y units) and slope.
    points
        Points fitted.
    hull_points
        Vertices of their lower hull.
    """

    a: float
    b: float
    points: int
    hull_points: int


def _support(hx: list[float] | np.ndarray, hy: list[float] | np.ndarray,
             mean_x: float) -> tuple[float, float]:
    """The lower-hull edge over ``mean_x`` as ``(a, b)``; slope 1 through a single vertex."""
    m = len(hx)
    if m == 1:
        return float(hy[0]) - float(hx[0]), 1.0
    i = min(max(bisect.bisect_right(hx, mean_x), 1), m - 1)
    b = (float(hy[i]) - float(hy[i - 1])) / (float(hx[i]) - float(hx[i - 1]))
    return float(hy[i - 1]) - b * float(hx[i - 1]), b


class LowerEnvelope:
    """Online lower convex hull of points with non-decreasing ``x``, and its fit.

    Coordinates are floats in any unit (the clock model uses ns relative to the segment's
    first point, which keeps them exact in float64).
    """

    def __init__(self) -> None:
        self.hx: list[float] = []
        self.hy: list[float] = []
        self.n = 0
        self.sum_x = 0.0
        self._fit: tuple[float, float] = (0.0, 1.0)
        self._dirty = False

    def add(self, x: float, y: float) -> None:
        """Add a point; ``x`` must not be smaller than the previous one."""
        hx, hy = self.hx, self.hy
        while len(hx) >= 2 and (
            (hx[-1] - hx[-2]) * (y - hy[-2]) - (hy[-1] - hy[-2]) * (x - hx[-2]) <= 0
        ):
            hx.pop()
            hy.pop()
        if hx and x == hx[-1]:
            hy[-1] = min(hy[-1], y)
        else:
            hx.append(x)
            hy.append(y)
        self.n += 1
        self.sum_x += x
        self._dirty = True

    def fit(self) -> tuple[float, float]:
        """``(a, b)`` of the supporting line at the mean ``x`` (``(0, 1)`` when empty)."""
        if self._dirty:
            if self.hx:
                self._fit = _support(self.hx, self.hy, self.sum_x / self.n)
            self._dirty = False
        return self._fit

    def predict(self, x: float) -> float:
        """The fitted line at ``x``."""
        a, b = self.fit()
        return a + b * x

    def result(self) -> EnvelopeFit:
        """The fit with its point counts."""
        a, b = self.fit()
        return EnvelopeFit(a, b, self.n, len(self.hx))


def lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull's vertices of points sorted by ``x``, left to right.

    Uses Qhull (``scipy.spatial.ConvexHull``) on centred coordinates; collinear points on an
    edge are not vertices.
    """
    n = x.size
    if n <= 2:
        return np.arange(n)
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    # a rough slope first, so the hull's lower chain is well conditioned
    slope = (ys[-1] - ys[0]) / (xs[-1] - xs[0]) if xs[-1] != xs[0] else 0.0
    u = xs - xs.mean()
    v = ys - slope * xs
    v = v - v.mean()
    scale_u = float(np.ptp(u)) or 1.0
    scale_v = float(np.ptp(v)) or 1.0
    pts = np.column_stack([u / scale_u, v / scale_v])
    try:
        from scipy.spatial import ConvexHull, QhullError

        hull = ConvexHull(pts)
    except (ImportError, ValueError, QhullError):  # all collinear: the ends are the hull
        return np.array([0, n - 1])
    vert = hull.vertices  # counter-clockwise in 2-D
    left = int(np.argmin(np.where(xs[vert] == xs[vert].min(), v[vert], np.inf)))
    right_x = xs[vert].max()
    out = []
    k = left
    m = vert.size
    while True:
        out.append(int(vert[k]))
        if xs[vert[k]] == right_x:
            break
        k = (k + 1) % m
        if len(out) > m:
            break
    return np.array(out)


def fit_lower_envelope(x: np.ndarray, y: np.ndarray) -> EnvelopeFit:
    """Fit ``y = a + b * x`` to the lower envelope of whole arrays.

    Parameters
    ----------
    x, y
        Device and host times (any unit, float64; centre large values first, e.g. ns from
        the first sample), ``x`` non-decreasing.

    Returns
    -------
    EnvelopeFit
        The edge of the lower hull over the mean ``x``, as :class:`LowerEnvelope` gives for
        the same points.
    """
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    if xs.size == 0:
        return EnvelopeFit(0.0, 1.0, 0, 0)
    # sorted by x, and of equal x only the lowest y (the only one that can be on the hull)
    order = np.lexsort((ys, xs))
    sx, sy = xs[order], ys[order]
    first = np.concatenate(([True], np.diff(sx) != 0))
    hx_all, hy_all = sx[first], sy[first]
    idx = lower_hull(hx_all, hy_all)
    hx, hy = hx_all[idx], hy_all[idx]
    a, b = _support(hx, hy, float(xs.mean()))
    return EnvelopeFit(a, b, int(xs.size), int(idx.size))


def fit_drift(t_s: np.ndarray, offset_s: np.ndarray,
              weights: np.ndarray | None = None) -> tuple[float, float, float]:
    """A clock's offset and rate error from offsets measured along a recording.

    For offsets that scatter both ways around the truth (each one measured, e.g. by
    cross-correlating a window of two signals), unlike arrival times, which only lag: a
    weighted least-squares line ``offset(t) = offset_ref + skew_ppm 1e-6 (t - t_ref)``
    about the weighted mean time ``t_ref``.

    Returns
    -------
    tuple
        ``(offset_ref_s, skew_ppm, t_ref_s)``.

    Raises
    ------
    ValueError
        With fewer than two offsets.
    """
    t = np.asarray(t_s, dtype=np.float64)
    o = np.asarray(offset_s, dtype=np.float64)
    if t.size < 2:
        raise ValueError(f"a drift needs at least two offsets, not {t.size}")
    w = np.ones_like(t) if weights is None else np.asarray(weights, dtype=np.float64)
    t_ref = float(np.average(t, weights=w))
    slope, icpt = np.polyfit(t - t_ref, o, 1, w=w)
    return float(icpt), float(slope * 1e6), t_ref
