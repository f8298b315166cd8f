"""agreement and mann_whitney: values worked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from processing.metrics import agreement, mann_whitney


def test_agreement_by_hand() -> None:
    ref = [1.0, 2.0, 3.0, 4.0, np.nan, 6.0]
    mea = [1.5, 2.5, 2.5, 4.5, 5.0, np.nan]
    a = agreement(ref, mea)
    # differences 0.5, 0.5, -0.5, 0.5 over the four complete pairs
    assert (a.n, a.excluded) == (4, 2)
    assert a.bias == pytest.approx(0.25)
    assert a.mae == pytest.approx(0.5) and a.rmse == pytest.approx(0.5)
    assert a.sd == pytest.approx(0.5)  # sqrt((3 * 0.25**2 + 0.75**2) / 3)
    assert a.loa_low == pytest.approx(0.25 - 0.98) and a.loa_high == pytest.approx(1.23)
    # Pearson r of (1,2,3,4) and (1.5,2.5,2.5,4.5): cov / (sx sy) by hand
    x, y = np.array([1, 2, 3, 4.0]), np.array([1.5, 2.5, 2.5, 4.5])
    r = ((x - 2.5) * (y - 2.75)).sum() / math.sqrt(((x - 2.5) ** 2).sum()
                                                    * ((y - 2.75) ** 2).sum())
    assert a.pearson_r == pytest.approx(r)
    # Spearman: ranks (1,2,3,4) against (1, 2.5, 2.5, 4)
    ry = np.array([1, 2.5, 2.5, 4])
    rs = ((x - 2.5) * (ry - 2.5)).sum() / math.sqrt(((x - 2.5) ** 2).sum()
                                                     * ((ry - 2.5) ** 2).sum())
    assert a.spearman_r == pytest.approx(rs)


def test_agreement_edge_cases() -> None:
    empty = agreement([np.nan], [1.0])
    assert empty.n == 0 and empty.excluded == 1 and math.isnan(empty.rmse)
    const = agreement([1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    assert const.bias == 1.0 and const.sd == 0.0 and math.isnan(const.pearson_r)
    with pytest.raises(ValueError, match="3 values, measured 2"):
        agreement([1, 2, 3], [1, 2])


def test_mann_whitney_exact_small_case() -> None:
    # every value of a below every value of b: U = 0; exact two-sided p = 2 / C(6, 3)
    r = mann_whitney([1, 2, 3, np.nan], [4, 5, 6])
    assert r.u == 0.0 and r.p == pytest.approx(2 / 20)
    assert (r.n_a, r.n_b, r.excluded_a, r.excluded_b) == (3, 3, 1, 0)
    one = mann_whitney([1, 2, 3], [4, 5, 6], alternative="less")
    assert one.p == pytest.approx(1 / 20)
    with pytest.raises(ValueError, match="both groups"):
        mann_whitney([np.nan], [1.0])
