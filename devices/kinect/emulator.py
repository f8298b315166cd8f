"""Camera emulator of the Azure Kinect DK: ``sim://azure-kinect?seed=1&...``.

The emulator stands where the Azure Kinect SDK stands: :func:`KinectEmulator.pyk4a` returns an
object with the names and methods of the ``pyk4a`` module that :mod:`devices.kinect.live` uses
(``Config``, ``PyK4A``, ``connected_device_count``, the enums and exceptions), so the driver
code that records a real camera on the bench is the code that runs against the emulator in CI.
No USB is emulated.

What the emulated camera does
-----------------------------
- **Geometry.** The virtual scene (:mod:`devices.sim.scene`) is ray cast with open3d
  (:class:`devices.sim.render.Renderer`) from the depth camera and from the colour camera,
  with the intrinsics, Brown-Conrady lens distortion and depth-to-colour extrinsics of a real
  Azure Kinect: the raw calibration JSON of the recording at
  ``../shared/fixtures/azure-kinect/recording.mkv`` (pyk4a's test asset, serial 001514394512)
  is hard-coded here (:data:`FIXTURE_CALIBRATION_JSON`) and turned into per-mode intrinsics the
  way the SDK does (crop and scale of the sensor-normalised parameters). For NFOV unbinned and
  720p this gives depth fx, fy, cx, cy = 504.6076, 504.7325, 332.7811, 348.8297 and colour
  611.7953, 611.9270, 639.3043, 365.8529, the values the SDK reads from that file. The scene's
  ``placement`` is the depth camera's frame.
- **Depth** (uint16 mm, z in the depth camera frame) with Azure-Kinect-like errors:

  - noise: Gaussian, standard deviation ``sigma(z, theta) = noise * (0.5 mm + 1.0 mm * z_m**2)
    / sqrt(max(cos theta, 0.25))`` with ``z_m`` the depth in metres and ``theta`` the angle
    of incidence (:func:`depth_noise_sigma_mm`). It grows quadratically with distance, as the
    random error of time-of-flight cameras does: about 0.9 mm at the paper's 0.6 m working
    distance, 15 mm at the 3.86 m end of the NFOV unbinned range (the data sheet gives a random
    error of at most 17 mm), and doubles at grazing incidence. Rounded to whole mm. The
    systematic error (data sheet: < 11 mm + 0.1 % of distance) and multipath are not modelled;
  - invalid pixels (0): nothing hit, outside the mode's operating range (NFOV unbinned
    0.5-3.86 m), grazing incidence (beyond ``grazing_deg``, default 80 deg) and depth edges
    (pixels whose depth differs from a 4-neighbour by more than ``edge_mm``, default 20 mm: the
    mixed "flying" pixels the depth engine invalidates). The NFOV hexagonal illumination mask is
    not modelled.
- **Colour**: skin-toned hand and forearm shaded by incidence, grey cushion, the paper's blue
  (back of the hand) and green (forearm) markers, a little sensor noise (``color_noise``
  grey levels: a fixed pattern on the static scene, a moving one over the hand, which is
  cheaper than fresh noise on a million pixels), encoded as MJPEG with ``cv2.imencode``
  (``jpeg_quality``) as the camera does; ``BGRA32`` delivers the decoded image instead, as the
  SDK does on the host.
- **IR** (optional): ``active brightness ~ albedo * cos(theta) / z**2`` plus noise.
- **Time.** The device clock resets to 0 when the cameras start (the SDK's device timestamps
  count from camera start) and runs ``drift_ppm`` fast (default: the scene's seeded clock of
  the device, within +-50 ppm): ``device_s = (1 + drift_ppm * 1e-6) * (t - t_start)``; it is
  registered with :meth:`Scene.register_clock <devices.sim.scene.Scene.register_clock>` at
  every start (``offset_s`` then changes). Frames are exposed at exact multiples of the frame
  period of the *device* clock, the first ``startup_s`` after start; the timestamps are at
  mid-exposure, depth ``depth_delay_off_color_usec`` after colour, a subordinate
  ``subordinate_delay_off_master_usec`` after its (virtual) master. A capture is delivered
  ``latency_ms`` after the colour exposure's middle, or when rendering is done if later; its
  host timestamps are ``time.perf_counter_ns()`` then (:func:`devices.timebase.perf_counter_ns`),
  as pyk4a's ``*_system_timestamp_nsec``. Rendering runs on a worker thread between the
  frame's readiness and its delivery.
- **Delivery.** Captures wait in a queue of ``capture_queue`` (default 4); when the reader is
  slower, the oldest is dropped, as the SDK does. A frame that rendering reaches late is
  delivered late (its host timestamp says so); one it would reach more than four frame
  periods late is skipped: both losses show as gaps in the device timestamps, which the
  driver turns into sequence-number gaps (drops). ``drop_prob`` loses frames at random.
- **Stall.** ``stall_after_s=S`` makes the camera stop delivering ``S`` scene seconds after its
  first start, for ``stall_for_s`` seconds (default: for good). Restarting the cameras does not
  end a stall.
- **Sync jacks.** ``sync_in`` and ``sync_out`` say whether a cable is plugged in; like the SDK,
  subordinate mode needs ``sync_in`` and master mode ``sync_out``.

The scene comes from the session (``sim``); without one the emulator makes its own
``Scene(seed=seed)``. Frames are timed on a thread named ``emulator-azure-kinect-<device>``
and rendered on one worker thread, ``render-<device>`` (open3d casts on that thread alone:
the least CPU per ray). It costs about 20 to 30 ms of CPU
per capture (depth, colour and MJPEG; ``benchmarks/bench_camera.py``), so 30 fps takes most
of a core; ``fps: 15`` halves it. Starting the first camera of a process takes a second or
two (open3d, and the per-camera rays and background, which later emulators reuse).
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import math
import threading
from collections import deque
from collections.abc import Mapping
from enum import IntEnum
from types import SimpleNamespace
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from devices import timebase
from devices.errors import TransportURLError
from devices.sim.clocks import DeviceClock, device_seed
from devices.sim.render import LABELS, CameraModel, Renderer, RenderResult

log = logging.getLogger(__name__)

__all__ = [
    "COLOR_RESOLUTIONS",
    "DEPTH_MODES",
    "FIXTURE_CALIBRATION_JSON",
    "EmulatedCapture",
    "KinectEmulator",
    "KinectEmulatorOptions",
    "camera_models",
    "depth_noise_sigma_mm",
    "mode_intrinsics",
]

PLUGIN = "azure-kinect"

# -- the calibration of a real camera ---------------------------------------------------------

#: Raw calibration JSON (``k4a_device_get_raw_calibration``) of the Azure Kinect that recorded
#: ``../shared/fixtures/azure-kinect/recording.mkv`` (pyk4a's test asset, MIT licence), read
#: from that file's ``calibration.json`` attachment and kept verbatim.
_FIXTURE_CALIBRATION_JSON = (
    '{"CalibrationInformation":{"Cameras":[{"Intrinsics":{"ModelParameterCount":14,"ModelPara'
    'meters":[0.5129697918891907,0.5169235467910767,0.4927808940410614,0.49290284514427185,0.'
    '5479397773742676,-0.020971370860934258,-0.002652231603860855,0.8896790742874146,0.086130'
    '20926713943,-0.013910384848713875,0,0,-7.210415787994862e-05,2.0557534298859537e-05],"Mo'
    'delType":"CALIBRATION_LensDistortionModelBrownConrady"},"Location":"CALIBRATION_CameraLo'
    'cationD0","Purpose":"CALIBRATION_CameraPurposeDepth","MetricRadius":1.739999771118164,"R'
    't":{"Rotation":[1,0,0,0,1,0,0,0,1],"Translation":[0,0,0]},"SensorHeight":1024,"SensorWid'
    'th":1024,"Shutter":"CALIBRATION_ShutterTypeUndefined","ThermalAdjustmentParams":{"Params'
    '":[0,0,0,0,0,0,0,0,0,0,0,0]}},{"Intrinsics":{"ModelParameterCount":14,"ModelParameters":'
    '[0.4998471438884735,0.5066176056861877,0.4779651165008545,0.6374239325523376,0.330121308'
    '56513977,-2.489396572113037,1.453670859336853,0.20891207456588745,-2.302915096282959,1.3'
    '751275539398193,0,0,-0.00012944525224156678,-0.00016178244550246745],"ModelType":"CALIBR'
    'ATION_LensDistortionModelBrownConrady"},"Location":"CALIBRATION_CameraLocationPV0","Purp'
    'ose":"CALIBRATION_CameraPurposePhotoVideo","MetricRadius":0,"Rt":{"Rotation":[0.99999922'
    '51396179,0.001181757659651339,-0.0004481404321268201,-0.0011387512786313891,0.9962806105'
    '613708,0.0861603245139122,0.0005482942215166986,-0.08615975081920624,0.9962812066078186]'
    ',"Translation":[-0.032083429396152496,-0.0022053730208426714,0.003883692668750882]},"Sen'
    'sorHeight":3072,"SensorWidth":4096,"Shutter":"CALIBRATION_ShutterTypeUndefined","Thermal'
    'AdjustmentParams":{"Params":[0,0,0,0,0,0,0,0,0,0,0,0]}}],"InertialSensors":[{"BiasTemper'
    'atureModel":[-0.0003884024918079376,0,0,0,0.006633328273892403,0,0,0,0.00117376015987247'
    '23,0,0,0],"BiasUncertainty":[9.999999747378752e-05,9.999999747378752e-05,9.9999997473787'
    '52e-05],"Id":"CALIBRATION_InertialSensorId_LSM6DSM","MixingMatrixTemperatureModel":[0.99'
    '51960444450378,0,0,0,0.001970290904864669,0,0,0,-0.00029000110225751996,0,0,0,0.00195105'
    '88608682156,0,0,0,1.00501549243927,0,0,0,0.0030893723014742136,0,0,0,-0.0002892469055950'
    '6416,0,0,0,0.003111711237579584,0,0,0,0.9977967143058777,0,0,0],"ModelTypeMask":16,"Nois'
    'e":[0.0009500000160187483,0.0009500000160187483,0.0009500000160187483,0,0,0],"Rt":{"Rota'
    'tion":[0.0018387800082564354,0.11238107085227966,-0.993663489818573,-0.9999949336051941,'
    '-0.002381625585258007,-0.0021198526956140995,-0.0026047658175230026,0.9936623573303223,0'
    '.11237611621618271],"Translation":[0,0,0]},"SecondOrderScaling":[0,0,0,0,0,0,0,0,0],"Sen'
    'sorType":"CALIBRATION_InertialSensorType_Gyro","TemperatureBounds":[5,60],"TemperatureC"'
    ':0},{"BiasTemperatureModel":[0.1411108672618866,0,0,0,0.005367336329072714,0,0,0,-0.4293'
    '3177947998047,0,0,0],"BiasUncertainty":[0.009999999776482582,0.009999999776482582,0.0099'
    '99999776482582],"Id":"CALIBRATION_InertialSensorId_LSM6DSM","MixingMatrixTemperatureMode'
    'l":[0.9994674921035767,0,0,0,3.0261040592449717e-05,0,0,0,-0.00310571794398129,0,0,0,3.0'
    '57485810131766e-05,0,0,0,0.9891996383666992,0,0,0,0.0005429426091723144,0,0,0,-0.0031195'
    '83008810878,0,0,0,0.0005397688946686685,0,0,0,0.995025634765625,0,0,0],"ModelTypeMask":5'
    '6,"Noise":[0.010700000450015068,0.010700000450015068,0.010700000450015068,0,0,0],"Rt":{"'
    'Rotation":[0.0019369830843061209,0.1084766760468483,-0.994097113609314,-0.99999403953552'
    '25,-0.0026388836558908224,-0.002236430300399661,-0.002865907270461321,0.994095504283905,'
    '0.10847091674804688],"Translation":[-0.0509832426905632,0.0034723200369626284,0.00132778'
    '13559398055]},"SecondOrderScaling":[0,0,0,0,0,0,0,0,0],"SensorType":"CALIBRATION_Inertia'
    'lSensorType_Accelerometer","TemperatureBounds":[5,60],"TemperatureC":0}],"Metadata":{"Se'
    'rialId":"001514394512","FactoryCalDate":"11/9/2019 10:32:12 AM GMT","Version":{"Major":1'
    ',"Minor":2},"DeviceName":"AzureKinect-PV","Notes":"PV0_max_radius_invalid"}}}'
)
FIXTURE_CALIBRATION_JSON: str = _FIXTURE_CALIBRATION_JSON

#: depth mode -> (width, height, crop x, crop y on the 1024x1024 sensor, binning,
#: operating range min mm, max mm); PASSIVE_IR has IR only.
DEPTH_MODES: dict[str, tuple[int, int, int, int, int, float, float]] = {
    "NFOV_2X2BINNED": (320, 288, 192, 180, 2, 500.0, 5460.0),
    "NFOV_UNBINNED": (640, 576, 192, 180, 1, 500.0, 3860.0),
    "WFOV_2X2BINNED": (512, 512, 0, 0, 2, 250.0, 2880.0),
    "WFOV_UNBINNED": (1024, 1024, 0, 0, 1, 250.0, 2210.0),
    "PASSIVE_IR": (1024, 1024, 0, 0, 1, 0.0, 0.0),
}
#: colour resolution -> (width, height); 16:9 modes crop the 4096x3072 sensor to 4096x2304.
COLOR_RESOLUTIONS: dict[str, tuple[int, int]] = {
    "720P": (1280, 720), "1080P": (1920, 1080), "1440P": (2560, 1440), "1536P": (2048, 1536),
    "2160P": (3840, 2160), "3072P": (4096, 3072),
}
#: depth exposure (mid-exposure timestamps; the capture is ready half an exposure later), us
_EXPOSURE_US = {"WFOV_UNBINNED": 20300}
_DEFAULT_EXPOSURE_US = 12800
#: a frame whose rendering would start more than this many frame periods late is skipped
#: (a host that busy loses frames); a shorter hiccup delays delivery instead
_MAX_BEHIND_FRAMES = 4


def _camera_entry(raw: Mapping[str, Any], purpose: str) -> Mapping[str, Any]:
    for cam in raw["CalibrationInformation"]["Cameras"]:
        if cam["Purpose"] == purpose:
            return cam  # type: ignore[no-any-return]
    raise KeyError(f"no camera with purpose {purpose} in the calibration JSON")


def mode_intrinsics(raw: Mapping[str, Any], camera: str, mode: str) \
        -> tuple[int, int, float, float, float, float, tuple[float, ...]]:
    """Intrinsics of one camera in one mode, from the raw calibration JSON, as the SDK does.

    The JSON holds sensor-normalised parameters ``cx, cy, fx, fy, k1..k6, codx, cody, p2, p1``
    of the full sensor (1024x1024 depth, 4096x3072 colour). A mode crops the sensor (NFOV at
    (192, 180), 16:9 colour to the middle 4096x2304), bins or scales it, and moves the origin
    to pixel centres.

    Parameters
    ----------
    raw
        The parsed calibration JSON.
    camera
        ``depth`` or ``color``.
    mode
        A key of :data:`DEPTH_MODES` or :data:`COLOR_RESOLUTIONS`.

    Returns
    -------
    width, height, fx, fy, cx, cy, distortion
        Pixels; the distortion in OpenCV order ``k1, k2, p1, p2, k3, k4, k5, k6``.
    """
    purpose = "CALIBRATION_CameraPurposeDepth" if camera == "depth" else \
        "CALIBRATION_CameraPurposePhotoVideo"
    cam = _camera_entry(raw, purpose)
    p = [float(v) for v in cam["Intrinsics"]["ModelParameters"]]
    sw, sh = float(cam["SensorWidth"]), float(cam["SensorHeight"])
    cxc, cyc, fx, fy = p[0] * sw, p[1] * sh, p[2] * sw, p[3] * sh  # corner origin
    if camera == "depth":
        w, h, crop_x, crop_y, binning, _lo, _hi = DEPTH_MODES[mode]
        ox, oy = float(crop_x), float(crop_y)
        scale = 1.0 / binning
    else:
        w, h = COLOR_RESOLUTIONS[mode]
        crop_h = sw * h / w
        ox, oy = 0.0, (sh - crop_h) / 2
        scale = w / sw
    cxc, cyc = (cxc - ox) * scale, (cyc - oy) * scale
    fx, fy = fx * scale, fy * scale
    k1, k2, k3, k4, k5, k6, _codx, _cody, p2, p1 = p[4:14]
    return w, h, fx, fy, cxc - 0.5, cyc - 0.5, (k1, k2, p1, p2, k3, k4, k5, k6)


def depth_to_color_extrinsics(raw: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(R, t_mm) taking depth-camera points to the colour camera: ``p_c = R p_d + t``."""
    cam = _camera_entry(raw, "CALIBRATION_CameraPurposePhotoVideo")
    r = np.asarray(cam["Rt"]["Rotation"], dtype=float).reshape(3, 3)
    t = np.asarray(cam["Rt"]["Translation"], dtype=float) * 1000.0
    return r, t


