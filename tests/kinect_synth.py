"""Synthetic Azure Kinect recordings in two layouts (tests and benchmarks).

- ``k4arecorder``: the layout Microsoft's recorder writes, as the real fixture shows it: an
  EBML header and one Segment of known size with a SeekHead, ``Info`` (``TimecodeScale`` 1000
  ns, so block times are microseconds), ``Tracks`` (``COLOR`` as ``V_MS/VFW/FOURCC`` with a
  40-byte BITMAPINFOHEADER of FourCC ``MJPG``/``NV12``/``YUY2``, ``DEPTH`` and ``IR`` of FourCC
  ``b16g``, each with its ``DefaultDuration``; ``IMU`` as ``S_K4A/IMU``), the calibration
  attachment, ``Tags`` with a ``CRC-32`` (``K4A_*``, per track by ``TagTrackUID``), then one
  cluster per capture with a ``CRC-32`` child, the capture's ``SimpleBlock``\\ s and the IMU
  samples of its period as ``BlockGroup``\\ s (one 40-byte record each, ``BlockDuration``
  1), and ``Cues``. :func:`write_k4arecorder_mkv` writes it; Microsoft's playback library plays
  it (see ``benchmarks/bench_kinect_read.py``).
- ``ffmpeg``: what PyAV's Matroska muxer writes for the same tracks (``V_MJPEG``, clusters of
  several frames, no CRC-32, no IMU track); :func:`give_b16g` gives its raw tracks the FourCC.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["LAYOUTS", "SynthCapture", "give_b16g", "imu_samples", "vint_at",
           "write_k4arecorder_mkv"]

#: The layouts every synthetic-recording test runs on.
LAYOUTS = ("k4arecorder", "ffmpeg")

#: What a cluster may span, us: block times are signed 16-bit offsets from the cluster's.
_MAX_REL_US = 32_767


def vint_at(data: bytes | bytearray, pos: int) -> tuple[int, int]:
    first = data[pos]
    length = 9 - first.bit_length()
    value = first & ((0x80 >> (length - 1)) - 1)
    for b in data[pos + 1:pos + length]:
        value = (value << 8) | b
    return value, length


def give_b16g(path: Path) -> None:
    """FFmpeg writes 16-bit raw tracks without a FourCC; give them k4arecorder's ``b16g``."""
    data = bytearray(path.read_bytes())
    pos = 0
    while True:  # the Tracks element itself, not its ID inside the SeekHead
        pos = data.find(b"\x16\x54\xae\x6b", pos + 1)
        assert pos > 0
        if data[pos - 3:pos - 1] != b"\x53\xab":
            break
    size, sl = vint_at(data, pos + 4)
    start, end = pos + 4 + sl, pos + 4 + sl + size
    p = start
    while (i := data.find(b"\x63\xa2", p, end)) >= 0:  # CodecPrivate: BITMAPINFOHEADER
        csize, cl = vint_at(data, i + 2)
        bmp = i + 2 + cl
        if csize >= 40 and data[bmp + 14:bmp + 16] == b"\x10\x00":
            data[bmp + 16:bmp + 20] = b"b16g"
        p = bmp + csize
    if data[start] == 0xBF:  # keep the Tracks CRC-32 right
        data[start + 2:start + 6] = zlib.crc32(bytes(data[start + 6:end])).to_bytes(4, "little")
    path.write_bytes(bytes(data))


# -- EBML writing ---------------------------------------------------------------------------------


