"""Geometry of the virtual touch scene, in millimetres.

Arm frame (the paper's, Figure 2B): ``x`` lateral, ``y`` longitudinal (elbow to wrist),
``z`` vertical (up); ``x = y cross z``, so (x, y, z) is right-handed, and the paper's lateral
axis ``i_lt = i_lg x i_vt`` is ``+x``. The origin is on the forearm's axis at the elbow end;
the forearm extends to ``y = length_mm``.

The forearm is a tapered, slightly elliptical tube resting on a cushion: its cross-section at
``y`` is an ellipse of semi-axes ``a(y)`` (lateral) and ``b(y)`` (vertical) whose mean radius
goes linearly from ``radius_elbow_mm`` to ``radius_wrist_mm``.

The arm frame is placed in the camera frame (Azure Kinect convention: x right, y down,
z forward) by :class:`Placement`, so that the forearm appears vertical in the image, as in the
paper's setup.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Arm", "ArmSurface", "Placement", "rotation_x", "rotation_y", "rotation_z"]


def rotation_x(angle_rad: float) -> np.ndarray:
    """Rotation about x."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(angle_rad: float) -> np.ndarray:
    """Rotation about y."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_z(angle_rad: float) -> np.ndarray:
    """Rotation about z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class ArmSurface:
    """Dense samples of the undeformed arm surface.

    Attributes
    ----------
    points_mm
        (N, 3) points in the arm frame.
    normals
        (N, 3) outward unit normals.
    areas_mm2
        (N,) surface area each point stands for.
    spacing_mm
        Nominal spacing of the samples.
    shape
        The samples form a grid of this shape (row-major), for coarse-to-fine searches.
    periodic
        Whether the first grid axis wraps around (a closed tube).
    """

    points_mm: np.ndarray
    normals: np.ndarray
    areas_mm2: np.ndarray
    spacing_mm: float
    shape: tuple[int, int]
    periodic: bool = False

    @staticmethod
    def flat(x_range_mm: tuple[float, float], y_range_mm: tuple[float, float],
             spacing_mm: float, z_mm: float = 0.0) -> ArmSurface:
        """A flat, upward-facing patch (a table; analytic checks)."""
        nx = max(2, round((x_range_mm[1] - x_range_mm[0]) / spacing_mm))
        ny = max(2, round((y_range_mm[1] - y_range_mm[0]) / spacing_mm))
        dx = (x_range_mm[1] - x_range_mm[0]) / nx
        dy = (y_range_mm[1] - y_range_mm[0]) / ny
        x = x_range_mm[0] + (np.arange(nx) + 0.5) * dx
        y = y_range_mm[0] + (np.arange(ny) + 0.5) * dy
        X, Y = np.meshgrid(x, y, indexing="ij")
        pts = np.stack([X, Y, np.full_like(X, z_mm)], -1).reshape(-1, 3)
        normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
        return ArmSurface(pts, normals, np.full(len(pts), dx * dy), spacing_mm, (nx, ny))


