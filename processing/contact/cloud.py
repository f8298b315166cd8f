"""Point clouds from depth, forearm extraction and colour markers (paper section 2.1).

Pipeline of :func:`extract_forearm` (all mm, depth-camera frame):

1. the depth image to points with the recording's own calibration
   (:class:`devices.kinect.calibration.KinectCalibration`, pure numpy; see the package
   docstring for why processing may import it);
2. crop to a region of interest (:class:`Roi`), voxel downsample (open3d);
3. the support surface removed by RANSAC plane segmentation (open3d ``segment_plane``):
   its inliers and everything beyond it; its normal, turned towards the camera, is the
   table's vertical;
4. normals by PCA of the ``k`` nearest neighbours, turned towards the camera (the viewpoint
   is the camera centre, not a zero direction), then *checked*: the fraction facing the
   camera and the agreement of each normal with its neighbours' are reported
   (:class:`NormalCheck`);
5. region growing by smoothness and distance (PCL's algorithm as a graph): points are
   joined when within ``radius_mm`` and their normals within ``angle_deg``; only points
   whose curvature is below ``curvature_max`` pass the region on (PCL's seeds), the others
   join a region as leaves. Done with one KD-tree radius query and
   ``scipy.sparse.csgraph.connected_components`` (no Python loop over points). A loose angle
   keeps the curved arm in one cluster; the cluster is the one holding the arm marker, else
   the largest.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from devices.kinect.calibration import KinectCalibration

log = logging.getLogger(__name__)

__all__ = [
    "ARM_MARKER_HSV",
    "HAND_MARKER_HSV",
    "Forearm",
    "Marker",
    "NormalCheck",
    "Roi",
    "depth_points",
    "estimate_normals",
    "extract_forearm",
    "find_marker",
    "open3d",
    "region_grow",
    "remove_plane",
    "voxel_downsample",
]

#: OpenCV HSV ranges (H 0-179, S, V 0-255) of the paper's markers as the emulator paints them
#: (``devices/sim/render.py``: blue on the back of the hand, green on the forearm).
HAND_MARKER_HSV = ((100, 120, 90), (130, 255, 255))
ARM_MARKER_HSV = ((45, 100, 70), (80, 255, 255))

_O3D: dict[str, Any] = {}


def open3d() -> Any:
    """Import open3d (it links ``libusb-1.0.so.0``: the copy ``libusb-package`` ships is loaded
    first, so nothing has to be installed by apt)."""
    if "o3d" not in _O3D:
        import ctypes

        try:
            import libusb_package

            ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
        except (ImportError, OSError) as err:  # pragma: no cover - a dependency
            log.debug("libusb preload failed: %s", err)
        import open3d as o3d

        _O3D["o3d"] = o3d
    return _O3D["o3d"]


@dataclass(frozen=True)
class Roi:
    """An axis-aligned box of the depth-camera frame, mm (None: unbounded)."""

    lo_mm: tuple[float, float, float] = (-400.0, -400.0, 250.0)
    hi_mm: tuple[float, float, float] = (400.0, 400.0, 1500.0)

    def mask(self, points_mm: np.ndarray) -> np.ndarray:
        """Which points lie inside."""
        p = np.asarray(points_mm)
        return np.asarray(np.all((p >= np.asarray(self.lo_mm)) & (p <= np.asarray(self.hi_mm)),
                             axis=1))


def depth_points(calibration: KinectCalibration, depth_mm: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points (depth-camera frame, mm) of a depth image's valid pixels."""
    pts = calibration.depth_to_points(depth_mm, frame="depth").reshape(-1, 3)
    return np.asarray(pts[np.isfinite(pts[:, 2])], dtype=np.float64)


def voxel_downsample(points_mm: np.ndarray, voxel_mm: float) -> np.ndarray:
    """Points averaged per ``voxel_mm`` voxel (open3d ``voxel_down_sample``)."""
    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_mm, np.float64)))
    return np.asarray(pc.voxel_down_sample(float(voxel_mm)).points, dtype=np.float64)


