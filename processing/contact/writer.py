"""The contact file: a new MCAP beside the session (the recording is never modified).

Topics (session time; ``log_time`` = the camera frame's time):

``/contact/attributes`` (JSON ``touchrig.contact.Attributes``)
    One message per camera frame: ``status``, ``contact`` (null unless measured),
    ``n_contact``, ``area_mm2``, ``depth_mm``, ``depth_max_mm``, ``velocity_abs_mm_s``,
    ``velocity_vertical_mm_s``, ``velocity_longitudinal_mm_s``, ``velocity_lateral_mm_s``
    (null where not measured: never a made-up value), ``frame`` and ``t_s``.
``/contact/touches`` (JSON ``touchrig.contact.Touch``)
    One per touch (eq. 10): ``touch``, ``start_s``, ``stop_s``, ``n_frames``, ``duration_s``.
``/contact/arm`` (``foxglove.PointCloud``), ``/contact/region`` (``foxglove.PointCloud``)
    The forearm cloud (when its shape is taken) and the arm points in contact, in the depth
    camera's frame.
``/contact/hand`` (``foxglove.SceneUpdate``)
    The hand's triangle mesh in the depth camera's frame.
``/contact/transform`` (``foxglove.FrameTransform``)
    Depth camera -> ``contact/arm``: the paper's arm coordinate frame (x lateral, y
    longitudinal, z vertical; eq. 5-8) at the arm's centroid, following the arm marker.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np

from devices.sessionfile import LIBRARY

__all__ = ["ARM_FRAME", "ContactWriter"]

ARM_FRAME = "contact/arm"
_ATTR_SCHEMA = {
    "type": "object", "title": "Contact attributes of one camera frame (mm, mm^2, mm/s)",
    "properties": {k: {"type": ["number", "null"]} for k in (
        "n_contact", "area_mm2", "depth_mm", "depth_max_mm", "velocity_abs_mm_s",
        "velocity_vertical_mm_s", "velocity_longitudinal_mm_s", "velocity_lateral_mm_s",
        "t_s", "frame")} | {"status": {"type": "string"}, "contact": {"type": ["boolean", "null"]}},
}
_TOUCH_SCHEMA = {
    "type": "object", "title": "One touch (eq. 10)",
    "properties": {"touch": {"type": "integer"}, "start_s": {"type": "number"},
                   "stop_s": {"type": "number"}, "n_frames": {"type": "integer"},
                   "duration_s": {"type": "number"}},
}


def _num(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def _quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(r).as_quat()
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


class ContactWriter:
    """Writes the contact file.

    Parameters
    ----------
    path
        The new file (refuses the session itself).
    camera_frame
        The depth camera's frame id (``<device>/depth``).
    metadata
        ``contact`` metadata record (settings, source).
    """

    def __init__(self, path: str | Path, camera_frame: str, metadata: dict[str, str]) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from mcap.writer import CompressionType, Writer
        from mcap_protobuf.schema import build_file_descriptor_set

        self.path = Path(path)
        self.camera_frame = camera_frame
        self._f: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        w = Writer(self._f, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"{LIBRARY} contact")
        self._w = w
        self._seq: dict[int, int] = {}

        def pb(cls: Any) -> int:
            return int(w.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                         build_file_descriptor_set(cls).SerializeToString()))

        def js(name: str, schema: dict[str, Any]) -> int:
            return int(w.register_schema(name, "jsonschema", json.dumps(schema).encode()))

        def ch(topic: str, sid: int, enc: str, units: dict[str, str] | None = None) -> int:
            md = {"frame_id": camera_frame}
            if units:
                md["units"] = json.dumps(units)
            return int(w.register_channel(topic, enc, sid, md))

        s_pc, s_scene, s_tf = pb(PointCloud), pb(SceneUpdate), pb(FrameTransform)
        self.ch_attr = ch("/contact/attributes", js("touchrig.contact.Attributes",
                                                    _ATTR_SCHEMA), "json",
                          {"area_mm2": "mm^2", "depth_mm": "mm", "velocity_abs_mm_s": "mm/s"})
        self.ch_touch = ch("/contact/touches", js("touchrig.contact.Touch", _TOUCH_SCHEMA),
                           "json", {"duration_s": "s"})
        self.ch_arm = ch("/contact/arm", s_pc, "protobuf")
        self.ch_region = ch("/contact/region", s_pc, "protobuf")
        self.ch_hand = ch("/contact/hand", s_scene, "protobuf")
        self.ch_tf = ch("/contact/transform", s_tf, "protobuf")
        w.add_metadata("contact", metadata)
        self._classes = (PointCloud, SceneUpdate, FrameTransform)

    def _write(self, channel: int, time_ns: int, data: bytes) -> None:
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        self._w.add_message(channel, log_time=time_ns, data=data, publish_time=time_ns,
                            sequence=seq)

    def attributes(self, time_ns: int, row: dict[str, Any]) -> None:
        """One frame's attributes (non-finite numbers become null)."""
        out = {k: (int(v) if isinstance(v, int | np.integer) and not isinstance(v, bool)
                   else _num(v) if isinstance(v, float | np.floating) else v)
               for k, v in row.items()}
        self._write(self.ch_attr, time_ns, json.dumps(out).encode())

    def touch(self, time_ns: int, row: dict[str, Any]) -> None:
        """One touch."""
        self._write(self.ch_touch, time_ns, json.dumps(row).encode())

    def _cloud(self, time_ns: int, points_mm: np.ndarray, rgba: tuple[int, int, int, int]
               ) -> bytes:
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField

        cls = self._classes[0]
        msg = cls()
        msg.timestamp.FromNanoseconds(int(time_ns))
        msg.frame_id = self.camera_frame
        msg.pose.orientation.w = 1.0
        msg.point_stride = 16
        for i, name in enumerate("xyz"):
            msg.fields.add(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
        msg.fields.add(name="rgba", offset=12, type=PackedElementField.UINT32)
        pts = np.asarray(points_mm, dtype=np.float32) / np.float32(1000.0)  # metres
        buf = np.zeros((len(pts), 4), dtype=np.float32)
        buf[:, :3] = pts
        col = np.array([(rgba[0] << 24) | (rgba[1] << 16) | (rgba[2] << 8) | rgba[3]],
                       dtype=np.uint32)
        buf.view(np.uint32)[:, 3] = col[0]
        msg.data = buf.tobytes()
        return bytes(msg.SerializeToString())

    def arm(self, time_ns: int, points_mm: np.ndarray) -> None:
        """The forearm cloud (depth-camera frame, mm; written in metres as Foxglove wants)."""
        self._write(self.ch_arm, time_ns, self._cloud(time_ns, points_mm, (230, 190, 160, 255)))

    def region(self, time_ns: int, points_mm: np.ndarray) -> None:
        """The arm points in contact."""
        self._write(self.ch_region, time_ns, self._cloud(time_ns, points_mm, (230, 30, 30, 255)))

    def hand(self, time_ns: int, vertices_mm: np.ndarray | None, faces: np.ndarray | None
             ) -> None:
        """The hand mesh as a ``SceneUpdate`` triangle list (or a deletion without a hand)."""
        cls = self._classes[1]
        msg = cls()
        if vertices_mm is None or faces is None:
            d = msg.deletions.add()
            d.timestamp.FromNanoseconds(int(time_ns))
            d.type = 1  # MATCHING_ID
            d.id = "hand"
        else:
            e = msg.entities.add()
            e.timestamp.FromNanoseconds(int(time_ns))
            e.frame_id = self.camera_frame
            e.id = "hand"
            tri = e.triangles.add()
            tri.pose.orientation.w = 1.0
            tri.color.r, tri.color.g, tri.color.b, tri.color.a = 0.78, 0.59, 0.49, 0.8
            v = np.asarray(vertices_mm, dtype=np.float64) / 1000.0
            for p in v:
                q = tri.points.add()
                q.x, q.y, q.z = float(p[0]), float(p[1]), float(p[2])
            tri.indices.extend(np.asarray(faces, dtype=np.int64).reshape(-1).tolist())
        self._write(self.ch_hand, time_ns, bytes(msg.SerializeToString()))

    def transform(self, time_ns: int, origin_mm: np.ndarray, axes: np.ndarray) -> None:
        """Depth camera -> arm frame: ``axes`` rows are the arm's x (lateral), y
        (longitudinal), z (vertical) in the camera frame; ``origin_mm`` its origin."""
        cls = self._classes[2]
        msg = cls()
        msg.timestamp.FromNanoseconds(int(time_ns))
        msg.parent_frame_id = self.camera_frame
        msg.child_frame_id = ARM_FRAME
        o = np.asarray(origin_mm, dtype=np.float64) / 1000.0
        msg.translation.x, msg.translation.y, msg.translation.z = (float(x) for x in o)
        x, y, z, w = _quaternion(np.asarray(axes, dtype=np.float64).T)
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = x, y, z, w
        self._write(self.ch_tf, time_ns, bytes(msg.SerializeToString()))

    def close(self) -> None:
        """Finish the file."""
        self._w.finish()  # type: ignore[no-untyped-call]
        self._f.close()
