"""Ray-cast images of the scene for camera emulators: depth (mm) and colour with markers.

Meshes: the forearm (its dense surface grid, triangulated), the cushion plane under it, and
the hand. The hand mesh is the union of its convex parts (finger capsules, pads, palm, thenar),
each meshed as a star-shaped surface around its centre by bisecting its own signed distance
along rays: ray casting returns the first hit, so the union needs no boolean operation. It
differs from the truth surface only where the truth blends parts smoothly (about 1 mm).

Colours: skin tones for hand and forearm, grey for the cushion, and the paper's colour markers
(Figure 2A): a blue disc on the back of the hand over the middle MCP joint and a green one on
the top of the forearm near the wrist.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from devices.sim.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["MARKERS", "CameraModel", "Renderer"]

SKIN_HAND = np.array([200, 150, 125], dtype=np.uint8)    # RGB
SKIN_ARM = np.array([225, 180, 150], dtype=np.uint8)
CUSHION = np.array([70, 70, 80], dtype=np.uint8)
#: name -> (RGB colour, radius mm)
MARKERS = {"hand": ((30, 80, 230), 6.0), "arm": ((40, 190, 60), 7.0)}


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera in the camera frame (x right, y down, z forward), no distortion.

    Attributes
    ----------
    width, height
        Image size, pixels.
    fx, fy, cx, cy
        Intrinsics, pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def rays(self) -> np.ndarray:
        """(height, width, 3) unit ray directions in the camera frame."""
        u, v = np.meshgrid(np.arange(self.width) + 0.0, np.arange(self.height) + 0.0)
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _star_mesh(sdf: Any, centre: np.ndarray, r_max: float, n_theta: int = 18,
               n_phi: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of a convex body given by its signed distance, by bisection along rays."""
    th = np.linspace(0, np.pi, n_theta)
    ph = np.linspace(0, 2 * np.pi, n_phi, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    dirs = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    lo = np.zeros(len(dirs))
    hi = np.full(len(dirs), r_max)
    for _ in range(22):
        mid = (lo + hi) / 2
        inside = sdf(centre + dirs * mid[:, None]) < 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    verts = centre + dirs * ((lo + hi) / 2)[:, None]
    faces = []
    for i in range(n_theta - 1):
        for j in range(n_phi):
            a = i * n_phi + j
            b = i * n_phi + (j + 1) % n_phi
            c, d = a + n_phi, b + n_phi
            faces += [(a, c, b), (b, c, d)]
    return verts, np.array(faces, dtype=np.int32)


class Renderer:
    """Renders depth and colour images of a :class:`~devices.sim.scene.Scene`.

    Parameters
    ----------
    scene
        The scene (its arm, hand and placement in the camera frame).
    """

    def __init__(self, scene: Scene) -> None:
        from devices.transport import load_libusb

        load_libusb()  # open3d links libusb-1.0.so.0
        import open3d as o3d

        self._o3d = o3d
        self.scene = scene
        surf = scene.arm.surface(2.0)
        nt, ny = surf.shape
        pts = scene.placement.arm_to_camera(surf.points_mm)
        idx = np.arange(nt * ny).reshape(nt, ny)
        a, b = idx[:, :-1], idx[:, 1:]
        c, d = np.roll(a, -1, 0), np.roll(b, -1, 0)
        faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                                np.stack([b, d, c], -1).reshape(-1, 3)])
        self._arm = (pts.astype(np.float32), faces.astype(np.uint32))
        z0 = scene.arm.bottom_z_mm
        quad = np.array([[-400, -300, z0], [400, -300, z0], [400, 600, z0], [-400, 600, z0]])
        self._cushion = (scene.placement.arm_to_camera(quad).astype(np.float32),
                         np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32))
        self._hand_cache: dict[tuple[float, ...], tuple[np.ndarray, np.ndarray]] = {}

    def hand_mesh_local(self, flexion: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Hand-frame mesh (vertices mm, faces) of the hand at ``flexion`` (cached)."""
        key = tuple(round(f, 2) for f in flexion)
        if key in self._hand_cache:
            return self._hand_cache[key]
        hand = self.scene.hand
        A, B, RA, RB = hand._primitives(key)
        verts, faces = [], []
        n = 0

        def add(v: np.ndarray, f: np.ndarray) -> None:
            nonlocal n
            verts.append(v)
            faces.append(f + n)
            n += len(v)

        for a, b, ra, rb in zip(A, B, RA, RB, strict=True):
            ab = b - a
            ab2 = float(ab @ ab)

            def capsule(p: np.ndarray, a: np.ndarray = a, ab: np.ndarray = ab, ab2: float = ab2,
                        ra: float = ra, rb: float = rb) -> np.ndarray:
                t = np.clip((p - a) @ ab / ab2, 0, 1)
                return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - (ra + t * (rb - ra))

            add(*_star_mesh(capsule, (a + b) / 2, float(np.sqrt(ab2)) / 2 + max(ra, rb) + 1))
        s = hand.scale
        centre = np.array([-34.0, -6.0, -3.0]) * s
        half = np.array([34.0, 38.0, 6.0]) * s

        def palm(p: np.ndarray) -> np.ndarray:
            q = np.abs(p - centre) - half
            return (np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
                    - 8.0 * s)

        add(*_star_mesh(palm, centre, 70.0 * s, 24, 48))
        e_c = np.array([-45.0, 20.0, -8.0]) * s
        e_r = np.array([24.0, 16.0, 11.0]) * s
        add(*_star_mesh(lambda p: np.linalg.norm((p - e_c) / e_r, axis=1) - 1.0, e_c,
                        30.0 * s))
        mesh = (np.vstack(verts), np.vstack(faces))
        self._hand_cache[key] = mesh
        return mesh

    def markers(self, t: float) -> dict[str, np.ndarray]:
        """Camera-frame centres (mm) of the colour markers at ``t``."""
        sc = self.scene
        hand, _ = sc.em_sensor(t, offset_mm=0.0)
        y = sc.arm.length_mm * 0.8
        arm = np.array([0.0, y, float(sc.arm.top_z(0.0, y))])
        return {"hand": sc.placement.arm_to_camera(hand), "arm": sc.placement.arm_to_camera(arm)}

    def render(self, t: float, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
        """Depth (uint16 mm, 0 where nothing is hit) and colour (uint8 RGB) at scene time ``t``.

        Depth is the z coordinate of the hit in the camera frame, as a depth camera reports.
        """
        o3d = self._o3d
        sc = self.scene
        pose = sc.pose(t)
        hv, hf = self.hand_mesh_local(pose.flexion)
        hand_cam = sc.placement.arm_to_camera(hv @ pose.rotation.T + pose.position_mm)
        rc = o3d.t.geometry.RaycastingScene()
        ids = {}
        for name, (v, f) in {"arm": self._arm, "cushion": self._cushion,
                             "hand": (hand_cam.astype(np.float32), hf.astype(np.uint32))}.items():
            ids[rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))] = name
        dirs = camera.rays().astype(np.float32)
        rays = np.concatenate([np.zeros_like(dirs), dirs], -1)
        ans = rc.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy()
        geom = ans["geometry_ids"].numpy()
        hit = np.isfinite(t_hit)
        z = np.where(hit, t_hit * dirs[..., 2], 0.0)
        depth = np.clip(np.round(z), 0, 65535).astype(np.uint16)
        colour = np.zeros((camera.height, camera.width, 3), dtype=np.uint8)
        names = np.vectorize(lambda g: ids.get(int(g), ""), otypes=[object])(geom)
        colour[names == "arm"] = SKIN_ARM
        colour[names == "hand"] = SKIN_HAND
        colour[names == "cushion"] = CUSHION
        pts = dirs * np.where(hit, t_hit, 0.0)[..., None]
        for name, centre in self.markers(t).items():
            rgb, radius = MARKERS[name]
            near = hit & (np.linalg.norm(pts - centre, axis=-1) < radius)
            colour[near & (names == name)] = rgb
        return depth, colour