@dataclass(frozen=True)
class Arm:
    """The receiver's forearm.

    Parameters
    ----------
    length_mm
        Elbow to wrist.
    radius_elbow_mm, radius_wrist_mm
        Mean radius of the cross-section at each end.
    ellipticity
        Ratio of the lateral to the vertical semi-axis (forearms are wider than deep).
    """

    length_mm: float = 250.0
    radius_elbow_mm: float = 35.0
    radius_wrist_mm: float = 25.0
    ellipticity: float = 1.2

    def semi_axes(self, y_mm: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Lateral and vertical semi-axes (mm) of the cross-section at ``y``."""
        y = np.clip(np.asarray(y_mm, dtype=float), 0.0, self.length_mm)
        r = self.radius_elbow_mm + (self.radius_wrist_mm - self.radius_elbow_mm) * (
            y / self.length_mm)
        k = np.sqrt(self.ellipticity)
        return r * k, r / k

    def top_z(self, x_mm: np.ndarray | float, y_mm: np.ndarray | float) -> np.ndarray:
        """Height (mm) of the upper arm surface above the axis at (x, y); NaN off the arm."""
        a, b = self.semi_axes(y_mm)
        x = np.asarray(x_mm, dtype=float)
        y = np.asarray(y_mm, dtype=float)
        inside = (np.abs(x) < a) & (y >= 0) & (y <= self.length_mm)
        with np.errstate(invalid="ignore"):
            z = b * np.sqrt(np.clip(1 - (x / a) ** 2, 0, None))
        return np.where(inside, z, np.nan)

    @property
    def bottom_z_mm(self) -> float:
        """Height of the cushion/table surface the arm rests on (the lowest arm point)."""
        return -float(self.semi_axes(0.0)[1])

    def surface(self, spacing_mm: float = 1.0, *, upper_only: bool = False) -> ArmSurface:
        """Sample the surface at about ``spacing_mm`` (area elements sum to the lateral area).

        Parameters
        ----------
        spacing_mm
            Target distance between neighbouring samples, mm.
        upper_only
            Only the upper half (z >= 0), which is all a hand above can touch.
        """
        ny = max(2, round(self.length_mm / spacing_mm))
        y = (np.arange(ny) + 0.5) * self.length_mm / ny
        dy = self.length_mm / ny
        a_max, b_max = self.semi_axes(0.0)
        perimeter = np.pi * (3 * (a_max + b_max) - np.sqrt((3 * a_max + b_max) *
                                                          (a_max + 3 * b_max)))
        nt = max(8, round(perimeter / spacing_mm))
        t = (np.arange(nt) + 0.5) * 2 * np.pi / nt
        if upper_only:
            t = t[np.sin(t) >= 0]
        T, Y = np.meshgrid(t, y, indexing="ij")
        A, B = self.semi_axes(Y)
        X = A * np.cos(T)
        Z = B * np.sin(T)
        # tangent vectors along t and y
        dX_dt, dZ_dt = -A * np.sin(T), B * np.cos(T)
        dA_dy = (self.radius_wrist_mm - self.radius_elbow_mm) / self.length_mm * np.sqrt(
            self.ellipticity)
        dB_dy = (self.radius_wrist_mm - self.radius_elbow_mm) / self.length_mm / np.sqrt(
            self.ellipticity)
        tu = np.stack([dX_dt, np.zeros_like(T), dZ_dt], -1)
        tv = np.stack([dA_dy * np.cos(T), np.ones_like(T), dB_dy * np.sin(T)], -1)
        n = np.cross(tv, tu)
        dt = 2 * np.pi / nt
        area = np.linalg.norm(n, axis=-1) * dt * dy
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        # outward: same side as the radial direction
        radial = np.stack([X, np.zeros_like(X), Z], -1)
        flip = np.sum(n * radial, -1) < 0
        n[flip] *= -1
        pts = np.stack([X, Y, Z], -1).reshape(-1, 3)
        return ArmSurface(pts, n.reshape(-1, 3), area.reshape(-1), spacing_mm, T.shape,
                          periodic=not upper_only)

    def describe(self) -> dict[str, float]:
        """Parameters for the truth stream."""
        return {"length_mm": self.length_mm, "radius_elbow_mm": self.radius_elbow_mm,
                "radius_wrist_mm": self.radius_wrist_mm, "ellipticity": self.ellipticity}


@dataclass(frozen=True)
class Placement:
    """Where the arm frame sits in the camera frame.

    The camera looks down at the forearm from ``distance_mm`` with a ``tilt_deg`` from the
    vertical, the forearm running down the image (camera +y is roughly the longitudinal axis)
    and lateral pointing to the image's left.

    Attributes
    ----------
    rotation
        3x3 rotation taking arm-frame vectors to camera-frame vectors.
    translation_mm
        Camera-frame position of the arm-frame origin.
    """

    distance_mm: float = 620.0
    tilt_deg: float = 25.0
    rotation: np.ndarray = field(init=False, repr=False)
    translation_mm: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        base = np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]])  # arm x,y,z -> cam -x,+y,-z
        r = rotation_x(np.radians(self.tilt_deg)) @ base
        # put the middle of the forearm on the optical axis at distance_mm
        mid = r @ np.array([0.0, 125.0, 0.0])
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_mm", np.array([0, 0, self.distance_mm]) - mid)

    def arm_to_camera(self, points_mm: np.ndarray) -> np.ndarray:
        """Arm-frame points (..., 3) to camera frame."""
        return np.asarray(points_mm) @ self.rotation.T + self.translation_mm

    def camera_to_arm(self, points_mm: np.ndarray) -> np.ndarray:
        """Camera-frame points (..., 3) to arm frame."""
        return (np.asarray(points_mm) - self.translation_mm) @ self.rotation

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous arm-to-camera transform (mm)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_mm
        return m