def _id(eid: int) -> bytes:
    return eid.to_bytes((eid.bit_length() + 7) // 8, "big")


def _size(n: int, length: int | None = None) -> bytes:
    if length is None:
        length = 1
        while n >= (1 << (7 * length)) - 1:
            length += 1
    return ((1 << (7 * length)) | n).to_bytes(length, "big")


def _el(eid: int, payload: bytes) -> bytes:
    return _id(eid) + _size(len(payload)) + payload


def _u(eid: int, value: int) -> bytes:
    return _el(eid, value.to_bytes(max(1, (value.bit_length() + 7) // 8), "big"))


def _s(eid: int, text: str) -> bytes:
    return _el(eid, text.encode())


def _crc_el(eid: int, payload: bytes) -> bytes:
    """An element whose first child is the CRC-32 of the rest, as libmatroska writes it."""
    return _el(eid, b"\xbf\x84" + zlib.crc32(payload).to_bytes(4, "little") + payload)


def _bitmapinfoheader(width: int, height: int, bits: int, fourcc: bytes, size: int) -> bytes:
    return struct.pack("<IiiHH4sIiiII", 40, width, height, 1, bits, fourcc, size, 0, 0, 0, 0)


@dataclass(frozen=True)
class SynthCapture:
    """One capture to write: any image may be None (the track then has no block)."""

    color: bytes | None
    depth_mm: np.ndarray | None
    ir_counts: np.ndarray | None


def imu_samples(start_offset_ns: int, length_us: int, rate_hz: float) -> Iterator[
        tuple[int, bytes]]:
    """(track time us, 40-byte record) of IMU samples at ``rate_hz`` over the recording.

    Acceleration is gravity along -z plus a 1 Hz wobble, in m/s^2; angular velocity a 0.5 Hz
    sine, rad/s; the gyroscope's timestamp 100 us after the accelerometer's.
    """
    rec = struct.Struct("<Q3fQ3f")
    period_us = 1e6 / rate_hz
    for i in range(int(length_us / period_us) + 1):
        t_us = round(i * period_us)
        s = t_us / 1e6
        acc_ns = start_offset_ns + t_us * 1000
        yield t_us, rec.pack(acc_ns, 0.1 * math.sin(2 * math.pi * s), 0.0, -9.81,
                             acc_ns + 100_000, 0.0, 0.02 * math.sin(math.pi * s), 0.0)


_UIDS = {"COLOR": 0x0324_4080_9F71_DFD2, "DEPTH": 0x0651_47E6_D36F_4632,
         "IR": 0x01D6_C177_4687_99B5, "IMU": 0x051C_EFC4_7826_651A}
_ATTACHMENT_UID = 0x0F9B_CA6A_FC51_2439


def _tracks(color_format: str | None, color_size_px: tuple[int, int],
            depth_size_px: tuple[int, int], fps: float, imu: bool) -> tuple[bytes, dict[str, int]]:
    """(the Tracks element's payload, track name -> number)."""
    numbers: dict[str, int] = {}
    entries = []
    cw, ch = color_size_px
    dw, dh = depth_size_px
    if color_format is not None:
        numbers["COLOR"] = 1
        bits, size = {"MJPG": (24, cw * ch * 3), "NV12": (12, cw * ch * 3 // 2),
                      "YUY2": (16, cw * ch * 2)}[color_format]
        entries.append(("COLOR", _bitmapinfoheader(cw, ch, bits, color_format.encode(), size),
                        cw, ch))
    for name in ("DEPTH", "IR"):
        numbers[name] = len(numbers) + 1
        entries.append((name, _bitmapinfoheader(dw, dh, 16, b"b16g", dw * dh * 2), dw, dh))
    default_duration = _u(0x23E383, round(1e9 / fps))
    tracks = b""
    for name, bmp, w, h in entries:
        tracks += _el(0xAE, _u(0xD7, numbers[name]) + _u(0x73C5, _UIDS[name]) + _u(0x83, 1)
                      + _s(0x86, "V_MS/VFW/FOURCC") + _s(0x536E, name) + _el(0x63A2, bmp)
                      + default_duration + _el(0xE0, _u(0xB0, w) + _u(0xBA, h)))
    if imu:
        numbers["IMU"] = len(numbers) + 1
        tracks += _el(0xAE, _u(0xD7, numbers["IMU"]) + _u(0x73C5, _UIDS["IMU"])
                      + _u(0x83, 0x11) + _s(0x86, "S_K4A/IMU") + _s(0x536E, "IMU"))
    return tracks, numbers


def _tag(key: str, value: str, track: str | None = None, attachment: int = 0) -> bytes:
    targets = b""
    if track is not None:
        targets = _s(0x63CA, "TRACK") + _u(0x63C5, _UIDS[track])
    elif attachment:
        targets = _s(0x63CA, "ATTACHMENT") + _u(0x63C6, attachment)
    return _el(0x7373, _el(0x63C0, targets) + _el(0x67C8, _s(0x45A3, key) + _s(0x4487, value)))


def _k4a_tags(numbers: dict[str, int], modes: dict[str, str], *, start_offset_ns: int,
              depth_delay_ns: int, calibration: bool) -> bytes:
    tags = b""
    for name in numbers:
        tags += _tag(f"K4A_{name}_TRACK", str(_UIDS[name]), name)
        tags += _tag(f"K4A_{name}_MODE", modes[name], name)
    tags += (_tag("K4A_DEPTH_DELAY_NS", str(depth_delay_ns))
             + _tag("K4A_WIRED_SYNC_MODE", "STANDALONE")
             + _tag("K4A_DEVICE_SERIAL_NUMBER", "000000000000")
             + _tag("K4A_START_OFFSET_NS", str(start_offset_ns)))
    if calibration:
        tags += _tag("K4A_CALIBRATION_FILE", "calibration.json", attachment=_ATTACHMENT_UID)
    return tags


def _cluster(t_us: int, cap: SynthCapture, numbers: dict[str, int], delay_us: int,
             imu: list[tuple[int, bytes]]) -> bytes:
    """One capture's cluster: CRC-32, Timecode, its blocks and ``imu`` in time order."""
    blocks: list[tuple[int, bytes]] = []
    for t_imu, rec in imu:
        rel = max(-_MAX_REL_US, min(_MAX_REL_US, t_imu - t_us))
        blocks.append((t_imu, _el(0xA0, _el(0xA1, _size(numbers["IMU"])
                                            + struct.pack(">hB", rel, 0) + rec)
                                  + _u(0x9B, 1))))
    payloads = [("COLOR", 0, cap.color)] if cap.color is not None else []
    for name, img in (("DEPTH", cap.depth_mm), ("IR", cap.ir_counts)):
        if img is not None:
            payloads.append((name, delay_us, img.astype(">u2").tobytes()))
    for name, delay, data in payloads:
        blocks.append((t_us + delay, _el(0xA3, _size(numbers[name])
                                         + struct.pack(">hB", delay, 0x80) + data)))
    blocks.sort(key=lambda b: b[0])
    return _crc_el(0x1F43B675, _u(0xE7, t_us) + b"".join(b for _t, b in blocks))


def _seekhead(positions: dict[int, int]) -> bytes:  # fixed size: 8-byte positions
    return _el(0x114D9B74, b"".join(
        _el(0x4DBB, _el(0x53AB, _id(eid)) + _el(0x53AC, pos.to_bytes(8, "big")))
        for eid, pos in positions.items()))


def write_k4arecorder_mkv(path: Path, captures: Iterable[SynthCapture], *, fps: float = 30.0,
                          color_format: str | None = "MJPG",
                          color_size_px: tuple[int, int] = (1280, 720),
                          depth_size_px: tuple[int, int] = (640, 576),
                          calibration: bytes | None = None, k4a_tags: bool = True,
                          start_offset_ns: int = 1_000_000_000, depth_delay_ns: int = 0,
                          imu_rate_hz: float = 1600.0, depth_mode: str = "NFOV_UNBINNED",
                          date_utc_ns: int = 0) -> Path:
    """Write ``captures`` as ``k4arecorder`` lays a recording out (see the module docstring).

    Capture ``i`` is at track time ``round(i * 1e6 / fps)`` us (device time: plus
    ``start_offset_ns``); depth and IR ``depth_delay_ns`` later. Its cluster holds the IMU
    samples from half a frame period before it to half a period after. ``imu_rate_hz`` 0
    writes no IMU track. ``date_utc_ns`` is the ``DateUTC`` (ns since 2001-01-01, Matroska's
    epoch).
    """
    caps = list(captures)
    period_us = 1e6 / fps
    times_us = [round(i * period_us) for i in range(len(caps))]
    length_us = times_us[-1] + round(period_us) if caps else 0
    tracks, numbers = _tracks(color_format, color_size_px, depth_size_px, fps, imu_rate_hz > 0)
    modes = {"COLOR": f"{color_format}_{color_size_px[1]}P", "DEPTH": depth_mode,
             "IR": "ACTIVE", "IMU": "ON"}
    tags = _k4a_tags(numbers, modes, start_offset_ns=start_offset_ns,
                     depth_delay_ns=depth_delay_ns,
                     calibration=calibration is not None) if k4a_tags else b""
    info = (_u(0x2AD7B1, 1000) + _s(0x4D80, "libmatroska-1.4.9") + _s(0x5741, "k4arecord-1.4.1")
            + _el(0x4461, date_utc_ns.to_bytes(8, "big", signed=True))
            + _s(0x7BA9, "Azure Kinect") + _el(0x4489, struct.pack(">d", float(length_us))))
    head = [(0x1549A966, _el(0x1549A966, info)), (0x1654AE6B, _el(0x1654AE6B, tracks))]
    if calibration is not None:
        head.append((0x1941A469, _el(0x1941A469, _el(0x61A7, (
            _s(0x466E, "calibration.json") + _s(0x4660, "application/octet-stream")
            + _el(0x465C, calibration) + _u(0x46AE, _ATTACHMENT_UID))))))
    if tags:
        head.append((0x1254C367, _crc_el(0x1254C367, tags)))
    seek_len = len(_seekhead(dict.fromkeys([eid for eid, _ in head] + [0x1C53BB6B], 0)))
    positions = {}
    at = seek_len
    for eid, blob in head:
        positions[eid] = at
        at += len(blob)
    imu = list(imu_samples(start_offset_ns, length_us, imu_rate_hz)) if imu_rate_hz > 0 else []
    ebml = _el(0x1A45DFA3, _u(0x4286, 1) + _u(0x42F7, 1) + _u(0x42F2, 4) + _u(0x42F3, 8)
               + _s(0x4282, "matroska") + _u(0x4287, 2) + _u(0x4285, 2))
    cues = b""
    with open(path, "wb") as f:
        f.write(ebml + _id(0x18538067) + _size(0, 8))
        seg_start = f.tell()
        f.write(b"\0" * seek_len + b"".join(blob for _eid, blob in head))
        for i, cap in enumerate(caps):
            end_us = times_us[i] + round(period_us / 2)
            mine = [s for s in imu if s[0] < end_us]
            imu = imu[len(mine):]
            cues += _el(0xBB, _u(0xB3, times_us[i]) + _el(0xB7, _u(0xF7, 1)
                                                           + _u(0xF1, f.tell() - seg_start)))
            f.write(_cluster(times_us[i], cap, numbers, depth_delay_ns // 1000, mine))
        positions[0x1C53BB6B] = f.tell() - seg_start
        f.write(_el(0x1C53BB6B, cues))
        end = f.tell()
        f.seek(seg_start - 8)
        f.write(_size(end - seg_start, 8))
        f.write(_seekhead(positions))
    return path
