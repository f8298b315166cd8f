"""What the contact pipeline reads of a session: the camera, its calibration, joint streams.

The camera is found by schema and channel metadata, not by topic: a ``foxglove.RawImage``
stream whose units say ``{"data": "mm"}`` is depth; the colour stream is the same device's
``foxglove.CompressedImage`` (or a ``RawImage`` that is not depth); the calibration is the
device's ``<device>/calibration.json`` attachment with the depth mode and colour resolution
of its ``device/<name>`` metadata record (as :mod:`devices.kinect.live` and ``touchrig
import`` write them).

Frame times are the images' own timestamps (the best estimate of acquisition on session
time); joint streams are placed at them by linear interpolation (none beyond a stream's ends
or across a gap of more than ``max_gap_s``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from devices.sessionfile import CH_DEVICE, CH_FRAME_ID, CH_UNITS, MD_DEVICE_PREFIX, TRUTH_PREFIX

log = logging.getLogger(__name__)

__all__ = ["CameraFrame", "ContactSession", "SessionError"]


class SessionError(ValueError):
    """The session cannot be processed (names the file and what is missing)."""


@dataclass
class CameraFrame:
    """One capture: depth now, colour decoded on demand."""

    index: int
    t_s: float
    time_ns: int
    depth_mm: np.ndarray | None
    _color: Any = field(default=None, repr=False)
    _rgb: np.ndarray | None = field(default=None, repr=False)

    reduce: int = 1

    def rgb(self) -> np.ndarray | None:
        """The colour image, RGB uint8 (decoded once, reduced ``reduce`` times: JPEG decodes
        at half size about four times faster), or None without colour."""
        if self._rgb is None and self._color is not None:
            self._rgb = _decode_color(self._color, self.reduce)
        return self._rgb


def _decode_color(msg: Any, reduce: int = 1) -> np.ndarray | None:
    import cv2

    if hasattr(msg, "format") and not hasattr(msg, "encoding"):  # CompressedImage
        buf = np.frombuffer(msg.data, dtype=np.uint8)
        flag = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2,
                4: cv2.IMREAD_REDUCED_COLOR_4}[reduce]
        bgr = cv2.imdecode(buf, flag)
        return None if bgr is None else np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    enc = str(msg.encoding)
    img = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, -1)
    img = img[::reduce, ::reduce]
    if enc == "bgra8":
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGRA2RGB))
    if enc == "bgr8":
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    if enc == "rgb8":
        return np.asarray(img)
    return None


def _stamp_ns(msg: Any, fallback: int) -> int:
    ts = getattr(msg, "timestamp", None)
    if ts is not None and (ts.seconds or ts.nanos):
        return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)
    return fallback


class ContactSession:
    """A session opened for contact processing (finalized MCAP, read through its index).

    Raises
    ------
    SessionError
        No depth camera, or no calibration for it.
    """

    def __init__(self, path: str | Path) -> None:
        from mcap.reader import make_reader

        self.path = Path(path)
        if not self.path.is_file():
            raise SessionError(f"{self.path}: no such session file")
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        try:
            self._reader = make_reader(self._f)
            summary = self._reader.get_summary()
        except Exception as err:
            self._f.close()
            raise SessionError(f"{self.path}: cannot read the MCAP summary ({err}); run "
                               "`touchrig recover` on an unfinalized file first") from err
        if summary is None:
            self._f.close()
            raise SessionError(f"{self.path}: no summary section; run `touchrig recover` first")
        self.summary = summary
        self.channels = summary.channels
        self.schemas = summary.schemas
        self.counts = dict(summary.statistics.channel_message_counts) if summary.statistics \
            else {}
        self._find_camera()
        self.calibration = self._calibration()

    # -- discovery ---------------------------------------------------------------------------

    def _schema_name(self, ch: Any) -> str:
        s = self.schemas.get(ch.schema_id)
        return str(s.name) if s is not None else ""

    def _find_camera(self) -> None:
        depth = []
        for ch in self.channels.values():
            units = ch.metadata.get(CH_UNITS, "")
            try:
                data_unit = json.loads(units).get("data") if units else None
            except ValueError:
                data_unit = None
            if self._schema_name(ch) == "foxglove.RawImage" and data_unit == "mm":
                depth.append(ch)
        if not depth:
            raise SessionError(f"{self.path}: no depth camera stream (a foxglove.RawImage with "
                               "units {\"data\": \"mm\"}); contact needs a colour + depth camera")
        depth.sort(key=lambda c: -self.counts.get(c.id, 0))
        self.depth_channel = depth[0]
        self.device = self.depth_channel.metadata.get(CH_DEVICE, "")
        color = [ch for ch in self.channels.values()
                 if ch.metadata.get(CH_DEVICE, "") == self.device and ch.id != depth[0].id
                 and (self._schema_name(ch) == "foxglove.CompressedImage"
                      or (self._schema_name(ch) == "foxglove.RawImage"
                          and "mm" not in ch.metadata.get(CH_UNITS, "")))
                 and "color" in (ch.topic + ch.metadata.get(CH_FRAME_ID, ""))]
        self.color_channel = color[0] if color else None
        rate = self.depth_channel.metadata.get("nominal_rate_hz", "")
        self.rate_hz = float(rate) if rate else 30.0

    def _calibration(self) -> Any:
        from devices.kinect.calibration import CalibrationError, KinectCalibration

        name = f"{self.device}/calibration.json"
        raw = None
        for att in self._reader.iter_attachments():
            if att.name == name or (raw is None and att.name.endswith("calibration.json")):
                raw = att.data
        if raw is None:
            raise SessionError(f"{self.path}: no camera calibration (attachment {name}); the "
                               "contact attributes need the recording's own calibration")
        dm, cr = None, None
        for md in self._reader.iter_metadata():
            if md.name == f"{MD_DEVICE_PREFIX}{self.device}":
                settings = json.loads(md.metadata.get("settings", "{}"))
                dm, cr = settings.get("depth_mode"), settings.get("color_resolution")
        if not dm or not cr:
            raise SessionError(f"{self.path}: metadata {MD_DEVICE_PREFIX}{self.device} gives no "
                               "depth_mode / color_resolution for the calibration")
        try:
            return KinectCalibration.from_json(raw, depth_mode=dm, color_resolution=cr,
                                               source=f"{self.path}:{name}")
        except CalibrationError as err:
            raise SessionError(str(err)) from err

    @property
    def n_frames(self) -> int:
        """Depth frames in the file."""
        return int(self.counts.get(self.depth_channel.id, 0))

    def topic_exists(self, topic: str) -> bool:
        """Whether the session has a stream on ``topic``."""
        return any(ch.topic == topic for ch in self.channels.values())

    # -- reading -----------------------------------------------------------------------------

    def frames(self, reduce: int = 1) -> Iterator[CameraFrame]:
        """Depth frames in time order, each with the colour image of the same capture
        (decoded on demand, reduced ``reduce`` times: 1, 2 or 4)."""
        from mcap_protobuf.decoder import DecoderFactory

        topics = [self.depth_channel.topic]
        if self.color_channel is not None:
            topics.append(self.color_channel.topic)
        reader = self._reader
        dec = DecoderFactory()
        decoders: dict[int, Any] = {}
        pending_color: dict[int, Any] = {}
        pending_depth: list[tuple[int, np.ndarray]] = []
        index = 0
        for schema, channel, message in reader.iter_messages(topics=topics):
            d = decoders.get(channel.id)
            if d is None:
                d = dec.decoder_for(channel.message_encoding, schema)
                if d is None:
                    raise SessionError(f"{self.path}: no protobuf decoder for {channel.topic}")
                decoders[channel.id] = d
            msg = d(message.data)
            t_ns = _stamp_ns(msg, message.log_time)
            if channel.id == self.depth_channel.id:
                arr = np.frombuffer(msg.data, dtype="<u2").reshape(msg.height, msg.width)
                pending_depth.append((t_ns, arr))
            else:
                pending_color[t_ns] = msg
            # emit depth frames whose colour has arrived (or that are well behind)
            while pending_depth:
                td, arr = pending_depth[0]
                col = _pop_near(pending_color, td)
                if col is None and self.color_channel is not None and \
                        t_ns - td < 200_000_000:
                    break
                pending_depth.pop(0)
                yield CameraFrame(index, td * 1e-9, td, arr, col, reduce=reduce)
                index += 1
        for td, arr in pending_depth:
            yield CameraFrame(index, td * 1e-9, td, arr, _pop_near(pending_color, td),
                              reduce=reduce)
            index += 1

    def json_stream(self, topic: str) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """(log times ns, decoded JSON payloads) of a JSON stream."""
        times, rows = [], []
        for _s, _c, m in self._reader.iter_messages(topics=[topic]):
            times.append(m.log_time)
            rows.append(json.loads(m.data))
        return np.asarray(times, dtype=np.int64), rows

    def arm_to_camera(self) -> np.ndarray | None:
        """The simulated scene's 4x4 arm-to-camera transform (``/truth/scene``), or None."""
        topic = f"{TRUTH_PREFIX}scene"
        if not self.topic_exists(topic):
            return None
        _, rows = self.json_stream(topic)
        for r in rows:
            m = r.get("scene", {}).get("arm_to_camera")
            if m is not None:
                return np.asarray(m, dtype=np.float64)
        return None

    def joints(self, topic: str) -> JointTrack:
        """A 21-joint stream in the depth-camera frame.

        Raises
        ------
        SessionError
            No such stream, or joints in the arm frame without the scene's transform.
        """
        if not self.topic_exists(topic):
            raise SessionError(f"{self.path}: no joint stream {topic}")
        frame = next(ch.metadata.get(CH_FRAME_ID, "") for ch in self.channels.values()
                     if ch.topic == topic)
        t, rows = self.json_stream(topic)
        j = np.array([r["joints_mm"] for r in rows], dtype=np.float64).reshape(-1, 21, 3)
        if frame == "arm":
            m = self.arm_to_camera()
            if m is None:
                raise SessionError(f"{self.path}: {topic} is in the arm frame but the session "
                                   "has no /truth/scene arm_to_camera transform")
            j = j @ m[:3, :3].T + m[:3, 3]
        return JointTrack(t * 1e-9, j)

    def close(self) -> None:
        """Close the file."""
        self._f.close()


