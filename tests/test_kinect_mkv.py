"""Azure Kinect MKV reader: equal to the SDK's decode of the real recording, and robust to
truncated, damaged and foreign files.

The SDK reference values below were produced by libk4arecord through ``pyk4a-bundle`` 1.5.0.1
(``PyK4APlayback``) on the fixture, in a throwaway virtual environment; the suite does not need
the SDK. The configuration, timestamps, sizes and intrinsics are also in the fixture's README.
"""

from __future__ import annotations

import fractions
import hashlib
import json
import math
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devices.kinect.frames import (
    IMU_RECORD,
    ColorFrame,
    DepthFrame,
    ImuSample,
    IrFrame,
    KinectRecordingError,
    parse_imu_block,
)
from devices.kinect.mkv import MkvRecording, open_recording
from tests.kinect_synth import LAYOUTS, SynthCapture, give_b16g, write_k4arecorder_mkv
from tests.test_kinect_calibration import made_up_json

FIXTURE = (Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "azure-kinect"
           / "recording.mkv")

#: What libk4arecord (pyk4a-bundle 1.5.0.1) decodes from the fixture.
SDK = {
    "start_offset_us": 336277,
    "length_us": 463945,
    "capture_device_time_us": 800222,
    "color_bytes": 217095,
    "color_sha256": "17d40c3d8495c985dc4621f344160d6cf88f42224f23557a9f07859f3a90feb0",
    # sha256 of the uint16 images as little-endian bytes
    "depth_sha256": "912df5eb8893c54b6d82443224a5e1d35c3098b080f00d58ad953ca311113793",
    "ir_sha256": "b622982a8f33733e0a7c4cfe5b2a0719472a293c6ec6911aa928e87713a00b73",
    "depth_sum": 380924829,
    "depth_at_288_320": 1939,
    "ir_sum": 1041828584,
    "imu": {"acc_timestamp": 336277, "gyro_timestamp": 336277,
            "acc_sample": (-2.888193130493164, -0.19380511343479156, -9.43713665008545),
            "gyro_sample": (-0.0010146003914996982, -0.0019477708265185356,
                            0.00602347869426012)},
}


@pytest.fixture(scope="module")
def fixture_path() -> Path:
    if not FIXTURE.is_file():
        pytest.skip(f"the Azure Kinect fixture {FIXTURE} is absent (shared/ is not laid out "
                    "beside the repository)")
    return FIXTURE


@pytest.fixture(scope="module")
def fixture_bytes(fixture_path: Path) -> bytes:
    return fixture_path.read_bytes()


@pytest.fixture(scope="module")
def rec(fixture_path: Path) -> MkvRecording:
    return open_recording(fixture_path)


@pytest.fixture(scope="module")
def frames(rec: MkvRecording) -> dict[str, list]:
    out: dict[str, list] = {"color": [], "depth": [], "ir": [], "imu": []}
    for f in rec.frames():
        out[f.kind].append(f)
    assert rec.report.complete, rec.report.summary()
    return out


def sha_u16(img: np.ndarray) -> str:
    return hashlib.sha256(img.astype("<u2").tobytes()).hexdigest()


# -- synthetic recordings made with PyAV ----------------------------------------------------------


def frame_time_us(i: int, fps: int, layout: str) -> int:
    """Track time of frame ``i``: microseconds in k4arecorder's layout, ms in FFmpeg's."""
    if layout == "k4arecorder":
        return round(i * 1e6 / fps)
    return round(i * 1000 / fps) * 1000


