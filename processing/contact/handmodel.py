"""A closed hand surface from 21 joints: tapered capsules and a palm in one signed distance.

MANO cannot be redistributed, so the hand is procedural. Joint order is MediaPipe's / MANO-21:
0 wrist; 1-4 thumb CMC, MCP, IP, tip; 5-8 index MCP, PIP, DIP, tip; 9-12 middle; 13-16 ring;
17-20 little.

Surface (all mm):

- one tapered capsule (round cone, exact SDF) per bone: 3 per finger, wrist to thumb CMC and 3
  thumb bones; radii from anthropometry (about 9 -> 6.5 mm along a finger, 10.5 -> 8 mm along
  the thumb), scaled by the hand's size (middle finger's proximal phalanx / 44 mm);
- the palm: the planar polygon wrist (radial and ulnar corners), index, middle, ring and little
  MCPs, swept by a ball (a rounded slab: exact SDF), half thickness about 12 mm;
- the parts are united by an exponential smooth minimum of width ``blend_mm`` (a closed form
  that differs from the exact union by at most ``blend_mm * ln(number of parts that
  overlap)``, i.e. only where the parts meet).

The field is negative inside. :meth:`HandModel.sdf` evaluates it anywhere (the ``sdf`` contact
method evaluates it at arm points); :meth:`HandModel.mesh` extracts a watertight triangle mesh
by marching cubes (scikit-image, Lewiner) on a grid whose border lies outside the hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BONES", "MIDDLE_MCP", "HandMesh", "HandModel", "edge_manifold", "rigid_fit"]

MIDDLE_MCP = 9
#: (from joint, to joint, radius at from, radius at to) per bone, mm for a reference hand
BONES: tuple[tuple[int, int, float, float], ...] = (
    (0, 1, 12.0, 11.0), (1, 2, 11.0, 10.0), (2, 3, 10.0, 8.8), (3, 4, 8.8, 7.8),
    (5, 6, 9.0, 7.8), (6, 7, 7.8, 7.0), (7, 8, 7.0, 6.5),
    (9, 10, 9.3, 8.0), (10, 11, 8.0, 7.2), (11, 12, 7.2, 6.7),
    (13, 14, 8.8, 7.6), (14, 15, 7.6, 6.9), (15, 16, 6.9, 6.3),
    (17, 18, 7.8, 6.7), (18, 19, 6.7, 6.1), (19, 20, 6.1, 5.6),
)
_REF_PROXIMAL_MM = 44.0   # middle finger proximal phalanx of the reference hand
_PALM_HALF_MM = 12.0
_WRIST_HALF_WIDTH = 0.38  # wrist corners at +- this fraction of |MCP5 - MCP17| beside the wrist


def _round_cones(p: np.ndarray, a: np.ndarray, b: np.ndarray, r1: np.ndarray, r2: np.ndarray
                 ) -> np.ndarray:
    """Exact SDF of round cones (I. Quilez's closed form): (P, K) for P points, K cones."""
    ba = b - a                                   # (K, 3)
    l2 = np.einsum("ij,ij->i", ba, ba)           # (K,)
    rr = r1 - r2
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pax = p[:, 0:1] - a[:, 0]
    pay = p[:, 1:2] - a[:, 1]
    paz = p[:, 2:3] - a[:, 2]
    y = pax * ba[:, 0] + pay * ba[:, 1] + paz * ba[:, 2]    # (P, K)
    z = y - l2
    qx = pax * l2 - ba[:, 0] * y
    qy = pay * l2 - ba[:, 1] * y
    qz = paz * l2 - ba[:, 2] * y
    x2 = qx * qx + qy * qy + qz * qz
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    d_b = np.sqrt(x2 + z2) * il2 - r2
    d_a = np.sqrt(x2 + y2) * il2 - r1
    d_s = (np.sqrt(np.maximum(x2 * a2 * il2, 0.0)) + y * rr) * il2 - r1
    return np.asarray(np.where(np.sign(z) * a2 * z2 > k, d_b,
                               np.where(np.sign(y) * a2 * y2 < k, d_a, d_s)))


def _polygon_distance_2d(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance (negative inside) of 2-D points (P, 2) to a convex polygon (V, 2)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a                                     # (V, 2)
    w = q[:, None, :] - a[None]                   # (P, V, 2)
    t = np.clip(np.einsum("pvi,vi->pv", w, e) / np.einsum("vi,vi->v", e, e), 0.0, 1.0)
    d = np.linalg.norm(w - t[..., None] * e[None], axis=-1).min(axis=1)
    # inside a convex, counter-clockwise polygon: left of every edge
    cross = e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0]
    inside = np.all(cross >= 0, axis=1)
    return np.asarray(np.where(inside, -d, d))


@dataclass(frozen=True)
class HandMesh:
    """A triangle mesh (vertices mm, faces as vertex indices, outward winding)."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    normals: np.ndarray


def edge_manifold(faces: np.ndarray) -> tuple[bool, int]:
    """Whether every edge is shared by exactly two faces, and the Euler characteristic."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    n_v = len(np.unique(f))
    return bool(np.all(counts == 2)), int(n_v - len(counts) + len(f))


class HandModel:
    """The procedural hand of 21 joints (camera or any frame, mm).

    Parameters
    ----------
    joints_mm
        (21, 3) joints.
    blend_mm
        Width of the smooth union.
    """

    def __init__(self, joints_mm: np.ndarray, *, blend_mm: float = 1.5) -> None:
        j = np.asarray(joints_mm, dtype=np.float64)
        if j.shape != (21, 3) or not np.all(np.isfinite(j)):
            raise ValueError(f"a hand needs 21 finite joints (21, 3), got {j.shape}")
        self.joints_mm = j
        self.blend_mm = float(blend_mm)
        prox = float(np.linalg.norm(j[10] - j[9]))
        self.scale = prox / _REF_PROXIMAL_MM if prox > 1.0 else 1.0
        s = self.scale
        idx = np.array([(b[0], b[1]) for b in BONES])
        self._a = j[idx[:, 0]]
        self._b = j[idx[:, 1]]
        self._r1 = np.array([b[2] for b in BONES]) * s
        self._r2 = np.array([b[3] for b in BONES]) * s
        # palm plane and polygon
        mcps = j[[5, 9, 13, 17]]
        across = j[5] - j[17]
        width = float(np.linalg.norm(across))
        u_across = across / max(width, 1e-9)
        along = j[9] - j[0]
        along = along - (along @ u_across) * u_across
        u_along = along / max(float(np.linalg.norm(along)), 1e-9)
        normal = np.cross(u_along, u_across)
        self._palm_origin = j[0]
        self._palm_basis = np.stack([u_across, u_along, normal])  # rows
        corners = np.array([j[0] + _WRIST_HALF_WIDTH * width * u_across,
                            *mcps, j[0] - _WRIST_HALF_WIDTH * width * u_across])
        q = (corners - j[0]) @ self._palm_basis[:2].T
        # keep the polygon convex and counter-clockwise
        from scipy.spatial import ConvexHull

        hull = ConvexHull(q)
        self._palm_poly = q[hull.vertices]
        self._palm_r = _PALM_HALF_MM * s

    def parts_sdf(self, points_mm: np.ndarray) -> np.ndarray:
        """(P, 17) signed distances to each bone and to the palm."""
        p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        d = np.empty((len(p), len(BONES) + 1))
        d[:, :-1] = _round_cones(p, self._a, self._b, self._r1, self._r2)
        loc = (p - self._palm_origin) @ self._palm_basis.T
        d2 = _polygon_distance_2d(loc[:, :2], self._palm_poly)
        h = loc[:, 2]
        d[:, -1] = np.where(d2 > 0, np.sqrt(np.maximum(d2, 0.0) ** 2 + h * h),
                            np.abs(h)) - self._palm_r
        return d

    def sdf(self, points_mm: np.ndarray) -> np.ndarray:
        """Signed distance (mm, negative inside) of points (..., 3) to the hand surface."""
        pts = np.asarray(points_mm, dtype=np.float64)
        shape = pts.shape[:-1]
        d = self.parts_sdf(pts.reshape(-1, 3))
        k = self.blend_mm
        m = d.min(axis=1)
        out = m - k * np.log(np.sum(np.exp(-(d - m[:, None]) / k), axis=1))
        return np.asarray(out.reshape(shape))

    def spheres(self, margin_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Spheres (centres, radii mm) that together cover the surface grown by
        ``margin_mm``: one per bone, and a few over the palm."""
        c = (self._a + self._b) / 2
        r = np.linalg.norm(self._b - self._a, axis=1) / 2 + np.maximum(self._r1, self._r2)
        poly = self._palm_poly
        centre2 = poly.mean(axis=0)
        pc = self._palm_origin + centre2 @ self._palm_basis[:2]
        pr = float(np.linalg.norm(poly - centre2, axis=1).max()) + self._palm_r
        return (np.concatenate([c, pc[None]]),
                np.concatenate([r, [pr]]) + margin_mm + self.blend_mm)

    def bounds(self, margin_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box containing the surface, grown by ``margin_mm``."""
        r = max(float(self._r1.max()), self._palm_r) + margin_mm
        return self.joints_mm.min(axis=0) - r, self.joints_mm.max(axis=0) + r

    def grid_sdf(self, step_mm: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """The field on a ``step_mm`` grid over :meth:`bounds` (border outside the hand).

        Coarse to fine: the field is 1-Lipschitz, so it is evaluated exactly only at grid
        nodes whose coarse value (every third node) is within reach of the surface; elsewhere
        the coarse value is kept, whose sign is right. Every edge that the surface crosses
        has both ends within ``step_mm`` of it, so those are exact.

        Returns
        -------
        volume, origin_mm
            (nx, ny, nz) signed distances and the position of node (0, 0, 0).
        """
        lo, hi = self.bounds(2.0 * step_mm)
        n = np.ceil((hi - lo) / step_mm).astype(int) + 1
        c = 3
        nc = (n + c - 1) // c + 1
        axes_c = [lo[i] + c * step_mm * np.arange(nc[i]) for i in range(3)]
        coarse = self.sdf(np.stack(np.meshgrid(*axes_c, indexing="ij"), -1).reshape(-1, 3))
        coarse = coarse.reshape(tuple(nc))
        ii = [np.arange(n[i]) for i in range(3)]
        near = [np.rint(ii[i] / c).astype(int) for i in range(3)]
        vol = coarse[np.ix_(near[0], near[1], near[2])].copy()
        reach = step_mm * (c * np.sqrt(3.0) / 2.0 + 1.0) + 1e-6
        todo = np.nonzero(np.abs(vol) <= reach)
        pts = lo + step_mm * np.stack(todo, axis=-1)
        vol[todo] = self.sdf(pts)
        return vol, lo

    def mesh(self, step_mm: float = 2.0) -> HandMesh:
        """A watertight triangle mesh of the surface by marching cubes on a ``step_mm`` grid.

        Faces of zero area that marching cubes leaves where the surface passes through a grid
        node are removed; faces are wound outward (positive enclosed volume).
        """
        from skimage.measure import marching_cubes

        vol, lo = self.grid_sdf(step_mm)
        # keep the surface off the grid nodes (no slivers where it passes through a node)
        tiny = 1e-3 * step_mm
        vol[np.abs(vol) < tiny] = tiny
        mc: Any = marching_cubes
        verts, faces, normals, _ = mc(vol, level=0.0, spacing=(step_mm,) * 3,
                                      gradient_direction="ascent", method="lewiner")
        verts = verts.astype(np.float64) + lo
        faces = faces.astype(np.int64)
        # merge coincident vertices, then drop faces that collapse
        key = np.round(verts / (step_mm * 1e-6)).astype(np.int64)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        faces = inverse.reshape(-1)[faces]
        verts, normals = verts[first], normals[first]
        ok = ((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
              & (faces[:, 2] != faces[:, 0]))
        faces = faces[ok]
        used = np.unique(faces)
        remap = np.full(len(verts), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        verts, normals, faces = verts[used], normals[used], remap[faces]
        v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
        if np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() < 0:
            faces = faces[:, ::-1].copy()
        nrm = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        probe = self.sdf(verts[:: max(1, len(verts) // 200)] + 0.5 * step_mm
                         * nrm[:: max(1, len(verts) // 200)])
        if np.mean(probe > 0) < 0.5:  # skimage's normals point down the gradient here
            nrm = -nrm
        return HandMesh(verts, np.ascontiguousarray(faces), nrm)


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares rotation and translation taking ``src`` onto ``dst`` (Kabsch).

    Returns
    -------
    rotation, translation_mm, rms_mm
        ``dst ~ src @ rotation.T + translation`` and the RMS residual.
    """
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    h = (a - ca).T @ (b - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = cb - ca @ r.T
    rms = float(np.sqrt(np.mean(np.sum((a @ r.T + t - b) ** 2, axis=1))))
    return r, t, rms
