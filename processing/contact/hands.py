"""Hand tracking backends: 21 joints in the depth-camera frame (mm) per camera frame.

``--hand`` values:

``joints[:TOPIC]``
    21 joints read from a stream of the session (default ``/truth/hand``): an external
    tracker, or the simulation's truth, to score the geometry apart from the detector.
    Joints in the ``arm`` frame (the truth's) are put in the camera frame with the scene's
    ``arm_to_camera`` transform. ``--joint-noise-mm`` adds seeded Gaussian noise per joint
    and frame (each axis, that standard deviation).
``marker``
    The paper's colour marker on the back of the hand (HSV, :data:`cloud.HAND_MARKER_HSV`),
    lifted to 3-D with the depth image; it carries a hand template whose posture comes from
    the last known joints (the joints stream when the session has one, held at its last value
    before the frame; otherwise a flat right hand, palm down along the arm) translated so that
    the template's marker point (on its back over the middle MCP) lands on the marker. The
    template is taken when no touch is going on and held during a touch, as the arm's shape is.
``onnx:MODEL.onnx``
    Any hand-landmark model through onnxruntime. Contract: one input, float32
    ``[1, 3, H, W]`` RGB in [0, 1] (H, W read from the model; the colour image is resized to
    them); one output ``[1, 21, 3]``: per joint ``u, v`` in [0, 1] of the image width and
    height, and ``z`` the joint's depth relative to the middle MCP joint, mm (positive away
    from the camera). Joints are placed in camera space by the registered depth at the middle
    MCP's pixel (the paper's "depth value of the hand joint"), then ``z`` offsets.
``mediapipe[:MODEL.task]``
    MediaPipe Tasks ``HandLandmarker`` (optional extra ``touchrig[mediapipe]``); the model
    file is given by path or found in an installed package that ships one
    (``mediapipe/modules/hand_landmark``); nothing is downloaded. World landmarks (metres,
    hand-centred) are placed like the onnx output.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from processing.contact import cloud
from processing.contact.handmodel import MIDDLE_MCP

if TYPE_CHECKING:
    from devices.kinect.calibration import KinectCalibration

log = logging.getLogger(__name__)

__all__ = ["BackendError", "HandBackend", "HandEstimate", "flat_template", "marker_point",
           "parse_backend"]

TRUTH_HAND_TOPIC = "/truth/hand"


class BackendError(ValueError):
    """A hand backend that cannot run (names the backend and what to do)."""


@dataclass(frozen=True)
class HandEstimate:
    """Joints of one frame, or why there are none.

    Attributes
    ----------
    joints_mm
        (21, 3) depth-camera joints, or None.
    status
        ``ok``, ``no_hand`` (not found) or ``depth_hole`` (found, but no depth under it).
    """

    joints_mm: np.ndarray | None
    status: str


@dataclass
class FrameView:
    """What a backend may look at in one frame."""

    t_s: float
    depth_mm: np.ndarray
    rgb: Callable[[], np.ndarray | None]
    joints_mm: np.ndarray | None  # the joints stream at this frame (camera frame), if any
    rgb_scale: int = 1            # the colour image is reduced this many times


def hand_axes(joints_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distal, radial (towards the thumb) and dorsal unit axes of a right hand."""
    j = np.asarray(joints_mm, dtype=np.float64)
    x = j[MIDDLE_MCP] - j[0]
    x /= np.linalg.norm(x)
    y = j[5] - j[17]
    y -= (y @ x) * x
    y /= np.linalg.norm(y)
    return x, y, np.cross(x, y)