def _test_images(i: int, color: str | None, depth_value_mm: int
                 ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    rgb = None
    if color is not None:
        rgb = np.zeros((720, 1280, 3), np.uint8)
        rgb[..., 0] = 40 * i
        rgb[..., 1] = 128
    return (rgb, np.full((576, 640), depth_value_mm + i, np.uint16),
            np.full((576, 640), 100 + i, np.uint16))


def _make_k4arecorder_layout(path: Path, *, color: str | None, frames: int,
                             calibration: bytes | None, k4a_tags: bool, start_offset_ns: int,
                             depth_delay_ns: int, depth_value_mm: int, fps: int) -> Path:
    import av

    enc = None
    if color == "mjpeg":
        enc = av.CodecContext.create("mjpeg", "w")
        enc.width, enc.height, enc.pix_fmt = 1280, 720, "yuvj420p"
        enc.time_base = fractions.Fraction(1, fps)
    caps = []
    for i in range(frames):
        rgb, depth, ir = _test_images(i, color, depth_value_mm)
        data = None
        if rgb is not None:
            f = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            if enc is not None:
                f = f.reformat(format="yuvj420p")
                f.pts = i
                data = b"".join(bytes(p) for p in enc.encode(f))
            else:
                data = f.reformat(format=color).to_ndarray().tobytes()
        caps.append(SynthCapture(data, depth, ir))
    fmt = {"mjpeg": "MJPG", "nv12": "NV12", "yuyv422": "YUY2", None: None}[color]
    return write_k4arecorder_mkv(path, caps, fps=fps, color_format=fmt,
                                 calibration=calibration, k4a_tags=k4a_tags,
                                 start_offset_ns=start_offset_ns, depth_delay_ns=depth_delay_ns)


def make_k4a_mkv(path: Path, *, color: str | None = "mjpeg", frames: int = 4,
                 calibration: bytes | None = None, k4a_tags: bool = True,
                 start_offset_ns: int = 1_000_000_000, depth_delay_ns: int = 0,
                 depth_value_mm: int = 1000, fps: int = 30, layout: str = "ffmpeg") -> Path:
    """A small Azure Kinect MKV: COLOR (MJPG, NV12 or YUY2), DEPTH and IR tracks.

    Frame ``i`` has depth ``depth_value_mm + i`` everywhere, IR ``100 + i`` and a colour image
    whose red channel is ``40 * i``. The depth track is written ``depth_delay_ns`` after
    colour. ``layout`` ``k4arecorder`` writes Microsoft's recorder's layout (with an IMU
    track at 1.6 kHz, times in us), ``ffmpeg`` PyAV's muxer's (no IMU, times in ms).
    """
    import av

    if layout == "k4arecorder":
        return _make_k4arecorder_layout(
            path, color=color, frames=frames, calibration=calibration, k4a_tags=k4a_tags,
            start_offset_ns=start_offset_ns, depth_delay_ns=depth_delay_ns,
            depth_value_mm=depth_value_mm, fps=fps)

    out = av.open(str(path), "w", format="matroska", options={"allow_raw_vfw": "1"})
    if k4a_tags:
        out.metadata["K4A_START_OFFSET_NS"] = str(start_offset_ns)
        out.metadata["K4A_DEPTH_DELAY_NS"] = str(depth_delay_ns)
        out.metadata["K4A_WIRED_SYNC_MODE"] = "STANDALONE"
    streams = []
    if color is not None:
        c = out.add_stream("mjpeg" if color == "mjpeg" else "rawvideo", rate=fps)
        c.width, c.height = 1280, 720
        c.pix_fmt = {"mjpeg": "yuvj420p", "nv12": "nv12", "yuyv422": "yuyv422"}[color]
        c.codec_context.time_base = fractions.Fraction(1, 1000)
        c.metadata["title"] = "COLOR"
        if k4a_tags:
            c.metadata["K4A_COLOR_MODE"] = {"mjpeg": "MJPG", "nv12": "NV12",
                                            "yuyv422": "YUY2"}[color] + "_720P"
        streams.append(("color", c))
    for name in ("DEPTH", "IR"):
        s = out.add_stream("rawvideo", rate=fps)
        s.codec_context.time_base = fractions.Fraction(1, 1000)
        s.width, s.height, s.pix_fmt = 640, 576, "gray16be"
        # k4arecorder's fourcc, set explicitly: left to the muxer, the tag came out as plain
        # BI_RGB (read back as rgb555le) in one full-suite run
        s.codec_context.codec_tag = "b16g"
        s.metadata["title"] = name
        if k4a_tags:
            s.metadata[f"K4A_{name}_MODE"] = "NFOV_UNBINNED" if name == "DEPTH" else "ACTIVE"
        streams.append((name.lower(), s))
    if calibration is not None:
        out.add_attachment("calibration.json", "application/octet-stream", calibration)
    tb = fractions.Fraction(1, 1000)
    delay_ms = depth_delay_ns // 1_000_000
    for i in range(frames):
        t_ms = round(i * 1000 / fps)
        for kind, s in streams:
            if kind == "color":
                rgb = np.zeros((720, 1280, 3), np.uint8)
                rgb[..., 0] = 40 * i
                rgb[..., 1] = 128
                f = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format=s.pix_fmt)
                f.pts = t_ms
            else:
                value = depth_value_mm + i if kind == "depth" else 100 + i
                f = av.VideoFrame.from_ndarray(np.full((576, 640), value, np.uint16),
                                               format="gray16be")
                f.pts = t_ms + delay_ms
            f.time_base = tb
            for p in s.encode(f):
                out.mux(p)
    for _kind, s in streams:
        for p in s.encode():
            out.mux(p)
    out.close()
    give_b16g(path)
    return path


# -- equal to the SDK -----------------------------------------------------------------------------


