"""Ray-cast images of the scene for camera emulators: depth (mm) and colour with markers.

Meshes: the forearm (its dense surface grid, triangulated), the cushion plane under it, and
the hand. The hand mesh is the union of its convex parts (finger capsules, pads, palm, thenar),
each meshed as a star-shaped surface around its centre by bisecting its own signed distance
along rays: ray casting returns the first hit, so the union needs no boolean operation. It
differs from the truth surface only where the truth blends parts smoothly (about 1 mm).

Colours: skin tones for hand and forearm, grey for the cushion (skin and cushion shaded by
the angle of incidence, light from the camera), and the paper's colour markers (Figure 2A),
drawn flat in their exact colour: a blue disc on the back of the hand over the middle MCP
joint and a green one on the top of the forearm near the wrist.

Speed. The forearm, the cushion and the arm marker do not move: for each camera they are cast
once (:meth:`Renderer.background`, shared by renderers of the same geometry) and kept. Each
frame then casts only the hand, in its own frame (its ray-casting structure is built once per
hand shape), and only inside the hand's projected bounding box: one ray per 4 x 4 pixels finds
it, then the blocks around those hits are cast at full resolution; the hand is kept where it is
nearer than the background, and a hand that has not moved since the last frame is not cast
again. A 640x576 depth frame costs about 5 to 10 ms and a 1280x720 colour frame (one ray per
2 x 2 pixels over the hand) about the same, against 170 ms and 500 ms for casting every pixel
against every mesh (``benchmarks/bench_camera.py``).

Cameras. :class:`CameraModel` is a pinhole with optional lens distortion (OpenCV's rational
model, which is the Azure Kinect's Brown-Conrady model with ``codx = cody = 0``) and an optional
pose relative to the *reference camera*: the frame :attr:`Scene.placement
<devices.sim.scene.Scene.placement>` puts the arm in, the depth camera of a simulated Azure
Kinect. A colour camera is the reference camera moved by its extrinsics.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from devices.sim.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["LABELS", "MARKERS", "CameraModel", "RenderResult", "Renderer", "distort",
           "undistort"]

SKIN_HAND = np.array([200, 150, 125], dtype=np.uint8)    # RGB
SKIN_ARM = np.array([225, 180, 150], dtype=np.uint8)
CUSHION = np.array([70, 70, 80], dtype=np.uint8)
#: name -> (RGB colour, radius mm)
MARKERS = {"hand": ((30, 80, 230), 6.0), "arm": ((40, 190, 60), 7.0)}
#: pixel labels of :attr:`RenderResult.label`
LABELS = {"none": 0, "arm": 1, "cushion": 2, "hand": 3}

#: shading: ambient + diffuse * cos(incidence), light at the camera
_AMBIENT, _DIFFUSE = 0.55, 0.45
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
#: ray directions per camera, and cast backgrounds per (camera, geometry), shared by every
#: renderer (read only)
_RAYS: dict[CameraModel, np.ndarray] = {}
_BACKGROUNDS: dict[tuple[Any, ...], _Background] = {}


def distort(xy: np.ndarray, coeffs: tuple[float, ...]) -> np.ndarray:
    """Apply lens distortion to normalised image coordinates (OpenCV's model).

    Parameters
    ----------
    xy
        (..., 2) undistorted normalised coordinates (x/z, y/z).
    coeffs
        ``k1, k2, p1, p2[, k3[, k4, k5, k6]]`` (4, 5 or 8 values; empty: no distortion).

    Returns
    -------
    numpy.ndarray
        (..., 2) distorted normalised coordinates.
    """
    if not coeffs:
        return np.asarray(xy, dtype=float)
    k = list(coeffs) + [0.0] * (8 - len(coeffs))
    k1, k2, p1, p2, k3, k4, k5, k6 = k[:8]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], -1)


def undistort(xy_d: np.ndarray, coeffs: tuple[float, ...], iterations: int = 30, *,
              guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort` by fixed-point iteration (from ``guess``, or ``xy_d``).

    Returns
    -------
    xy, error
        (..., 2) undistorted normalised coordinates, and the residual (normalised units) of
        re-distorting them; a large residual marks where the model does not invert (far
        outside the calibrated field of view).
    """
    xy_d = np.asarray(xy_d, dtype=float)
    if not coeffs:
        return xy_d.copy(), np.zeros(xy_d.shape[:-1])
    k = list(coeffs) + [0.0] * (8 - len(coeffs))
    k1, k2, p1, p2, k3, k4, k5, k6 = k[:8]
    xd, yd = xy_d[..., 0], xy_d[..., 1]
    start = xy_d if guess is None else np.asarray(guess, dtype=float)
    x, y = start[..., 0].copy(), start[..., 1].copy()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # diverging corners
        for _ in range(iterations):
            r2 = x * x + y * y
            r4 = r2 * r2
            r6 = r4 * r2
            radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x = (xd - dx) / radial
            y = (yd - dy) / radial
        xy = np.stack([x, y], -1)
        err = np.linalg.norm(distort(xy, coeffs) - xy_d, axis=-1)
    return xy, np.nan_to_num(err, nan=np.inf)


@dataclass(frozen=True)
class CameraModel:
    """A camera: pinhole intrinsics, optional lens distortion and pose.

    Camera frame: x right, y down, z forward (the Azure Kinect's convention).

    Attributes
    ----------
    width, height
        Image size, pixels.
    fx, fy, cx, cy
        Intrinsics, pixels (pixel centres at integer coordinates).
    distortion
        OpenCV distortion coefficients ``k1, k2, p1, p2[, k3[, k4, k5, k6]]``; empty for an
        ideal pinhole.
    rotation
        Row-major 3x3 rotation taking reference-camera vectors to this camera's frame.
    translation_mm
        Position of the reference-camera origin in this camera's frame, mm: a point ``p`` of
        the reference frame is at ``R p + t`` in this camera's frame.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()
    rotation: tuple[float, ...] = _IDENTITY
    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t): reference-camera frame to this camera's frame, ``p_cam = R p_ref + t``."""
        return (np.asarray(self.rotation, dtype=float).reshape(3, 3),
                np.asarray(self.translation_mm, dtype=float))

    def to_camera(self, points_mm: np.ndarray) -> np.ndarray:
        """Reference-camera points (..., 3) in this camera's frame, mm."""
        r, t = self.extrinsics()
        return np.asarray(points_mm) @ r.T + t

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of reference-camera points (..., 3), with distortion.

        Points behind the camera get NaN.
        """
        p = self.to_camera(points_mm)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[..., :2] / z[..., None]
        xy = np.where((z > 0)[..., None], xy, np.nan)
        d = distort(xy, self.distortion)
        return np.stack([d[..., 0] * self.fx + self.cx, d[..., 1] * self.fy + self.cy], -1)

    def rays(self) -> np.ndarray:
        """(height, width, 3) unit ray directions in this camera's frame (a new array).

        Pixels where the distortion model does not invert get NaN directions. Cached per
        camera (the undistortion of a million pixels takes a while).
        """
        cached = _RAYS.get(self)
        if cached is None:
            cached = self._rays()
            if len(_RAYS) > 16:
                _RAYS.clear()
            _RAYS[self] = cached
        return cached.copy()

    def _rays(self) -> np.ndarray:
        u, v = np.meshgrid(np.arange(self.width) + 0.0, np.arange(self.height) + 0.0)
        xy_d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy], -1)
        guess = None
        if self.distortion and self.width * self.height > 4096:
            # converge on a coarse grid, interpolate, then refine every pixel
            from scipy.interpolate import RegularGridInterpolator

            uc = np.unique(np.r_[np.arange(0, self.width, 8), self.width - 1]) + 0.0
            vc = np.unique(np.r_[np.arange(0, self.height, 8), self.height - 1]) + 0.0
            gu, gv = np.meshgrid(uc, vc)
            coarse, _ = undistort(np.stack([(gu - self.cx) / self.fx,
                                            (gv - self.cy) / self.fy], -1), self.distortion)
            interp = RegularGridInterpolator((vc, uc), coarse)
            guess = interp(np.stack([v, u], -1))
        xy, err = undistort(xy_d, self.distortion, 30 if guess is None else 4, guess=guess)
        d = np.concatenate([xy, np.ones_like(u)[..., None]], -1)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        bad = err > 0.05 / max(self.fx, self.fy)  # more than 0.05 px off
        d[bad] = np.nan
        return d


@dataclass
class RenderResult:
    """One rendered image and what the emulators need to post-process it.

    Attributes
    ----------
    z_mm
        (H, W) float32 depth (z in the camera's frame), mm; 0 where nothing is hit. None when
        geometry was not asked for (a colour-only render).
    colour
        (H, W, 3) uint8 RGB, or None when colour was not asked for.
    label
        (H, W) uint8 surface hit (:data:`LABELS`), or None as ``z_mm``.
    cos_incidence
        (H, W) float32 cosine of the angle between the ray and the surface normal (0 grazing,
        1 facing the camera); 0 where nothing is hit. None as ``z_mm``.
    bbox
        (v0, v1, u0, u1): the pixel rows and columns re-cast for the hand this frame (the rest
        is the cached background), or None when the hand is out of view.
    """

    z_mm: np.ndarray | None
    colour: np.ndarray | None
    label: np.ndarray | None
    cos_incidence: np.ndarray | None
    bbox: tuple[int, int, int, int] | None

    @property
    def depth_mm(self) -> np.ndarray:
        """(H, W) uint16 depth rounded to mm, as a depth camera reports it."""
        if self.z_mm is None:
            raise ValueError("this render has no geometry (render_frame(geometry=False))")
        return np.clip(np.rint(self.z_mm), 0, 65535).astype(np.uint16)


@dataclass
class _Background:
    """The static part of one camera's view: rays and the cast forearm and cushion."""

    origin: np.ndarray        # (3,) camera centre in the reference frame
    dirs: np.ndarray          # (H, W, 3) float32 unit rays in the reference frame (NaN: none)
    dir_z: np.ndarray         # (H, W) float32 z component of each ray in the camera frame
    t_hit: np.ndarray         # (H, W) float32 distance to the background (inf: none)
    z_mm: np.ndarray          # (H, W) float32 the background's depth
    colour: np.ndarray        # (H, W, 3) uint8
    label: np.ndarray         # (H, W) uint8
    cos: np.ndarray           # (H, W) float32

    def result(self) -> RenderResult:
        return RenderResult(self.z_mm.copy(), self.colour.copy(), self.label.copy(),
                            self.cos.copy(), None)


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


def _frame_along(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +x to the unit vector of ``direction`` (any roll about it)."""
    e1 = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(e1[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e2 = np.cross(helper, e1)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    return np.stack([e1, e2, e3], axis=1)


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Square dilation of a boolean mask by ``r`` cells (separable: rows, then columns)."""
    if r <= 0:
        return mask
    out = mask.copy()
    for d in range(1, r + 1):
        out[d:] |= mask[:-d]
        out[:-d] |= mask[d:]
    rows = out.copy()
    for d in range(1, r + 1):
        out[:, d:] |= rows[:, :-d]
        out[:, :-d] |= rows[:, d:]
    return out


def _shade(base: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of ``base`` lit at incidence cosines ``cos`` (N,)."""
    f = (_AMBIENT + _DIFFUSE * np.clip(cos, 0.0, 1.0)).astype(np.float32)
    return np.clip(base[None, :].astype(np.float32) * f[:, None], 0, 255).astype(np.uint8)


class Renderer:
    """Renders depth and colour images of a :class:`~devices.sim.scene.Scene`.

    Parameters
    ----------
    scene
        The scene (its arm, hand and placement in the reference camera's frame).
    threads
        Threads open3d casts each frame's rays with (0: every core). One thread costs the
        least CPU per ray, which matters when an emulator shares the machine with a recorder.
    """

    def __init__(self, scene: Scene, *, threads: int = 0) -> None:
        from devices.transport import load_libusb

        load_libusb()  # open3d links libusb-1.0.so.0
        import open3d as o3d

        self._o3d: Any = o3d
        self.scene = scene
        #: threads open3d casts the per-frame rays with (0: all cores)
        self.threads = int(threads)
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
        self._hand_scenes: dict[tuple[tuple[float, ...], int], Any] = {}
        self._part_cache: dict[Any, tuple[np.ndarray, np.ndarray]] = {}
        self._backgrounds: dict[CameraModel, _Background] = {}
        self._last_hand: dict[CameraModel, tuple[Any, ...]] = {}

    # -- geometry ----------------------------------------------------------------------------

    def hand_mesh_local(self, flexion: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Hand-frame mesh (vertices mm, faces) of the hand at ``flexion`` (cached).

        Flexion moves the finger segments but does not change their shape: each tapered
        capsule is meshed once along the x axis and placed by a rotation, and the palm and
        thenar meshes do not depend on flexion, so a new hand shape costs a few transforms.
        """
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
            length = float(np.linalg.norm(b - a))
            v, f = self._capsule_mesh(length, float(ra), float(rb))
            add(v @ _frame_along(b - a).T + a, f)
        for v, f in self._palm_meshes():
            add(v, f)
        mesh = (np.vstack(verts), np.vstack(faces))
        if len(self._hand_cache) > 256:  # flexion changes continuously in some gestures
            self._hand_cache.clear()
        self._hand_cache[key] = mesh
        return mesh

    def _capsule_mesh(self, length_mm: float, ra: float, rb: float) \
            -> tuple[np.ndarray, np.ndarray]:
        """Mesh of a tapered capsule from the origin to (length, 0, 0) (cached)."""
        key = (round(length_mm, 4), round(ra, 4), round(rb, 4))
        mesh = self._part_cache.get(key)
        if mesh is None:
            a = np.zeros(3)
            ab = np.array([length_mm, 0.0, 0.0])
            ab2 = float(ab @ ab)

            def capsule(p: np.ndarray) -> np.ndarray:
                t = np.clip((p - a) @ ab / ab2, 0, 1)
                return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - (ra + t * (rb - ra))

            mesh = _star_mesh(capsule, ab / 2, length_mm / 2 + max(ra, rb) + 1)
            self._part_cache[key] = mesh
        return mesh

    def _palm_meshes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Meshes of the palm and the thenar eminence (they do not depend on flexion)."""
        cached = self._part_cache.get("palm")
        if cached is not None:
            return cached  # type: ignore[return-value]
        s = self.scene.hand.scale
        centre = np.array([-34.0, -6.0, -3.0]) * s
        half = np.array([34.0, 38.0, 6.0]) * s

        def palm(p: np.ndarray) -> np.ndarray:
            q = np.abs(p - centre) - half
            return (np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
                    - 8.0 * s)

        e_c = np.array([-45.0, 20.0, -8.0]) * s
        e_r = np.array([24.0, 16.0, 11.0]) * s
        meshes = [_star_mesh(palm, centre, 70.0 * s, 24, 48),
                  _star_mesh(lambda p: np.linalg.norm((p - e_c) / e_r, axis=1) - 1.0, e_c,
                             30.0 * s)]
        self._part_cache["palm"] = meshes  # type: ignore[assignment]
        return meshes

    def _hand_scene(self, flexion: tuple[float, ...]) -> Any:
        """A ray-casting scene of the hand in its own frame, cached by flexion so that its
        bounding-volume hierarchy is built once per hand shape, not once per frame (and per
        thread: cameras rendered on two threads never share one)."""
        key = tuple(round(f, 2) for f in flexion)
        rc = self._hand_scenes.get((key, threading.get_ident()))
        if rc is None:
            o3d = self._o3d
            hv, hf = self.hand_mesh_local(key)
            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(hv.astype(np.float32)),
                             o3d.core.Tensor(hf.astype(np.uint32)))
            if len(self._hand_scenes) > 64:
                self._hand_scenes.clear()
            self._hand_scenes[(key, threading.get_ident())] = rc
        return rc

    def _cast_hand(self, rc: Any, origin_local: np.ndarray, m: np.ndarray,
                   dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cast (N, 3) reference-frame rays at the hand: distance (inf: miss), and incidence
        cosine. ``m`` rotates hand-frame vectors to the reference frame."""
        if not len(dirs):
            return np.zeros(0, np.float32), np.zeros(0, np.float32)
        d_local = np.nan_to_num(dirs @ m).astype(np.float32)
        rays = np.empty((len(dirs), 6), dtype=np.float32)
        rays[:, :3] = origin_local
        rays[:, 3:] = d_local
        ans = rc.cast_rays(self._o3d.core.Tensor(rays), nthreads=self.threads)
        t_h = ans["t_hit"].numpy()
        t_h[~np.isfinite(dirs[:, 0])] = np.inf
        cos = np.abs(np.einsum("ij,ij->i", ans["primitive_normals"].numpy(), d_local))
        return t_h, cos.astype(np.float32)

    def hand_mesh(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The posed hand mesh at ``t``: vertices (reference-camera frame, mm) and faces."""
        pose = self.scene.pose(t)
        hv, hf = self.hand_mesh_local(pose.flexion)
        verts = self.scene.placement.arm_to_camera(hv @ pose.rotation.T + pose.position_mm)
        return verts.astype(np.float32), hf.astype(np.uint32)

    def markers(self, t: float) -> dict[str, np.ndarray]:
        """Reference-camera centres (mm) of the colour markers at ``t``."""
        sc = self.scene
        hand, _ = sc.em_sensor(t, offset_mm=0.0)
        return {"hand": sc.placement.arm_to_camera(hand), "arm": self._arm_marker()}

    def _arm_marker(self) -> np.ndarray:
        sc = self.scene
        y = sc.arm.length_mm * 0.8
        arm = np.array([0.0, y, float(sc.arm.top_z(0.0, y))])
        return np.asarray(sc.placement.arm_to_camera(arm))

    # -- casting -----------------------------------------------------------------------------

    def _cast(self, meshes: list[tuple[np.ndarray, np.ndarray]], origin: np.ndarray,
              dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast (N, 3) rays from ``origin``: distance (inf: miss), mesh index, unit normals."""
        o3d = self._o3d
        rc = o3d.t.geometry.RaycastingScene()
        ids = [rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f)) for v, f in meshes]
        rays = np.empty((len(dirs), 6), dtype=np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = np.nan_to_num(dirs, nan=0.0)
        ans = rc.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy()
        t_hit[~np.isfinite(dirs[:, 0])] = np.inf
        geom = ans["geometry_ids"].numpy()
        which = np.full(len(dirs), -1, dtype=np.int64)
        for i, gid in enumerate(ids):
            which[geom == gid] = i
        which[~np.isfinite(t_hit)] = -1
        return t_hit, which, ans["primitive_normals"].numpy()

    def background(self, camera: CameraModel) -> RenderResult:
        """The static scene (forearm, cushion, arm marker) seen by ``camera``, without the
        hand (cast once per camera; a copy)."""
        return self._background(camera).result()

    def _geometry_key(self) -> tuple[Any, ...]:
        sc = self.scene
        return (tuple(sorted(sc.arm.describe().items())),
                tuple(np.round(sc.placement.matrix(), 9).reshape(-1)))

    def _background(self, camera: CameraModel) -> _Background:
        bg = self._backgrounds.get(camera)
        if bg is not None:
            return bg
        key = (camera, self._geometry_key())
        bg = _BACKGROUNDS.get(key)  # another renderer of the same forearm and placement
        if bg is not None:
            self._backgrounds[camera] = bg
            return bg
        r, t = camera.extrinsics()
        origin = (-r.T @ t).astype(np.float32)
        dirs_cam = camera.rays()
        dirs = (dirs_cam @ r).astype(np.float32)  # camera frame -> reference frame
        h, w = camera.height, camera.width
        flat = dirs.reshape(-1, 3)
        t_hit, which, normals = self._cast([self._arm, self._cushion], origin, flat)
        cos = np.abs(np.einsum("ij,ij->i", normals, np.nan_to_num(flat)))
        hit = which >= 0
        label = np.zeros(h * w, dtype=np.uint8)
        label[which == 0] = LABELS["arm"]
        label[which == 1] = LABELS["cushion"]
        dir_z = np.nan_to_num(dirs_cam[..., 2]).astype(np.float32)
        z = np.where(hit, np.where(hit, t_hit, 0.0) * dir_z.reshape(-1), 0.0).astype(np.float32)
        colour = np.zeros((h * w, 3), dtype=np.uint8)
        arm = label == LABELS["arm"]
        cush = label == LABELS["cushion"]
        colour[arm] = _shade(SKIN_ARM, cos[arm])
        colour[cush] = _shade(CUSHION, cos[cush])
        # the arm marker does not move: paint it once
        rgb, radius = MARKERS["arm"]
        pts = origin + flat * np.where(hit, t_hit, 0.0)[:, None]
        near = arm & (np.linalg.norm(pts - self._arm_marker(), axis=-1) < radius)
        colour[near] = rgb
        bg = _Background(origin, dirs, dir_z, t_hit.reshape(h, w).astype(np.float32),
                         z.reshape(h, w), colour.reshape(h, w, 3), label.reshape(h, w),
                         np.where(hit, cos, 0.0).astype(np.float32).reshape(h, w))
        self._backgrounds[camera] = bg
        if len(_BACKGROUNDS) > 16:
            _BACKGROUNDS.clear()
        _BACKGROUNDS[key] = bg
        log.debug("renderer: background of a %dx%d camera cast", w, h)
        return bg

    def _cast_box(self, bg: _Background, rc: Any, c: np.ndarray, m: np.ndarray, v0: int,
                  v1: int, u0: int, u1: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Distances and incidence cosines of the hand over the box rows v0:v1, columns
        u0:u1 (inf where the hand is missed)."""
        bh, bw = v1 - v0, u1 - u0
        o_local = ((bg.origin - c) @ m).astype(np.float32)  # rays into the hand's frame
        box_dirs = bg.dirs[v0:v1, u0:u1]
        # Coarse to fine: one ray per 4 x 4 pixels finds the hand (a finger is 10 to 20
        # pixels wide); only the blocks around a coarse hit are cast at full resolution.
        coarse = 4
        cd = box_dirs[::coarse, ::coarse]
        t_c, _ = self._cast_hand(rc, o_local, m, cd.reshape(-1, 3))
        hit_c = _dilate(np.isfinite(t_c).reshape(cd.shape[:2]), 1)
        cand = np.repeat(np.repeat(hit_c, coarse, 0), coarse, 1)[:bh, :bw]
        cand_s = cand[::step, ::step] if step > 1 else cand
        flat = box_dirs[::step, ::step][cand_s]
        t_grid = np.full(cand_s.shape, np.inf, dtype=np.float32)
        c_grid = np.zeros(cand_s.shape, dtype=np.float32)
        if len(flat):
            t_h, c_h = self._cast_hand(rc, o_local, m, flat)
            t_grid[cand_s] = t_h
            c_grid[cand_s] = c_h
        if step > 1:
            t_grid = np.repeat(np.repeat(t_grid, step, 0), step, 1)[:bh, :bw]
            c_grid = np.repeat(np.repeat(c_grid, step, 0), step, 1)[:bh, :bw]
        return t_grid, c_grid

    def render_frame(self, t: float, camera: CameraModel, *, colour: bool = True,
                     geometry: bool = True, hand_step: int = 1, margin_px: int = 2,
                     bgr: bool = False,
                     colour_base: np.ndarray | None = None) -> RenderResult:
        """Render the scene at scene time ``t`` as ``camera`` sees it.

        The background comes from the per-camera cache; only the pixels of the hand's
        projected bounding box are cast, against the hand alone (in the hand's own frame,
        whose ray-casting structure is cached per hand shape).

        Parameters
        ----------
        t
            Scene time, s.
        camera
            The camera (its pose relative to the reference camera, its distortion).
        colour
            Shade the colour image (False: no colour, faster).
        geometry
            Return depth, labels and incidence (False: colour only, faster).
        hand_step
            Cast one ray every ``hand_step`` pixels in the hand's box and repeat it over the
            block (2: a quarter of the rays; edges become ``hand_step``-pixel steps).
        margin_px
            Pixels added around the projected box.
        bgr
            Colour in B, G, R order (what OpenCV encodes), instead of R, G, B.
        colour_base
            The image the hand is drawn onto, in the chosen channel order (copied; default:
            the cached background); an emulator's background with its sensor pattern, say.

        Returns
        -------
        RenderResult
        """
        bg = self._background(camera)
        z = bg.z_mm.copy() if geometry else None
        label = bg.label.copy() if geometry else None
        cos = bg.cos.copy() if geometry else None
        if colour_base is None and colour:
            colour_base = bg.colour[..., ::-1] if bgr else bg.colour
        col = np.array(colour_base, order="C") if colour_base is not None and colour else None
        order = slice(None, None, -1) if bgr else slice(None)
        sc = self.scene
        pose = sc.pose(t)
        hv, _hf = self.hand_mesh_local(pose.flexion)
        rc = self._hand_scene(pose.flexion)
        # hand frame -> arm frame -> reference camera: p_ref = M p_local + c
        m = sc.placement.rotation @ pose.rotation
        c = sc.placement.arm_to_camera(pose.position_mm)
        uv = camera.project(hv[::3] @ m.T + c)  # every third vertex: the box, not the image
        uv = uv[np.isfinite(uv).all(axis=1)]
        h, w = camera.height, camera.width
        if not len(uv):
            return RenderResult(z, col, label, cos, None)
        u0 = max(0, int(np.floor(uv[:, 0].min())) - margin_px)
        u1 = min(w, int(np.ceil(uv[:, 0].max())) + margin_px + 1)
        v0 = max(0, int(np.floor(uv[:, 1].min())) - margin_px)
        v1 = min(h, int(np.ceil(uv[:, 1].max())) + margin_px + 1)
        if u0 >= u1 or v0 >= v1:
            return RenderResult(z, col, label, cos, None)
        step = max(1, int(hand_step))
        key = (camera, step, margin_px, pose.position_mm.tobytes(), pose.rotation.tobytes(),
               pose.flexion)
        last = self._last_hand.get(camera)
        box = (slice(v0, v1), slice(u0, u1))
        if last is not None and last[0] == key:  # the hand has not moved: same hits
            nearer, t_grid, c_grid = last[1:]
        else:
            t_grid, c_grid = self._cast_box(bg, rc, c, m, v0, v1, u0, u1, step)
            nearer = t_grid < bg.t_hit[box]
            self._last_hand[camera] = (key, nearer, t_grid, c_grid)
        if nearer.any():
            t_n = t_grid[nearer]
            c_n = c_grid[nearer]
            if z is not None and label is not None and cos is not None:
                z[box][nearer] = t_n * bg.dir_z[box][nearer]
                label[box][nearer] = LABELS["hand"]
                cos[box][nearer] = c_n
            if col is not None:
                self._paint_hand(t, bg, box, col[box], nearer, t_n, c_n, order)
        return RenderResult(z, col, label, cos, (v0, v1, u0, u1))

    def _paint_hand(self, t: float, bg: _Background, box: tuple[slice, slice],
                    col_box: np.ndarray, nearer: np.ndarray, t_n: np.ndarray, c_n: np.ndarray,
                    order: slice) -> None:
        """Shade the hand's pixels in ``col_box`` (the colour image's ``box`` view), with its
        marker.

        ``nearer`` marks the box's pixels where the hand is in front of the background;
        ``t_n`` (ray lengths, mm) and ``c_n`` (incidence cosines) are theirs.
        """
        col_box[nearer] = _shade(SKIN_HAND[order], c_n)
        rgb, radius = MARKERS["hand"]
        paint = tuple(rgb)[order]
        centre = self.markers(t)["hand"]
        pts = bg.origin + bg.dirs[box][nearer] * t_n[:, None]
        disc = np.linalg.norm(pts - centre, axis=-1) < radius
        if disc.any():
            rows, cols = np.nonzero(nearer)
            col_box[rows[disc], cols[disc]] = paint

    def render(self, t: float, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
        """Depth (uint16 mm, 0 where nothing is hit) and colour (uint8 RGB) at scene time ``t``.

        Depth is the z coordinate of the hit in the camera's frame, as a depth camera reports.
        """
        res = self.render_frame(t, camera)
        assert res.colour is not None
        return res.depth_mm, res.colour
