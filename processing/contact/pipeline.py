"""Frame by frame: the arm's shape and position, the hand, the attributes.

The arm's shape (paper section 2.1) is extracted while no touch is going on (every
``shape_interval_s``), without the points within ``clear_mm / 2`` of the hand (the hand's
model says where it is; with the hand lost, not within 1 s of a touch), merged with the
previous shape where the new one has no point (the hand hides part of the arm in any one
frame: a hand resting over the arm between trials would otherwise hide that part for good),
and held during a touch. Its position follows the arm marker: the shape is moved by the
marker's displacement since the shape was taken (when the marker is not seen, the last
displacement is kept).

Per-frame statuses (never a fabricated value: a frame without a status ``ok`` has no contact
flag or attributes):

``ok``
    Attributes measured (``contact`` may be false).
``no_arm``
    No forearm shape yet (nothing extracted, or the cloud had no arm).
``no_hand``
    The backend found no hand.
``depth_hole``
    The hand was found in colour but there is no depth under it.
``hand_out_of_reach``
    The hand is farther than ``reach_mm`` from every arm point: no contact is possible and
    ``contact`` is false, ``n_contact`` 0; depth and area are not defined.
``no_depth``
    The frame has no depth image.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from processing.contact import cloud
from processing.contact.attributes import FrameContact, paper_frame, sdf_frame
from processing.contact.equations import ArmCloud, arm_axes
from processing.contact.handmodel import MIDDLE_MCP, HandMesh, HandModel, rigid_fit
from processing.contact.hands import (
    FrameView,
    HandBackend,
    HandEstimate,
    MarkerBackend,
    MarkerDetector,
)

if TYPE_CHECKING:
    from devices.kinect.calibration import KinectCalibration

log = logging.getLogger(__name__)

__all__ = ["STATUSES", "ContactProcessor", "FrameResult", "Options"]

STATUSES = ("ok", "no_arm", "no_hand", "depth_hole", "hand_out_of_reach", "no_depth")


@dataclass
class Options:
    """Settings of the pipeline (mm, s, degrees)."""

    method: str = "sdf"
    velocity: str = "savgol"  # or "paper" (eq. 4); used on the whole track, after the frames
    roi: cloud.Roi = field(default_factory=cloud.Roi)
    voxel_mm: float = 2.5
    pixel_stride: int = 1
    plane_mm: float = 6.0
    angle_deg: float = 35.0
    mesh_step_mm: float = 2.5
    reach_mm: float = 12.0
    out_of_reach_mm: float = 120.0
    clear_mm: float = 25.0
    shape_interval_s: float = 1.0
    occluded_mm: float = 10.0  # an old arm point this far behind the depth seen is hidden
    track_arm_marker: bool = True
    rigid_tolerance_mm: float = 1.0


@dataclass
class FrameResult:
    """One camera frame's outcome (mm, mm^2; NaN where not measured)."""

    index: int
    t_s: float
    time_ns: int
    status: str
    contact: bool | None = None
    n_contact: int = 0
    area_mm2: float = float("nan")
    depth_mm: float = float("nan")
    depth_max_mm: float = float("nan")
    mcp_mm: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vertical: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    arm_offset_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hand_vertices_mm: np.ndarray | None = None
    hand_faces: np.ndarray | None = None
    contact_points_mm: np.ndarray | None = None
    arm_changed: bool = False
    arm_points_mm: np.ndarray | None = None  # the new shape, when it changed


class _MeshCache:
    """Hand meshes reused under a rigid motion of the joints (marching cubes is costly)."""

    def __init__(self, step_mm: float, tol_mm: float) -> None:
        self.step_mm, self.tol_mm = step_mm, tol_mm
        self.ref: np.ndarray | None = None
        self.mesh: HandMesh | None = None
        self.built = 0

    def get(self, joints_mm: np.ndarray, model: HandModel) -> tuple[np.ndarray, np.ndarray]:
        if self.ref is not None and self.mesh is not None:
            r, t, rms = rigid_fit(self.ref, joints_mm)
            if rms <= self.tol_mm:
                return self.mesh.vertices_mm @ r.T + t, self.mesh.faces
        self.mesh = model.mesh(self.step_mm)
        self.ref = np.asarray(joints_mm, dtype=np.float64).copy()
        self.built += 1
        return self.mesh.vertices_mm, self.mesh.faces