def test_configuration_equals_the_sdks(rec: MkvRecording) -> None:
    i = rec.info
    assert (i.color_format, i.color_resolution) == ("MJPG", "720P")
    assert (i.tracks["color"].width_px, i.tracks["color"].height_px) == (1280, 720)
    assert i.depth_mode == "NFOV_UNBINNED"
    assert (i.tracks["depth"].width_px, i.tracks["depth"].height_px) == (640, 576)
    assert i.fps == 5.0 and i.frame_period_us == 200_000
    assert set(i.tracks) == {"color", "depth", "ir", "imu"} and i.imu_enabled
    assert i.ir_mode == "ACTIVE"
    assert i.wired_sync_mode == "STANDALONE"
    assert i.start_offset_us == SDK["start_offset_us"]
    assert i.length_us == SDK["length_us"]
    assert i.depth_delay_us == 0 and i.subordinate_delay_us == 0
    assert i.serial_number == "001514394512"
    assert i.creation_time_utc.startswith("2020-08-31T15:20:37")


def test_the_one_capture_equals_the_sdks_decode(rec: MkvRecording) -> None:
    caps = list(rec.captures())
    assert len(caps) == 1
    cap = caps[0]
    assert cap.color is not None and cap.depth is not None and cap.ir is not None
    ts = SDK["capture_device_time_us"]
    assert cap.depth.device_time_us == cap.color.device_time_us == cap.ir.device_time_us == ts
    assert cap.color.track_time_us == ts - SDK["start_offset_us"]
    d = cap.depth.depth_mm
    assert d.shape == (576, 640) and d.dtype == np.uint16
    assert sha_u16(d) == SDK["depth_sha256"]
    assert int(d.sum(dtype=np.int64)) == SDK["depth_sum"]
    assert int(d[288, 320]) == SDK["depth_at_288_320"]
    ir = cap.ir.ir_counts
    assert ir.shape == (576, 640) and ir.dtype == np.uint16
    assert sha_u16(ir) == SDK["ir_sha256"]
    assert int(ir.sum(dtype=np.int64)) == SDK["ir_sum"]
    assert len(cap.color.data) == SDK["color_bytes"]
    assert hashlib.sha256(cap.color.data).hexdigest() == SDK["color_sha256"]


def test_colour_is_the_jpeg_as_recorded(frames: dict[str, list], fixture_bytes: bytes) -> None:
    (c,) = frames["color"]
    assert isinstance(c, ColorFrame) and c.format == "MJPG"
    start = c.byte_offset + 4  # after the block header: track, relative time, flags
    assert c.data == fixture_bytes[start:start + len(c.data)]
    assert c.data[:2] == b"\xff\xd8" and c.data[-2:] == b"\xff\xd9"
    rgb = c.to_rgb()
    assert rgb.shape == (720, 1280, 3) and rgb.dtype == np.uint8
    assert 20 < float(rgb.mean()) < 235  # a real picture, not a blank


def test_depth_is_the_big_endian_track_as_millimetres(frames: dict[str, list],
                                                      fixture_bytes: bytes) -> None:
    (d,) = frames["depth"]
    assert isinstance(d, DepthFrame)
    start = d.byte_offset + 4
    raw = np.frombuffer(fixture_bytes[start:start + 640 * 576 * 2], ">u2")
    assert np.array_equal(d.depth_mm.ravel(), raw)
    assert d.depth_mm.dtype.byteorder in "=<|"  # native uint16, ready for numpy maths


def test_imu_sample_equals_the_sdks(frames: dict[str, list]) -> None:
    (s,) = frames["imu"]
    assert isinstance(s, ImuSample)
    ref = SDK["imu"]
    assert s.acc_time_us == ref["acc_timestamp"] and s.gyro_time_us == ref["gyro_timestamp"]
    assert s.acc_mps2 == pytest.approx(ref["acc_sample"], abs=0)
    assert s.gyro_radps == pytest.approx(ref["gyro_sample"], abs=0)
    assert math.isnan(s.temperature_c)  # not recorded; the SDK also returns NaN
    assert 9.0 < float(np.linalg.norm(s.acc_mps2)) < 10.6  # gravity


def test_calibration_attachment_is_the_raw_json(rec: MkvRecording,
                                                fixture_bytes: bytes) -> None:
    raw = rec.calibration_json
    assert raw in fixture_bytes
    doc = json.loads(raw)
    assert doc["CalibrationInformation"]["Metadata"]["SerialId"] == rec.info.serial_number
    assert rec.info.calibration_file == "calibration.json"