def camera_models(raw: Mapping[str, Any], depth_mode: str, color_resolution: str) \
        -> tuple[CameraModel | None, CameraModel | None]:
    """Renderer cameras (depth, colour) of a configuration; None for a camera that is off."""
    depth = color = None
    if depth_mode != "OFF":
        w, h, fx, fy, cx, cy, d = mode_intrinsics(raw, "depth", depth_mode)
        depth = CameraModel(w, h, fx, fy, cx, cy, d)
    if color_resolution != "OFF":
        w, h, fx, fy, cx, cy, d = mode_intrinsics(raw, "color", color_resolution)
        r, t = depth_to_color_extrinsics(raw)
        color = CameraModel(w, h, fx, fy, cx, cy, d, tuple(float(v) for v in r.reshape(-1)),
                            (float(t[0]), float(t[1]), float(t[2])))
    return depth, color


def depth_noise_sigma_mm(z_mm: np.ndarray | float, cos_incidence: np.ndarray | float,
                         scale: float = 1.0) -> np.ndarray:
    """Standard deviation (mm) of the emulated depth noise.

    ``sigma = scale * (0.5 + 1.0 * z_m**2) / sqrt(max(cos, 0.25))``, ``z_m`` in metres (see
    the module docstring).
    """
    z_m = np.asarray(z_mm, dtype=np.float32) * np.float32(1e-3)
    c = np.maximum(np.asarray(cos_incidence, dtype=np.float32), np.float32(0.25))
    return (np.float32(scale) * (np.float32(0.5) + z_m * z_m) / np.sqrt(c)).astype(np.float32)


