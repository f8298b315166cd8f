"""TEMPORARY stand-in for processing.align.dtw until the proc branch commits it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Alignment:
    path: Any
    distance: float


def dtw(a: Any, b: Any, *, window: int | None = None, psi: int | None = None) -> Alignment:
    from dtaidistance import dtw as d

    path = d.warping_path(np.asarray(a, float), np.asarray(b, float), window=window)
    return Alignment(np.asarray(path), float("nan"))
