"""Resampling one stream onto another's timestamps, without aliasing and without inventing data.

Going from a 1.5 kHz laser or a 240 Hz tracker to 30 Hz camera frames by interpolation alone
folds everything above 15 Hz into the result. :func:`resample` first low-passes (zero phase)
below the target's Nyquist frequency, then interpolates, and does both within gap-free
segments only: a reference time that falls into a drop, or outside the source, gets NaN.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy import signal

__all__ = ["cutoff_hz", "gap_segments", "resample"]

#: Low-pass corner as a fraction of the target rate (0.4: 12 Hz for 30 Hz frames, 80 % of
#: the target's Nyquist frequency).
CUTOFF_FRACTION = 0.4
#: Butterworth order of the final low-pass; run forwards and backwards, so the magnitude
#: falls as an order-8 filter's and the phase is zero.
ORDER = 4


def cutoff_hz(target_rate_hz: float) -> float:
    """The anti-alias corner frequency used for a target rate, Hz."""
    return CUTOFF_FRACTION * target_rate_hz


def gap_segments(t_ns: np.ndarray, max_gap_s: float | None = None,
                 valid: np.ndarray | None = None) -> list[tuple[int, int]]:
    """``[start, stop)`` index ranges of a time series with no gap longer than ``max_gap_s``.

    Parameters
    ----------
    t_ns
        Sample times, ns, increasing.
    max_gap_s
        Longest allowed spacing, s; None: 1.5 times the median spacing (any dropped sample
        starts a new segment).
    valid
        Samples to keep (NaN values are gaps too); None: all.
    """
    t = np.asarray(t_ns)
    n = t.size
    if n == 0:
        return []
    dt = np.diff(t).astype(np.float64)
    if max_gap_s is None:
        pos = dt[dt > 0]
        limit = 1.5 * float(np.median(pos)) if pos.size else math.inf
    else:
        limit = max_gap_s * 1e9
    breaks = np.flatnonzero(dt > limit) + 1
    bounds = np.concatenate(([0], breaks, [n]))
    segs = [(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
    if valid is None or bool(np.all(valid)):
        return segs
    out: list[tuple[int, int]] = []
    ok = np.asarray(valid, dtype=bool)
    for a, b in segs:
        edges = np.diff(np.concatenate(([0], ok[a:b].astype(np.int8), [0])))
        starts = np.flatnonzero(edges == 1)
        stops = np.flatnonzero(edges == -1)
        out.extend((a + int(s), a + int(e)) for s, e in zip(starts, stops, strict=True))
    return out


def _lowpass(x: np.ndarray, fs_hz: float, fc_hz: float) -> tuple[np.ndarray, int]:
    """Zero-phase low-pass of a regularly sampled segment; returns (y, decimation).

    Above eight times the corner frequency's target rate the segment is first decimated
    with a polyphase Kaiser FIR (``scipy.signal.resample_poly``, zero phase), so the
    Butterworth stage runs on fewer samples; ``y[k]`` then belongs to input ``k * q``.
    """
    target_hz = fc_hz / CUTOFF_FRACTION
    q = max(1, int(fs_hz // (8 * target_hz)))
    y = x
    if q >= 2 and x.shape[0] >= 4 * q:
        y = signal.resample_poly(x, 1, q, axis=0, padtype="line")
        fs_hz /= q
    else:
        q = 1
    if fc_hz >= 0.5 * fs_hz or y.shape[0] < 4:
        return y, q
    sos = signal.butter(ORDER, fc_hz, fs=fs_hz, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), y.shape[0] - 1)
    return signal.sosfiltfilt(sos, y, axis=0, padlen=padlen), q


def _segment(t_rel_ns: np.ndarray, xs: np.ndarray, ref_rel: np.ndarray, out: np.ndarray,
             kind: str, ref_rate_hz: float) -> None:
    """Fill ``out`` at the reference times one gap-free segment covers (within half a period
    of its ends); ``ref_rate_hz`` 0: no anti-alias filter."""
    ts = t_rel_ns.astype(np.float64)
    n = ts.size
    half = 0.5 * (ts[-1] - ts[0]) / (n - 1) if n > 1 else 0.0
    lo = int(np.searchsorted(ref_rel, ts[0] - half, side="left"))
    hi = int(np.searchsorted(ref_rel, ts[-1] + half, side="right"))
    if hi <= lo:
        return
    r = ref_rel[lo:hi]
    if kind == "nearest" or n == 1:
        if n == 1:
            out[lo:hi] = xs[0]
            return
        j = np.clip(np.searchsorted(ts, r), 1, n - 1)
        j = np.where(np.abs(ts[j - 1] - r) <= np.abs(ts[j] - r), j - 1, j)
        out[lo:hi] = xs[j]
        return
    if ref_rate_hz > 0:
        fs = 1e9 * (n - 1) / (ts[-1] - ts[0])
        fc = cutoff_hz(ref_rate_hz)
        if fs > 2.5 * fc:
            xs, q = _lowpass(xs, fs, fc)
            if q > 1:
                ts = ts[::q][: xs.shape[0]]
                xs = xs[: ts.shape[0]]
    rc = np.clip(r, ts[0], ts[-1])
    if xs.ndim == 1:
        out[lo:hi] = np.interp(rc, ts, xs)
        return
    flat = xs.reshape(xs.shape[0], -1)
    res = np.empty((rc.size, flat.shape[1]))
    for c in range(flat.shape[1]):
        res[:, c] = np.interp(rc, ts, flat[:, c])
    out[lo:hi] = res.reshape(rc.size, *xs.shape[1:])


def resample(t_src_ns: np.ndarray, values: np.ndarray, t_ref_ns: np.ndarray, *,
             kind: str = "linear", antialias: bool = True,
             max_gap_s: float | None = None) -> np.ndarray:
    """Resample ``values`` taken at ``t_src_ns`` onto the reference times ``t_ref_ns``.

    Parameters
    ----------
    t_src_ns
        Source times, ns on session time, increasing (a :class:`~processing.session.Stream`'s
        ``t_ns``).
    values
        ``(N,)`` or ``(N, k)`` source values; NaN values count as gaps.
    t_ref_ns
        Reference times, ns (the camera's frames, usually).
    kind
        ``linear`` (interpolation, after the low-pass) or ``nearest`` (the nearest sample
        of the same segment, no filtering: for states, flags and counters).
    antialias
        Low-pass (Butterworth order 4 run forwards and backwards, corner at
        0.4 x the reference rate; preceded by a zero-phase polyphase decimation when the
        source is much faster) before interpolating, when the source is faster than the
        reference. The reference rate is the median spacing of ``t_ref_ns``.
    max_gap_s
        Longest source spacing interpolated across, s; None: 1.5 x the median spacing, so any
        dropped sample is a gap.

    Returns
    -------
    numpy.ndarray
        ``(M,)`` or ``(M, k)`` float64; NaN at reference times inside a gap or outside the
        source. Within a gap-free segment a reference time within half a source period of
        its ends is still served (by the end sample).

    Raises
    ------
    ValueError
        For an unknown ``kind`` or mismatched lengths.
    """
    if kind not in {"linear", "nearest"}:
        raise ValueError(f"kind must be 'linear' or 'nearest', not {kind!r}")
    t_src = np.asarray(t_src_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    t_ref = np.asarray(t_ref_ns, dtype=np.int64)
    if v.shape[0] != t_src.shape[0]:
        raise ValueError(f"{t_src.shape[0]} source times but {v.shape[0]} values")
    out = np.full((t_ref.shape[0], *v.shape[1:]), np.nan)
    if t_src.size == 0 or t_ref.size == 0:
        return out
    finite = np.isfinite(v) if v.ndim == 1 else np.all(np.isfinite(v), axis=1)
    segs = gap_segments(t_src, max_gap_s, finite)
    base = t_src[0]
    ref_rel = (t_ref - base).astype(np.float64)
    ref_rate = 0.0
    if t_ref.size > 1:
        d = np.diff(t_ref)
        d = d[d > 0]
        ref_rate = 1e9 / float(np.median(d)) if d.size else 0.0
    for a, b in segs:
        _segment(t_src[a:b] - base, v[a:b], ref_rel, out, kind,
                 ref_rate if antialias else 0.0)
    return out
