"""Read an Azure Kinect (``k4arecorder``) MKV without the Azure Kinect SDK.

The Matroska file written by ``k4arecorder`` / ``k4a_record`` holds (Microsoft's "Azure Kinect
recording file format"):

- a ``COLOR`` track: codec ``V_MS/VFW/FOURCC`` with a 40-byte BITMAPINFOHEADER as its
  ``CodecPrivate``, FourCC ``MJPG`` (the default), ``NV12`` or ``YUY2`` (the real fixture
  shows it; k4arecorder does not write ``V_MJPEG``, though files remuxed by FFmpeg carry it
  and are read too);
- ``DEPTH`` and ``IR`` tracks: ``V_MS/VFW/FOURCC`` with FourCC ``b16g``, 16-bit big-endian
  pixels (depth in mm, IR in counts);
- an ``IMU`` track (codec ``S_K4A/IMU``) whose blocks are little-endian
  ``{u64 acc_timestamp_ns, f32 acc[3] (m/s^2), u64 gyro_timestamp_ns, f32 gyro[3] (rad/s)}``,
  40 bytes each, stamped with the device clock; the IMU temperature is not recorded (the SDK's
  playback returns NaN);
- tags ``K4A_START_OFFSET_NS``, ``K4A_DEPTH_DELAY_NS``, ``K4A_WIRED_SYNC_MODE``,
  ``K4A_SUBORDINATE_DELAY_NS``, ``K4A_DEVICE_SERIAL_NUMBER``, ``K4A_*_FIRMWARE_VERSION`` and
  per track ``K4A_COLOR_MODE`` (``MJPG_720P``), ``K4A_DEPTH_MODE`` (``NFOV_UNBINNED``),
  ``K4A_IR_MODE``, ``K4A_IMU_MODE`` and ``K4A_*_TRACK`` (the track's UID);
- the factory calibration as an attachment ``calibration.json`` (tag ``K4A_CALIBRATION_FILE``);
- one cluster per capture (the SDK's ``MAX_CLUSTER_LENGTH_NS`` is 32 ms), with a ``CRC-32``
  element, the capture's images as ``SimpleBlock``\\ s and the IMU samples of its period as
  ``BlockGroup``\\ s, then ``Cues``; ``TimecodeScale`` is 1000 ns, so block times are us.

Block times are device time minus the start offset, so a frame's **device timestamp** is
``(block time + K4A_START_OFFSET_NS) // 1000`` in microseconds, as
``k4a_image_get_device_timestamp_usec`` gives it in playback; IMU samples carry their own
device timestamps (``acc_timestamp_ns // 1000``). ``K4A_DEPTH_DELAY_NS`` is reported and used
to group images into captures, as the SDK does; it is not added to any timestamp.

PyAV reads the header (tracks, tags, attachments, duration). The frames come from the EBML
walker of :mod:`devices.kinect.ebml` in one pass: each cluster is a view of the file's memory
mapping (or read once into a reused buffer), its ``CRC-32`` checked on it, its blocks sliced
out of it; every level-1 element and cluster child must be whole. Colour is copied out as
bytes, depth and IR are byte-swapped once (``b16g`` is big-endian) into pooled images, IMU
records are unpacked. A truncated or damaged file is read up to what is whole;
:class:`ReadReport` says where it broke. Only a file that is not a Matroska file, not an Azure
Kinect recording, or has no calibration is refused, with a :class:`KinectRecordingError`
naming the file, what is missing and what to do.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import struct
import sys
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np

from devices.kinect.ebml import Walker
from devices.kinect.frames import (
    COLOR_RESOLUTIONS_PX,
    DEPTH_MODES_PX,
    IMU_RECORD,
    TRACK_NAMES,
    Capture,
    ColorFrame,
    DepthFrame,
    Frame,
    ImuRun,
    ImuSample,
    IrFrame,
    KinectRecordingError,
    ReadReport,
    RecordingInfo,
    TrackInfo,
    parse_imu_block,
)

if TYPE_CHECKING:
    from devices.kinect.calibration import KinectCalibration

log = logging.getLogger(__name__)

__all__ = ["MkvRecording", "open_recording"]

_IMU_SIZE = IMU_RECORD.itemsize
_IMU_UNPACK = struct.Struct("<Q3fQ3f").unpack
_NAN = float("nan")
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"

# -- the reader ---------------------------------------------------------------------------------


def _imu_run(run: list[tuple[bytes, int, int]]) -> ImuRun:
    """One-sample IMU blocks, (record, track time ns, byte offset) each, as arrays."""
    records = np.frombuffer(b"".join([r[0] for r in run]), IMU_RECORD)
    times = np.fromiter((r[1] for r in run), np.int64, len(run)) // 1000
    offsets = np.fromiter((r[2] for r in run), np.int64, len(run))
    return ImuRun(records, times, offsets)


def _tag_int(path: Path, tags: Mapping[str, str], name: str, default: int = 0) -> int:
    raw = tags.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise KinectRecordingError(path, f"tag {name} is {raw!r}, not an integer",
                                   setting=name, fix="The file's tags are damaged") from None


def _track_kind(stream: Any) -> str | None:
    meta = stream.metadata
    for kind, name in TRACK_NAMES.items():
        if f"K4A_{name}_TRACK" in meta:
            return kind
    title = str(meta.get("title", "")).upper()
    for kind, name in TRACK_NAMES.items():
        if title == name:
            return kind
    return None


def _av_error_types() -> tuple[type[BaseException], ...]:
    import av

    return (av.FFmpegError, OSError, EOFError)


def _numbered(tracks: Mapping[str, TrackInfo], walker: Walker) -> dict[str, TrackInfo]:
    """The tracks with the ``TrackNumber`` their blocks carry (by UID tag, name or order)."""
    entries = walker.tracks
    by_uid = {e.uid: e.number for e in entries if e.uid}
    by_name = {e.name.upper(): e.number for e in entries if e.name}
    out = {}
    for kind, t in tracks.items():
        name = TRACK_NAMES[kind]
        uid = t.tags.get(f"K4A_{name}_TRACK", "")
        number = by_uid.get(int(uid)) if uid.isdigit() else None
        if number is None:
            number = by_name.get(name)
        if number is None and t.stream_index < len(entries):
            number = entries[t.stream_index].number
        out[kind] = dataclasses.replace(t, track_number=number or 0)
    return out


def _end_pass(walker: Walker, report: ReadReport, *, completed: bool) -> None:
    """Close a pass: walk the rest of the file when it ran to the end, fill in the report."""
    if completed:
        try:
            walker.finish()
        except OSError as err:
            report.problems.append(f"checking the file failed: {err}")
        report.finished = True
    walker.close()
    report.damage = list(walker.damage)
    report.truncated_at_byte = walker.truncated_at
    report.problems[:0] = [d.what for d in walker.damage]
    if completed:
        (log.info if report.complete else log.warning)("%s", report.summary())


class _ImagePool:
    """Native uint16 images of one size, each reused once nothing else refers to it."""

    def __init__(self, shape: tuple[int, int], keep: int = 4) -> None:
        self.shape = shape
        self.keep = keep
        self._arrays: list[np.ndarray] = []

    def take(self) -> np.ndarray:
        arrays = self._arrays
        for i in range(len(arrays)):
            if sys.getrefcount(arrays[i]) == 2:  # the list's and this call's: free
                return arrays[i]
        img = np.empty(self.shape, np.uint16)
        if len(arrays) < self.keep:
            arrays.append(img)
        return img


class MkvRecording:
    """An Azure Kinect recording: its header read with PyAV, its clusters by the EBML walker.

    Parameters
    ----------
    path
        The ``.mkv`` file.
    calibration_json
        The device's calibration JSON (bytes, text or a path to it) when the file has none
        (``k4a_device_get_raw_calibration``, pyk4a ``calibration_raw``); the file's attachment
        is used otherwise.
    verify_crc
        Check the CRC-32 of every element that has one (on the cluster as it is read, not a
        second read).
    keep_damaged
        Deliver frames from clusters that fail their CRC-32 (otherwise they are skipped and
        counted in :attr:`ReadReport.skipped`).

    Raises
    ------
    KinectRecordingError
        When the file does not exist, is not a Matroska file, is not an Azure Kinect recording
        (no ``COLOR``/``DEPTH``/``IR`` track, no ``K4A_*`` tag) or has no calibration; the
        message names the file, what is missing and what to do.
    """

    def __init__(self, path: str | Path, *, calibration_json: bytes | str | Path | None = None,
                 verify_crc: bool = True, keep_damaged: bool = False) -> None:
        self.path = Path(path)
        self.verify_crc = verify_crc
        self.keep_damaged = keep_damaged
        if not self.path.is_file():
            raise KinectRecordingError(
                self.path, "no such file" if not self.path.exists() else "not a file",
                setting="path", fix="Give the path of a .mkv written by k4arecorder")
        walker = Walker(self.path, verify_crc=False)  # the header, Info and Tracks
        try:
            walker.head()
        finally:
            walker.close()
        try:
            container = self._open_container()
            try:
                info, attachment = self._read_info(container)
            finally:
                container.close()
            self.info = dataclasses.replace(info, tracks=_numbered(info.tracks, walker))
            self.calibration_json = self._calibration_bytes(attachment, calibration_json)
        except KinectRecordingError as err:
            declared = walker.segment_end
            if declared > walker.file_size:  # say so: it explains what is missing
                raise err.noted(f"the file is truncated: it ends at byte {walker.file_size} "
                                f"of the {declared} its Segment declares") from err
            raise
        self._calibration: KinectCalibration | None = None
        self._pools: dict[str, _ImagePool] = {}
        self._scratch_buf: np.ndarray | None = None
        self.report = ReadReport(self.path)

    # -- opening --------------------------------------------------------------------------------

    def _open_container(self) -> Any:
        import av

        try:
            return av.open(str(self.path), metadata_errors="replace")
        except _av_error_types() as err:
            raise KinectRecordingError(
                self.path, f"PyAV/FFmpeg cannot open it ({type(err).__name__}: {err}); the "
                "file's header is damaged or it ends before its tracks are described",
                fix="Nothing in it can be read; re-copy the recording from its source"
            ) from err

    def _read_info(self, container: Any) -> tuple[RecordingInfo, bytes | None]:
        path = self.path
        tags = {str(k): str(v) for k, v in container.metadata.items()}
        tracks, attachments, cal_name = self._streams(container, tags)
        color_format, color_resolution = self._color_config(tracks)
        depth_mode, ir_mode = self._depth_ir_modes(tracks)
        fps = self._fps(container, tracks)
        duration = container.duration  # in AV_TIME_BASE (us)
        start_offset_us = _tag_int(path, tags, "K4A_START_OFFSET_NS") // 1000
        info = RecordingInfo(
            path=path, file_size_bytes=path.stat().st_size, color_format=color_format,
            color_resolution=color_resolution, depth_mode=depth_mode, ir_mode=ir_mode,
            imu_enabled="imu" in tracks, fps=fps, frame_period_us=round(1e6 / fps),
            start_offset_us=start_offset_us,
            depth_delay_us=_tag_int(path, tags, "K4A_DEPTH_DELAY_NS") // 1000,
            subordinate_delay_us=_tag_int(path, tags, "K4A_SUBORDINATE_DELAY_NS") // 1000,
            wired_sync_mode=tags.get("K4A_WIRED_SYNC_MODE", "STANDALONE"),
            length_us=int(duration) if duration is not None else 0,
            serial_number=tags.get("K4A_DEVICE_SERIAL_NUMBER", ""),
            color_firmware=tags.get("K4A_COLOR_FIRMWARE_VERSION", ""),
            depth_firmware=tags.get("K4A_DEPTH_FIRMWARE_VERSION", ""),
            creation_time_utc=tags.get("creation_time", ""),
            calibration_file=cal_name, tracks=tracks, tags=tags)
        return info, attachments.get(cal_name)

    def _streams(self, container: Any, tags: Mapping[str, str]
                 ) -> tuple[dict[str, TrackInfo], dict[str, bytes], str]:
        """(tracks by kind, attachments by file name, calibration file name)."""
        path = self.path
        tracks: dict[str, TrackInfo] = {}
        others: list[str] = []
        cal_name = tags.get("K4A_CALIBRATION_FILE", "")
        attachments: dict[str, bytes] = {}
        for s in container.streams:
            if s.type == "attachment":
                meta = {str(k): str(v) for k, v in s.metadata.items()}
                fname = meta.get("filename", "")
                cal_name = cal_name or meta.get("K4A_CALIBRATION_FILE", "")
                try:
                    attachments[fname] = bytes(s.data)
                except Exception as err:  # a damaged attachment
                    log.warning("%s: attachment %s unreadable: %s", path, fname, err)
                continue
            kind = _track_kind(s)
            cc = s.codec_context
            codec = cc.name if cc is not None else ""
            if kind is None or kind in tracks:
                others.append(f"{s.type} {s.metadata.get('title', '')!r} ({codec or 'no codec'})")
                continue
            pix = ""
            w = h = 0
            if s.type == "video" and cc is not None:
                pix = str(cc.pix_fmt or "")
                w, h = int(cc.width), int(cc.height)
            tracks[kind] = TrackInfo(kind, s.index, codec, pix, w, h,
                                     {str(k): str(v) for k, v in s.metadata.items()})
        k4a_tags = [k for k in tags if k.startswith("K4A_")]
        if not any(k in tracks for k in ("color", "depth", "ir")):
            found = ", ".join(others) or "none"
            raise KinectRecordingError(
                path, "not an Azure Kinect recording: no COLOR, DEPTH or IR track "
                f"(tracks found: {found}; K4A_* tags: {', '.join(k4a_tags) or 'none'})",
                setting="tracks",
                fix="This reader reads files written by k4arecorder or k4a_record; another "
                    "camera's file needs that camera's reader")
        if "K4A_START_OFFSET_NS" not in tags and not k4a_tags:
            raise KinectRecordingError(
                path, "not an Azure Kinect recording: it has no K4A_* tags (no "
                "K4A_START_OFFSET_NS), so device timestamps cannot be recovered",
                setting="K4A_START_OFFSET_NS",
                fix="This reader reads files written by k4arecorder or k4a_record")
        return tracks, attachments, cal_name or "calibration.json"

    def _color_config(self, tracks: Mapping[str, TrackInfo]) -> tuple[str | None, str | None]:
        """(colour format, colour resolution) of the COLOR track; (None, None) without one."""
        path = self.path
        color_format = color_resolution = None
        if "color" in tracks:
            t = tracks["color"]
            mode = t.tags.get("K4A_COLOR_MODE", "")
            fmt_tag, _, res_tag = mode.partition("_")
            by_codec = {("mjpeg", ""): "MJPG"}.get((t.codec, ""))
            if by_codec is None and t.codec == "rawvideo":
                by_codec = {"nv12": "NV12", "yuyv422": "YUY2", "bgra": "BGRA32"}.get(
                    t.pixel_format)
            if by_codec is None:
                raise KinectRecordingError(
                    path, f"the COLOR track has codec {t.codec or 'unknown'} "
                    f"({t.pixel_format or 'no pixel format'}), which k4arecorder does not "
                    "write (MJPG, NV12, YUY2 or BGRA32)", setting="COLOR track",
                    fix="Re-record with k4arecorder --color-mode (MJPG is the default)")
            if fmt_tag and fmt_tag.replace("BGRA", "BGRA32") != by_codec and fmt_tag != by_codec:
                log.warning("%s: K4A_COLOR_MODE %s disagrees with the track's codec (%s); "
                            "the codec is used", path, mode, by_codec)
            color_format = by_codec
            color_resolution = res_tag or next(
                (r for r, (_w, hh) in COLOR_RESOLUTIONS_PX.items() if hh == t.height_px), None)
        return color_format, color_resolution

    def _depth_ir_modes(self, tracks: Mapping[str, TrackInfo]) -> tuple[str | None, str | None]:
        """(depth mode, IR mode); None for a track that is absent."""
        path = self.path
        depth_mode = None
        if "depth" in tracks:
            t = tracks["depth"]
            if t.codec != "rawvideo" or t.pixel_format != "gray16be":
                raise KinectRecordingError(
                    path, f"the DEPTH track is {t.codec}/{t.pixel_format}, not b16g "
                    "(16-bit big-endian)", setting="DEPTH track",
                    fix="This is not a depth track written by k4arecorder")
            depth_mode = t.tags.get("K4A_DEPTH_MODE") or next(
                (m for m, size in DEPTH_MODES_PX.items()
                 if size == (t.width_px, t.height_px)), None)
        ir_mode = None
        if "ir" in tracks:
            t = tracks["ir"]
            if t.codec != "rawvideo" or t.pixel_format != "gray16be":
                raise KinectRecordingError(
                    path, f"the IR track is {t.codec}/{t.pixel_format}, not b16g",
                    setting="IR track", fix="This is not an IR track written by k4arecorder")
            ir_mode = t.tags.get("K4A_IR_MODE", "ACTIVE")
            if depth_mode is None:
                depth_mode = "PASSIVE_IR" if ir_mode == "PASSIVE" else None
        return depth_mode, ir_mode

    def _fps(self, container: Any, tracks: Mapping[str, TrackInfo]) -> float:
        """Frame rate from the image tracks' ``DefaultDuration``, frames per second."""
        path = self.path
        fps = 0.0
        for kind in ("color", "depth", "ir"):
            if kind in tracks:
                s = container.streams[tracks[kind].stream_index]
                rate = s.average_rate or s.guessed_rate or s.base_rate
                if rate:
                    fps = float(rate)
                    break
        if fps <= 0:
            raise KinectRecordingError(
                path, "the image tracks have no frame rate (Matroska DefaultDuration)",
                setting="DefaultDuration", fix="The file's track headers are damaged")
        return fps

    def _calibration_bytes(self, attachment: bytes | None,
                           override: bytes | str | Path | None) -> bytes:
        source = f"attachment {self.info.calibration_file}"
        if override is not None:
            if isinstance(override, Path) or (isinstance(override, str)
                                              and not override.lstrip().startswith("{")):
                source = str(override)
                try:
                    data = Path(override).read_bytes()
                except OSError as err:
                    raise KinectRecordingError(
                        self.path, f"the calibration file {override} cannot be read: "
                        f"{err.strerror or err}", setting="calibration_json",
                        fix="Give the JSON from k4a_device_get_raw_calibration") from err
            else:
                source = "the calibration_json argument"
                data = override.encode() if isinstance(override, str) else bytes(override)
        elif attachment is None:
            raise KinectRecordingError(
                self.path, f"no calibration: the file has no attachment "
                f"{self.info.calibration_file!r} (tag K4A_CALIBRATION_FILE), so no pixel can be "
                "mapped to 3-D (the SDK refuses such files too)",
                setting="calibration.json attachment",
                fix="Pass calibration_json= with the same device's calibration (pyk4a "
                    "calibration_raw, or k4a_device_get_raw_calibration), or re-record with "
                    "k4arecorder")
        else:
            data = attachment
        try:
            doc = json.loads(data.rstrip(b"\x00"))
            doc["CalibrationInformation"]["Cameras"]
        except (ValueError, KeyError, TypeError) as err:
            raise KinectRecordingError(
                self.path, f"the calibration ({source}) is not Azure Kinect calibration JSON "
                f"({type(err).__name__}: {err})", setting="calibration.json",
                fix="Give the JSON from k4a_device_get_raw_calibration") from err
        return data

    # -- calibration ----------------------------------------------------------------------------

    def calibration(self) -> KinectCalibration:
        """The geometry of this recording's cameras at its depth mode and colour resolution."""
        if self._calibration is None:
            from devices.kinect.calibration import KinectCalibration

            self._calibration = KinectCalibration.from_json(
                self.calibration_json, depth_mode=self.info.depth_mode or "NFOV_UNBINNED",
                color_resolution=self.info.color_resolution or "720P", source=str(self.path))
        return self._calibration

    # -- reading -----------------------------------------------------------------------------

    @overload
    def frames(self, kinds: Iterable[str] | None = None, *,
               imu_runs: Literal[False] = False) -> Iterator[Frame]: ...

    @overload
    def frames(self, kinds: Iterable[str] | None = None, *,
               imu_runs: bool) -> Iterator[Frame | ImuRun]: ...

    def frames(self, kinds: Iterable[str] | None = None, *,
               imu_runs: bool = False) -> Iterator[Frame | ImuRun]:
        """Every frame and IMU sample in file order.

        Each call is a new pass over the file; :attr:`report` describes the last pass (final
        once the iterator is exhausted). Damaged or cut-off parts are skipped and reported,
        never raised. Depth and IR images come from a small pool of buffers: an image is
        reused for a later frame only once nothing refers to it any more.

        Parameters
        ----------
        kinds
            Only these of ``color``, ``depth``, ``ir``, ``imu`` (all when None).
        imu_runs
            Give the samples of one-sample IMU blocks (k4arecorder's) between two images as
            one :class:`ImuRun` of arrays, in file order, instead of an :class:`ImuSample`
            each (blocks of several samples still give ImuSamples).
        """
        report, by_number, imu_number = self._begin_pass(kinds)
        walker = Walker(self.path, verify_crc=self.verify_crc)
        completed = False
        keep_damaged = self.keep_damaged
        counts = report.counts
        last_us = -1
        new = tuple.__new__  # ImuSample without NamedTuple's argument handling
        run: list[tuple[bytes, int, int]] = []  # (record, track time ns, byte offset)
        try:
            try:
                for track, time_ns, pos, data, damaged in walker.blocks():
                    if track == imu_number and len(data) == _IMU_SIZE and (keep_damaged
                                                                          or not damaged):
                        # k4arecorder's IMU block: one sample (1 600 a second), the hot path
                        counts["imu"] += 1
                        if imu_runs:  # copied: a cluster's buffer may be reused
                            run.append((bytes(data), time_ns, pos))
                            continue
                        acc_ns, ax, ay, az, gyro_ns, gx, gy, gz = _IMU_UNPACK(data)
                        track_us = time_ns // 1000
                        last_us = max(last_us, track_us)
                        yield new(ImuSample, (acc_ns // 1000, gyro_ns // 1000, (ax, ay, az),
                                              (gx, gy, gz), _NAN, track_us, pos, "imu"))
                        continue
                    if run:
                        last_us = max(last_us, run[-1][1] // 1000)
                        yield _imu_run(run)
                        run = []
                    kind = by_number.get(track)
                    if kind is None:
                        continue
                    if damaged and not keep_damaged:
                        report.skipped[kind] += 1
                        continue
                    got = self._frames_of(kind, time_ns, pos, data, report)
                    if got:
                        last_us = max(last_us, time_ns // 1000)
                        yield from got
            except OSError as err:
                report.problems.append(f"reading stopped near byte {walker.pos} "
                                       f"({type(err).__name__}: {err})")
            if run:  # the samples after the last image (or before reading stopped)
                last_us = max(last_us, run[-1][1] // 1000)
                yield _imu_run(run)
            completed = True
        finally:
            if last_us >= 0:
                report.last_track_time_us = last_us
            _end_pass(walker, report, completed=completed)

    def _begin_pass(self, kinds: Iterable[str] | None) -> tuple[ReadReport, dict[int, str], int]:
        """(the new pass's report, kind by track number, the IMU's track number or -1)."""
        wanted = set(kinds) if kinds is not None else set(TRACK_NAMES)
        unknown = wanted - set(TRACK_NAMES)
        if unknown:
            raise ValueError(f"unknown kinds {sorted(unknown)}; choose from "
                             f"{', '.join(TRACK_NAMES)}")
        report = ReadReport(self.path)
        self.report = report
        by_number = {t.track_number: k for k, t in self.info.tracks.items()
                     if k in wanted and t.track_number}
        if not self._pools:
            self._pools = {k: _ImagePool((t.height_px, t.width_px))
                           for k, t in self.info.tracks.items() if k in ("depth", "ir")}
        imu = self.info.tracks.get("imu")
        imu_number = imu.track_number if imu is not None and "imu" in wanted else 0
        return report, by_number, imu_number or -1  # 0: the Tracks could not be walked

    def _frames_of(self, kind: str, track_ns: int, pos: int, data: memoryview,
                   report: ReadReport) -> list[Frame]:
        """The frame(s) of one block, counted in ``report``; none when it is not whole."""
        track_us = track_ns // 1000
        device_us = (track_ns + self.info.start_offset_us * 1000) // 1000
        if kind == "imu":
            try:
                samples = parse_imu_block(data, track_time_us=track_us, byte_offset=pos)
            except ValueError as err:
                return self._skip(report, kind, f"IMU block at byte {pos}: {err}")
            report.counts["imu"] += len(samples)
            return list(samples)
        frame: Frame
        if kind in ("depth", "ir"):
            t = self.info.tracks[kind]
            expected = t.width_px * t.height_px * 2
            if len(data) != expected:
                return self._skip(report, kind, (
                    f"{TRACK_NAMES[kind]} block at byte {pos} (track time {track_us} us) has "
                    f"{len(data)} bytes, not {t.width_px}x{t.height_px}x2 = {expected}"))
            img = self._pools[kind].take()  # b16g is big-endian: one conversion, no view
            src = np.frombuffer(data, np.uint8)
            if src.ctypes.data & 1:  # an odd address: numpy's byte swap is 4x slower there
                scratch = self._scratch(len(data))
                scratch[:] = src
                src = scratch
            np.copyto(img, src.view(">u2").reshape(img.shape))
            frame = (DepthFrame(device_us, track_us, img, pos) if kind == "depth"
                     else IrFrame(device_us, track_us, img, pos))
        else:
            tc = self.info.tracks["color"]
            fmt = self.info.color_format or "MJPG"
            w, h = tc.width_px, tc.height_px
            raw_size = {"NV12": w * h * 3 // 2, "YUY2": w * h * 2, "BGRA32": w * h * 4}.get(fmt)
            if fmt == "MJPG":
                if data[:2] != _JPEG_SOI:
                    return self._skip(report, kind, (
                        f"COLOR block at byte {pos} (track time {track_us} us) is not a JPEG "
                        "(no start-of-image marker)"))
                if _JPEG_EOI not in bytes(data[-64:]):
                    report.problems.append(f"COLOR block at byte {pos} (track time {track_us} "
                                           "us): the JPEG has no end-of-image marker; "
                                           "delivered as recorded")
            elif raw_size is not None and len(data) != raw_size:
                return self._skip(report, kind, (
                    f"COLOR block at byte {pos} (track time {track_us} us) has {len(data)} "
                    f"bytes, not {raw_size} for {fmt} {w}x{h}"))
            frame = ColorFrame(device_us, track_us, bytes(data), fmt, w, h, pos)
        report.counts[kind] += 1
        return [frame]

    def _scratch(self, n: int) -> np.ndarray:
        buf = self._scratch_buf
        if buf is None or len(buf) < n:
            buf = self._scratch_buf = np.empty(n, np.uint8)
        return buf[:n]

    @staticmethod
    def _skip(report: ReadReport, kind: str, problem: str) -> list[Frame]:
        report.skipped[kind] += 1
        report.problems.append(problem)
        return []

    def imu_samples(self) -> Iterator[ImuSample]:
        """The IMU samples in order (``k4a_playback_get_next_imu_sample``)."""
        for f in self.frames(["imu"]):
            if isinstance(f, ImuSample):
                yield f

    def captures(self) -> Iterator[Capture]:
        """Images grouped into captures, as ``k4a_playback_get_next_capture`` does.

        Images go into one capture when their times, depth and IR moved back by the depth
        delay, are within half a frame period of the capture's first image and its slot is
        free.
        """
        half_us = self.info.frame_period_us // 2
        delay_us = self.info.depth_delay_us
        slots: dict[str, Any] = {}
        sync_us: int | None = None
        for f in self.frames(["color", "depth", "ir"]):
            t = f.device_time_us - (delay_us if f.kind in ("depth", "ir") else 0)
            if sync_us is not None and (f.kind in slots or abs(t - sync_us) > half_us):
                yield Capture(slots.get("color"), slots.get("depth"), slots.get("ir"))
                slots, sync_us = {}, None
            if sync_us is None:
                sync_us = t
            slots[f.kind] = f
        if slots:
            yield Capture(slots.get("color"), slots.get("depth"), slots.get("ir"))

    # -- context manager ----------------------------------------------------------------------

    def close(self) -> None:
        """Nothing stays open between passes; kept for symmetry with ``with``."""

    def __enter__(self) -> MkvRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        i = self.info
        return (f"<MkvRecording {self.path.name} {i.color_format} {i.color_resolution} "
                f"{i.depth_mode} {i.fps:g} fps {i.length_us} us>")


def open_recording(path: str | Path, *, calibration_json: bytes | str | Path | None = None,
                   verify_crc: bool = True, keep_damaged: bool = False) -> MkvRecording:
    """Open an Azure Kinect recording (see :class:`MkvRecording`)."""
    return MkvRecording(path, calibration_json=calibration_json, verify_crc=verify_crc,
                           keep_damaged=keep_damaged)