def _invalid(z: np.ndarray, cos: np.ndarray, lo: float, hi: float, cos_min: float,
             edge_mm: float) -> np.ndarray:
    """Pixels a depth camera reports as 0: no hit, out of range, grazing, or at an edge."""
    inv = (z <= 0) | (z < lo) | (z > hi) | (cos < cos_min)
    dv = np.abs(np.diff(z, axis=0)) > edge_mm
    dh = np.abs(np.diff(z, axis=1)) > edge_mm
    inv[1:] |= dv
    inv[:-1] |= dv
    inv[:, 1:] |= dh
    inv[:, :-1] |= dh
    return inv


# -- pyk4a's names ------------------------------------------------------------------------------

class FPS(IntEnum):
    """``pyk4a.FPS``."""

    FPS_5 = 0
    FPS_15 = 1
    FPS_30 = 2


class ImageFormat(IntEnum):
    """``pyk4a.ImageFormat``."""

    COLOR_MJPG = 0
    COLOR_NV12 = 1
    COLOR_YUY2 = 2
    COLOR_BGRA32 = 3
    DEPTH16 = 4
    IR16 = 5
    CUSTOM8 = 6
    CUSTOM16 = 7
    CUSTOM = 8


class DepthMode(IntEnum):
    """``pyk4a.DepthMode``."""

    OFF = 0
    NFOV_2X2BINNED = 1
    NFOV_UNBINNED = 2
    WFOV_2X2BINNED = 3
    WFOV_UNBINNED = 4
    PASSIVE_IR = 5


