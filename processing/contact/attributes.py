"""Per-frame contact attributes: the paper's method and the signed-distance method.

``paper`` (eq. 1-3, :func:`processing.contact.paper_contact`): hand *mesh vertices* against the
arm cloud and its normals.

``sdf``: the closed hand surface's signed distance evaluated at the *arm points*
(:class:`processing.contact.handmodel.HandModel`): an arm point is in contact when it lies
inside the hand (``sdf < 0``); its penetration is ``-sdf``, the true distance to the hand's
surface, not half a nearest-neighbour distance; the area is the sum of the contacting arm
points' own patch areas (:meth:`processing.contact.cloud.Forearm.patch_areas_mm2`), not
``3 N_C l^2``. Depth is reported as the area-weighted mean penetration (``depth_mm``) and the
largest (``depth_max_mm``).

Both restrict the test to where the hand is within ``reach_mm`` of an arm point, so that a
hand beside the arm (below the rim's tangent plane) is not read as under it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from processing.contact.equations import ArmCloud
from processing.contact.handmodel import HandModel

__all__ = ["FrameContact", "paper_frame", "sdf_frame"]


@dataclass(frozen=True)
class FrameContact:
    """Contact attributes of one frame (mm, mm^2).

    Attributes
    ----------
    contact, n_contact
        Flag and count (hand vertices for ``paper``, arm points for ``sdf``).
    area_mm2, depth_mm, depth_max_mm
        NaN depths without contact.
    arm_contact
        Indices of the arm points in contact (the contact region).
    min_gap_mm
        Smallest distance between hand and arm found (0 in contact); inf beyond reach.
    """

    contact: bool
    n_contact: int
    area_mm2: float
    depth_mm: float
    depth_max_mm: float
    arm_contact: np.ndarray
    min_gap_mm: float


_NONE = np.zeros(0, dtype=np.intp)


def paper_frame(arm: ArmCloud, hand_vertices_mm: np.ndarray, *, reach_mm: float = 12.0
                ) -> FrameContact:
    """Equations 1-3 on hand vertices within ``reach_mm`` of the arm (arm cloud's frame)."""
    v = np.asarray(hand_vertices_mm, dtype=np.float64)
    v = v[arm.near_mask(v, reach_mm)]
    dist, idx = arm.tree.query(v, k=1, distance_upper_bound=reach_mm)
    near = np.isfinite(dist)
    if not np.any(near):
        return FrameContact(False, 0, 0.0, float("nan"), float("nan"), _NONE, float("inf"))
    d, i = dist[near], idx[near]
    diff = v[near] - arm.points_mm[i]
    under = np.einsum("ij,ij->i", diff, arm.normals[i]) <= 0.0
    n_c = int(np.count_nonzero(under))
    if n_c == 0:
        return FrameContact(False, 0, 0.0, float("nan"), float("nan"), _NONE,
                            float(d.min()))
    depth = float(d[under].sum() / (2 * n_c))
    area = 3.0 * n_c * arm.spacing_mm ** 2
    return FrameContact(True, n_c, area, depth, float(d[under].max() / 2), np.unique(i[under]),
                        0.0)


def sdf_frame(arm: ArmCloud, hand: HandModel, offset_mm: np.ndarray | None = None, *,
              reach_mm: float = 12.0) -> FrameContact:
    """The hand's signed distance at the arm points near it.

    Parameters
    ----------
    arm
        The arm cloud (with ``patch_area_mm2``) in its shape frame.
    hand
        The hand, in the camera frame.
    offset_mm
        Where the arm's shape frame now is (the arm marker's displacement), added to the
        arm points before evaluating the hand's field.
    """
    off = np.zeros(3) if offset_mm is None else np.asarray(offset_mm, dtype=np.float64)
    pts = arm.points_mm
    centres, radii = hand.spheres(reach_mm)
    lists = arm.tree.query_ball_point(centres - off, radii)
    sel = np.unique(np.concatenate([np.asarray(x, dtype=np.intp) for x in lists]))
    if len(sel) == 0:
        return FrameContact(False, 0, 0.0, float("nan"), float("nan"), _NONE, float("inf"))
    s = hand.sdf(pts[sel] + off)
    inside = s < 0.0
    n_c = int(np.count_nonzero(inside))
    if n_c == 0:
        gap = float(s.min())
        return FrameContact(False, 0, 0.0, float("nan"), float("nan"), _NONE,
                            gap if gap <= reach_mm else float("inf"))
    areas = arm.patch_area_mm2
    a = areas[sel[inside]] if areas is not None else np.full(n_c, arm.spacing_mm ** 2)
    pen = -s[inside]
    return FrameContact(True, n_c, float(a.sum()), float(np.sum(a * pen) / a.sum()),
                        float(pen.max()), sel[inside], 0.0)