def test_imu_blocks_of_several_records_and_partial_ones() -> None:
    recs = np.zeros(3, IMU_RECORD)
    recs["acc_timestamp_ns"] = [1_000_999, 2_000_000, 3_000_000]
    recs["gyro_timestamp_ns"] = [1_500_000, 2_500_000, 3_500_000]
    recs["acc_mps2"] = [[0, 0, 9.8], [1, 2, 3], [4, 5, 6]]
    recs["gyro_radps"][2] = [0.5, -0.25, 0.125]
    samples = parse_imu_block(recs.tobytes(), track_time_us=7, byte_offset=99)
    assert [s.acc_time_us for s in samples] == [1000, 2000, 3000]  # ns // 1000, as the SDK
    assert [s.gyro_time_us for s in samples] == [1500, 2500, 3500]
    assert samples[1].acc_mps2 == (1.0, 2.0, 3.0)
    assert samples[2].gyro_radps == (0.5, -0.25, 0.125)
    with pytest.raises(ValueError, match="not a multiple of 40"):
        parse_imu_block(recs.tobytes()[:-1])


# -- truncated and damaged copies -----------------------------------------------------------------


def _read_all(path: Path, **kw: object) -> tuple[MkvRecording, dict[str, list]]:
    r = open_recording(path, **kw)  # type: ignore[arg-type]
    out: dict[str, list] = {"color": [], "depth": [], "ir": [], "imu": []}
    for f in r.frames():
        out[f.kind].append(f)
    return r, out


@pytest.mark.parametrize(("cut_in", "whole"), [
    ("color", {"imu"}),
    ("depth", {"imu", "color"}),
    ("ir", {"imu", "color", "depth"}),
    ("end", {"imu", "color", "depth", "ir"}),
    ("between", {"imu"}),  # exactly at the image cluster: nothing overflows, the end is gone
])
def test_a_truncated_copy_reads_what_is_whole_and_says_where(
        tmp_path: Path, fixture_bytes: bytes, frames: dict[str, list], cut_in: str,
        whole: set[str]) -> None:
    if cut_in == "end":
        cut = len(fixture_bytes) - 5  # inside the Cues at the very end
    elif cut_in == "between":
        cut = frames["color"][0].byte_offset - 22  # where the image cluster starts
    else:
        block = frames[cut_in][0].byte_offset
        cut = block + 1000
    p = tmp_path / "cut.mkv"
    p.write_bytes(fixture_bytes[:cut])
    r, got = _read_all(p)
    assert {k for k, v in got.items() if v} == whole
    rep = r.report
    assert rep.finished and not rep.complete
    assert rep.truncated_at_byte is not None and rep.truncated_at_byte <= cut
    if cut_in in {"color", "depth", "ir"}:
        # the block that is cut off starts a few header bytes before its data
        assert frames[cut_in][0].byte_offset - 12 <= rep.truncated_at_byte < \
            frames[cut_in][0].byte_offset
        assert f"{cut_in.upper()} block" in rep.problems[0]
    assert f"byte {rep.truncated_at_byte}" in rep.summary()
    assert str(p) in rep.summary()
    for kind in whole:  # what is delivered is exactly what was recorded
        assert _payload(got[kind][0]) == _payload(frames[kind][0])


def _payload(f: object) -> object:
    if isinstance(f, ColorFrame):
        return (f.device_time_us, f.data)
    if isinstance(f, DepthFrame):
        return (f.device_time_us, sha_u16(f.depth_mm))
    if isinstance(f, IrFrame):
        return (f.device_time_us, sha_u16(f.ir_counts))
    assert isinstance(f, ImuSample)
    return (f.acc_time_us, f.gyro_time_us, f.acc_mps2, f.gyro_radps)


def test_a_killed_recorders_file_of_unknown_sizes_reads_to_where_it_ends(
        tmp_path: Path, fixture_bytes: bytes, frames: dict[str, list]) -> None:
    data = bytearray(fixture_bytes)
    assert data[40:44] == bytes.fromhex("18538067")  # the Segment
    data[44:52] = bytes.fromhex("01ffffffffffffff")  # size: unknown (never finalised)
    cluster = frames["color"][0].byte_offset - 22  # the image cluster's ID
    assert data[cluster:cluster + 4] == bytes.fromhex("1f43b675")
    data[cluster + 4:cluster + 7] = bytes.fromhex("3fffff")  # unknown size too
    p = tmp_path / "killed.mkv"
    p.write_bytes(bytes(data[:1_000_000]))
    r, got = _read_all(p)
    assert [len(got[k]) for k in ("imu", "color", "depth", "ir")] == [1, 1, 1, 0]
    assert r.report.truncated_at_byte == frames["ir"][0].byte_offset - 4
    assert "inside the IR block (track time 463945 us)" in r.report.summary()


def test_a_copy_cut_inside_its_header_is_a_clear_error(tmp_path: Path,
                                                       fixture_bytes: bytes) -> None:
    p = tmp_path / "head.mkv"
    p.write_bytes(fixture_bytes[:3000])
    with pytest.raises(KinectRecordingError) as info:
        open_recording(p)
    assert str(p) in str(info.value)
    assert "header" in str(info.value)
    assert "truncated: it ends at byte 3000 of the 1699264" in str(info.value)


