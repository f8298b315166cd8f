"""Contact between the hand and the undeformed arm surface, from dense geometry.

The hand may go below the undeformed arm surface (the skin is indented). For each dense
sample ``p`` of the arm surface, the hand's signed distance ``sdf(p)`` is negative when ``p``
lies inside the hand: that sample is in contact, and its penetration is ``-sdf(p)``, the
distance from ``p`` to the hand's surface. Then:

- contact flag: any sample in contact;
- contact area (mm^2): the summed area of the samples in contact;
- indentation depth (mm): the largest penetration (``depth_max_mm``), and its area-weighted
  mean over the contact (``depth_mean_mm``).

The search is coarse to fine: the signed distance is 1-Lipschitz, so fine samples are only
evaluated near coarse samples closer to the hand than a coarse cell.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from devices.sim.geometry import ArmSurface

__all__ = ["ContactState", "measure_contact"]

_STRIDE = 3


@dataclass(frozen=True)
class ContactState:
    """Contact attributes at one instant.

    Attributes
    ----------
    contact
        Any part of the hand below the undeformed arm surface.
    area_mm2
        Arm surface area under the hand.
    depth_max_mm
        Deepest penetration of the hand below the undeformed surface.
    depth_mean_mm
        Area-weighted mean penetration over the contact.
    clearance_mm
        When not in contact, the smallest gap between hand and arm found (else 0).
    """

    contact: bool
    area_mm2: float
    depth_max_mm: float
    depth_mean_mm: float
    clearance_mm: float


NO_CONTACT_FAR = ContactState(False, 0.0, 0.0, 0.0, float("inf"))


def _dilate(mask: np.ndarray, periodic: bool) -> np.ndarray:
    out = mask.copy()
    for axis in (0, 1):
        for shift in (-1, 1):
            if axis == 0 and periodic:
                out |= np.roll(mask, shift, axis=0)
            else:
                m = np.roll(mask, shift, axis=axis)
                if shift == 1:
                    idx = [slice(None)] * 2
                    idx[axis] = slice(0, 1)
                    m[tuple(idx)] = False
                else:
                    idx = [slice(None)] * 2
                    idx[axis] = slice(-1, None)
                    m[tuple(idx)] = False
                out |= m
    return out


def measure_contact(surface: ArmSurface, sdf: Callable[[np.ndarray], np.ndarray],
                    bounds: tuple[np.ndarray, np.ndarray] | None = None) -> ContactState:
    """Contact attributes of a hand (given by its signed distance) on a sampled surface.

    Parameters
    ----------
    surface
        Dense samples of the undeformed surface (a grid).
    sdf
        Signed distance (mm) of arm-frame points to the hand, negative inside.
    bounds
        Arm-frame box holding the hand; samples outside it are skipped.
    """
    nt, ny = surface.shape
    pts = surface.points_mm.reshape(nt, ny, 3)
    coarse = pts[::_STRIDE, ::_STRIDE]
    cmask = np.ones(coarse.shape[:2], dtype=bool)
    if bounds is not None:
        lo, hi = bounds
        cmask = np.all((coarse >= lo - _STRIDE * surface.spacing_mm)
                       & (coarse <= hi + _STRIDE * surface.spacing_mm), axis=-1)
        if not cmask.any():
            return NO_CONTACT_FAR
    cd = np.full(coarse.shape[:2], np.inf)
    cd[cmask] = sdf(coarse[cmask])
    cell = _STRIDE * surface.spacing_mm * 1.5  # farthest a fine sample is from its coarse one
    near = cd < cell
    if not near.any():
        return ContactState(False, 0.0, 0.0, 0.0, float(np.min(cd)))
    near = _dilate(near, surface.periodic)
    fine = np.repeat(np.repeat(near, _STRIDE, 0), _STRIDE, 1)[:nt, :ny].reshape(-1)
    idx = np.flatnonzero(fine)
    d = sdf(surface.points_mm[idx])
    inside = d < 0
    if not inside.any():
        return ContactState(False, 0.0, 0.0, 0.0, float(max(0.0, d.min())))
    pen = -d[inside]
    areas = surface.areas_mm2[idx[inside]]
    area = float(areas.sum())
    return ContactState(True, area, float(pen.max()), float((pen * areas).sum() / area), 0.0)
