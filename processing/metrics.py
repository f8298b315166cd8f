"""Agreement between two instruments, and the group test the paper uses.

:func:`agreement` compares a measured series with a reference one sample by sample (both on
the same timestamps, e.g. after :func:`processing.resample.resample`): error figures,
Bland-Altman limits of agreement and correlations. :func:`mann_whitney` is the two-sample rank
test of Xu et al. 2022 (section 4: "paired-sample Mann-Whitney U tests" across gestures and
force levels, which is the two-sample Mann-Whitney U test of scipy.stats). NaNs are excluded
pairwise and counted, never silently dropped.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["Agreement", "MannWhitney", "agreement", "mann_whitney"]


@dataclass(frozen=True)
class Agreement:
    """Agreement of ``measured`` with ``reference`` (in their units).

    Attributes
    ----------
    n
        Pairs used (both finite).
    excluded
        Pairs left out because either value was NaN (or infinite).
    mae, rmse
        Mean absolute and root-mean-square error of ``measured - reference``.
    bias
        Mean of ``measured - reference``.
    sd
        Standard deviation of the differences (ddof 1).
    loa_low, loa_high
        Bland-Altman 95 % limits of agreement, ``bias -/+ 1.96 sd``.
    pearson_r, spearman_r
        Correlation coefficients (NaN with fewer than 3 pairs or a constant series).
    pearson_p, spearman_p
        Their two-sided p values.
    """

    n: int
    excluded: int
    mae: float
    rmse: float
    bias: float
    sd: float
    loa_low: float
    loa_high: float
    pearson_r: float
    pearson_p: float
    spearman_r: float
    spearman_p: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _pairs(a: Any, b: Any) -> tuple[np.ndarray, np.ndarray, int]:
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"reference has {x.size} values, measured {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok], int(x.size - ok.sum())


def agreement(reference: Any, measured: Any) -> Agreement:
    """Error, Bland-Altman limits and correlations of ``measured`` against ``reference``.

    Parameters
    ----------
    reference, measured
        Equal-length arrays on the same timestamps, same units.

    Raises
    ------
    ValueError
        When the lengths differ.
    """
    x, y, excluded = _pairs(reference, measured)
    n = int(x.size)
    nan = math.nan
    if n == 0:
        return Agreement(0, excluded, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    d = y - x
    bias = float(d.mean())
    sd = float(d.std(ddof=1)) if n > 1 else nan
    pr = pp = sr = sp = nan
    if n >= 3 and np.ptp(x) > 0 and np.ptp(y) > 0:
        p = stats.pearsonr(x, y)
        s = stats.spearmanr(x, y)
        pr, pp = float(p.statistic), float(p.pvalue)
        sr, sp = float(s.statistic), float(s.pvalue)
    return Agreement(n, excluded, float(np.abs(d).mean()), float(np.sqrt((d * d).mean())),
                     bias, sd, bias - 1.96 * sd, bias + 1.96 * sd, pr, pp, sr, sp)


@dataclass(frozen=True)
class MannWhitney:
    """A Mann-Whitney U test between two groups.

    Attributes
    ----------
    u
        The U statistic of the first group (scipy's convention).
    p
        The p value for ``alternative``.
    n_a, n_b
        Values used per group.
    excluded_a, excluded_b
        NaNs left out per group.
    alternative
        ``two-sided``, ``less`` or ``greater``.
    """

    u: float
    p: float
    n_a: int
    n_b: int
    excluded_a: int
    excluded_b: int
    alternative: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def mann_whitney(a: Any, b: Any, *, alternative: str = "two-sided") -> MannWhitney:
    """Mann-Whitney U test of group ``a`` against group ``b`` (``scipy.stats.mannwhitneyu``,
    exact or asymptotic as scipy chooses).

    Raises
    ------
    ValueError
        When a group has no finite value.
    """
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    fx, fy = x[np.isfinite(x)], y[np.isfinite(y)]
    if fx.size == 0 or fy.size == 0:
        raise ValueError(f"a Mann-Whitney test needs values in both groups "
                         f"({fx.size} and {fy.size} finite)")
    r = stats.mannwhitneyu(fx, fy, alternative=alternative)
    return MannWhitney(float(r.statistic), float(r.pvalue), int(fx.size), int(fy.size),
                       int(x.size - fx.size), int(y.size - fy.size), alternative)