class ColorResolution(IntEnum):
    """``pyk4a.ColorResolution``."""

    OFF = 0
    RES_720P = 1
    RES_1080P = 2
    RES_1440P = 3
    RES_1536P = 4
    RES_2160P = 5
    RES_3072P = 6


class WiredSyncMode(IntEnum):
    """``pyk4a.WiredSyncMode``."""

    STANDALONE = 0
    MASTER = 1
    SUBORDINATE = 2


class CalibrationType(IntEnum):
    """``pyk4a.CalibrationType``."""

    UNKNOWN = -1
    DEPTH = 0
    COLOR = 1
    GYRO = 2
    ACCEL = 3
    NUM = 4


class K4AException(Exception):  # noqa: N818 - pyk4a's name
    """``pyk4a.K4AException``."""


class K4ATimeoutException(K4AException):
    """``pyk4a.K4ATimeoutException``."""


_FPS_HZ = {FPS.FPS_5: 5, FPS.FPS_15: 15, FPS.FPS_30: 30}


class Config:
    """``pyk4a.Config``: the camera configuration (same arguments and defaults)."""

    def __init__(
        self,
        color_resolution: ColorResolution = ColorResolution.RES_720P,
        color_format: ImageFormat = ImageFormat.COLOR_BGRA32,
        depth_mode: DepthMode = DepthMode.NFOV_UNBINNED,
        camera_fps: FPS = FPS.FPS_30,
        synchronized_images_only: bool = True,
        depth_delay_off_color_usec: int = 0,
        wired_sync_mode: WiredSyncMode = WiredSyncMode.STANDALONE,
        subordinate_delay_off_master_usec: int = 0,
        disable_streaming_indicator: bool = False,
    ) -> None:
        self.color_resolution = ColorResolution(color_resolution)
        self.color_format = ImageFormat(color_format)
        self.depth_mode = DepthMode(depth_mode)
        self.camera_fps = FPS(camera_fps)
        self.synchronized_images_only = synchronized_images_only
        self.depth_delay_off_color_usec = int(depth_delay_off_color_usec)
        self.wired_sync_mode = WiredSyncMode(wired_sync_mode)
        self.subordinate_delay_off_master_usec = int(subordinate_delay_off_master_usec)
        self.disable_streaming_indicator = disable_streaming_indicator


# -- options ------------------------------------------------------------------------------------

class KinectEmulatorOptions(BaseModel):
    """Options of ``sim://azure-kinect`` (URL query parameters)."""

    model_config = ConfigDict(extra="forbid")

    #: Seed of the noise, the drops and the private scene.
    seed: int = 0
    #: Device clock rate error, ppm (None: the scene's seeded clock of this device). Real
    #: cameras: tens of ppm; large values are accepted for tests.
    drift_ppm: float | None = Field(None, ge=-1e5, le=1e5)
    #: Time from camera start to the first frame's mid-exposure, s.
    startup_s: float = Field(0.15, ge=0, le=10)
    #: Mid-exposure of the colour image to delivery, at least, ms.
    latency_ms: float = Field(35.0, ge=0, le=1000)
    #: Scale of the depth noise (0: exact depth).
    noise: float = Field(1.0, ge=0, le=20)
    #: Incidence beyond which depth is invalid, degrees.
    grazing_deg: float = Field(80.0, gt=0, le=90)
    #: Depth step to a neighbour that invalidates a pixel, mm.
    edge_mm: float = Field(20.0, gt=0)
    #: Colour sensor noise, grey levels (0: none).
    color_noise: int = Field(3, ge=0, le=50)
    #: MJPEG quality, 1-100.
    jpeg_quality: int = Field(90, ge=1, le=100)
    #: Cast the hand in the colour image at one ray per N x N pixels (2: a quarter of the
    #: rays, hand edges in 2-pixel steps; 1: every pixel).
    color_hand_step: int = Field(2, ge=1, le=8)
    #: Captures the SDK queue holds before dropping the oldest.
    capture_queue: int = Field(4, ge=1, le=64)
    #: Probability that a frame is lost on the way.
    drop_prob: float = Field(0.0, ge=0, le=1)
    #: Stop delivering this many scene seconds after the first start (None: never).
    stall_after_s: float | None = Field(None, ge=0)
    #: How long a stall lasts, s (None: for good).
    stall_for_s: float | None = Field(None, gt=0)
    #: Whether cables are plugged into the Sync In and Sync Out jacks.
    sync_in: bool = False
    sync_out: bool = False
    #: How many emulated cameras are attached (device ids 0..n-1; serials differ by index).
    cameras: int = Field(1, ge=0, le=8)
    #: Serial number of device 0 (the calibration's own by default).
    serial: str = "001514394512"


# -- captures -----------------------------------------------------------------------------------