def marker_point(joints_mm: np.ndarray, sdf: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The template's marker point: on the back of the hand over the middle MCP joint (8 mm
    proximal of it, where the paper's marker and the emulator's are), found on the surface
    ``sdf`` along the dorsal axis."""
    x, _, z = hand_axes(joints_mm)
    base = joints_mm[MIDDLE_MCP] - 8.0 * x
    h = np.linspace(0.0, 40.0, 401)
    d = sdf(base[None] + h[:, None] * z[None])
    k = int(np.argmax(d > 0)) if np.any(d > 0) else len(h) - 1
    return np.asarray(base + h[k] * z)


def flat_template(vertical: np.ndarray, longitudinal: np.ndarray) -> np.ndarray:
    """A flat right hand, palm down (dorsal = ``vertical``), fingers along ``longitudinal``,
    middle MCP at the origin (the reference hand of :mod:`processing.contact.handmodel`)."""
    z = np.asarray(vertical, dtype=np.float64)
    x = np.asarray(longitudinal, dtype=np.float64)
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    local = np.array([
        [-72, -4, -2], [-58, 22, -7], [-29, 51, -8], [-6, 74, -9], [12, 93, -10],
        [-2, 21, 0], [38, 22, 0], [62, 23, 0], [82, 23, 0],
        [0, 0, 0], [44, 0, 0], [72, 0, 0], [93, 0, 0],
        [-4, -19, -1], [37, -20, -1], [64, -20, -1], [85, -21, -1],
        [-12, -36, -3], [20, -37, -3], [41, -38, -3], [59, -38, -3]], dtype=np.float64)
    return np.asarray(local @ np.stack([x, y, z]))


class HandBackend:
    """Base: ``estimate(view) -> HandEstimate``."""

    name = "base"
    needs_rgb = False
    joints_topic: str | None = None

    def estimate(self, view: FrameView) -> HandEstimate:  # pragma: no cover - abstract
        raise NotImplementedError


class JointsBackend(HandBackend):
    """Joints from a stream (with optional noise)."""

    name = "joints"

    def __init__(self, topic: str = TRUTH_HAND_TOPIC, noise_mm: float = 0.0, seed: int = 0
                 ) -> None:
        self.joints_topic = topic
        self.noise_mm = float(noise_mm)
        self._rng = np.random.default_rng(seed)

    def estimate(self, view: FrameView) -> HandEstimate:
        if view.joints_mm is None:
            return HandEstimate(None, "no_hand")
        j = np.asarray(view.joints_mm, dtype=np.float64)
        if self.noise_mm > 0:
            j = j + self._rng.normal(0.0, self.noise_mm, j.shape)
        return HandEstimate(j, "ok")


class MarkerBackend(HandBackend):
    """The colour marker on the back of the hand, carrying a template."""

    name = "marker"
    needs_rgb = True

    def __init__(self, calibration: KinectCalibration, joints_topic: str | None = None,
                 hsv: tuple[tuple[int, int, int], tuple[int, int, int]] = cloud.HAND_MARKER_HSV
                 ) -> None:
        self.calibration = calibration
        self.joints_topic = joints_topic
        self.hsv = hsv
        self.template: np.ndarray | None = None     # joints, camera frame
        self.template_marker: np.ndarray | None = None
        self.default_axes: tuple[np.ndarray, np.ndarray] | None = None
        self.hold = False                            # True during a touch
        self._search: tuple[int, int, int, int] | None = None

    def set_template(self, joints_mm: np.ndarray) -> None:
        """Take a new template posture (joints, camera frame)."""
        from processing.contact.handmodel import HandModel

        j = np.asarray(joints_mm, dtype=np.float64)
        self.template = j
        self.template_marker = marker_point(j, HandModel(j).sdf)

    def _follow(self, joints_mm: np.ndarray) -> None:
        """Take the joints' posture; a rigid motion of the old one just moves it."""
        from processing.contact.handmodel import rigid_fit

        if self.template is not None and self.template_marker is not None:
            r, t, rms = rigid_fit(self.template, joints_mm)
            if rms < 1.0:
                self.template = self.template @ r.T + t
                self.template_marker = self.template_marker @ r.T + t
                return
        self.set_template(joints_mm)

    def estimate(self, view: FrameView) -> HandEstimate:
        rgb = view.rgb()
        if rgb is None:
            return HandEstimate(None, "no_hand")
        k = view.rgb_scale
        m = cloud.find_marker(rgb, view.depth_mm, self.calibration, self.hsv,
                              search=self._search, scale=k)
        if m is None and self._search is not None:
            m = cloud.find_marker(rgb, view.depth_mm, self.calibration, self.hsv, scale=k)
        if m is None:
            self._search = None
            return HandEstimate(None, "no_hand")
        u, v = m.uv_px[0] / k, m.uv_px[1] / k
        h, w = rgb.shape[:2]
        r = 80 // k
        self._search = (max(0, int(v) - r), min(h, int(v) + r), max(0, int(u) - r),
                        min(w, int(u) + r))
        if not m.has_depth:
            return HandEstimate(None, "depth_hole")
        if view.joints_mm is not None and not self.hold:
            self._follow(view.joints_mm)
        if self.template is None:
            if self.default_axes is None:
                return HandEstimate(None, "no_hand")
            self.set_template(flat_template(*self.default_axes))
        assert self.template is not None and self.template_marker is not None
        return HandEstimate(self.template + (m.position_mm - self.template_marker), "ok")