def test_flipped_bytes_in_an_image_cluster_fail_its_crc(tmp_path: Path, fixture_bytes: bytes,
                                                        frames: dict[str, list]) -> None:
    pixel = 288 * 640 + 320  # mid-image
    where = frames["depth"][0].byte_offset + 4 + 2 * pixel  # its high byte
    data = bytearray(fixture_bytes)
    data[where] ^= 0xFF
    p = tmp_path / "flip.mkv"
    p.write_bytes(bytes(data))
    r, got = _read_all(p)
    assert len(got["imu"]) == 1  # its own cluster is whole
    assert not got["color"] and not got["depth"] and not got["ir"]
    rep = r.report
    assert rep.skipped == {"color": 1, "depth": 1, "ir": 1, "imu": 0}
    (damage,) = rep.damage
    assert damage.start_byte < frames["color"][0].byte_offset <= where < damage.end_byte
    assert "CRC-32" in damage.what and damage.track_time_us == 463945
    # asked for, the damaged frames are delivered: the flipped pixel shows
    r2, kept = _read_all(p, keep_damaged=True)
    d = kept["depth"][0].depth_mm
    diff = np.argwhere(d != frames["depth"][0].depth_mm)
    assert diff.tolist() == [[288, 320]]
    assert int(d[288, 320]) == int(frames["depth"][0].depth_mm[288, 320]) ^ 0xFF00
    assert not r2.report.complete


def test_flipped_bytes_in_the_imu_cluster_spare_the_images(tmp_path: Path,
                                                           fixture_bytes: bytes,
                                                           frames: dict[str, list]) -> None:
    data = bytearray(fixture_bytes)
    data[frames["imu"][0].byte_offset + 10] ^= 0x01
    p = tmp_path / "imu.mkv"
    p.write_bytes(bytes(data))
    r, got = _read_all(p)
    assert not got["imu"] and len(got["color"]) == len(got["depth"]) == 1
    assert got["color"][0].data == frames["color"][0].data
    assert r.report.broken_at_byte is not None
    assert r.report.broken_at_byte < frames["imu"][0].byte_offset


def test_random_damage_never_crashes(tmp_path: Path, fixture_bytes: bytes) -> None:
    rng = random.Random(20240611)
    n = len(fixture_bytes)
    p = tmp_path / "fuzz.mkv"
    positions = [rng.randrange(n) for _ in range(8)] + [rng.randrange(7400, 7700)
                                                        for _ in range(6)]
    for pos in positions:
        data = bytearray(fixture_bytes)
        for i in range(pos, min(n, pos + rng.choice([1, 4, 16]))):
            data[i] = rng.randrange(256)
        p.write_bytes(bytes(data))
        try:
            r, _got = _read_all(p)
        except KinectRecordingError as err:  # only a clear refusal, naming the file
            assert str(p) in str(err)
            continue
        assert r.report.finished


# -- foreign and incomplete files -----------------------------------------------------------------


def test_a_missing_file_and_a_non_mkv_are_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(KinectRecordingError, match="no such file") as info:
        open_recording(tmp_path / "nope.mkv")
    assert "nope.mkv" in str(info.value)
    txt = tmp_path / "notes.mkv"
    txt.write_text("not a video\n" * 10)
    with pytest.raises(KinectRecordingError, match="not a Matroska") as info:
        open_recording(txt)
    assert str(txt) in str(info.value)


def test_an_mkv_from_another_camera_is_refused_saying_what_is_missing(tmp_path: Path) -> None:
    import av

    p = tmp_path / "webcam.mkv"
    out = av.open(str(p), "w", format="matroska")
    s = out.add_stream("mjpeg", rate=30)
    s.width, s.height, s.pix_fmt = 64, 48, "yuvj420p"
    s.metadata["title"] = "Integrated Camera"
    for i in range(3):
        f = av.VideoFrame.from_ndarray(np.zeros((48, 64, 3), np.uint8), format="rgb24")
        f = f.reformat(format="yuvj420p")
        f.pts = i
        for pk in s.encode(f):
            out.mux(pk)
    for pk in s.encode():
        out.mux(pk)
    out.close()
    with pytest.raises(KinectRecordingError) as info:
        open_recording(p)
    msg = str(info.value)
    assert str(p) in msg
    assert "not an Azure Kinect recording" in msg and "COLOR, DEPTH or IR" in msg
    assert "Integrated Camera" in msg  # what was found instead