class EmulatedCapture:
    """A capture with pyk4a's attributes (``color``, ``depth``, ``ir``, their timestamps).

    As in pyk4a, the IR image is made when it is first read. Attributes beyond pyk4a's
    (``scene_time_s``, ``depth_scene_time_s``, ``rendered_bgr``/``rendered_rgb``,
    ``frame_index``) are the emulator's truth, for tests.
    """

    def __init__(self, frame_index: int, scene_time_s: float, depth_scene_time_s: float) \
            -> None:
        self.frame_index = frame_index
        self.scene_time_s = scene_time_s
        self.depth_scene_time_s = depth_scene_time_s
        self.color: np.ndarray | None = None
        self.depth: np.ndarray | None = None
        self.rendered_bgr: np.ndarray | None = None
        self.color_timestamp_usec = 0
        self.depth_timestamp_usec = 0
        self.ir_timestamp_usec = 0
        self.color_system_timestamp_nsec = 0
        self.depth_system_timestamp_nsec = 0
        self.ir_system_timestamp_nsec = 0
        self._ir: np.ndarray | None = None
        self._ir_factory: Any = None

    @property
    def rendered_rgb(self) -> np.ndarray | None:
        """The colour image as rendered (before MJPEG), R, G, B."""
        return None if self.rendered_bgr is None else self.rendered_bgr[..., ::-1]

    @property
    def has_ir(self) -> bool:
        """Whether the capture carries an IR image (without making it)."""
        return self._ir is not None or self._ir_factory is not None

    @property
    def ir(self) -> np.ndarray | None:
        """The IR image (uint16), made on first access."""
        if self._ir is None and self._ir_factory is not None:
            self._ir = self._ir_factory()
            self._ir_factory = None
        return self._ir


class EmulatedCalibration:
    """``pyk4a.Calibration`` of the configured modes: camera matrices and distortion."""

    def __init__(self, raw: Mapping[str, Any], depth_mode: str, color_resolution: str) -> None:
        self._raw = raw
        self._modes = {CalibrationType.DEPTH: ("depth", depth_mode),
                       CalibrationType.COLOR: ("color", color_resolution)}

    def _intrinsics(self, camera: Any) -> tuple[int, int, float, float, float, float,
                                                tuple[float, ...]]:
        kind, mode = self._modes[CalibrationType(int(camera))]
        if mode == "OFF":
            raise K4AException(f"the {kind} camera is off in this configuration")
        return mode_intrinsics(self._raw, kind, mode)

    def get_camera_matrix(self, camera: Any) -> np.ndarray:
        """The 3x3 camera matrix of the DEPTH or COLOR camera."""
        _w, _h, fx, fy, cx, cy, _d = self._intrinsics(camera)
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])

    def get_distortion_coefficients(self, camera: Any) -> np.ndarray:
        """``k1, k2, p1, p2, k3, k4, k5, k6`` (OpenCV order) of the DEPTH or COLOR camera."""
        return np.array(self._intrinsics(camera)[6])


# -- the emulated camera ---------------------------------------------------------------------

def _mode_name(enum_value: Any, prefix: str = "") -> str:
    name = enum_value.name if hasattr(enum_value, "name") else str(enum_value)
    return name[len(prefix):] if prefix and name.startswith(prefix) else name


class _Run:
    """One start-to-stop of the emulated cameras: the frame thread and its queue."""

    def __init__(self, emu: KinectEmulator, config: Config, device_id: int) -> None:
        self.emu = emu
        self.config = config
        self.device_id = device_id
        self.fps = _FPS_HZ[config.camera_fps]
        self.period_us = 1e6 / self.fps
        self.depth_mode = _mode_name(config.depth_mode)
        self.color_res = _mode_name(config.color_resolution, "RES_")
        self.queue: deque[EmulatedCapture] = deque(maxlen=emu.options.capture_queue)
        self.lock = threading.Lock()
        self.ready = timebase.Signal(f"captures of {emu.device}")
        self.stopping = timebase.Flag(f"{emu.device} cameras stopping")
        self.dropped_by_queue = 0
        self.skipped = 0
        self.delivered = 0
        #: how late (s) each frame's rendering started, the last few thousand
        self.late_s: deque[float] = deque(maxlen=4096)
        sc = emu.scene
        self.t_on = sc.now()
        d = emu.drift_ppm
        self.clock = DeviceClock(offset_s=-(1.0 + d * 1e-6) * self.t_on, drift_ppm=d)
        sc.register_clock(emu.device, self.clock, None, fps=float(self.fps),
                          latency_ms=emu.options.latency_ms, clock_resets_at_start=True,
                          emulator="azure-kinect")
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        self.thread = timebase.start_thread(self._loop, f"emulator-azure-kinect-{self.emu.device}")

    def stop(self) -> None:
        self.stopping.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            timebase.join(self.thread, 5)

    def get(self, timeout_s: float | None) -> EmulatedCapture | None:
        if not self.queue:
            self.ready.wait_for(lambda: bool(self.queue) or self.stopping.is_set(), timeout_s)
        with self.lock:
            return self.queue.popleft() if self.queue else None

    # -- frame loop ------------------------------------------------------------------------

    def _sleep_until_scene(self, t_s: float) -> bool:
        """Sleep until scene time ``t_s``; False when stopping."""
        clock = self.emu.scene.clock
        left = (clock.to_monotonic_ns(t_s) - timebase.now_ns()) / 1e9
        if left > 0:
            return not self.stopping.wait(left)
        return not self.stopping.is_set()

    def _loop(self) -> None:
        try:
            self._frames()
        except Exception:  # a bug: the camera goes silent and the driver reports the stall
            log.exception("emulator azure-kinect (%s) failed", self.emu.device)

    def _frames(self) -> None:
        emu, cfg, opt = self.emu, self.config, self.emu.options
        sc = emu.scene
        depth_delay = cfg.depth_delay_off_color_usec
        sub = (cfg.subordinate_delay_off_master_usec
               if cfg.wired_sync_mode == WiredSyncMode.SUBORDINATE else 0)
        first_us = opt.startup_s * 1e6 + sub + max(0, -depth_delay)
        exposure_s = _EXPOSURE_US.get(self.depth_mode, _DEFAULT_EXPOSURE_US) / 1e6
        rng = np.random.default_rng(device_seed(opt.seed, f"{emu.device}-run-{emu.runs}"))
        k = 0
        while not self.stopping.is_set():
            ts_us = round(first_us + k * self.period_us)
            t_color = float(self.clock.scene_time(ts_us / 1e6))
            t_depth = float(self.clock.scene_time((ts_us + depth_delay) / 1e6))
            t_ready = max(t_color, t_depth) + exposure_s / 2
            if not self._sleep_until_scene(t_ready):
                return
            behind = sc.now() - t_ready
            self.late_s.append(behind)
            if behind > _MAX_BEHIND_FRAMES / self.fps:  # far behind: skip to the newest frame
                n = int(behind * self.fps)
                self.skipped += n
                log.debug("emulator azure-kinect (%s): %.0f ms behind, %d frames skipped",
                          emu.device, behind * 1000, n)
                k += n
                continue
            if emu.stalled(t_color) or (opt.drop_prob and rng.random() < opt.drop_prob):
                k += 1
                continue
            # render on the emulator's worker while the clock moves on to the delivery time
            # (the scene before now is final); delivery waits for the render when it is late
            job = emu.render_pool.submit(emu.render_capture, cfg, k, ts_us, ts_us + depth_delay,
                                         t_color, t_depth)
            if not self._sleep_until_scene(t_color + opt.latency_ms / 1000.0):
                job.cancel()
                return
            cap = job.result()
            host_ns = timebase.perf_counter_ns()
            cap.color_system_timestamp_nsec = host_ns if cap.color is not None else 0
            cap.depth_system_timestamp_nsec = host_ns if cap.depth is not None else 0
            cap.ir_system_timestamp_nsec = host_ns if cap.has_ir else 0
            with self.lock:
                if len(self.queue) == self.queue.maxlen:
                    self.dropped_by_queue += 1
                self.queue.append(cap)
                self.delivered += 1
            self.ready.notify()
            k += 1