def remove_plane(points_mm: np.ndarray, *, distance_mm: float = 6.0, iterations: int = 400,
                 seed: int = 0, min_fraction: float = 0.15
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """Remove the support plane (RANSAC, open3d ``segment_plane``) and what lies beyond it.

    Parameters
    ----------
    points_mm
        (N, 3) depth-camera points.
    distance_mm
        Inlier distance of the plane.
    iterations, seed
        RANSAC iterations and seed (open3d's random generator), for repeatable results.
    min_fraction
        A plane holding fewer of the points is not taken as the support.

    Returns
    -------
    kept, plane
        The points in front of the plane (towards the camera) farther than ``distance_mm``
        from it, and the plane ``(a, b, c, d)`` with its unit normal ``(a, b, c)`` turned
        towards the camera (the table's upward vertical), or None when no plane was found.
    """
    o3d = open3d()
    pts = np.asarray(points_mm, dtype=np.float64)
    if len(pts) < 100:
        return pts, None
    o3d.utility.random.seed(seed)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    model, inliers = pc.segment_plane(float(distance_mm), 3, int(iterations))
    if len(inliers) < min_fraction * len(pts):
        return pts, None
    plane = np.asarray(model, dtype=np.float64)
    plane /= np.linalg.norm(plane[:3])
    if plane[3] < 0:  # the camera centre (origin) must be on the positive side
        plane = -plane
    signed = pts @ plane[:3] + plane[3]
    return pts[signed > distance_mm], plane


@dataclass(frozen=True)
class NormalCheck:
    """How well the normals are oriented (reported, not assumed).

    Attributes
    ----------
    facing_camera
        Fraction of normals with a positive dot product with the direction to the camera.
    neighbour_agreement
        Fraction of normals whose dot product with their neighbours' mean normal is positive.
    """

    facing_camera: float
    neighbour_agreement: float

    @property
    def ok(self) -> bool:
        """Both fractions at least 0.98."""
        return self.facing_camera >= 0.98 and self.neighbour_agreement >= 0.98


def estimate_normals(points_mm: np.ndarray, *, k: int = 16,
                     camera_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
                     tree: cKDTree | None = None
                     ) -> tuple[np.ndarray, np.ndarray, NormalCheck]:
    """Unit normals (PCA of ``k`` neighbours) turned towards the camera, and curvature.

    Returns
    -------
    normals, curvature, check
        (N, 3) normals, (N,) surface variation ``l0 / (l0 + l1 + l2)``, and the check.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    n = len(pts)
    if n < 3:
        return np.zeros((n, 3)), np.zeros(n), NormalCheck(0.0, 0.0)
    t = tree if tree is not None else cKDTree(pts)
    kk = min(k, n)
    _, idx = t.query(pts, k=kk)
    nb = pts[idx]                                       # (N, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / kk
    w, v = np.linalg.eigh(cov)                          # ascending eigenvalues
    normals = v[:, :, 0]
    curvature = w[:, 0] / np.maximum(w.sum(axis=1), 1e-12)
    to_cam = np.asarray(camera_mm, dtype=np.float64) - pts
    flip = np.einsum("ij,ij->i", normals, to_cam) < 0
    normals[flip] *= -1
    facing = float(np.mean(np.einsum("ij,ij->i", normals, to_cam) > 0))
    mean_nb = normals[idx].mean(axis=1)
    agree = float(np.mean(np.einsum("ij,ij->i", normals, mean_nb) > 0))
    return normals, curvature, NormalCheck(facing, agree)


def region_grow(points_mm: np.ndarray, normals: np.ndarray, curvature: np.ndarray, *,
                radius_mm: float = 6.0, angle_deg: float = 30.0, curvature_max: float = 0.05,
                tree: cKDTree | None = None) -> np.ndarray:
    """Region growing by smoothness and distance; (N,) cluster labels (0 is the largest).

    Two points are joined when within ``radius_mm`` and their normals differ by less than
    ``angle_deg``. A point whose curvature exceeds ``curvature_max`` joins a region but does
    not grow it (PCL's seed rule).
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    t = tree if tree is not None else cKDTree(pts)
    pairs = t.query_pairs(radius_mm, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    smooth = np.abs(np.einsum("ij,ij->i", normals[i], normals[j])) >= np.cos(
        np.radians(angle_deg))
    i, j = i[smooth], j[smooth]
    seed = curvature <= curvature_max
    both = seed[i] & seed[j]
    g = sparse.coo_matrix((np.ones(int(both.sum())), (i[both], j[both])), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    # leaves (high curvature) take the label of a seed neighbour, if any
    leaf_i = np.concatenate([i[~seed[i] & seed[j]], j[seed[i] & ~seed[j]]])
    leaf_of = np.concatenate([j[~seed[i] & seed[j]], i[seed[i] & ~seed[j]]])
    out = labels.copy()
    if len(leaf_i):
        out[leaf_i] = labels[leaf_of]
    # relabel by size, largest first
    _, inv, counts = np.unique(out, return_inverse=True, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inv.reshape(-1)]


@dataclass(frozen=True)
class Marker:
    """A colour marker found in the colour image and lifted to 3-D.

    Attributes
    ----------
    uv_px
        Centroid in the colour image.
    n_px
        Its pixel count.
    position_mm
        Depth-camera point of the marker's surface (NaN when there is no depth under it).
    n_depth
        Depth points found under the marker.
    """

    uv_px: tuple[float, float]
    n_px: int
    position_mm: np.ndarray
    n_depth: int

    @property
    def has_depth(self) -> bool:
        """Whether depth was found under the marker."""
        return bool(np.all(np.isfinite(self.position_mm)))


def _hsv_mask(rgb: np.ndarray, hsv_range: tuple[tuple[int, int, int], tuple[int, int, int]]
              ) -> np.ndarray:
    import cv2

    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    return np.asarray(cv2.inRange(hsv, np.array(hsv_range[0], np.uint8),
                                  np.array(hsv_range[1], np.uint8)) > 0)


def find_marker(rgb: np.ndarray, depth_mm: np.ndarray, calibration: KinectCalibration,
                hsv_range: tuple[tuple[int, int, int], tuple[int, int, int]], *,
                min_px: int = 12, search: tuple[int, int, int, int] | None = None,
                scale: int = 1) -> Marker | None:
    """The largest blob of a colour in the colour image, lifted to 3-D with the depth image.

    The depth pixels whose points project into the blob are found by projecting only the
    depth pixels of the window that can see it (the blob's box unprojected at 0.25 and 3 m);
    the nearest surface under it (within 15 mm of the closest point: not the arm behind a
    hand) gives the median position.

    Parameters
    ----------
    rgb
        (H, W, 3) colour image, RGB.
    depth_mm
        The depth image of the same capture.
    search
        Window ``(v0, v1, u0, u1)`` of ``rgb`` to search (None: all).
    scale
        ``rgb`` is the colour image reduced this many times (``cv2.IMREAD_REDUCED_COLOR_2``:
        2); positions are returned in full-resolution pixels.

    Returns
    -------
    Marker or None
        None when fewer than ``min_px`` pixels have the colour.
    """
    import cv2

    v0, v1, u0, u1 = search if search is not None else (0, rgb.shape[0], 0, rgb.shape[1])
    mask = _hsv_mask(rgb[v0:v1, u0:u1], hsv_range).astype(np.uint8)
    n_lab, lab, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n_lab <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = int(stats[best, cv2.CC_STAT_AREA])
    if area < min_px:
        return None
    x, y, w, h = (int(stats[best, c]) for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                 cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    blob = np.zeros(rgb.shape[:2], dtype=bool)
    blob[v0 + y:v0 + y + h, u0 + x:u0 + x + w] = lab[y:y + h, x:x + w] == best
    k = scale
    # pixel centres: reduced pixel i covers full pixels k*i .. k*i + k - 1
    uv = (float(cent[best][0] + u0) * k + (k - 1) / 2, float(cent[best][1] + v0) * k + (k - 1) / 2)
    pos, n_depth = _lift(blob, ((v0 + y) * k, (v0 + y + h) * k, (u0 + x) * k, (u0 + x + w) * k),
                         depth_mm, calibration, scale=k)
    return Marker(uv, area * k * k, pos, n_depth)


def _lift(blob: np.ndarray, box: tuple[int, int, int, int], depth_mm: np.ndarray,
          calibration: KinectCalibration, scale: int = 1) -> tuple[np.ndarray, int]:
    cal = calibration
    bv0, bv1, bu0, bu1 = box
    corners = np.array([[bu0, bv0], [bu1, bv0], [bu0, bv1], [bu1, bv1]], dtype=np.float64)
    win: list[np.ndarray] = []
    for z_mm in (250.0, 3000.0):
        p, ok = cal.pixel_to_point(corners, z_mm, camera="color", target="depth")
        uv, ok2 = cal.point_to_pixel(p, camera="depth")
        if np.any(ok & ok2):
            win.append(uv[ok & ok2])
    d = cal.depth
    if not win:
        return np.full(3, np.nan), 0
    allw = np.concatenate(win)
    du0 = int(max(0, np.floor(allw[:, 0].min()) - 3))
    du1 = int(min(d.width_px, np.ceil(allw[:, 0].max()) + 4))
    dv0 = int(max(0, np.floor(allw[:, 1].min()) - 3))
    dv1 = int(min(d.height_px, np.ceil(allw[:, 1].max()) + 4))
    if du1 <= du0 or dv1 <= dv0:
        return np.full(3, np.nan), 0
    rays, ok = d.ray_table()
    z = np.asarray(depth_mm)[dv0:dv1, du0:du1].astype(np.float64)
    r = rays[dv0:dv1, du0:du1]
    valid = ok[dv0:dv1, du0:du1] & (z > 0)
    pts = np.stack([r[..., 0] * z, r[..., 1] * z, z], axis=-1)[valid]
    if len(pts) == 0:
        return np.full(3, np.nan), 0
    uv, okc = cal.point_to_pixel(pts, camera="color", source="depth")
    ui = np.rint(uv[:, 0]).astype(np.int64) // scale
    vi = np.rint(uv[:, 1]).astype(np.int64) // scale
    inside = okc & (ui >= 0) & (ui < blob.shape[1]) & (vi >= 0) & (vi < blob.shape[0])
    inside[inside] = blob[vi[inside], ui[inside]]
    hit = pts[inside]
    if len(hit) == 0:
        return np.full(3, np.nan), 0
    near = hit[hit[:, 2] <= hit[:, 2].min() + 15.0]
    return np.asarray(np.median(near, axis=0)), len(near)


def _arm_clusters(pts: np.ndarray, labels: np.ndarray, plane: np.ndarray | None,
                  tree: cKDTree, near_mm: np.ndarray | None, min_points: int,
                  max_height_mm: float = 90.0) -> np.ndarray:
    """Which points are the arm: the cluster under the arm marker, else the largest one whose
    median height above the support is a forearm's (below ``max_height_mm``: a hovering hand
    is higher), joined by the other clusters of the arm that a hand's occlusion cut off (no
    higher than it)."""
    height = pts @ plane[:3] + plane[3] if plane is not None else -pts[:, 2]
    n_lab = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=n_lab)
    big = [k for k in range(n_lab) if counts[k] >= max(min_points // 4, 0.03 * counts.max())]
    if not big:
        return np.zeros(len(pts), dtype=bool)
    base = -1
    if near_mm is not None and np.all(np.isfinite(near_mm)):
        dist, i = tree.query(np.asarray(near_mm, dtype=np.float64))
        if dist < 15.0:
            base = int(labels[int(i)])
    if base < 0:  # the largest cluster at a forearm's height (a hovering hand is higher)
        low = [k for k in big if float(np.median(height[labels == k])) < max_height_mm]
        base = max(low or big, key=lambda k: int(counts[k]))
    top = float(np.percentile(height[labels == base], 99))
    keep = labels == base
    for k in big:
        if k != base and float(np.percentile(height[labels == k], 90)) <= top + 5.0:
            keep |= labels == k
    return np.asarray(keep, dtype=bool)


@dataclass
class Forearm:
    """The forearm's shape: points, outward normals and what they were found from.

    Attributes
    ----------
    points_mm, normals
        (N, 3) depth-camera points and unit outward normals.
    curvature
        (N,) surface variation.
    plane
        The support plane ``(a, b, c, d)`` (unit normal towards the camera), or None.
    check
        How the normals are oriented.
    voxel_mm
        The voxel size the cloud was downsampled with.
    n_clusters
        Clusters region growing found.
    """

    points_mm: np.ndarray
    normals: np.ndarray
    curvature: np.ndarray
    plane: np.ndarray | None
    check: NormalCheck
    voxel_mm: float
    n_clusters: int

    def patch_areas_mm2(self) -> np.ndarray:
        """Area of surface each point stands for, mm^2.

        A surface of unit normal ``n`` meets on average ``(|n_x| + |n_y| + |n_z|) / v^2``
        voxels of size ``v`` per unit area, each becoming one point after downsampling, so
        a point stands for ``v^2 / (|n_x| + |n_y| + |n_z|)`` (``v^2`` for a plane facing an
        axis).
        """
        return np.asarray(self.voxel_mm ** 2 / np.abs(self.normals).sum(axis=1))

    def vertical(self) -> np.ndarray:
        """The upward vertical: the support plane's normal, else the mean arm normal."""
        if self.plane is not None:
            return np.asarray(self.plane[:3], dtype=np.float64)
        m = self.normals.mean(axis=0)
        return np.asarray(m / np.linalg.norm(m), dtype=np.float64)


def extract_forearm(points_mm: np.ndarray, *, roi: Roi | None = None, voxel_mm: float = 2.5,
                    plane_mm: float = 6.0, angle_deg: float = 35.0, radius_mm: float = 0.0,
                    curvature_max: float = 0.08, near_mm: np.ndarray | None = None,
                    min_points: int = 200, seed: int = 0) -> Forearm | None:
    """The forearm cloud from a depth frame's points (paper section 2.1).

    Parameters
    ----------
    points_mm
        (N, 3) depth-camera points (:func:`depth_points`).
    roi
        Region of interest (default :class:`Roi`).
    voxel_mm
        Downsampling voxel.
    plane_mm
        RANSAC inlier distance of the support plane.
    angle_deg, radius_mm, curvature_max
        Region growing: normal angle, neighbour distance (0: 2.5 voxels), seed curvature.
    near_mm
        The arm marker's position: the cluster nearest to it is the arm (else the largest).
    min_points
        Fewer arm points than this: no arm (None).
    seed
        RANSAC seed.

    Returns
    -------
    Forearm or None
    """
    r = roi or Roi()
    pts = np.asarray(points_mm, dtype=np.float64)
    pts = pts[r.mask(pts)]
    if len(pts) < min_points:
        return None
    pts = voxel_downsample(pts, voxel_mm)
    pts, plane = remove_plane(pts, distance_mm=plane_mm, seed=seed)
    if len(pts) < min_points:
        return None
    tree = cKDTree(pts)
    normals, curv, _ = estimate_normals(pts, tree=tree)
    labels = region_grow(pts, normals, curv, radius_mm=radius_mm or 2.5 * voxel_mm,
                         angle_deg=angle_deg, curvature_max=curvature_max, tree=tree)
    keep = _arm_clusters(pts, labels, plane, tree, near_mm, min_points)
    if int(keep.sum()) < min_points:
        return None
    arm = pts[keep]
    # normals again on the arm alone (no background neighbours), checked
    normals, curv, check = estimate_normals(arm)
    if not check.ok:
        log.warning("arm normals: %.1f%% face the camera, %.1f%% agree with their neighbours",
                    100 * check.facing_camera, 100 * check.neighbour_agreement)
    return Forearm(arm, normals, curv, plane, check, float(voxel_mm),
                   int(labels.max()) + 1 if len(labels) else 0)
