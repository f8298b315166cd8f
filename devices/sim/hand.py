"""The toucher's right hand: 21 joints and a closed truth surface around them.

Joint order is the usual one (MediaPipe, MANO-21): 0 wrist; 1-4 thumb CMC, MCP, IP, tip;
5-8 index MCP, PIP, DIP, tip; 9-12 middle; 13-16 ring; 17-20 little.

Hand frame: origin at the middle MCP joint (9), ``x`` distal (towards the fingers),
``z`` dorsal (out of the back of the hand), ``y = z cross x`` (towards the thumb of a right
hand). A :class:`HandPose` places the hand frame in the arm frame and sets finger flexion.

The truth surface (:meth:`Hand.sdf`) is a signed distance field: tapered finger capsules with
finger-pad bulges, a rounded-box palm with a thenar eminence, blended by a smooth minimum. It
is deliberately *not* the capsule model a measurement pipeline would fit, so that model error
shows in validation scores instead of cancelling out.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from devices.sim.geometry import rotation_y, rotation_z

__all__ = ["JOINT_NAMES", "MIDDLE_MCP", "Hand", "HandPose"]

JOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
)
MIDDLE_MCP = 9

# MCP positions (hand frame, mm) and phalanx lengths (proximal, middle, distal)
_FINGERS = {
    "index": (np.array([-2.0, 21.0, 0.0]), (40.0, 24.0, 20.0), 9.0),
    "middle": (np.array([0.0, 0.0, 0.0]), (44.0, 28.0, 21.0), 9.3),
    "ring": (np.array([-4.0, -19.0, -1.0]), (41.0, 27.0, 21.0), 8.8),
    "little": (np.array([-12.0, -36.0, -3.0]), (32.0, 21.0, 18.0), 7.8),
}
_WRIST = np.array([-72.0, -4.0, -2.0])
_THUMB_CMC = np.array([-58.0, 22.0, -7.0])
_THUMB_DIR = np.array([0.70, 0.71, -0.04])
_THUMB_LEN = (42.0, 32.0, 26.0)


@dataclass(frozen=True)
class HandPose:
    """Where the hand is and how it is shaped.

    Attributes
    ----------
    position_mm
        Arm-frame position of the middle MCP joint.
    rotation
        3x3 rotation from hand frame to arm frame.
    flexion
        Per finger (thumb, index, middle, ring, little), 0 (straight) to 1 (fist).
    """

    position_mm: np.ndarray
    rotation: np.ndarray
    flexion: tuple[float, float, float, float, float] = (0.1, 0.1, 0.1, 0.1, 0.1)

    @staticmethod
    def palm_down(position_mm: np.ndarray, yaw_deg: float = 90.0, pitch_deg: float = 0.0,
                  roll_deg: float = 0.0,
                  flexion: tuple[float, float, float, float, float] = (0.1,) * 5) -> HandPose:
        """A palm-down pose: dorsal side up, fingers pointing along ``yaw_deg``.

        ``yaw_deg`` is measured in the arm's horizontal plane from +x (lateral) towards +y
        (longitudinal); 90 points the fingers towards the wrist. ``pitch_deg`` > 0 tips the
        fingertips down; ``roll_deg`` rolls about the finger direction.
        """
        r = (rotation_z(np.radians(yaw_deg)) @ rotation_y(np.radians(pitch_deg))
             @ _rotation_about_x(np.radians(roll_deg)))
        return HandPose(np.asarray(position_mm, dtype=float), r, flexion)


def _rotation_about_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _chain(start: np.ndarray, direction: np.ndarray, lengths: tuple[float, ...],
           angles: tuple[float, ...], bend_axis: np.ndarray) -> list[np.ndarray]:
    """Joint positions of a finger: each joint bends the rest by its angle about bend_axis."""
    pts = [start]
    d = direction / np.linalg.norm(direction)
    p = start
    for length, angle in zip(lengths, angles, strict=True):
        d = _rodrigues(d, bend_axis, angle)
        p = p + d * length
        pts.append(p)
    return pts


def _rodrigues(v: np.ndarray, k: np.ndarray, angle: float) -> np.ndarray:
    k = k / np.linalg.norm(k)
    return (v * np.cos(angle) + np.cross(k, v) * np.sin(angle)
            + k * np.dot(k, v) * (1 - np.cos(angle)))


@dataclass(frozen=True)
class Hand:
    """A right hand of adjustable size.

    Parameters
    ----------
    scale
        Uniform size factor (1.0: an adult hand, middle finger about 93 mm).
    """

    scale: float = 1.0
    _cache: _Lru = field(default_factory=lambda: _Lru(512), repr=False, compare=False)

    def joints_local(self, flexion: tuple[float, ...]) -> np.ndarray:
        """(21, 3) joint positions in the hand frame, mm."""
        key = tuple(round(f, 4) for f in flexion)
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        j = np.zeros((21, 3))
        j[0] = _WRIST
        # Fingers flex towards the palm: rotation about +y by a positive angle turns +x
        # towards -z (palmar side).
        bend = np.array([0.0, 1.0, 0.0])
        ft, fi, fm, fr, fl = flexion
        th = _chain(_THUMB_CMC, _THUMB_DIR, _THUMB_LEN,
                    (0.0, 0.5 * ft, 0.8 * ft), np.array([-0.3, 0.3, -0.9]))
        j[1:5] = th
        for base, (name, f) in zip((5, 9, 13, 17), (("index", fi), ("middle", fm),
                                                     ("ring", fr), ("little", fl)), strict=True):
            mcp, lengths, _ = _FINGERS[name]
            angles = (np.radians(75) * f, np.radians(95) * f, np.radians(65) * f)
            j[base:base + 4] = _chain(mcp, np.array([1.0, 0.02 * (base - 9) / 4, 0.0]),
                                      lengths, angles, bend)
        j *= self.scale
        self._cache[key] = j
        return j

    def joints(self, pose: HandPose) -> np.ndarray:
        """(21, 3) joint positions in the arm frame, mm."""
        return self.joints_local(pose.flexion) @ pose.rotation.T + pose.position_mm

    # -- truth surface ---------------------------------------------------------------------

    def _primitives(self, flexion: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray, np.ndarray]:
        """Capsule segments (A, B, rA, rB) of the fingers, thumb and pads, hand frame."""
        key = ("prim", *(round(f, 4) for f in flexion))
        cached = self._cache.get(key)
        if cached is None:
            cached = self._build_primitives(flexion)
            self._cache[key] = cached
        return cached

    def _build_primitives(self, flexion: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray, np.ndarray]:
        j = self.joints_local(flexion)
        s = self.scale
        a, b, ra, rb = [], [], [], []
        for base, (name, _) in zip((5, 9, 13, 17), (("index", 0), ("middle", 0),
                                                    ("ring", 0), ("little", 0)), strict=True):
            r0 = _FINGERS[name][2] * s
            radii = (r0, r0 * 0.86, r0 * 0.78, r0 * 0.72)
            for k in range(3):
                a.append(j[base + k])
                b.append(j[base + k + 1])
                ra.append(radii[k])
                rb.append(radii[k + 1])
            # finger pad: a short capsule on the palmar side of the distal phalanx
            tip, dip = j[base + 3], j[base + 2]
            axis = (tip - dip) / np.linalg.norm(tip - dip)
            palmar = -np.cross(np.array([0.0, 1.0, 0.0]), axis)
            palmar = -palmar if palmar[2] > 0 else palmar
            a.append(dip + 0.35 * (tip - dip) + palmar * 1.6 * s)
            b.append(dip + 0.75 * (tip - dip) + palmar * 1.6 * s)
            ra.append(radii[2] * 0.8)
            rb.append(radii[3] * 0.85)
        thumb_r = (11.0 * s, 10.0 * s, 8.8 * s, 7.8 * s)
        for k in range(3):
            a.append(j[1 + k])
            b.append(j[2 + k])
            ra.append(thumb_r[k])
            rb.append(thumb_r[k + 1])
        return np.array(a), np.array(b), np.array(ra), np.array(rb)

    def sdf_local(self, points: np.ndarray, flexion: tuple[float, ...]) -> np.ndarray:
        """Signed distance (mm, negative inside) of hand-frame points to the hand surface."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        s = self.scale
        A, B, RA, RB = self._primitives(flexion)
        # tapered capsules (round cones, radius interpolated along the segment)
        ab = B - A                                  # (K, 3)
        ab2 = (ab * ab).sum(-1)
        # per coordinate (N, K) arrays: much faster than (N, K, 3) reductions
        dx = p[:, 0:1] - A[:, 0]
        dy = p[:, 1:2] - A[:, 1]
        dz = p[:, 2:3] - A[:, 2]
        t = np.clip((dx * ab[:, 0] + dy * ab[:, 1] + dz * ab[:, 2]) / ab2, 0.0, 1.0)
        dx -= t * ab[:, 0]
        dy -= t * ab[:, 1]
        dz -= t * ab[:, 2]
        dist = np.sqrt(dx * dx + dy * dy + dz * dz) - (RA + t * (RB - RA))
        # fingers and pads are united by an exact minimum (touching fingers stay apart);
        # the smooth blend is kept for where the fingers, palm and thenar meet
        d_fingers = dist.min(axis=1)
        # palm: rounded box from the wrist to just past the MCP line, a little palmar
        centre = np.array([-34.0, -6.0, -3.0]) * s
        half = np.array([34.0, 38.0, 6.0]) * s
        rounding = 8.0 * s
        q = np.abs(p - centre) - half
        d_palm = (np.linalg.norm(np.maximum(q, 0.0), axis=-1)
                  + np.minimum(np.max(q, axis=-1), 0.0) - rounding)
        # thenar eminence: an ellipsoid at the base of the thumb, palmar side
        e_c = np.array([-45.0, 20.0, -8.0]) * s
        e_r = np.array([24.0, 16.0, 11.0]) * s
        k = np.linalg.norm((p - e_c) / e_r, axis=-1)
        d_thenar = (k - 1.0) * np.min(e_r)
        d = _smooth_min(np.stack([d_fingers, d_palm, d_thenar], -1), 5.0 * s)
        return d.reshape(np.shape(points)[:-1])

    def sdf_point(self, point_mm: np.ndarray, pose: HandPose) -> float:
        """Signed distance (mm) of one arm-frame point: the same field as :meth:`sdf`, in
        plain Python floats, about ten times faster for a single point (ray marching)."""
        lx, ly, lz = ((np.asarray(point_mm, dtype=float) - pose.position_mm)
                      @ pose.rotation).tolist()
        key = ("scalar", *(round(f, 4) for f in pose.flexion))
        prims = self._cache.get(key)
        if prims is None:
            A, B, RA, RB = self._primitives(pose.flexion)
            ab = B - A
            prims = [(*a, *d, 1.0 / float(d @ d), ra, rb - ra)
                     for a, d, ra, rb in zip(A.tolist(), ab, RA.tolist(), RB.tolist(),
                                             strict=True)]
            prims = [tuple(float(v) for v in q) for q in prims]
            self._cache[key] = prims
        best = math.inf
        for ax, ay, az, dx, dy, dz, inv, ra, dr in prims:
            px, py, pz = lx - ax, ly - ay, lz - az
            t = (px * dx + py * dy + pz * dz) * inv
            t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
            qx, qy, qz = px - t * dx, py - t * dy, pz - t * dz
            d = math.sqrt(qx * qx + qy * qy + qz * qz) - (ra + t * dr)
            if d < best:  # noqa: PLR1730 - min() costs a call per primitive
                best = d
        sc = self.scale
        cx, cy, cz = -34.0 * sc, -6.0 * sc, -3.0 * sc
        hx, hy, hz = 34.0 * sc, 38.0 * sc, 6.0 * sc
        qx, qy, qz = abs(lx - cx) - hx, abs(ly - cy) - hy, abs(lz - cz) - hz
        outside = math.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2 + max(qz, 0.0) ** 2)
        d_palm = outside + min(max(qx, qy, qz), 0.0) - 8.0 * sc
        ex, ey, ez = (lx + 45.0 * sc) / (24.0 * sc), (ly - 20.0 * sc) / (16.0 * sc), \
            (lz + 8.0 * sc) / (11.0 * sc)
        d_thenar = (math.sqrt(ex * ex + ey * ey + ez * ez) - 1.0) * 11.0 * sc
        out = best
        for b, k in ((d_palm, 5.0 * sc), (d_thenar, 5.0 * sc)):
            h = min(max(0.5 + 0.5 * (b - out) / k, 0.0), 1.0)
            out = b * (1 - h) + out * h - k * h * (1 - h)
        return out

    def sdf(self, points_mm: np.ndarray, pose: HandPose) -> np.ndarray:
        """Signed distance (mm) of arm-frame points to the posed hand's surface."""
        local = (np.asarray(points_mm) - pose.position_mm) @ pose.rotation
        return self.sdf_local(local, pose.flexion)

    def bounds(self, pose: HandPose, margin_mm: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
        """Arm-frame axis-aligned box containing the posed hand."""
        j = self.joints(pose)
        # palm box corners as well, so the box holds the whole surface
        corners = np.array([[sx, sy, sz] for sx in (-80, 12) for sy in (-52, 40)
                            for sz in (-17, 11)], dtype=float) * self.scale
        pts = np.vstack([j, corners @ pose.rotation.T + pose.position_mm])
        return pts.min(0) - margin_mm, pts.max(0) + margin_mm

    def dorsal_point(self, pose: HandPose, offset_mm: float = 8.0) -> np.ndarray:
        """Arm-frame point on the back of the hand over the middle MCP, ``offset_mm`` above
        the skin (where an EM sensor is taped)."""
        local = np.array([-8.0, 0.0, 0.0]) * self.scale
        # walk up from inside the hand to the dorsal surface
        z = np.linspace(0.0, 40.0 * self.scale, 401)
        col = np.tile(local, (len(z), 1))
        col[:, 2] = z
        d = self.sdf_local(col, pose.flexion)
        surface_z = z[np.argmax(d > 0)]
        local[2] = surface_z + offset_mm
        return local @ pose.rotation.T + pose.position_mm


class _Lru(OrderedDict[tuple[Any, ...], Any]):
    """A small least-recently-used cache (flexion changes smoothly in transitions, so the
    keys would otherwise grow without bound over a long session)."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size

    def get(self, key: tuple[Any, ...], default: Any = None) -> Any:
        if key in self:
            self.move_to_end(key)
            return self[key]
        return default

    def __setitem__(self, key: tuple[Any, ...], value: Any) -> None:
        super().__setitem__(key, value)
        if len(self) > self.size:
            self.popitem(last=False)


def _smooth_min(d: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum along the last axis (exact minimum where parts are apart)."""
    out = d[..., 0]
    for i in range(1, d.shape[-1]):
        b = d[..., i]
        h = np.clip(0.5 + 0.5 * (b - out) / k, 0.0, 1.0)
        out = b * (1 - h) + out * h - k * h * (1 - h)
    return out