class KinectEmulator:
    """The emulated Azure Kinect(s) behind ``sim://azure-kinect``.

    Parameters
    ----------
    options
        The URL query (:class:`KinectEmulatorOptions`), validated.
    sim
        The session's scene; a private ``Scene(seed=seed)`` when None.
    device
        The rig's device name (the scene's clock registry, the thread's name).

    Raises
    ------
    TransportURLError
        For an unknown option or a bad value, listing the accepted options.
    """

    plugin = PLUGIN

    def __init__(self, options: Mapping[str, Any] | KinectEmulatorOptions | None = None, *,
                 sim: Any = None, device: str = PLUGIN) -> None:
        if isinstance(options, KinectEmulatorOptions):
            self.options = options
        else:
            self.options = self.parse_options(options or {})
        if sim is None:
            from devices.sim.scene import Scene

            sim = Scene(seed=self.options.seed, devices=[device])
        self.scene = sim
        self.device = device
        self.raw_calibration = json.loads(FIXTURE_CALIBRATION_JSON)
        opt = self.options
        self.drift_ppm = (float(opt.drift_ppm) if opt.drift_ppm is not None
                          else float(sim.default_clock(device).drift_ppm))
        self.runs = 0
        self.first_start_s: float | None = None
        self._renderer: Renderer | None = None
        self._lock = threading.Lock()
        self._noise: dict[tuple[int, int], np.ndarray] = {}
        self._texture: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._bases: dict[CameraModel, np.ndarray] = {}
        self._static: dict[CameraModel, tuple[np.ndarray, np.ndarray]] = {}
        self.open_ids: set[int] = set()
        self.last_run: _Run | None = None
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None

    @property
    def render_pool(self) -> concurrent.futures.ThreadPoolExecutor:
        """The worker that renders captures (one: the renderer is not shared by threads;
        open3d and OpenCV release the GIL, so it runs beside the rest of the process)."""
        with self._lock:
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(
                    1, thread_name_prefix=f"render-{self.device}")
            return self._pool

    @classmethod
    def parse_options(cls, options: Mapping[str, Any]) -> KinectEmulatorOptions:
        """Validate URL options, refusing unknown ones with the list of accepted ones."""
        clean = {k: (None if v in ("", "none", "None") else v) for k, v in options.items()}
        try:
            return KinectEmulatorOptions.model_validate(clean)
        except ValidationError as err:
            first = err.errors()[0]
            key = ".".join(str(p) for p in first["loc"])
            accepted = ", ".join(sorted(KinectEmulatorOptions.model_fields))
            raise TransportURLError(
                f"sim://{PLUGIN}: option '{key}': {first['msg']} "
                f"(found {first.get('input')!r}); accepted options: {accepted}"
            ) from err

    # -- the pyk4a facade ------------------------------------------------------------------

    def pyk4a(self) -> Any:
        """An object with the ``pyk4a`` names the driver uses, bound to this emulator."""
        emu = self

        class PyK4A(_EmulatedPyK4A):
            def __init__(self, config: Config | None = None, device_id: int = 0,
                         thread_safe: bool = True) -> None:
                super().__init__(emu, config, device_id, thread_safe)

        return SimpleNamespace(
            __name__="pyk4a (touchrig emulator)", __version__="1.5.0+touchrig-emulator",
            Config=Config, PyK4A=PyK4A, FPS=FPS, ImageFormat=ImageFormat, DepthMode=DepthMode,
            ColorResolution=ColorResolution, WiredSyncMode=WiredSyncMode,
            CalibrationType=CalibrationType, K4AException=K4AException,
            K4ATimeoutException=K4ATimeoutException,
            connected_device_count=lambda: emu.options.cameras,
        )

    def serial(self, device_id: int) -> str:
        """Serial number of emulated camera ``device_id``."""
        base = self.options.serial
        if device_id == 0:
            return base
        digits = "".join(c for c in base if c.isdigit()) or "0"
        return str(int(digits) + device_id).zfill(len(base))

    def stalled(self, t_s: float) -> bool:
        """Whether the camera delivers nothing at scene time ``t_s``."""
        after = self.options.stall_after_s
        if after is None or self.first_start_s is None:
            return False
        start = self.first_start_s + after
        end = math.inf if self.options.stall_for_s is None else start + self.options.stall_for_s
        return start <= t_s < end

    # -- rendering ---------------------------------------------------------------------------

    @property
    def renderer(self) -> Renderer:
        """The scene's renderer (built on first use: open3d and the static meshes)."""
        with self._lock:
            if self._renderer is None:
                self._renderer = Renderer(self.scene, threads=1)
            return self._renderer

    def cameras(self, config: Config) -> tuple[CameraModel | None, CameraModel | None]:
        """Renderer cameras (depth, colour) of a configuration."""
        dm = _mode_name(config.depth_mode)
        cr = _mode_name(config.color_resolution, "RES_")
        return camera_models(self.raw_calibration, dm, cr)

    def prepare(self, config: Config) -> None:
        """Cast the static background of each camera and render one frame of each, so that
        the first capture is not late (open3d, OpenCV and the caches warm up: about a
        second the first time)."""
        cams = [c for c in self.cameras(config) if c is not None]
        if all(c in self._static for c in cams):
            return
        for cam in cams:
            self._static_depth(cam, config)
        t = float(self.scene.now())
        self.render_capture(config, 0, 0, 0, t, t).ir  # noqa: B018 - warms the IR path too

    def _static_depth(self, cam: CameraModel, config: Config) -> tuple[np.ndarray, np.ndarray]:
        """(invalid mask, noise sigma) of the static background (cached)."""
        st = self._static.get(cam)
        if st is None:
            bg = self.renderer.background(cam)
            assert bg.z_mm is not None and bg.cos_incidence is not None
            lo, hi = self._range(config)
            inv = _invalid(bg.z_mm, bg.cos_incidence, lo, hi, self._cos_min, self.options.edge_mm)
            sigma = depth_noise_sigma_mm(bg.z_mm, bg.cos_incidence, self.options.noise)
            st = (inv, sigma)
            self._static[cam] = st
        return st

    @property
    def _cos_min(self) -> float:
        return math.cos(math.radians(self.options.grazing_deg))

    def _range(self, config: Config) -> tuple[float, float]:
        dm = _mode_name(config.depth_mode)
        _w, _h, _ox, _oy, _b, lo, hi = DEPTH_MODES.get(dm, DEPTH_MODES["NFOV_UNBINNED"])
        return lo, hi

    def _noise_view(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        """A (H, W) standard-normal float32 view into a larger bank, moved every frame."""
        bank = self._noise.get(shape)
        if bank is None:
            g = np.random.default_rng(device_seed(self.options.seed, f"{self.device}-noise"))
            bank = g.standard_normal((shape[0] + 64, shape[1] + 64), dtype=np.float32)
            self._noise[shape] = bank
        dy, dx = (int(v) for v in rng.integers(0, 64, 2))
        return bank[dy:dy + shape[0], dx:dx + shape[1]]

    def _colour_noise(self, shape: tuple[int, int], rng: np.random.Generator) \
            -> tuple[np.ndarray, np.ndarray] | None:
        """(add, subtract) uint8 views of a tiled sensor-noise pattern, moved every frame."""
        amp = self.options.color_noise
        if amp <= 0:
            return None
        tex = self._texture.get(shape)
        if tex is None:
            g = np.random.default_rng(device_seed(self.options.seed, f"{self.device}-tex"))
            n = g.normal(0.0, amp, (shape[0] + 32, shape[1] + 32, 3))
            tex = (np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8))
            self._texture[shape] = tex
        dy, dx = (int(v) for v in rng.integers(0, 32, 2))
        h, w = shape
        return tex[0][dy:dy + h, dx:dx + w], tex[1][dy:dy + h, dx:dx + w]

    def _colour_base(self, cam: CameraModel) -> np.ndarray:
        """The colour camera's background in B, G, R with the sensor pattern (cached): the
        static scene's noise stays put; the hand's moves with the hand (see
        :meth:`render_color`)."""
        import cv2

        base = self._bases.get(cam)
        if base is None:
            bg = self.renderer.background(cam).colour
            assert bg is not None
            base = cv2.cvtColor(bg, cv2.COLOR_RGB2BGR)
            noise = self._colour_noise((cam.height, cam.width), np.random.default_rng(0))
            if noise is not None:
                cv2.add(base, noise[0], dst=base)
                cv2.subtract(base, noise[1], dst=base)
            self._bases[cam] = base
        return base

    def render_color(self, t_s: float, cam: CameraModel, rng: np.random.Generator) \
            -> np.ndarray:
        """The colour image (uint8 B, G, R, with sensor noise) at scene time ``t_s``."""
        import cv2

        res = self.renderer.render_frame(t_s, cam, geometry=False,
                                         hand_step=self.options.color_hand_step, bgr=True,
                                         colour_base=self._colour_base(cam))
        bgr = res.colour
        assert bgr is not None
        noise = self._colour_noise((cam.height, cam.width), rng)
        if noise is not None and res.bbox is not None:
            v0, v1, u0, u1 = res.bbox
            box = bgr[v0:v1, u0:u1]
            cv2.add(box, noise[0][v0:v1, u0:u1], dst=box)
            cv2.subtract(box, noise[1][v0:v1, u0:u1], dst=box)
        return bgr

    def render_depth(self, t_s: float, cam: CameraModel, config: Config,
                     rng: np.random.Generator) -> tuple[np.ndarray, RenderResult]:
        """Emulated depth (uint16 mm, noisy, invalid pixels 0) at scene time ``t_s``, with the
        exact render it was made from."""
        res = self.renderer.render_frame(t_s, cam, colour=False)
        z, cos = res.z_mm, res.cos_incidence
        assert z is not None and cos is not None
        inv_bg, sigma_bg = self._static_depth(cam, config)
        nv = self._noise_view(z.shape, rng)
        noisy = sigma_bg * nv
        noisy += z
        region: tuple[slice, slice] | None = None
        if res.bbox is not None:  # the hand's box: its own noise and invalid pixels
            v0, v1, u0, u1 = res.bbox
            h, w = z.shape
            region = (slice(max(0, v0 - 1), min(h, v1 + 1)), slice(max(0, u0 - 1), min(w, u1 + 1)))
            lo, hi = self._range(config)
            z_r, cos_r = z[region], cos[region]
            inv_r = _invalid(z_r, cos_r, lo, hi, self._cos_min, self.options.edge_mm)
            noisy[region] = z_r + depth_noise_sigma_mm(z_r, cos_r, self.options.noise) * nv[region]
        np.rint(noisy, out=noisy)
        np.clip(noisy, 0, 65535, out=noisy)
        out = noisy.astype(np.uint16)
        if region is None:
            out[inv_bg] = 0
        else:
            keep = out[region].copy()
            out[inv_bg] = 0
            keep[inv_r] = 0
            out[region] = keep
        return out, res

    def render_ir(self, z: np.ndarray | None, cos: np.ndarray | None, label: np.ndarray | None,
                  shape: tuple[int, int], rng: np.random.Generator,
                  passive: bool = False) -> np.ndarray:
        """Emulated IR (uint16 counts): active brightness ~ albedo cos / z^2, or ambient only."""
        if passive or z is None or cos is None or label is None:
            base = np.full(shape, 40.0, dtype=np.float32)
        else:
            albedo = np.zeros(256, dtype=np.float32)
            albedo[LABELS["arm"]] = albedo[LABELS["hand"]] = 0.55
            albedo[LABELS["cushion"]] = 0.3
            with np.errstate(divide="ignore"):
                base = 300.0 * albedo[label] * cos / np.maximum(z * 1e-3, 0.1) ** 2
        noisy = base + 4.0 * self._noise_view(shape, rng)
        return np.clip(np.rint(noisy), 0, 65535).astype(np.uint16)

    def render_capture(self, config: Config, k: int, color_ts_us: int, depth_ts_us: int,
                       t_color: float, t_depth: float) -> EmulatedCapture:
        """Render one capture: frame ``k``, colour at ``t_color``, depth at ``t_depth`` (scene
        seconds), with those device timestamps (µs)."""
        import cv2

        cfg, opt = config, self.options
        rng = np.random.default_rng(device_seed(opt.seed + k, f"{self.device}-{self.runs}"))
        dcam, ccam = self.cameras(cfg)
        cap = EmulatedCapture(frame_index=k, scene_time_s=t_color, depth_scene_time_s=t_depth)
        passive = cfg.depth_mode == DepthMode.PASSIVE_IR
        if dcam is not None:
            shape = (dcam.height, dcam.width)
            ir_rng = np.random.default_rng(device_seed(opt.seed + k, f"{self.device}-ir"))
            if passive:
                cap._ir_factory = lambda: self.render_ir(None, None, None, shape, ir_rng, True)
            else:
                depth, res = self.render_depth(t_depth, dcam, cfg, rng)
                cap.depth = depth
                cap.depth_timestamp_usec = depth_ts_us
                cap._ir_factory = lambda: self.render_ir(res.z_mm, res.cos_incidence,
                                                         res.label, shape, ir_rng)
            cap.ir_timestamp_usec = depth_ts_us
        if ccam is not None:
            bgr = self.render_color(t_color, ccam, rng)
            cap.rendered_bgr = bgr
            if cfg.color_format == ImageFormat.COLOR_BGRA32:
                cap.color = cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)
            else:
                ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, opt.jpeg_quality])
                if not ok:
                    raise RuntimeError("cv2.imencode could not encode the colour image")
                cap.color = np.asarray(buf, dtype=np.uint8).reshape(-1)
            cap.color_timestamp_usec = color_ts_us
        return cap