@pytest.mark.parametrize("layout", LAYOUTS)
def test_tracks_without_k4a_tags_are_refused(tmp_path: Path, layout: str) -> None:
    p = make_k4a_mkv(tmp_path / "notags.mkv", k4a_tags=False, frames=1, layout=layout)
    with pytest.raises(KinectRecordingError, match="K4A_START_OFFSET_NS") as info:
        open_recording(p)
    assert str(p) in str(info.value)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_recording_without_calibration_is_refused_until_one_is_given(
        tmp_path: Path, layout: str) -> None:
    p = make_k4a_mkv(tmp_path / "nocal.mkv", frames=2, layout=layout)
    with pytest.raises(KinectRecordingError) as info:
        open_recording(p)
    msg = str(info.value)
    assert str(p) in msg and "no calibration" in msg and "calibration.json" in msg
    assert "calibration_json=" in msg  # the fix
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps(made_up_json()))
    r = open_recording(p, calibration_json=cal)
    assert r.calibration().depth.fx_px == pytest.approx(0.49 * 1024)
    assert r.calibration_json == cal.read_bytes()
    assert len([f for f in r.frames() if f.kind == "depth"]) == 2
    with pytest.raises(KinectRecordingError, match="not Azure Kinect calibration JSON"):
        open_recording(p, calibration_json=b'{"something": "else"}')


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize(("color", "fmt"), [("mjpeg", "MJPG"), ("nv12", "NV12"),
                                            ("yuyv422", "YUY2")])
def test_a_synthetic_recording_reads_with_its_times_and_captures(
        tmp_path: Path, color: str, fmt: str, layout: str) -> None:
    p = make_k4a_mkv(tmp_path / f"{color}.mkv", color=color, frames=3,
                     calibration=json.dumps(made_up_json()).encode(),
                     start_offset_ns=2_000_000_000,
                     depth_delay_ns=4_000_000, layout=layout)
    r = open_recording(p)
    assert r.info.color_format == fmt and r.info.depth_delay_us == 4000
    assert r.info.fps == pytest.approx(30.0)
    caps = list(r.captures())
    assert r.report.complete, r.report.summary()
    assert len(caps) == 3  # depth 4 ms after colour is still the same capture
    for i, cap in enumerate(caps):
        assert cap.color is not None and cap.depth is not None and cap.ir is not None
        t_color = 2_000_000 + frame_time_us(i, 30, layout)
        assert cap.color.device_time_us == t_color
        assert cap.depth.device_time_us == cap.ir.device_time_us == t_color + 4000
        assert int(cap.depth.depth_mm[0, 0]) == 1000 + i
        assert np.all(cap.depth.depth_mm == 1000 + i)
        assert np.all(cap.ir.ir_counts == 100 + i)
        rgb = cap.color.to_rgb()
        assert rgb.shape == (720, 1280, 3)
        assert abs(int(rgb[..., 0].mean()) - 40 * i) <= 6  # colour survives the format
        assert abs(int(rgb[..., 1].mean()) - 128) <= 6
    assert isinstance(caps[0].color, ColorFrame) and isinstance(caps[0].ir, IrFrame)


def test_frames_kept_by_the_caller_are_never_overwritten(tmp_path: Path) -> None:
    p = make_k4a_mkv(tmp_path / "keep.mkv", frames=6, layout="k4arecorder",
                     calibration=json.dumps(made_up_json()).encode())
    depth = [f for f in open_recording(p).frames(["depth"]) if isinstance(f, DepthFrame)]
    # six images held at once, more than the reader's pool keeps: each is still its own
    assert [int(f.depth_mm[0, 0]) for f in depth] == [1000, 1001, 1002, 1003, 1004, 1005]
    assert all(np.all(f.depth_mm == 1000 + i) for i, f in enumerate(depth))


def test_the_imu_track_of_the_k4arecorder_layout(tmp_path: Path) -> None:
    p = make_k4a_mkv(tmp_path / "imu.mkv", frames=3, layout="k4arecorder",
                     calibration=json.dumps(made_up_json()).encode())
    r = open_recording(p)
    imu = list(r.imu_samples())
    assert r.report.complete, r.report.summary()
    # 1.6 kHz = every 625 us, in the clusters of the 3 captures: up to the last capture's
    # time (66 667 us) plus half a frame period (16 667 us)
    assert len(imu) == 134
    assert [s.acc_time_us for s in imu[:3]] == [1_000_000, 1_000_625, 1_001_250]
    assert all(s.gyro_time_us == s.acc_time_us + 100 for s in imu)
    assert imu[0].acc_mps2 == pytest.approx((0.0, 0.0, -9.81), abs=1e-6)


def _sample_fields(s: Any) -> tuple[Any, ...]:
    return (s.acc_time_us, s.gyro_time_us, s.acc_mps2, s.gyro_radps, s.track_time_us,
            s.byte_offset)


