"""Import an Azure Kinect recording (``k4arecorder`` MKV) into a touchrig session file.

``touchrig import RECORDING.mkv --out SESSION.mcap`` calls :func:`import_recording`. The
session file has the streams of the ``kinect-recording`` plugin under ``/<device>/``
(``/kinect/color``, ``/kinect/depth``, ``/kinect/ir``, ``/kinect/imu``,
``/kinect/calibration``; see :mod:`devices.kinect.recording`), the raw calibration JSON as the
attachment ``<device>/calibration.json``, and metadata records ``touchrig``,
``device/<device>``, ``kinect/source`` (the file and its configuration), ``kinect/import``
(how the read went: counts, skipped frames, where the file broke) and ``session_summary``.

Times:

- ``publish_time`` is the device timestamp of the original file, in ns (``us * 1000``, as the
  SDK gives it in microseconds); the IMU's is its accelerometer timestamp;
- ``log_time`` = the recording's start on UTC + the message's time in the recording, i.e.
  ``DateUTC_ns + (device_time_us - K4A_START_OFFSET_NS / 1000) * 1000``, where ``DateUTC`` is
  the MKV's creation date (written by ``k4arecorder`` from the host clock, whole seconds). A
  file without ``DateUTC`` is placed at the Unix epoch (``log_time`` is then the time since
  the recording's start). The ``touchrig`` metadata record says ``time_base: real`` (the
  recording ran on the host's clock) and writes the rule under ``timestamps``;
- the payloads' own ``timestamp`` is the ``log_time``.

A damaged or truncated recording is imported up to what is whole; :class:`ImportReport` and
the ``kinect/import`` metadata say what was skipped and where the file broke.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import platform
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np

from acquire import __version__
from acquire.store import SessionWriter
from devices.base import StreamSpec
from devices.kinect.frames import ImuRun, ReadReport
from devices.kinect.mkv import MkvRecording
from devices.kinect.recording import STREAMS, recording_items, stream_specs
from devices.schemas import ProtobufSchema
from devices.sessionfile import MD_TOUCHRIG, TIME_BASE_REAL

log = logging.getLogger(__name__)

__all__ = ["PLUGIN", "ImportReport", "import_recording", "imu_json", "imu_run_json",
           "log_time_anchor_ns"]

#: Written as the channels' ``plugin``: the plugin that publishes the same streams live.
PLUGIN = "kinect-recording"

TIMESTAMPS = ("imported recording: log_time = the MKV's DateUTC (UTC, ns) + (device time - "
             "K4A_START_OFFSET_NS) in ns (the Unix epoch when DateUTC is absent); "
             "publish_time: the recording's device timestamp in ns (us * 1000; the IMU's is "
             "its accelerometer timestamp); payload timestamp: log_time")


@dataclass(frozen=True)
class ImportReport:
    """What :func:`import_recording` wrote.

    Attributes
    ----------
    source
        The recording.
    path
        The session file written.
    messages
        Messages written.
    counts
        Messages per stream.
    read
        How reading the recording went (:class:`devices.kinect.frames.ReadReport`).
    elapsed_s
        Wall time of the import, s.
    log_time_anchor_ns
        UTC time of the recording's start used for ``log_time``, ns.
    """

    source: Path
    path: Path
    messages: int
    counts: dict[str, int]
    read: ReadReport
    elapsed_s: float
    log_time_anchor_ns: int
    problems: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """True when the whole recording was read and nothing was skipped."""
        return self.read.complete

    def summary(self) -> str:
        """One line for a terminal."""
        got = ", ".join(f"{v} {k}" for k, v in self.counts.items())
        line = f"{self.source} -> {self.path}: {self.messages} messages ({got}) in " \
               f"{self.elapsed_s:.2f} s"
        if not self.complete:
            line += f"; INCOMPLETE: {self.read.summary()}"
        return line


def log_time_anchor_ns(creation_time_utc: str) -> int:
    """``DateUTC`` of the recording as ns since the Unix epoch (0 when absent or unreadable)."""
    if not creation_time_utc:
        return 0
    text = creation_time_utc.strip().replace("Z", "+00:00")
    try:
        when = dt.datetime.fromisoformat(text)
    except ValueError:
        log.warning("creation_time %r is not ISO 8601; log_time starts at the epoch",
                    creation_time_utc)
        return 0
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.UTC)
    delta = when - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


def _resolve_out(mkv: Path, out: Path) -> Path:
    if out.is_dir():
        out = out / (mkv.stem + ".mcap")
    if out.exists():
        raise FileExistsError(
            f"{out} exists; nothing is overwritten (setting: --out). Choose another --out or "
            "delete the file")
    if not out.parent.is_dir():
        raise FileNotFoundError(
            f"folder {out.parent} does not exist (setting: --out). Create it or choose "
            "another --out")
    return out


_IMU_JSON = ('{"timestamp":{"sec":%d,"nsec":%d},"acc_time_us":%d,"gyro_time_us":%d,'
             '"acc_mps2":[%.17g,%.17g,%.17g],"gyro_radps":[%.17g,%.17g,%.17g],'
             '"temperature_c":null}')


def imu_json(payload: dict[str, Any], log_time_ns: int) -> bytes | None:
    """The ``touchrig.KinectImu`` JSON of one IMU payload: the schema's encoder's message.

    Parsed, it is the message the generic encoder writes, value for value: the floats have
    17 significant digits, which give back the same double (``repr``'s shortest digits cost
    half as much again). About twice as fast as the generic encoder (4 against 9.5 us a
    sample). None when a value is not finite (the generic encoder is then used).
    """
    acc, gyro = payload["acc_mps2"], payload["gyro_radps"]
    values = (*acc, *gyro)
    if payload["temperature_c"] is not None or not all(map(math.isfinite, values)):
        return None
    sec, nsec = divmod(log_time_ns, 1_000_000_000)
    return (_IMU_JSON % (sec, nsec, payload["acc_time_us"], payload["gyro_time_us"],
                         *values)).encode()


def imu_run_json(run: ImuRun, log_offset_ns: int,
                 fallback: Callable[[dict[str, Any], int, str], bytes],
                 frame_id: str) -> tuple[
                     list[bytes], list[int], list[int]]:
    """The ``touchrig.KinectImu`` JSON of every sample of a run, with their ``log_time``
    (``log_offset_ns`` + accelerometer time) and ``publish_time`` (accelerometer time), ns.

    The same bytes as :func:`imu_json` of each sample, formatted in one operation (3.2
    against 4 us a sample). A sample with a value that is not finite is encoded by
    ``fallback`` (payload, log_time ns, frame id).
    """
    r = run.records
    acc_us, gyro_us = run.acc_time_us, run.gyro_time_us
    publish = acc_us * 1000
    log_ns = publish + log_offset_ns
    sec, nsec = np.divmod(log_ns, 1_000_000_000)
    acc, gyro = r["acc_mps2"].tolist(), r["gyro_radps"].tolist()
    acc_l, gyro_l = acc_us.tolist(), gyro_us.tolist()
    values = chain.from_iterable(
        (s, ns, a, g, *av, *gv) for s, ns, a, g, av, gv in zip(
            sec.tolist(), nsec.tolist(), acc_l, gyro_l, acc, gyro, strict=True))
    datas = ("\n".join([_IMU_JSON] * len(run)) % tuple(values)).encode().split(b"\n")
    log_l = log_ns.tolist()
    bad = ~(np.isfinite(r["acc_mps2"]).all(axis=1) & np.isfinite(r["gyro_radps"]).all(axis=1))
    for i in np.flatnonzero(bad).tolist():
        datas[i] = fallback({"acc_time_us": acc_l[i], "gyro_time_us": gyro_l[i],
                             "acc_mps2": acc[i], "gyro_radps": gyro[i],
                             "temperature_c": None}, log_l[i], frame_id)
    return datas, log_l, publish.tolist()


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def with_data_field(msg: Any, data: Any) -> tuple[bytes, memoryview]:
    """A protobuf message and its ``data`` bytes field as two buffers, the pixels not copied.

    ``msg`` has every field but ``data`` set; returned are its serialised fields followed by
    ``data``'s tag and length, and a byte view of ``data`` (a C-contiguous array or bytes).
    Joined, they are a message protobuf parses as ``msg`` with ``data`` set (a parser takes
    fields in any order). Encoding a depth or IR frame through ``SerializeToString`` or
    ``Schema.encode`` copies its 0.7 MB at least once more.
    """
    view = memoryview(data).cast("B")
    number = msg.DESCRIPTOR.fields_by_name["data"].number
    return (msg.SerializeToString() + _varint(number << 3 | 2) + _varint(view.nbytes), view)


def _encoders(specs: list[StreamSpec]) -> dict[str, Callable[[Any, int, str], Any]]:
    """Per stream, payload -> message bytes (or buffers) for :meth:`SessionWriter.write`."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    def jpeg(frame: Any, ts: int, frame_id: str) -> tuple[bytes, memoryview]:
        msg = CompressedImage(frame_id=frame_id, format="jpeg")
        msg.timestamp.FromNanoseconds(ts)
        return with_data_field(msg, frame.data)

    def raw(build: Callable[[Any, int, str], Any]) -> Callable[[Any, int, str], Any]:
        def encode(arr: Any, ts: int, frame_id: str) -> tuple[bytes, memoryview]:
            return with_data_field(build(arr, ts, frame_id), np.ascontiguousarray(arr))
        return encode

    def imu(encode: Callable[[Any, int, str], bytes]) -> Callable[[Any, int, str], bytes]:
        return lambda p, ts, frame_id: imu_json(p, ts) or encode(p, ts, frame_id)

    out: dict[str, Callable[[Any, int, str], Any]] = {}
    for spec in specs:
        schema = spec.schema
        if spec.name in ("depth", "ir") and schema.name == "foxglove.RawImage" and \
                isinstance(schema, ProtobufSchema):
            out[spec.name] = raw(schema.build)
        elif spec.name == "color" and schema.name == "foxglove.CompressedImage":
            out[spec.name] = jpeg
        elif spec.name == "imu":
            out[spec.name] = imu(schema.encode)
        else:
            out[spec.name] = schema.encode
    return out


