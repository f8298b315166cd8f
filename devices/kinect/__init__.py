"""Azure Kinect recordings without the Azure Kinect SDK.

- :mod:`devices.kinect.mkv` reads a ``k4arecorder`` MKV (:class:`MkvRecording`; the EBML
  walker is :mod:`devices.kinect.ebml`, the frame types :mod:`devices.kinect.frames`): the
  colour track as the bytes recorded (MJPG, NV12, YUY2), the ``b16g`` depth and IR tracks
  as uint16, the IMU track, the ``calibration.json`` attachment and the ``K4A_*`` tags, with
  device timestamps as the SDK gives them; it checks the file's structure and CRC-32
  elements and reports where a damaged or truncated file breaks instead of failing.
- :mod:`devices.kinect.calibration` is the Brown-Conrady geometry of the calibration JSON in
  numpy: pixel and depth to 3-D point, point to pixel, depth registered to colour and colour to
  depth (the SDK's transformation engine fails on a headless machine; this does not need it).
- :mod:`devices.kinect.recording` is the ``kinect-recording`` device plugin: a recording played
  as the camera of a rig. Its class is ``devices.kinect.recording.KinectRecordingDevice`` (the
  registry's name); the file reader is ``devices.kinect.mkv.MkvRecording``.
"""

from devices.kinect.calibration import CameraIntrinsics, Extrinsics, KinectCalibration
from devices.kinect.frames import (
    Capture,
    ColorFrame,
    DepthFrame,
    ImuSample,
    IrFrame,
    KinectRecordingError,
    ReadReport,
    RecordingInfo,
)
from devices.kinect.mkv import MkvRecording, open_recording

__all__ = [
    "CameraIntrinsics",
    "Capture",
    "ColorFrame",
    "DepthFrame",
    "Extrinsics",
    "ImuSample",
    "IrFrame",
    "KinectCalibration",
    "KinectRecordingError",
    "MkvRecording",
    "ReadReport",
    "RecordingInfo",
    "open_recording",
]
