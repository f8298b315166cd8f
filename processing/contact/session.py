"""What the contact pipeline reads of a session: the camera, its calibration, joint streams.

The camera is found by schema and channel metadata, not by topic: a ``foxglove.RawImage``
stream whose units say ``{"data": "mm"}`` is depth; the colour stream is the same device's
``foxglove.CompressedImage`` (or a ``RawImage`` that is not depth); the calibration is the
device's ``<device>/calibration.json`` attachment with the depth mode and colour resolution
of its ``device/<name>`` metadata record (as :mod:`devices.kinect.device` and ``touchrig
import`` write them). Everything is read through :mod:`processing.session` (one pass over the
chunks for depth and colour, its chunk cache), so a killed or damaged recording is processed
as far as it goes.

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


class ContactSession:
    """A session opened for contact processing, read through :mod:`processing.session`
    (indexed when finalized, sequentially when killed or damaged).

    Raises
    ------
    SessionError
        No such file, no depth camera, or no calibration for it.
    """

    def __init__(self, path: str | Path) -> None:
        from processing.session import SessionError as ReadError
        from processing.session import open_session

        self.path = Path(path)
        if not self.path.is_file():
            raise SessionError(f"{self.path}: no such session file")
        try:
            self._s = open_session(self.path)
        except (ReadError, OSError) as err:
            raise SessionError(f"{self.path}: cannot be read as a session file ({err})") \
                from err
        for note in self._s.damaged:
            log.warning("%s: %s", self.path, note)
        st = self._s.statistics
        self._counts = dict(st.channel_message_counts) if st is not None else {}
        self._find_camera()
        self.calibration = self._calibration()

    # -- discovery ---------------------------------------------------------------------------

    def _count(self, topic: str) -> int:
        cid = self._s.channel(topic).id
        if cid not in self._counts:  # no Statistics record (a killed file): count the times
            self._counts[cid] = len(self._s.times(topic)[0])
        return int(self._counts[cid])

    def _find_camera(self) -> None:
        depth = []
        for topic in self._s.topics:
            units = self._s.channel_metadata(topic).get(CH_UNITS, "")
            try:
                data_unit = json.loads(units).get("data") if units else None
            except ValueError:
                data_unit = None
            if self._s.schema_name(topic) == "foxglove.RawImage" and data_unit == "mm":
                depth.append(self._s.channel(topic))
        if not depth:
            raise SessionError(f"{self.path}: no depth camera stream (a foxglove.RawImage with "
                               "units {\"data\": \"mm\"}); contact needs a colour + depth camera")
        depth.sort(key=lambda c: -self._count(c.topic))
        self.depth_channel = depth[0]
        self.device = self.depth_channel.metadata.get(CH_DEVICE, "")
        color = []
        for topic in self._s.topics:
            ch, schema = self._s.channel(topic), self._s.schema_name(topic)
            if ch.metadata.get(CH_DEVICE, "") == self.device and ch.id != depth[0].id \
                    and (schema == "foxglove.CompressedImage"
                         or (schema == "foxglove.RawImage"
                             and "mm" not in ch.metadata.get(CH_UNITS, ""))) \
                    and "color" in (ch.topic + ch.metadata.get(CH_FRAME_ID, "")):
                color.append(ch)
        self.color_channel = color[0] if color else None
        rate = self.depth_channel.metadata.get("nominal_rate_hz", "")
        self.rate_hz = float(rate) if rate else 30.0

    def _calibration(self) -> Any:
        from devices.kinect.calibration import CalibrationError, KinectCalibration

        name = f"{self.device}/calibration.json"
        if name not in self._s.attachments:
            name = next((a for a in self._s.attachments if a.endswith("calibration.json")),
                        name)
        if name not in self._s.attachments:
            raise SessionError(f"{self.path}: no camera calibration (attachment {name}); the "
                               "contact attributes need the recording's own calibration")
        raw = self._s.attachment(name)
        md = self._s.metadata.get(f"{MD_DEVICE_PREFIX}{self.device}", {})
        settings = json.loads(md.get("settings", "{}"))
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
        return self._count(self.depth_channel.topic)

    def topic_exists(self, topic: str) -> bool:
        """Whether the session has a stream on ``topic``."""
        return topic in self._s.topics

    # -- reading -----------------------------------------------------------------------------

    def time_range_ns(self) -> tuple[int, int]:
        """First and last message log times of the file (of the camera's frames when the
        file has no statistics), ns."""
        st = self._s.statistics
        if st is not None:
            return int(st.message_start_time), int(st.message_end_time)
        t = self._s.times(self.depth_channel.topic)[0]
        if not len(t):
            raise SessionError(f"{self.path}: the camera stream has no frames")
        return int(t[0]), int(t[-1])

    def frames(self, reduce: int = 1, start_ns: int | None = None, end_ns: int | None = None
               ) -> Iterator[CameraFrame]:
        """Depth frames in time order, each with the colour image of the same capture
        (decoded on demand, reduced ``reduce`` times: 1, 2 or 4); only frames whose own
        timestamp is in ``[start_ns, end_ns)`` when given."""
        margin = 500_000_000
        lo = None if start_ns is None else start_ns - margin
        hi = None if end_ns is None else end_ns + margin
        for fr in self._frames(reduce, lo, hi):
            if (start_ns is None or fr.time_ns >= start_ns) and \
                    (end_ns is None or fr.time_ns < end_ns):
                yield fr

    def _frames(self, reduce: int, lo: int | None, hi: int | None) -> Iterator[CameraFrame]:
        topics = [self.depth_channel.topic]
        if self.color_channel is not None:
            topics.append(self.color_channel.topic)
        got = self._s.streams(topics, start_ns=lo, end_ns=hi)
        depth = got[self.depth_channel.topic]
        color = got[self.color_channel.topic] if self.color_channel is not None else None
        order = np.argsort(depth.t_ns, kind="stable")
        c_t = np.asarray(color.t_ns, dtype=np.int64) if color is not None else np.zeros(0)
        c_order = np.argsort(c_t, kind="stable")
        c_sorted = c_t[c_order]
        for index, i in enumerate(order.tolist()):
            td = int(depth.t_ns[i])
            col = None
            if color is not None and c_sorted.size:
                k = int(np.searchsorted(c_sorted, td))
                near = [j for j in (k - 1, k) if 0 <= j < c_sorted.size]
                j = min(near, key=lambda j: abs(int(c_sorted[j]) - td))
                if abs(int(c_sorted[j]) - td) <= _PAIR_NS:
                    col = color.message(int(c_order[j]))
            yield CameraFrame(index, td * 1e-9, td, depth.frame(i), col, reduce=reduce)

    def json_stream(self, topic: str) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """(log times ns, decoded JSON payloads) of a JSON stream."""
        msgs = list(self._s.messages(topic))
        return (np.asarray([t for t, _ in msgs], dtype=np.int64),
                [m for _, m in msgs])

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
        frame = self._s.channel_metadata(topic).get(CH_FRAME_ID, "")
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
        """Let go of the session and its cached chunks (the file is opened per read); the
        object is not used after."""
        del self._s


#: Colour and depth of one capture are paired when their timestamps are this close, ns.
_PAIR_NS = 5_000_000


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