def _encoded(rec: MkvRecording, specs: list[StreamSpec], device: str, streams: list[str],
             log_offset_ns: int) -> Iterator[tuple[str, list[Any], list[int], list[int], int]]:
    """(stream, messages' bytes or buffers, their log_time and publish_time in ns, the first
    one's sequence) in file order: one message each, or a run of IMU samples;
    ``log_time`` is ``log_offset_ns`` + device time."""
    encoders = _encoders(specs)
    for item in recording_items(rec, device=device, streams=streams, imu_runs=True):
        if type(item.payload) is ImuRun:
            datas, logs, pubs = imu_run_json(item.payload, log_offset_ns, encoders["imu"],
                                             item.frame_id)
            yield item.stream, datas, logs, pubs, item.seq
            continue
        log_ns = log_offset_ns + item.device_time_us * 1000
        yield (item.stream, [encoders[item.stream](item.payload, log_ns, item.frame_id)],
               [log_ns], [item.device_time_us * 1000], item.seq)


def import_recording(mkv_path: str | Path, out_path: str | Path, *, device: str = "kinect",
                     streams: tuple[str, ...] = STREAMS, compression: str = "zstd",
                     compression_level: int = 1, compression_threads: int = 2,
                     chunk_mb: float = 4.0, keep_damaged: bool = False,
                     verify_crc: bool = True,
                     calibration_json: bytes | str | Path | None = None) -> ImportReport:
    """Write an Azure Kinect recording into a new session file.

    Parameters
    ----------
    mkv_path
        The ``k4arecorder`` ``.mkv``.
    out_path
        The session file to create (``.mcap``), or an existing folder (the file is then
        ``<folder>/<recording stem>.mcap``). Nothing is overwritten.
    device
        The device name: topics are ``/<device>/<stream>``.
    streams
        Which of ``color``, ``depth``, ``ir``, ``imu``, ``calibration`` to write (those the
        file has).
    compression
        ``zstd``, ``lz4`` or ``none``.
    compression_level, compression_threads
        zstd's level, and how many chunks are compressed at once (see
        :class:`acquire.store.SessionWriter`).
    chunk_mb
        MCAP chunk size, MiB (4: the last chunk, compressed while the other core has
        nothing left to do, is short; larger chunks compress no better at zstd's low levels,
        whose window is 0.5 MiB).
    keep_damaged
        Also write frames from clusters that fail their CRC-32.
    verify_crc
        Check the recording's CRC-32 elements.
    calibration_json
        The device's calibration when the recording has none (bytes, text or a path).

    Returns
    -------
    ImportReport
        Its ``path`` is the file written.

    Raises
    ------
    devices.kinect.frames.KinectRecordingError
        The recording is missing, not an MKV, not from an Azure Kinect or has no calibration;
        nothing is written.
    FileExistsError, FileNotFoundError
        ``out_path`` exists, or its folder does not.
    acquire.store.StoreError
        Writing the session file failed (a full disk); what was flushed stays readable.
    """
    t_start = time.perf_counter()
    src = Path(mkv_path)
    rec = MkvRecording(src, calibration_json=calibration_json, verify_crc=verify_crc,
                        keep_damaged=keep_damaged)
    info = rec.info
    out = _resolve_out(src, Path(out_path))
    anchor_ns = log_time_anchor_ns(info.creation_time_utc)
    start_us = info.start_offset_us
    wanted = [s for s in streams if s == "calibration" or s in info.tracks]
    specs = stream_specs(info, device=device, streams=wanted)
    counts = {s.name: 0 for s in specs}
    n = 0
    with SessionWriter(out, chunk_size_bytes=int(chunk_mb * 2**20), compression=compression,
                       compression_level=compression_level,
                       compression_threads=compression_threads,
                       library=f"touchrig {__version__} import") as w:
        w.add_metadata(MD_TOUCHRIG, {
            "version": __version__,
            "host": socket.gethostname(),
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "started_utc": dt.datetime.now(dt.UTC).isoformat(),
            "utc_anchor_ns": str(anchor_ns),
            "time_base": TIME_BASE_REAL,
            "timestamps": TIMESTAMPS,
            "imported_from": str(src),
        })
        stat = src.stat()
        w.add_metadata("kinect/source", {
            **info.as_metadata(),
            "file_mtime_utc": dt.datetime.fromtimestamp(stat.st_mtime, dt.UTC).isoformat(),
            "log_time_anchor": "DateUTC" if anchor_ns else "none (Unix epoch)"})
        w.add_metadata(f"device/{device}", {
            "plugin": PLUGIN, "url": src.resolve().as_uri(),
            "settings": json.dumps({"streams": wanted}),
            "streams": json.dumps([s.name for s in specs]),
        })
        w.add_attachment(f"{device}/calibration.json", rec.calibration_json,
                         media_type="application/json", log_time_ns=anchor_ns)
        w.add_metadata("kinect/calibration", {
            k: json.dumps(v) for k, v in rec.calibration().summary().items()})
        ids = {s.name: w.add_stream(device, PLUGIN, s) for s in specs}
        write = w.write
        for stream, datas, logs, pubs, seq in _encoded(rec, specs, device, wanted,
                                                       anchor_ns - start_us * 1000):
            cid = ids[stream]
            for i, (data, log_ns, publish_ns) in enumerate(zip(datas, logs, pubs,
                                                               strict=True)):
                write(cid, data, log_time_ns=log_ns, publish_time_ns=publish_ns,
                      sequence=seq + i)
            counts[stream] += len(datas)
            n += len(datas)
        report = rec.report
        w.add_metadata("kinect/import", {**report.as_metadata(),
                                         "keep_damaged": str(keep_damaged).lower(),
                                         "verify_crc": str(verify_crc).lower()})
        w.add_metadata("session_summary", {
            "stopped_by": "end of recording" if report.finished else "import stopped",
            "elapsed_s": f"{time.perf_counter() - t_start:.3f}",
            "failures": json.dumps(report.problems),
            "devices": json.dumps([{"device": device, "plugin": PLUGIN, "streams": counts,
                                    "complete": report.complete}]),
        })
    result = ImportReport(src, out, n, counts, report, time.perf_counter() - t_start,
                          anchor_ns, list(report.problems))
    (log.info if result.complete else log.warning)("%s", result.summary())
    return result