def _place(uv01: np.ndarray, rel_z_mm: np.ndarray, rgb_shape: tuple[int, ...],
           depth_mm: np.ndarray, calibration: KinectCalibration) -> HandEstimate:
    """Joints from image positions and MCP-relative depths, with the depth under the MCP."""
    h, w = calibration.color.height_px, calibration.color.width_px
    uv = np.asarray(uv01, dtype=np.float64) * [w, h]
    u, v = uv[MIDDLE_MCP]
    blob = np.zeros((h, w), dtype=bool)
    r = 4
    vi, ui = round(float(v)), round(float(u))
    if not (0 <= vi < h and 0 <= ui < w):
        return HandEstimate(None, "no_hand")
    blob[max(0, vi - r):vi + r + 1, max(0, ui - r):ui + r + 1] = True
    pos, n = cloud._lift(blob, (max(0, vi - r), min(h, vi + r + 1), max(0, ui - r),
                                min(w, ui + r + 1)), depth_mm, calibration)
    if n == 0:
        return HandEstimate(None, "depth_hole")
    # the MCP's colour-camera depth, then each joint at MCP depth + its offset
    cal = calibration
    mcp_c = cal.extrinsics("depth", "color").apply(pos)
    z = mcp_c[2] + np.asarray(rel_z_mm, dtype=np.float64)
    pts, ok = cal.pixel_to_point(uv, z, camera="color", target="depth")
    if not np.all(ok):
        return HandEstimate(None, "no_hand")
    return HandEstimate(np.asarray(pts), "ok")


class OnnxBackend(HandBackend):
    """An ONNX hand-landmark model (contract in the module docstring)."""

    name = "onnx"
    needs_rgb = True

    def __init__(self, model_path: str | Path, calibration: KinectCalibration) -> None:
        path = Path(model_path)
        if not path.is_file():
            raise BackendError(f"--hand onnx:{model_path}: no such model file")
        import onnxruntime as ort

        try:
            self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as err:
            raise BackendError(f"--hand onnx:{model_path}: onnxruntime cannot load it ({err})"
                               ) from err
        inp = self.session.get_inputs()
        out = self.session.get_outputs()
        if len(inp) != 1 or len(inp[0].shape) != 4 or not out:
            raise BackendError(f"--hand onnx:{model_path}: expected one [1, 3, H, W] input and "
                               f"a [1, 21, 3] output, got inputs "
                               f"{[i.shape for i in inp]}, outputs {[o.shape for o in out]}")
        shape = inp[0].shape
        if not all(isinstance(s, int) for s in shape[2:]):
            raise BackendError(f"--hand onnx:{model_path}: input height and width must be "
                               f"fixed, got {shape}")
        self.input_name = inp[0].name
        self.hw = (int(shape[2]), int(shape[3]))
        self.calibration = calibration

    def run(self, rgb: np.ndarray) -> np.ndarray:
        """The model's (21, 3) output for an RGB image."""
        import cv2

        h, w = self.hw
        x = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        x = np.ascontiguousarray(x.transpose(2, 0, 1)[None])
        y = np.asarray(self.session.run(None, {self.input_name: x})[0], dtype=np.float64)
        if y.size != 63:
            raise BackendError(f"onnx hand model: output has {y.size} values, 63 expected "
                               "([1, 21, 3])")
        return y.reshape(21, 3)

    def estimate(self, view: FrameView) -> HandEstimate:
        rgb = view.rgb()
        if rgb is None:
            return HandEstimate(None, "no_hand")
        y = self.run(rgb)
        if not np.all(np.isfinite(y)):
            return HandEstimate(None, "no_hand")
        return _place(y[:, :2], y[:, 2], rgb.shape, view.depth_mm, self.calibration)