def _pop_near(pending: dict[int, Any], t_ns: int, tol_ns: int = 5_000_000) -> Any:
    if not pending:
        return None
    best = min(pending, key=lambda k: abs(k - t_ns))
    if abs(best - t_ns) > tol_ns:
        return None
    # older colour frames than the match will never pair: drop them
    for k in [k for k in pending if k < best]:
        del pending[k]
    return pending.pop(best)


@dataclass
class JointTrack:
    """A joint stream: (N,) times s and (N, 21, 3) camera-frame joints mm."""

    t_s: np.ndarray
    joints_mm: np.ndarray
    max_gap_s: float = 0.1

    def at(self, t_s: float) -> np.ndarray | None:
        """Joints at ``t_s`` by linear interpolation (None outside or across a gap)."""
        t = self.t_s
        if len(t) == 0 or t_s < t[0] or t_s > t[-1]:
            return None
        i = int(np.searchsorted(t, t_s))
        if i < len(t) and t[i] == t_s:
            return np.asarray(self.joints_mm[i])
        i = max(1, i)
        t0, t1 = t[i - 1], t[i]
        if t1 - t0 > self.max_gap_s:
            return None
        w = (t_s - t0) / (t1 - t0)
        return np.asarray((1 - w) * self.joints_mm[i - 1] + w * self.joints_mm[i])
