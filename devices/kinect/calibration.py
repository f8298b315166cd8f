"""Azure Kinect camera geometry from the calibration JSON, in numpy.

The calibration JSON (the ``calibration.json`` attachment of a recording, or
``k4a_device_get_raw_calibration``) gives each camera's Brown-Conrady intrinsics on its full
sensor, normalised, as ``ModelParameters`` = ``[cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx,
cody, p2, p1]``, a ``MetricRadius`` beyond which the model is not valid, and the extrinsics of
every sensor as ``Rt`` from the depth camera to that sensor (rotation, translation in metres).

What this module does is what libk4a's ``transformation`` code does (``k4a_calibration_2d_to_3d``
and ``k4a_calibration_3d_to_2d``), in float64 numpy, vectorised, with no GPU and no depth
engine:

- intrinsics of one image mode: ``c = c_norm * binned_size - crop_offset - 0.5`` and
  ``f = f_norm * binned_size`` (the SDK's mode table, :data:`DEPTH_MODE_GEOMETRY`,
  :data:`COLOR_MODE_GEOMETRY`), pixel centres at integer coordinates;
- projection: ``x' = x - codx``, ``r^2 = x'^2 + y'^2`` (invalid beyond ``MetricRadius``; libk4a
  uses 1.7 when the JSON gives 0, as it does for the colour camera), radial
  ``(1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)``, tangential
  ``(r^2 + 2x'^2) p2 + 2 x'y' p1`` (and the ``y`` counterpart), then ``u = (x_d + codx) fx + cx``;
- unprojection: libk4a's closed-form first guess refined by Newton iterations on the
  projection's Jacobian (at most 20), valid when the reprojection error is below 1e-3 px;
- a depth pixel ``(u, v)`` with depth ``z`` mm is the point ``(x z, y z, z)`` mm.

Depth registered to colour (``k4a_transformation_depth_image_to_color_camera``) and colour to
depth (``..._color_image_to_depth_camera``) are built on these; the SDK's own versions need its
transformation engine, which fails on a headless machine.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "COLOR_MODE_GEOMETRY",
    "DEFAULT_METRIC_RADIUS",
    "DEPTH_MODE_GEOMETRY",
    "SENSORS",
    "CalibrationError",
    "CameraIntrinsics",
    "Extrinsics",
    "KinectCalibration",
]

#: Depth mode -> (binned calibration image size, crop offset, output size), pixels (libk4a).
DEPTH_MODE_GEOMETRY: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
    "PASSIVE_IR": ((1024, 1024), (0, 0), (1024, 1024)),
}

#: Colour resolution -> (binned calibration image size, crop offset, output size), pixels.
COLOR_MODE_GEOMETRY: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "720P": ((1280, 960), (0, 120), (1280, 720)),
    "1080P": ((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": ((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": ((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": ((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": ((4096, 3072), (0, 0), (4096, 3072)),
}

#: Radius of validity (normalised image plane) used when the JSON's ``MetricRadius`` is 0;
#: libk4a 1.4 refuses colour projections beyond it (checked with pyk4a-bundle 1.5.0.1).
DEFAULT_METRIC_RADIUS = 1.7

#: Sensors with extrinsics: the cameras, the gyroscope and the accelerometer.
SENSORS = ("depth", "color", "gyro", "accel")

_LOCATIONS = {"CALIBRATION_CameraLocationD0": "depth", "CALIBRATION_CameraLocationPV0": "color"}
_INERTIAL = {"CALIBRATION_InertialSensorType_Gyro": "gyro",
             "CALIBRATION_InertialSensorType_Accelerometer": "accel"}
_MODELS = {"CALIBRATION_LensDistortionModelBrownConrady": "brown_conrady",
           "CALIBRATION_LensDistortionModelRational6KT": "rational_6kt"}
_MAX_PASSES = 20
_MAX_ERROR_PX2 = 1e-6  # libk4a's acceptance of an unprojection, squared pixels
_CONVERGED_PX2 = 1e-16  # Newton stops below (1e-8 px)^2
#: Growth of each depth pixel's footprint in the colour image, px: closes the hair-line gaps
#: that parallax opens between neighbours at slightly different depths.
_FOOTPRINT_MARGIN_PX = 0.0
#: Largest depth difference, mm, across a one-pixel gap that :func:`_close_hairlines` fills.
_HAIRLINE_MAX_STEP_MM = 30


class CalibrationError(ValueError):
    """The calibration JSON lacks something the geometry needs."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Brown-Conrady intrinsics of one camera at one image mode.

    Attributes
    ----------
    width_px, height_px
        Image size in pixels.
    fx_px, fy_px
        Focal lengths in pixels.
    cx_px, cy_px
        Principal point in pixels (pixel centres at integer coordinates).
    k
        Radial coefficients k1..k6 (rational: numerator k1..k3, denominator k4..k6).
    p1, p2
        Tangential coefficients.
    codx, cody
        Centre of distortion, normalised image plane.
    metric_radius
        Radius of validity, normalised image plane.
    model
        ``brown_conrady`` (tangential terms with the factor 2) or ``rational_6kt``.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    k: tuple[float, float, float, float, float, float]
    p1: float
    p2: float
    codx: float = 0.0
    cody: float = 0.0
    metric_radius: float = DEFAULT_METRIC_RADIUS
    model: str = "brown_conrady"
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_parameters(cls, params: list[float], *, metric_radius: float, model: str,
                        geometry: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]
                        ) -> CameraIntrinsics:
        """Intrinsics at one mode from the JSON's 14 ``ModelParameters``.

        Parameters
        ----------
        params
            ``[cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1]`` normalised to
            the sensor.
        metric_radius
            ``MetricRadius`` (0 means :data:`DEFAULT_METRIC_RADIUS`).
        model
            ``brown_conrady`` or ``rational_6kt``.
        geometry
            (binned calibration size, crop offset, output size) of the mode, pixels.
        """
        (bw, bh), (ox, oy), (w, h) = geometry
        cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1 = (float(v)
                                                                      for v in params[:14])
        return cls(width_px=w, height_px=h, fx_px=fx * bw, fy_px=fy * bh,
                   cx_px=cx * bw - ox - 0.5, cy_px=cy * bh - oy - 0.5,
                   k=(k1, k2, k3, k4, k5, k6), p1=p1, p2=p2, codx=codx, cody=cody,
                   metric_radius=float(metric_radius) or DEFAULT_METRIC_RADIUS, model=model)

    def camera_matrix(self) -> np.ndarray:
        """The 3x3 pinhole matrix K, pixels."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    def distortion(self) -> np.ndarray:
        """``[k1, k2, p1, p2, k3, k4, k5, k6]`` (OpenCV's rational order, as the SDK gives)."""
        k1, k2, k3, k4, k5, k6 = self.k
        return np.array([k1, k2, self.p1, self.p2, k3, k4, k5, k6])

    # -- projection on the normalised image plane ------------------------------------------

    def _project(self, xy: np.ndarray, *, jacobian: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Pixels of normalised points ``xy`` (..., 2): (uv, valid, J (..., 2, 2) or None)."""
        k1, k2, k3, k4, k5, k6 = self.k
        p1, p2 = self.p1, self.p2
        tang = 2.0 if self.model == "brown_conrady" else 1.0
        x = xy[..., 0] - self.codx
        y = xy[..., 1] - self.cody
        xx, yy, xy_ = x * x, y * y, x * y
        rs = xx + yy
        valid = rs <= self.metric_radius * self.metric_radius
        a = 1.0 + rs * (k1 + rs * (k2 + rs * k3))
        b = 1.0 + rs * (k4 + rs * (k5 + rs * k6))
        bi = np.divide(1.0, b, out=np.ones_like(b), where=b != 0)
        d = a * bi
        xd = x * d + (rs + 2.0 * xx) * p2 + tang * xy_ * p1
        yd = y * d + (rs + 2.0 * yy) * p1 + tang * xy_ * p2
        uv = np.stack([(xd + self.codx) * self.fx_px + self.cx_px,
                       (yd + self.cody) * self.fy_px + self.cy_px], axis=-1)
        if not jacobian:
            return uv, valid, None
        da = k1 + rs * (2.0 * k2 + 3.0 * k3 * rs)
        db = k4 + rs * (2.0 * k5 + 3.0 * k6 * rs)
        dd = (da * b - a * db) * bi * bi
        j = np.empty((*x.shape, 2, 2))
        j[..., 0, 0] = self.fx_px * (d + 2.0 * xx * dd + 6.0 * x * p2 + tang * y * p1)
        j[..., 0, 1] = self.fx_px * (2.0 * xy_ * dd + 2.0 * y * p2 + tang * x * p1)
        j[..., 1, 0] = self.fy_px * (2.0 * xy_ * dd + 2.0 * x * p1 + tang * y * p2)
        j[..., 1, 1] = self.fy_px * (d + 2.0 * yy * dd + 6.0 * y * p1 + tang * x * p2)
        return uv, valid, j

    def distort(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (..., 2) of points on the normalised image plane (..., 2), and validity."""
        uv, valid, _ = self._project(np.asarray(xy, dtype=np.float64))
        return uv, valid

    def undistort(self, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image-plane points (..., 2) of pixels (..., 2), and validity.

        libk4a's first guess, then Newton steps on the projection; a pixel is valid when the
        model reprojects it within 1e-3 px without leaving the metric radius.
        """
        uv = np.asarray(uv_px, dtype=np.float64)
        shape = uv.shape[:-1]
        uv = uv.reshape(-1, 2)
        k1, k2, k3, k4, k5, k6 = self.k
        xp = (uv[:, 0] - self.cx_px) / self.fx_px - self.codx
        yp = (uv[:, 1] - self.cy_px) / self.fy_px - self.cody
        rs = xp * xp + yp * yp
        a = 1.0 + rs * (k1 + rs * (k2 + rs * k3))
        b = 1.0 + rs * (k4 + rs * (k5 + rs * k6))
        ai = np.divide(1.0, a, out=np.ones_like(a), where=a != 0)
        x, y = xp * ai * b, yp * ai * b
        two_xy, xx, yy = 2.0 * x * y, x * x, y * y
        x = x - ((yy + 3.0 * xx) * self.p2 + two_xy * self.p1) + self.codx
        y = y - ((xx + 3.0 * yy) * self.p1 + two_xy * self.p2) + self.cody
        xy = np.stack([x, y], axis=-1)
        n = len(xy)
        best = xy.copy()
        best_err = np.full(n, np.inf)
        active = np.ones(n, dtype=bool)
        valid = np.ones(n, dtype=bool)
        for _ in range(_MAX_PASSES):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            p, ok, j = self._project(xy[idx], jacobian=True)
            assert j is not None
            valid[idx[~ok]] = False
            active[idx[~ok]] = False
            e = uv[idx] - p
            err = np.einsum("ij,ij->i", e, e)
            worse = ok & (err >= best_err[idx])
            active[idx[worse]] = False
            better = ok & ~worse
            ib = idx[better]
            best[ib] = xy[ib]
            best_err[ib] = err[better]
            converged = better & (err < _CONVERGED_PX2)
            active[idx[converged]] = False
            step = better & ~converged
            if not step.any():
                continue
            js, es = j[step], e[step]
            det = js[:, 0, 0] * js[:, 1, 1] - js[:, 0, 1] * js[:, 1, 0]
            det = np.where(det == 0, 1e-300, det)
            dx = (js[:, 1, 1] * es[:, 0] - js[:, 0, 1] * es[:, 1]) / det
            dy = (js[:, 0, 0] * es[:, 1] - js[:, 1, 0] * es[:, 0]) / det
            ist = idx[step]
            xy[ist, 0] += dx
            xy[ist, 1] += dy
        valid &= best_err <= _MAX_ERROR_PX2
        return best.reshape(*shape, 2), valid.reshape(shape)

    # -- 3-D ----------------------------------------------------------------------------------

    def project_points(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (..., 2) of 3-D points (..., 3) in this camera's frame, mm, and validity.

        Points at or behind the camera (z <= 0) are invalid.
        """
        pts = np.asarray(points_mm, dtype=np.float64)
        z = pts[..., 2]
        front = z > 0
        zs = np.where(front, z, 1.0)
        xy = pts[..., :2] / zs[..., None]
        uv, valid, _ = self._project(xy)
        return uv, valid & front & np.isfinite(z)

    def unproject_pixels(self, uv_px: np.ndarray, depth_mm: np.ndarray | float
                         ) -> tuple[np.ndarray, np.ndarray]:
        """3-D points (..., 3) mm in this camera's frame of pixels (..., 2) at depths (mm).

        A depth of 0 (no measurement) or below is invalid; invalid points are NaN.
        """
        xy, valid = self.undistort(uv_px)
        z = np.broadcast_to(np.asarray(depth_mm, dtype=np.float64), valid.shape)
        valid = valid & (z > 0)
        pts = np.stack([xy[..., 0] * z, xy[..., 1] * z, z], axis=-1)
        pts[~valid] = np.nan
        return pts, valid

    def ray_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised (x, y) of every pixel centre, (height, width, 2), and validity."""
        if "rays" not in self._cache:
            u, v = np.meshgrid(np.arange(self.width_px, dtype=np.float64),
                               np.arange(self.height_px, dtype=np.float64))
            self._cache["rays"] = self.undistort(np.stack([u, v], axis=-1))
        rays: tuple[np.ndarray, np.ndarray] = self._cache["rays"]
        return rays

    def corner_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised (x, y) of every pixel corner, (height + 1, width + 1, 2), and validity."""
        if "corners" not in self._cache:
            u, v = np.meshgrid(np.arange(self.width_px + 1, dtype=np.float64) - 0.5,
                               np.arange(self.height_px + 1, dtype=np.float64) - 0.5)
            self._cache["corners"] = self.undistort(np.stack([u, v], axis=-1))
        corners: tuple[np.ndarray, np.ndarray] = self._cache["corners"]
        return corners

    def foxglove(self) -> dict[str, Any]:
        """A ``foxglove.CameraCalibration`` payload (``rational_polynomial`` distortion).

        The centre of distortion (codx, cody) has no place in that model; it is 0 on the
        devices seen so far.
        """
        fx, fy, cx, cy = self.fx_px, self.fy_px, self.cx_px, self.cy_px
        return {"width": self.width_px, "height": self.height_px,
                "distortion_model": "rational_polynomial",
                "D": [float(v) for v in self.distortion()],
                "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]}


@dataclass(frozen=True)
class Extrinsics:
    """A rigid transform ``p' = R p + t`` between two sensors' frames.

    Attributes
    ----------
    rotation
        (3, 3) rotation matrix.
    translation_mm
        (3,) translation in millimetres.
    """

    rotation: np.ndarray
    translation_mm: np.ndarray

    @classmethod
    def identity(cls) -> Extrinsics:
        return cls(np.eye(3), np.zeros(3))

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        """Transform points (..., 3), mm."""
        pts = np.asarray(points_mm, dtype=np.float64)
        out: np.ndarray = pts @ self.rotation.T + self.translation_mm
        return out

    def inverse(self) -> Extrinsics:
        r_t = self.rotation.T
        return Extrinsics(r_t, -r_t @ self.translation_mm)

    def then(self, other: Extrinsics) -> Extrinsics:
        """``other`` after ``self``."""
        return Extrinsics(other.rotation @ self.rotation,
                          other.rotation @ self.translation_mm + other.translation_mm)

    def as_matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix, translation in mm."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_mm
        return m


def _close_hairlines(img: np.ndarray, *, max_step_mm: int = _HAIRLINE_MAX_STEP_MM) -> np.ndarray:
    """Fill one-pixel gaps between two neighbours of about the same depth (in place).

    Neighbouring depth pixels at slightly different depths project to footprints that can
    miss a colour pixel centre between them; such a pixel gets the nearer of the two.
    """
    out = img
    for axis in (1, 0):
        a = out[:, :-2] if axis == 1 else out[:-2, :]
        b = out[:, 2:] if axis == 1 else out[2:, :]
        mid = out[:, 1:-1] if axis == 1 else out[1:-1, :]
        ai, bi = a.astype(np.int32), b.astype(np.int32)
        gap = (mid == 0) & (a > 0) & (b > 0) & (np.abs(ai - bi) <= max_step_mm)
        mid[gap] = np.minimum(a, b)[gap]
    return out


def _rt(path: str, entry: Mapping[str, Any], name: str) -> Extrinsics:
    try:
        rot = np.asarray(entry["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3)
        t_m = np.asarray(entry["Rt"]["Translation"], dtype=np.float64).reshape(3)
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: calibration of {name} has no valid Rt "
                               f"(Rotation 3x3, Translation 3): {err}") from err
    return Extrinsics(rot, t_m * 1000.0)



def _calibration_document(data: bytes | str | Mapping[str, Any], source: str) -> dict[str, Any]:
    """The parsed calibration JSON, checked to hold ``CalibrationInformation.Cameras``."""
    if isinstance(data, bytes | str):
        text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
        try:
            doc = json.loads(text.rstrip("\x00"))
        except ValueError as err:
            raise CalibrationError(f"{source}: not JSON ({err})") from err
    else:
        doc = dict(data)
    try:
        doc["CalibrationInformation"]["Cameras"]
    except (KeyError, TypeError) as err:
        raise CalibrationError(f"{source}: no CalibrationInformation.Cameras; this is not "
                               "Azure Kinect calibration JSON") from err
    return dict(doc)


def _camera_intrinsics(cam: Mapping[str, Any], name: str, geometry: Any,
                       source: str) -> CameraIntrinsics:
    """One camera's lens model from its JSON entry, at a mode's ``geometry``."""
    model_name = str(cam.get("Intrinsics", {}).get("ModelType", ""))
    model = _MODELS.get(model_name)
    if model is None:
        raise CalibrationError(f"{source}: {name} camera lens model {model_name!r} is "
                               f"not supported (supported: {', '.join(_MODELS)})")
    params = list(cam["Intrinsics"].get("ModelParameters", []))
    if len(params) < 14:
        raise CalibrationError(f"{source}: {name} camera has {len(params)} model "
                               "parameters, 14 needed")
    return CameraIntrinsics.from_parameters(
        params, metric_radius=float(cam.get("MetricRadius", 0.0)), model=model,
        geometry=geometry)


def _footprints(u: np.ndarray, v: np.ndarray, valid: np.ndarray, c: CameraIntrinsics) \
        -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Colour pixels covered by each depth pixel, from its four corners' projections
    ``u``, ``v`` (4, n) in colour pixels: (first column, first row, columns, pixel count)."""
    m = _FOOTPRINT_MARGIN_PX
    x0 = np.ceil(u.min(axis=0) - m).astype(np.int64)
    x1 = np.floor(u.max(axis=0) + m).astype(np.int64) + 1  # exclusive
    y0 = np.ceil(v.min(axis=0) - m).astype(np.int64)
    y1 = np.floor(v.max(axis=0) + m).astype(np.int64) + 1
    x0 = np.clip(x0, 0, c.width_px)
    x1 = np.clip(x1, 0, c.width_px)
    y0 = np.clip(y0, 0, c.height_px)
    y1 = np.clip(y1, 0, c.height_px)
    nx = np.where(valid, np.maximum(x1 - x0, 0), 0)
    ny = np.where(valid, np.maximum(y1 - y0, 0), 0)
    # a footprint larger than 64 colour pixels a side is a projection gone wrong
    nx = np.where((nx > 64) | (ny > 64), 0, nx)
    return x0, y0, nx, nx * ny


class KinectCalibration:
    """The geometry of one Azure Kinect at one depth mode and colour resolution.

    Build it with :meth:`from_json`. Points are in millimetres, pixels in pixels, in the frame
    of the named camera (``depth`` or ``color``).

    Attributes
    ----------
    depth, color
        :class:`CameraIntrinsics` at the modes given.
    depth_mode, color_resolution
        The modes.
    raw
        The parsed JSON.
    """

    def __init__(self, depth: CameraIntrinsics, color: CameraIntrinsics,
                 depth_to: Mapping[str, Extrinsics], *, depth_mode: str,
                 color_resolution: str, raw: Mapping[str, Any] | None = None) -> None:
        self.depth = depth
        self.color = color
        self._depth_to = dict(depth_to)
        self.depth_mode = depth_mode
        self.color_resolution = color_resolution
        self.raw = dict(raw or {})

    @classmethod
    def from_json(cls, data: bytes | str | Mapping[str, Any], *, depth_mode: str,
                  color_resolution: str, source: str = "calibration.json"
                  ) -> KinectCalibration:
        """Parse the calibration JSON.

        Parameters
        ----------
        data
            The JSON (bytes, text, or already parsed).
        depth_mode
            ``NFOV_UNBINNED``, ``NFOV_2X2BINNED``, ``WFOV_UNBINNED``, ``WFOV_2X2BINNED`` or
            ``PASSIVE_IR``.
        color_resolution
            ``720P``, ``1080P``, ``1440P``, ``1536P``, ``2160P`` or ``3072P``.
        source
            Named in errors (the file it came from).

        Raises
        ------
        CalibrationError
            Naming the source and what is missing.
        """
        if depth_mode not in DEPTH_MODE_GEOMETRY:
            raise CalibrationError(f"{source}: depth mode {depth_mode!r} unknown; choose from "
                                   f"{', '.join(DEPTH_MODE_GEOMETRY)}")
        if color_resolution not in COLOR_MODE_GEOMETRY:
            raise CalibrationError(f"{source}: colour resolution {color_resolution!r} unknown; "
                                   f"choose from {', '.join(COLOR_MODE_GEOMETRY)}")
        doc = _calibration_document(data, source)
        info = doc["CalibrationInformation"]
        cams = info["Cameras"]
        intr: dict[str, CameraIntrinsics] = {}
        depth_to: dict[str, Extrinsics] = {}
        for cam in cams:
            name = _LOCATIONS.get(str(cam.get("Location", "")))
            if name is None:
                continue
            geometry = (DEPTH_MODE_GEOMETRY[depth_mode] if name == "depth"
                        else COLOR_MODE_GEOMETRY[color_resolution])
            intr[name] = _camera_intrinsics(cam, name, geometry, source)
            depth_to[name] = _rt(source, cam, name)
        for sensor in info.get("InertialSensors", []):
            name = _INERTIAL.get(str(sensor.get("SensorType", "")))
            if name is not None:
                depth_to[name] = _rt(source, sensor, name)
        missing = [n for n in ("depth", "color") if n not in intr]
        if missing:
            raise CalibrationError(f"{source}: no calibration of the {' or '.join(missing)} "
                                   "camera (Location CALIBRATION_CameraLocationD0 / PV0)")
        # The JSON's Rt of each sensor is depth -> sensor; make depth itself exact.
        return cls(intr["depth"], intr["color"], depth_to, depth_mode=depth_mode,
                   color_resolution=color_resolution, raw=doc)

    @classmethod
    def from_file(cls, path: str | Path, **kwargs: Any) -> KinectCalibration:
        """Parse a calibration JSON file (keyword arguments as :meth:`from_json`)."""
        return cls.from_json(Path(path).read_bytes(), source=str(path), **kwargs)

    # -- frames -------------------------------------------------------------------------------

    def camera(self, name: str) -> CameraIntrinsics:
        """``depth`` or ``color`` intrinsics."""
        if name == "depth":
            return self.depth
        if name == "color":
            return self.color
        raise ValueError(f"camera {name!r}: choose depth or color")

    def extrinsics(self, source: str, target: str) -> Extrinsics:
        """The transform from ``source``'s frame to ``target``'s (``depth``, ``color``,
        ``gyro``, ``accel``), as ``k4a_calibration_t.extrinsics[source][target]``."""
        for s in (source, target):
            if s not in self._depth_to:
                raise ValueError(f"sensor {s!r} has no extrinsics; known: "
                                 f"{', '.join(self._depth_to)}")
        return self._depth_to[source].inverse().then(self._depth_to[target])

    # -- points and pixels --------------------------------------------------------------------

    def pixel_to_point(self, uv_px: np.ndarray, depth_mm: np.ndarray | float, *,
                       camera: str = "depth", target: str | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """3-D points of pixels with depth (``k4a_calibration_2d_to_3d``).

        Parameters
        ----------
        uv_px
            (..., 2) pixel coordinates in ``camera``'s image.
        depth_mm
            Depth along ``camera``'s optical axis, mm (broadcast to the pixels).
        camera
            The camera the pixels belong to.
        target
            The frame of the result (``camera`` when None).

        Returns
        -------
        points_mm, valid
            (..., 3) points in mm (NaN where invalid) and (...) validity.
        """
        pts, valid = self.camera(camera).unproject_pixels(uv_px, depth_mm)
        if target is not None and target != camera:
            pts = self.extrinsics(camera, target).apply(pts)
        return pts, valid

    def point_to_pixel(self, points_mm: np.ndarray, *, camera: str = "color",
                       source: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of 3-D points (``k4a_calibration_3d_to_2d``).

        Parameters
        ----------
        points_mm
            (..., 3) points in mm, in ``source``'s frame (``camera``'s when None).
        camera
            The camera to project into.

        Returns
        -------
        uv_px, valid
            (..., 2) pixels and (...) validity.
        """
        pts = np.asarray(points_mm, dtype=np.float64)
        if source is not None and source != camera:
            pts = self.extrinsics(source, camera).apply(pts)
        return self.camera(camera).project_points(pts)

    def depth_to_points(self, depth_mm: np.ndarray, *, frame: str = "depth") -> np.ndarray:
        """The point cloud of a depth image (``k4a_transformation_depth_image_to_point_cloud``).

        Parameters
        ----------
        depth_mm
            (height, width) depth image in mm at the depth mode's size.
        frame
            Frame of the points: ``depth`` or ``color``.

        Returns
        -------
        np.ndarray
            (height, width, 3) float32 points in mm; NaN where there is no depth or the pixel
            is outside the lens model.
        """
        return self._points(depth_mm, frame).astype(np.float32)

    def _points(self, depth_mm: np.ndarray, frame: str) -> np.ndarray:
        d = self.depth
        depth = np.asarray(depth_mm)
        if depth.shape != (d.height_px, d.width_px):
            raise ValueError(f"depth image is {depth.shape}, not ({d.height_px}, "
                             f"{d.width_px}) of {self.depth_mode}")
        rays, ok = d.ray_table()
        z = depth.astype(np.float64)
        valid = ok & (z > 0)
        pts = np.empty((*depth.shape, 3))
        pts[..., 0] = rays[..., 0] * z
        pts[..., 1] = rays[..., 1] * z
        pts[..., 2] = z
        pts[~valid] = np.nan
        if frame != "depth":
            pts = self.extrinsics("depth", frame).apply(pts)
        return pts

    def depth_to_color(self, depth_mm: np.ndarray) -> np.ndarray:
        """The depth image registered to the colour camera
        (``k4a_transformation_depth_image_to_color_camera``).

        Each depth pixel covers the colour pixels whose centres fall inside the bounding box
        of its four corners, unprojected at its depth and projected into the colour camera;
        where several cover one colour pixel the nearest wins. Nothing is interpolated across
        depth edges.

        Parameters
        ----------
        depth_mm
            (height, width) uint16 depth image in mm.

        Returns
        -------
        np.ndarray
            (colour height, colour width) uint16: depth in mm along the colour camera's
            optical axis, 0 where no depth pixel lands.
        """
        d, c = self.depth, self.color
        depth = np.asarray(depth_mm)
        if depth.shape != (d.height_px, d.width_px):
            raise ValueError(f"depth image is {depth.shape}, not ({d.height_px}, "
                             f"{d.width_px}) of {self.depth_mode}")
        corners, ok_c = d.corner_table()
        z = depth.astype(np.float64)
        ok = (z > 0) & ok_c[:-1, :-1] & ok_c[1:, :-1] & ok_c[:-1, 1:] & ok_c[1:, 1:]
        iy, ix = np.nonzero(ok)
        zs = z[iy, ix]
        to_color = self.extrinsics("depth", "color")
        us, vs = [], []
        valid = np.ones(len(zs), dtype=bool)
        for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)):
            xy = corners[iy + dy, ix + dx]
            pts = np.stack([xy[:, 0] * zs, xy[:, 1] * zs, zs], axis=-1)
            uv, v_ok = c.project_points(to_color.apply(pts))
            us.append(uv[:, 0])
            vs.append(uv[:, 1])
            valid &= v_ok
        # the z-buffer holds the colour-axis depth of the pixel centre's point
        rays, _ = d.ray_table()
        pc = np.stack([rays[iy, ix, 0] * zs, rays[iy, ix, 1] * zs, zs], axis=-1)
        zc = to_color.apply(pc)[:, 2]
        x0, y0, nx, count = _footprints(np.stack(us), np.stack(vs), valid, c)
        total = int(count.sum())
        out = np.zeros((c.height_px, c.width_px), dtype=np.uint16)
        if total == 0:
            return out
        owner = np.repeat(np.arange(len(count)), count)
        start = np.cumsum(count) - count
        local = np.arange(total) - start[owner]
        nxo = nx[owner]
        px = x0[owner] + local % nxo
        py = y0[owner] + local // nxo
        zbuf = np.full(c.height_px * c.width_px, np.inf)
        np.minimum.at(zbuf, py * c.width_px + px, zc[owner])
        hit = np.isfinite(zbuf) & (zbuf > 0)
        flat = out.reshape(-1)
        flat[hit] = np.clip(np.rint(zbuf[hit]), 0, 65535).astype(np.uint16)
        return _close_hairlines(out)

    def color_to_depth(self, color_image: np.ndarray, depth_mm: np.ndarray, *,
                       occlusion_tolerance_mm: float | None = None) -> np.ndarray:
        """The colour image seen from the depth camera
        (``k4a_transformation_color_image_to_depth_camera``).

        Each depth pixel with a depth takes the colour pixel nearest to where its 3-D point
        projects (no interpolation).

        Parameters
        ----------
        color_image
            (colour height, colour width[, channels]) image (any dtype), decoded.
        depth_mm
            (height, width) depth image in mm.
        occlusion_tolerance_mm
            When given, a depth pixel whose point lies more than this behind the depth
            registered at its colour pixel (:meth:`depth_to_color`) is hidden from the colour
            camera and gets 0.

        Returns
        -------
        np.ndarray
            (height, width[, channels]) of ``color_image``'s dtype; 0 where there is no depth,
            the point falls outside the colour image, or it is occluded.
        """
        c = self.color
        img = np.asarray(color_image)
        if img.shape[:2] != (c.height_px, c.width_px):
            raise ValueError(f"colour image is {img.shape[:2]}, not ({c.height_px}, "
                             f"{c.width_px}) of {self.color_resolution}")
        pts = self._points(depth_mm, "color")
        uv, valid = c.project_points(pts)
        valid &= np.isfinite(pts[..., 2])
        ui = np.rint(np.where(valid, uv[..., 0], -1)).astype(np.int64)
        vi = np.rint(np.where(valid, uv[..., 1], -1)).astype(np.int64)
        inside = valid & (ui >= 0) & (ui < c.width_px) & (vi >= 0) & (vi < c.height_px)
        if occlusion_tolerance_mm is not None:
            reg = self.depth_to_color(depth_mm).astype(np.float64)
            seen = np.zeros_like(inside)
            r = reg[vi[inside], ui[inside]]
            seen[inside] = (r > 0) & (pts[..., 2][inside] <= r + occlusion_tolerance_mm)
            inside &= seen
        out = np.zeros((*pts.shape[:2], *img.shape[2:]), dtype=img.dtype)
        out[inside] = img[vi[inside], ui[inside]]
        return out

    def foxglove_calibrations(self) -> dict[str, dict[str, Any]]:
        """``foxglove.CameraCalibration`` payloads of the ``depth`` and ``color`` cameras."""
        return {"depth": self.depth.foxglove(), "color": self.color.foxglove()}

    def summary(self) -> dict[str, Any]:
        """Intrinsics and the depth-to-colour extrinsics, for metadata and logs."""
        e = self.extrinsics("depth", "color")

        def cam(ci: CameraIntrinsics) -> dict[str, Any]:
            return {"width_px": ci.width_px, "height_px": ci.height_px, "fx_px": ci.fx_px,
                    "fy_px": ci.fy_px, "cx_px": ci.cx_px, "cy_px": ci.cy_px,
                    "k": list(ci.k), "p1": ci.p1, "p2": ci.p2, "codx": ci.codx,
                    "cody": ci.cody, "metric_radius": ci.metric_radius, "model": ci.model}

        angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(e.rotation) - 1) / 2))))
        return {"depth_mode": self.depth_mode, "color_resolution": self.color_resolution,
                "depth": cam(self.depth), "color": cam(self.color),
                "depth_to_color": {"rotation": e.rotation.tolist(),
                                   "translation_mm": e.translation_mm.tolist(),
                                   "rotation_deg": angle}}