def _mediapipe_model(spec: str) -> Path:
    if spec:
        p = Path(spec)
        if not p.is_file():
            raise BackendError(f"--hand mediapipe:{spec}: no such model file")
        return p
    try:
        import mediapipe as mp
    except ImportError as err:
        raise BackendError("--hand mediapipe needs the optional extra: pip install "
                           "'touchrig[mediapipe]' (and a hand_landmarker.task model file "
                           "given as --hand mediapipe:PATH)") from err
    root = Path(mp.__file__).parent
    found = sorted(root.rglob("hand_landmarker*.task"))
    if not found:
        raise BackendError(f"--hand mediapipe: no hand_landmarker .task model in the installed "
                           f"mediapipe ({root}); give one: --hand mediapipe:PATH (nothing is "
                           "downloaded)")
    return found[0]


class MediapipeBackend(HandBackend):
    """MediaPipe Tasks HandLandmarker (optional)."""

    name = "mediapipe"
    needs_rgb = True

    def __init__(self, model: str, calibration: KinectCalibration) -> None:
        path = _mediapipe_model(model)
        try:
            import mediapipe as mp
            from mediapipe.tasks.python import BaseOptions, vision
        except ImportError as err:
            raise BackendError("--hand mediapipe needs the optional extra: pip install "
                               "'touchrig[mediapipe]'") from err
        opts = vision.HandLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(path)),
                                            num_hands=1)
        self._mp = mp
        self.landmarker: Any = vision.HandLandmarker.create_from_options(opts)
        self.calibration = calibration

    def estimate(self, view: FrameView) -> HandEstimate:  # pragma: no cover - needs a model
        rgb = view.rgb()
        if rgb is None:
            return HandEstimate(None, "no_hand")
        img = self._mp.Image(image_format=self._mp.ImageFormat.SRGB,
                             data=np.ascontiguousarray(rgb))
        res = self.landmarker.detect(img)
        if not res.hand_landmarks:
            return HandEstimate(None, "no_hand")
        uv = np.array([[lm.x, lm.y] for lm in res.hand_landmarks[0]])
        world = np.array([[lm.z] for lm in res.hand_world_landmarks[0]]).reshape(-1) * 1000.0
        return _place(uv, world - world[MIDDLE_MCP], rgb.shape, view.depth_mm,
                      self.calibration)


def parse_backend(spec: str, calibration: KinectCalibration, *, noise_mm: float = 0.0,
                  seed: int = 0, template_topic: str | None = None) -> HandBackend:
    """A backend from its ``--hand`` value.

    Raises
    ------
    BackendError
        For an unknown value or a backend that cannot run here.
    """
    kind, _, arg = spec.partition(":")
    if kind == "joints":
        return JointsBackend(arg or TRUTH_HAND_TOPIC, noise_mm, seed)
    if kind == "marker":
        return MarkerBackend(calibration, template_topic)
    if kind == "onnx":
        if not arg:
            raise BackendError("--hand onnx needs a model: --hand onnx:MODEL.onnx")
        return OnnxBackend(arg, calibration)
    if kind == "mediapipe":
        return MediapipeBackend(arg, calibration)
    raise BackendError(f"--hand {spec!r}: choose marker, joints[:TOPIC], onnx:MODEL.onnx or "
                       "mediapipe[:MODEL.task]")