class _EmulatedPyK4A:
    """``pyk4a.PyK4A`` on the emulator: open, start, get_capture, stop, close."""

    TIMEOUT_WAIT_INFINITE = -1

    def __init__(self, emu: KinectEmulator, config: Config | None, device_id: int,
                 thread_safe: bool) -> None:
        self._emu = emu
        self._config = config if config is not None else Config()
        self._device_id = device_id
        self.thread_safe = thread_safe
        self._opened = False
        self._run: _Run | None = None
        self.is_running = False

    @property
    def opened(self) -> bool:
        return self._opened

    def open(self) -> None:
        if self._opened:
            raise K4AException("Device already opened")
        if not 0 <= self._device_id < self._emu.options.cameras:
            raise K4AException(f"Failed to open device {self._device_id}")
        if self._device_id in self._emu.open_ids:
            raise K4AException(f"Failed to open device {self._device_id}: already in use")
        self._emu.open_ids.add(self._device_id)
        self._opened = True

    def close(self) -> None:
        self._validate_is_opened()
        self._stop_cameras()
        self._emu.open_ids.discard(self._device_id)
        self._opened = False

    def start(self) -> None:
        if not self._opened:
            self.open()
        cfg = self._config
        if cfg.depth_mode == DepthMode.OFF and cfg.color_resolution == ColorResolution.OFF:
            raise K4AException("Failed to start cameras: depth and color are both off")
        jack_in, jack_out = self.sync_jack_status
        if cfg.wired_sync_mode == WiredSyncMode.SUBORDINATE and not jack_in:
            raise K4AException("Failed to start cameras: subordinate mode needs Sync In")
        if cfg.wired_sync_mode == WiredSyncMode.MASTER and not jack_out:
            raise K4AException("Failed to start cameras: master mode needs Sync Out")
        emu = self._emu
        emu.prepare(cfg)
        emu.runs += 1
        run = _Run(emu, cfg, self._device_id)
        if emu.first_start_s is None:
            emu.first_start_s = run.t_on
        self._run = run
        emu.last_run = run
        run.start()
        self.is_running = True

    def stop(self) -> None:
        self._stop_cameras()
        if self._opened:
            self.close()
        self.is_running = False

    def _stop_cameras(self) -> None:
        if self._run is not None:
            self._run.stop()
            self._run = None
        self.is_running = False

    def get_capture(self, timeout: int = TIMEOUT_WAIT_INFINITE) -> EmulatedCapture:
        self._validate_is_opened()
        if self._run is None:
            raise K4AException("Failed to get capture: cameras are not started")
        cap = self._run.get(None if timeout < 0 else timeout / 1000.0)
        if cap is None:
            raise K4ATimeoutException()
        return cap

    @property
    def calibration_raw(self) -> str:
        self._validate_is_opened()
        return FIXTURE_CALIBRATION_JSON

    @property
    def calibration(self) -> EmulatedCalibration:
        self._validate_is_opened()
        cfg = self._config
        return EmulatedCalibration(self._emu.raw_calibration, _mode_name(cfg.depth_mode),
                                   _mode_name(cfg.color_resolution, "RES_"))

    @property
    def serial(self) -> str:
        self._validate_is_opened()
        return self._emu.serial(self._device_id)

    @property
    def sync_jack_status(self) -> tuple[bool, bool]:
        self._validate_is_opened()
        return bool(self._emu.options.sync_in), bool(self._emu.options.sync_out)

    def _validate_is_opened(self) -> None:
        if not self._opened:
            raise K4AException("Device is not opened")
