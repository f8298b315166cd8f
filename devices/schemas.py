"""Message schemas: how a stream's payloads become bytes in the session file.

Foxglove's well-known schemas (protobuf-encoded, from ``foxglove-schemas-protobuf``) are used
wherever one fits, so a session opens in Foxglove or Lichtblick with images and plots. Every
other stream gets a real JSON Schema; nothing is written schemaless.

A :class:`Schema` turns a device's payload plus the sample's acquisition time into bytes. The
payload conventions of each builder are given in its docstring.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "Encoded",
    "JsonSchema",
    "ProtobufSchema",
    "RecordedSchema",
    "Schema",
    "camera_calibration",
    "compressed_image",
    "event",
    "frame_transform",
    "grid",
    "json_schema",
    "log_message",
    "pose_in_frame",
    "protobuf_schema",
    "raw_image",
]


@dataclass(frozen=True, slots=True)
class Encoded:
    """A payload that is already encoded for its schema (replayed or imported bytes)."""

    data: bytes


@dataclass(frozen=True)
class Schema:
    """A named schema with its MCAP encodings.

    Attributes
    ----------
    name
        Schema name as written in the MCAP schema record (``foxglove.RawImage``).
    encoding
        MCAP schema encoding (``protobuf`` or ``jsonschema``).
    message_encoding
        MCAP message encoding (``protobuf`` or ``json``).
    data
        The schema definition bytes (a FileDescriptorSet or a JSON Schema document).
    """

    name: str
    encoding: str
    message_encoding: str
    data: bytes

    def encode(self, payload: Any, timestamp_ns: int, frame_id: str = "") -> bytes:
        """Encode one payload; ``timestamp_ns`` is the acquisition time on session time."""
        raise NotImplementedError

    def key(self) -> tuple[str, str, bytes]:
        """Identity used to refuse a change of type on a topic."""
        return (self.name, self.encoding, self.data)


@dataclass(frozen=True)
class ProtobufSchema(Schema):
    """A protobuf schema with a builder from payload to message."""

    build: Callable[[Any, int, str], Any] = field(default=None, repr=False, compare=False)  # type: ignore[assignment]

    def encode(self, payload: Any, timestamp_ns: int, frame_id: str = "") -> bytes:
        if isinstance(payload, Encoded):
            return payload.data
        msg = self.build(payload, timestamp_ns, frame_id)
        return bytes(msg.SerializeToString())


@dataclass(frozen=True)
class JsonSchema(Schema):
    """A JSON Schema; payloads are mappings, written as JSON with a ``timestamp`` field."""

    def encode(self, payload: Any, timestamp_ns: int, frame_id: str = "") -> bytes:
        if isinstance(payload, Encoded):
            return payload.data
        sec, nsec = divmod(int(timestamp_ns), 1_000_000_000)
        doc = {"timestamp": {"sec": sec, "nsec": nsec}, **payload}
        return _ENCODER.encode(doc).encode()


@dataclass(frozen=True)
class RecordedSchema(Schema):
    """A schema read back from a session file; only accepts :class:`Encoded` payloads."""

    def encode(self, payload: Any, timestamp_ns: int, frame_id: str = "") -> bytes:
        if not isinstance(payload, Encoded):
            raise TypeError(f"schema {self.name} was read from a file and only re-writes bytes")
        return payload.data


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


#: One encoder for every JSON message (json.dumps with options builds a new one per call).
_ENCODER = json.JSONEncoder(separators=(",", ":"), default=_json_default, check_circular=False)


_PROTO_CACHE: dict[str, bytes] = {}


def _descriptor_bytes(message_class: Any) -> bytes:
    name = message_class.DESCRIPTOR.full_name
    if name not in _PROTO_CACHE:
        from mcap_protobuf.schema import build_file_descriptor_set

        _PROTO_CACHE[name] = bytes(build_file_descriptor_set(message_class).SerializeToString())
    return _PROTO_CACHE[name]


def protobuf_schema(message_class: Any, build: Callable[[Any, int, str], Any]) -> ProtobufSchema:
    """A schema for any protobuf message class (a plugin's own, or a Foxglove one).

    ``build(payload, timestamp_ns, frame_id)`` returns the message to serialise.
    """
    return _protobuf(message_class, build)


def _protobuf(message_class: Any, build: Callable[[Any, int, str], Any]) -> ProtobufSchema:
    return ProtobufSchema(
        name=message_class.DESCRIPTOR.full_name,
        encoding="protobuf",
        message_encoding="protobuf",
        data=_descriptor_bytes(message_class),
        build=build,
    )


def json_schema(name: str, properties: Mapping[str, Any], *, title: str = "") -> JsonSchema:
    """A JSON Schema for a custom stream.

    Parameters
    ----------
    name
        Schema name, dotted (``touchrig.Signal``).
    properties
        JSON Schema ``properties`` of the payload; ``timestamp`` is added.
    title
        Human description.
    """
    doc = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title or name,
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "acquisition time on session time",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            },
            **properties,
        },
        "required": ["timestamp", *properties.keys()],
    }
    return JsonSchema(
        name=name,
        encoding="jsonschema",
        message_encoding="json",
        data=json.dumps(doc, sort_keys=True).encode(),
    )


# -- Foxglove well-known schemas ----------------------------------------------------------

_RAW_ENCODINGS = {
    (np.dtype(np.uint16), 1): "16UC1",
    (np.dtype(np.uint8), 1): "mono8",
    (np.dtype(np.uint8), 3): "rgb8",
    (np.dtype(np.float32), 1): "32FC1",
}


def raw_image(encoding: str | None = None) -> ProtobufSchema:
    """``foxglove.RawImage``.

    The payload is a C-contiguous numpy array, (rows, cols) or (rows, cols, 3); its dtype
    picks the encoding (uint16 -> ``16UC1``, uint8 -> ``mono8``/``rgb8``, float32 ->
    ``32FC1``) unless ``encoding`` forces one (``bgr8``, say).
    """
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    def build(arr: np.ndarray, ts: int, frame_id: str) -> Any:
        channels = 1 if arr.ndim == 2 else arr.shape[2]
        enc = encoding or _RAW_ENCODINGS.get((arr.dtype, channels))
        if enc is None:
            raise TypeError(f"no RawImage encoding for dtype {arr.dtype} x {channels} channels")
        msg = RawImage(  # the pixels are appended by _RawImageSchema.encode
            frame_id=frame_id,
            width=arr.shape[1],
            height=arr.shape[0],
            encoding=enc,
            step=arr.shape[1] * channels * arr.dtype.itemsize,
        )
        msg.timestamp.FromNanoseconds(ts)
        return msg

    base = _protobuf(RawImage, build)
    return _RawImageSchema(name=base.name, encoding=base.encoding,
                           message_encoding=base.message_encoding, data=base.data, build=build)


@dataclass(frozen=True)
class _RawImageSchema(ProtobufSchema):
    """``foxglove.RawImage`` whose pixels are copied once, straight into the message bytes.

    The header fields are serialised by protobuf; ``data`` (field 6, length-delimited) is
    appended after them, which protobuf parsers accept in any order. Building the message
    with ``data=arr.tobytes()`` copied each image three times.
    """

    def encode(self, payload: Any, timestamp_ns: int, frame_id: str = "") -> bytes:
        if isinstance(payload, Encoded):
            return payload.data
        arr = np.ascontiguousarray(payload)
        head = self.build(arr, timestamp_ns, frame_id).SerializeToString()
        n = arr.nbytes
        size = bytearray()
        while True:  # varint of the data's length
            byte, n = n & 0x7F, n >> 7
            size.append(byte | (0x80 if n else 0))
            if not n:
                break
        return b"".join((head, b"\x32", size, arr.data.cast("B")))


def compressed_image(fmt: str = "jpeg") -> ProtobufSchema:
    """``foxglove.CompressedImage``; the payload is the encoded image bytes, written as is."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    def build(data: bytes, ts: int, frame_id: str) -> Any:
        msg = CompressedImage(frame_id=frame_id, format=fmt, data=bytes(data))
        msg.timestamp.FromNanoseconds(ts)
        return msg

    return _protobuf(CompressedImage, build)


def event() -> ProtobufSchema:
    """``foxglove.Event``.

    The payload is a mapping with ``start_ns`` and ``end_ns`` (session time) and
    ``metadata`` (str -> str; ``kind`` names the event: ``trial_start``, ``note``,
    ``device_error``...).
    """
    from foxglove_schemas_protobuf.Event_pb2 import Event
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        msg = Event(
            metadata=[KeyValuePair(key=str(k), value=str(v)) for k, v in p["metadata"].items()]
        )
        msg.start_time.FromNanoseconds(int(p.get("start_ns", ts)))
        msg.end_time.FromNanoseconds(int(p.get("end_ns", ts)))
        return msg

    return _protobuf(Event, build)


_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def log_message() -> ProtobufSchema:
    """``foxglove.Log``; the payload is ``{"level": "info", "message": str, "name": str}``."""
    from foxglove_schemas_protobuf.Log_pb2 import Log

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        msg = Log(
            level=_LOG_LEVELS.get(str(p.get("level", "info")), 2),  # type: ignore[arg-type]
            message=str(p["message"]),
            name=str(p.get("name", "")),
        )
        msg.timestamp.FromNanoseconds(ts)
        return msg

    return _protobuf(Log, build)


def pose_in_frame() -> ProtobufSchema:
    """``foxglove.PoseInFrame``.

    The payload is ``{"position_mm": (x, y, z), "orientation_xyzw": (x, y, z, w)}``; the
    position is written in metres, as Foxglove expects.
    """
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        msg = PoseInFrame(frame_id=frame_id)
        msg.timestamp.FromNanoseconds(ts)
        x, y, z = (float(v) / 1000.0 for v in p["position_mm"])
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
        qx, qy, qz, qw = (float(v) for v in p["orientation_xyzw"])
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        return msg

    return _protobuf(PoseInFrame, build)


def frame_transform() -> ProtobufSchema:
    """``foxglove.FrameTransform``.

    The payload is ``{"parent": str, "child": str, "translation_mm": (x, y, z),
    "rotation_xyzw": (x, y, z, w)}``; the translation is written in metres.
    """
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        msg = FrameTransform(parent_frame_id=p["parent"], child_frame_id=p["child"])
        msg.timestamp.FromNanoseconds(ts)
        t = msg.translation
        t.x, t.y, t.z = (float(v) / 1000.0 for v in p["translation_mm"])
        r = msg.rotation
        r.x, r.y, r.z, r.w = (float(v) for v in p["rotation_xyzw"])
        return msg

    return _protobuf(FrameTransform, build)


def camera_calibration() -> ProtobufSchema:
    """``foxglove.CameraCalibration``.

    The payload is ``{"width", "height", "distortion_model", "D", "K", "R", "P"}`` with the
    matrices row-major (K 9 values, R 9, P 12), as in Foxglove's schema.
    """
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        msg = CameraCalibration(
            frame_id=frame_id, width=int(p["width"]), height=int(p["height"]),
            distortion_model=str(p.get("distortion_model", "")),
            D=[float(v) for v in p.get("D", [])], K=[float(v) for v in p["K"]],
            R=[float(v) for v in p.get("R", [1, 0, 0, 0, 1, 0, 0, 0, 1])],
            P=[float(v) for v in p.get("P", [0.0] * 12)])
        msg.timestamp.FromNanoseconds(ts)
        return msg

    return _protobuf(CameraCalibration, build)


def grid() -> ProtobufSchema:
    """``foxglove.Grid`` of float32 cells.

    The payload is ``{"values": 2-D array (rows, cols), "cell_size_mm": (x, y),
    "fields": ("pressure_kpa",)}`` or, for several fields, ``"values"`` of shape
    (rows, cols, n_fields).
    """
    from foxglove_schemas_protobuf.Grid_pb2 import Grid
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField

    def build(p: Mapping[str, Any], ts: int, frame_id: str) -> Any:
        values = np.ascontiguousarray(p["values"], dtype="<f4")
        if values.ndim == 2:
            values = values[..., None]
        _rows, cols, nf = values.shape
        names = list(p.get("fields", [f"f{i}" for i in range(nf)]))
        msg = Grid(frame_id=frame_id, column_count=cols, cell_stride=4 * nf,
                   row_stride=4 * nf * cols, data=values.tobytes(),
                   fields=[PackedElementField(name=n, offset=4 * i, type=7)  # type: ignore[arg-type]  # FLOAT32
                           for i, n in enumerate(names)])
        msg.timestamp.FromNanoseconds(ts)
        sx, sy = (float(v) / 1000.0 for v in p.get("cell_size_mm", (1.0, 1.0)))
        msg.cell_size.x, msg.cell_size.y = sx, sy
        msg.pose.orientation.w = 1.0
        return msg

    return _protobuf(Grid, build)