class ContactProcessor:
    """Runs the pipeline over frames in time order.

    Parameters
    ----------
    calibration
        The camera's calibration (:class:`devices.kinect.calibration.KinectCalibration`).
    backend
        The hand backend.
    options
        :class:`Options`.
    """

    def __init__(self, calibration: KinectCalibration, backend: HandBackend,
                 options: Options | None = None) -> None:
        self.cal = calibration
        self.backend = backend
        self.opt = options or Options()
        if self.opt.method not in {"paper", "sdf"}:
            raise ValueError(f"method {self.opt.method!r}: choose paper or sdf")
        if self.opt.velocity not in {"savgol", "paper"}:
            raise ValueError(f"velocity {self.opt.velocity!r}: choose savgol or paper")
        self.forearm: cloud.Forearm | None = None
        self.arm: ArmCloud | None = None
        self.arm_marker_ref: np.ndarray | None = None
        self.offset = np.zeros(3)
        self.in_touch = False
        self.last_shape_t = -np.inf
        self.last_touch_t = -np.inf
        self.shapes = 0
        self._meshes = _MeshCache(self.opt.mesh_step_mm, self.opt.rigid_tolerance_mm)
        self._arm_detector = MarkerDetector(calibration, cloud.ARM_MARKER_HSV, window_px=60,
                                            every=15)
        self.timing: dict[str, float] = {"arm": 0.0, "hand": 0.0, "mesh": 0.0,
                                         "attributes": 0.0, "colour": 0.0}

    # -- arm ---------------------------------------------------------------------------------

    def _arm_marker(self, view: FrameView, rgb: np.ndarray | None) -> np.ndarray | None:
        """The arm marker's position (searched near where it was; the whole image every
        15th frame while it is lost, e.g. under the hand)."""
        if view.markers is not None and "arm" in view.markers:
            m = view.markers["arm"]
        else:
            m = self._arm_detector.detect(rgb, view.depth_mm, view.rgb_scale)
        return m.position_mm if m is not None and m.has_depth else None

    def _update_shape(self, t_s: float, depth: np.ndarray, marker: np.ndarray | None,
                      hand: HandModel | None) -> bool:
        pts = cloud.depth_points(self.cal, depth, stride=self.opt.pixel_stride)
        fa = cloud.extract_forearm(pts, roi=self.opt.roi, voxel_mm=self.opt.voxel_mm,
                                   plane_mm=self.opt.plane_mm, angle_deg=self.opt.angle_deg,
                                   near_mm=marker)
        self.last_shape_t = t_s
        if fa is None:
            return False
        keep = np.ones(len(fa.points_mm), dtype=bool)
        if hand is not None:  # never take the hand for arm
            keep &= hand.sdf(fa.points_mm) > self.opt.clear_mm / 2
        new_pts, new_n = fa.points_mm[keep], fa.normals[keep]
        if self.forearm is not None and self.arm is not None:
            # bring the old shape to where the arm is now, keep what the new one lacks
            old = self.arm.points_mm + self.offset
            d, _ = cKDTree(new_pts).query(old, distance_upper_bound=1.5 * self.opt.voxel_mm)
            lack = ~np.isfinite(d)
            lack[lack] = self._hidden(old[lack], depth, hand)
            new_pts = np.concatenate([new_pts, old[lack]])
            new_n = np.concatenate([new_n, self.arm.normals[lack]])
        plane = fa.plane if fa.plane is not None else (self.forearm.plane if self.forearm
                                                       else None)
        self.forearm = cloud.Forearm(new_pts, new_n, np.zeros(len(new_pts)), plane, fa.check,
                                     fa.voxel_mm, fa.n_clusters)
        arm = ArmCloud.build(new_pts, new_n)
        arm.patch_area_mm2 = self.forearm.patch_areas_mm2()
        self.arm = arm
        self.offset = np.zeros(3)
        self.arm_marker_ref = marker
        self.shapes += 1
        return True

    def _hidden(self, points_mm: np.ndarray, depth: np.ndarray, hand: HandModel | None
                ) -> np.ndarray:
        """Which old arm points the new shape could not have seen: near the hand (left out
        of it on purpose), behind something nearer the camera (the hand, the other arm), or
        where the depth image has no measurement. A point in plain view that the new shape
        lacks is not kept: keeping it would pile a displaced copy of the surface on the arm
        at every shape (a marker seen off its centre moves the old shape by millimetres),
        and each copy would count in the contact area."""
        hidden = np.zeros(len(points_mm), dtype=bool)
        if not len(points_mm):
            return hidden
        if hand is not None:
            hidden |= hand.sdf(points_mm) <= self.opt.clear_mm / 2
        cam = self.cal.depth
        uv, ok = cam.project_points(points_mm)
        u = np.round(uv[:, 0]).astype(np.int64)
        v = np.round(uv[:, 1]).astype(np.int64)
        ok &= (u >= 0) & (u < cam.width_px) & (v >= 0) & (v < cam.height_px)
        seen = np.zeros(len(points_mm))
        seen[ok] = depth[v[ok], u[ok]]
        hidden |= ~ok | (seen <= 0) | (seen < points_mm[:, 2] - self.opt.occluded_mm)
        return hidden

    # -- frames ------------------------------------------------------------------------------

    def _follow_arm(self, marker: np.ndarray | None) -> None:
        """Move the held shape with the arm marker."""
        if marker is not None and self.arm_marker_ref is not None:
            self.offset = marker - self.arm_marker_ref
        elif marker is not None and self.arm is not None and not self.in_touch:
            # hidden when the shape was taken: its first sighting since is the reference
            self.arm_marker_ref = marker - self.offset

    def _estimate(self, view: FrameView) -> HandEstimate:
        if isinstance(self.backend, MarkerBackend):
            self.backend.hold = self.in_touch
            if self.backend.default_axes is None and self.forearm is not None:
                vt, lg, _ = arm_axes(self.forearm.vertical())
                self.backend.default_axes = (vt, lg)
        return self.backend.estimate(view)

    def _maybe_shape(self, view: FrameView, marker: np.ndarray | None,
                     hand: HandModel | None, res: FrameResult) -> None:
        """Take the arm's shape, while no touch is going on and the hand is clear."""
        if self.in_touch or view.t_s - self.last_shape_t < self.opt.shape_interval_s:
            return
        # with the hand known, the points near it are left out (and the old shape kept
        # there); with the hand unknown, not right after a touch
        if hand is not None or view.t_s - self.last_touch_t > 1.0:
            res.arm_changed = self._update_shape(view.t_s, view.depth_mm, marker, hand)
            if res.arm_changed and self.forearm is not None:
                res.arm_points_mm = self.forearm.points_mm

    def process(self, view: FrameView, index: int = 0, time_ns: int = 0,
                viz: bool = False) -> FrameResult:
        """One frame: ``view`` carries depth, lazy colour and the joints stream's value."""
        import time

        res = FrameResult(index, view.t_s, time_ns, "ok")
        if view.depth_mm is None:
            res.status = "no_depth"
            return res
        t0 = time.perf_counter()
        need_rgb = (self.backend.needs_rgb or self.opt.track_arm_marker) and not (
            view.markers is not None and {"hand", "arm"} <= set(view.markers))
        rgb = view.rgb() if need_rgb else None
        t1 = time.perf_counter()
        self.timing["colour"] += t1 - t0
        marker = self._arm_marker(view, rgb) if self.opt.track_arm_marker else None
        self._follow_arm(marker)
        est = self._estimate(view)
        t2 = time.perf_counter()
        self.timing["hand"] += t2 - t1
        hand = HandModel(est.joints_mm) if est.joints_mm is not None else None
        self._maybe_shape(view, marker, hand, res)
        t3 = time.perf_counter()
        self.timing["arm"] += t3 - t2
        res.arm_offset_mm = self.offset.copy()
        if self.arm is None or self.forearm is None:
            res.status = "no_arm"
            return res
        res.vertical = self.forearm.vertical()
        if est.joints_mm is None or hand is None:
            res.status = est.status
            self.in_touch = False
            return res
        res.mcp_mm = np.asarray(est.joints_mm[MIDDLE_MCP], dtype=np.float64)
        fc = self._attributes(hand, est.joints_mm, res, viz)
        self.timing["attributes"] += time.perf_counter() - t3
        if fc is None:
            res.status = "hand_out_of_reach"
            res.contact = False
            self.in_touch = False
            return res
        res.contact, res.n_contact = fc.contact, fc.n_contact
        res.area_mm2 = fc.area_mm2
        res.depth_mm, res.depth_max_mm = fc.depth_mm, fc.depth_max_mm
        if viz and len(fc.arm_contact):
            res.contact_points_mm = self.arm.points_mm[fc.arm_contact] + self.offset
        self.in_touch = fc.contact
        if fc.contact:
            self.last_touch_t = view.t_s
        return res

    def _attributes(self, hand: HandModel, joints: np.ndarray, res: FrameResult,
                    viz: bool) -> FrameContact | None:
        import time

        assert self.arm is not None
        lo, hi = hand.bounds(0.0)
        alo = self.arm.points_mm.min(axis=0) + self.offset - self.opt.out_of_reach_mm
        ahi = self.arm.points_mm.max(axis=0) + self.offset + self.opt.out_of_reach_mm
        if np.any(hi < alo) or np.any(lo > ahi):
            return None
        if self.opt.method == "sdf":
            fc = sdf_frame(self.arm, hand, self.offset, reach_mm=self.opt.reach_mm)
            if viz:
                t = time.perf_counter()
                res.hand_vertices_mm, res.hand_faces = self._meshes.get(joints, hand)
                self.timing["mesh"] += time.perf_counter() - t
        else:
            t = time.perf_counter()
            verts, faces = self._meshes.get(joints, hand)
            self.timing["mesh"] += time.perf_counter() - t
            fc = paper_frame(self.arm, verts - self.offset, reach_mm=self.opt.reach_mm)
            if viz:
                res.hand_vertices_mm, res.hand_faces = verts, faces
        if not fc.contact and not np.isfinite(fc.min_gap_mm):
            d, _ = self.arm.tree.query(joints - self.offset, k=1)
            if float(d.min()) > self.opt.out_of_reach_mm:
                return None
        return fc

    @property
    def meshes_built(self) -> int:
        """Marching-cubes meshes built so far (the rest were moved rigidly)."""
        return self._meshes.built

    def describe(self) -> dict[str, Any]:
        """Settings and counters for the output's metadata."""
        o = self.opt
        return {"method": o.method, "velocity": o.velocity, "hand": self.backend.name,
                "voxel_mm": o.voxel_mm,
                "plane_mm": o.plane_mm, "angle_deg": o.angle_deg,
                "mesh_step_mm": o.mesh_step_mm, "reach_mm": o.reach_mm,
                "shape_interval_s": o.shape_interval_s, "occluded_mm": o.occluded_mm,
                "roi_lo_mm": list(o.roi.lo_mm),
                "roi_hi_mm": list(o.roi.hi_mm), "shapes": self.shapes,
                "meshes_built": self.meshes_built}