@pytest.mark.parametrize("kinds", [None, ["imu"], ["depth", "imu"]])
def test_imu_runs_are_the_same_samples_in_the_same_file_order(tmp_path: Path,
                                                              kinds: list[str] | None) -> None:
    from devices.kinect.frames import ImuRun

    p = make_k4a_mkv(tmp_path / "imu.mkv", frames=5, layout="k4arecorder",
                     calibration=json.dumps(made_up_json()).encode())
    r = open_recording(p)
    one = list(r.frames(kinds))
    report_one = r.report
    runs = list(r.frames(kinds, imu_runs=True))
    assert r.report.counts == report_one.counts and r.report.complete
    assert r.report.last_track_time_us == report_one.last_track_time_us
    assert any(isinstance(f, ImuRun) and len(f) > 1 for f in runs)
    assert not any(isinstance(f, ImuSample) for f in runs)
    flat = [x for f in runs for x in (f.samples() if isinstance(f, ImuRun) else [f])]
    assert len(flat) == len(one)
    for a, b in zip(one, flat, strict=True):  # the images where they were, between runs
        assert a.kind == b.kind and a.byte_offset == b.byte_offset
        if isinstance(a, ImuSample):
            assert _sample_fields(a) == _sample_fields(b) and math.isnan(b.temperature_c)


def test_imu_runs_read_with_read_and_cut_files_keep_what_is_whole(tmp_path: Path) -> None:
    from devices.kinect.ebml import Walker
    from devices.kinect.frames import ImuRun

    p = make_k4a_mkv(tmp_path / "imu.mkv", frames=6, layout="k4arecorder",
                     calibration=json.dumps(made_up_json()).encode())
    full = list(open_recording(p).imu_samples())
    # without a mapping the reader reuses one buffer for every cluster: runs are copies
    orig = Walker.__init__

    def unmapped(self: Walker, path: Path, **kw: Any) -> None:
        orig(self, path, **{**kw, "use_mmap": False})

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Walker, "__init__", unmapped)
        got = [x for f in open_recording(p).frames(["imu"], imu_runs=True)
               if isinstance(f, ImuRun) for x in f.samples()]
    assert [_sample_fields(s) for s in got] == [_sample_fields(s) for s in full]
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size * 2 // 3])
    r = open_recording(cut)
    got = [x for f in r.frames(["imu"], imu_runs=True) if isinstance(f, ImuRun)
           for x in f.samples()]
    assert 0 < len(got) < len(full) and not r.report.complete
    assert [_sample_fields(s) for s in got] == [_sample_fields(s) for s in full[:len(got)]]


def test_a_file_cut_while_it_is_read_is_reported_not_a_crash(tmp_path: Path) -> None:
    p = make_k4a_mkv(tmp_path / "cut.mkv", frames=6, layout="k4arecorder",
                     calibration=json.dumps(made_up_json()).encode())
    r = open_recording(p)
    it = r.frames(["depth"])
    first = next(it)
    assert isinstance(first, DepthFrame) and int(first.depth_mm[0, 0]) == 1000
    size = p.stat().st_size
    with open(p, "r+b") as f:  # another process cuts the file in half
        f.truncate(size // 2)
    rest = [f for f in it if isinstance(f, DepthFrame)]
    assert 0 < len(rest) < 5  # what was whole before the cut, nothing after
    assert [int(f.depth_mm[0, 0]) for f in rest] == list(range(1001, 1001 + len(rest)))
    assert r.report.finished and not r.report.complete
    assert r.report.broken_at_byte is not None and r.report.broken_at_byte <= size // 2


def test_the_walker_reads_the_same_blocks_mapped_and_with_read(tmp_path: Path) -> None:
    from devices.kinect.ebml import Walker

    p = make_k4a_mkv(tmp_path / "w.mkv", frames=3, layout="k4arecorder",
                     calibration=json.dumps(made_up_json()).encode())
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x10  # one flipped bit: the middle cluster fails its CRC-32
    p.write_bytes(bytes(data))
    seen = []
    for use_mmap in (True, False):
        w = Walker(p, use_mmap=use_mmap)
        blocks = [(b.track, b.time_ns, b.pos, hashlib.sha256(b.data).hexdigest(), b.damaged)
                  for b in w.blocks()]
        w.finish()
        seen.append((blocks, [d.what for d in w.damage]))
        w.close()
    assert seen[0] == seen[1]
    blocks, damage = seen[0]
    assert len(damage) == 1 and "CRC-32" in damage[0]
    assert any(b[4] for b in blocks) and not all(b[4] for b in blocks)
    # 3 captures of colour, depth and IR, and the IMU at 1.6 kHz
    assert sum(1 for b in blocks if b[0] != 4) == 9


def _el(eid: bytes, payload: bytes) -> bytes:  # sizes below 127: one size byte
    assert len(payload) < 127
    return eid + bytes([0x80 | len(payload)]) + payload


def _block(track: bytes, rel: int, flags: int, body: bytes) -> bytes:
    return track + rel.to_bytes(2, "big", signed=True) + bytes([flags]) + body


def _one_cluster_file(path: Path, children: list[bytes]) -> int:
    """A Matroska file of one cluster with ``children`` (TimecodeScale 1000 ns); the offset of
    the cluster's data."""
    head = (_el(b"\x1a\x45\xdf\xa3", _el(b"\x42\x82", b"matroska"))
            + b"\x18\x53\x80\x67\x01\xff\xff\xff\xff\xff\xff\xff")  # Segment, unknown size
    info = _el(b"\x15\x49\xa9\x66", _el(b"\x2a\xd7\xb1", (1000).to_bytes(2, "big")))
    body = b"".join(children)
    assert len(body) < 127
    path.write_bytes(head + info + b"\x1f\x43\xb6\x75" + bytes([0x80 | len(body)]) + body)
    return len(head) + len(info) + 5


def test_the_walker_reads_every_block_form_matroska_allows(tmp_path: Path) -> None:
    """Hand-written bytes: a plain SimpleBlock, BlockGroups with their Block first (as
    k4arecorder writes IMU samples) and not first, negative relative times, a 2-byte track
    number, Xiph, fixed-size and EBML lacing.
    """
    from devices.kinect.ebml import Walker

    el, block = _el, _block
    children = [
        el(b"\xe7", (200).to_bytes(2, "big")),  # Timecode 200 (x 1000 ns)
        el(b"\xa3", block(b"\x81", 5, 0x80, b"abcd")),
        el(b"\xa0", el(b"\x9b", b"\x01") + el(b"\xa1", block(b"\x82", -3, 0, b"xy"))),
        el(b"\xa3", block(b"\x40\x81", 7, 0x80, b"two-byte")),  # track 129
        el(b"\xa3", block(b"\x81", 9, 0x82, b"\x02\x01\x02" + b"A" + b"BB" + b"CCC")),  # Xiph
        el(b"\xa3", block(b"\x81", 11, 0x84, b"\x01" + b"1234")),  # fixed: 2 x 2 bytes
        el(b"\xa3", block(b"\x81", 13, 0x86, b"\x02\x82\xc0" + b"pq" + b"rst" + b"u")),  # EBML
        el(b"\xa0", el(b"\xa1", block(b"\x83", -1, 0, b"imu!")) + el(b"\x9b", b"\x01")),
    ]
    p = tmp_path / "forms.mkv"
    starts = []
    at = _one_cluster_file(p, children)
    for c in children:
        if c[0] == 0xA0:  # the Block's bytes in a group: after its own header (+ BlockDuration)
            starts.append(at + 4 + (3 if c[2] == 0x9B else 0))
        else:
            starts.append(at + 2)
        at += len(c)
    for use_mmap in (True, False):
        w = Walker(p, use_mmap=use_mmap)
        got = [(b.track, b.time_ns, b.pos, bytes(b.data), b.damaged) for b in w.blocks()]
        w.close()
        assert got == [
            (1, 205_000, starts[1], b"abcd", False),
            (2, 197_000, starts[2], b"xy", False),
            (129, 207_000, starts[3], b"two-byte", False),
            (1, 209_000, starts[4], b"A", False), (1, 209_000, starts[4], b"BB", False),
            (1, 209_000, starts[4], b"CCC", False),
            (1, 211_000, starts[5], b"12", False), (1, 211_000, starts[5], b"34", False),
            (1, 213_000, starts[6], b"pq", False), (1, 213_000, starts[6], b"rst", False),
            (1, 213_000, starts[6], b"u", False),
            (3, 199_000, starts[7], b"imu!", False),
        ]
        assert not w.damage


def test_a_block_shorter_than_its_header_is_damage_not_a_frame(tmp_path: Path) -> None:
    from devices.kinect.ebml import Walker

    p = tmp_path / "short.mkv"
    at = _one_cluster_file(p, [
        _el(b"\xe7", b"\x64"),
        _el(b"\xa0", _el(b"\xa1", b"\x83\x00") + _el(b"\x9b", b"\x01")),  # 2 of 4 bytes
        _el(b"\xa3", _block(b"\x81", 0, 0x80, b"ok"))])
    w = Walker(p)
    got = [(b.track, b.time_ns, bytes(b.data)) for b in w.blocks()]
    w.close()
    assert got == [(1, 100_000, b"ok")]
    assert [d.start_byte for d in w.damage] == [at + 3 + 4]
    assert "shorter than its header" in w.damage[0].what
