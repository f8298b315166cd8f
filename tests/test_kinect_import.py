"""Recording -> session file (``acquire.importers.kinect``) and the ``kinect-recording`` plugin."""

from __future__ import annotations

import datetime as dt
import json
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acquire.importers.kinect import import_recording, log_time_anchor_ns
from devices import registry
from devices.errors import DeviceError
from devices.kinect.frames import KinectRecordingError
from devices.kinect.mkv import open_recording
from devices.sessionfile import MD_TOUCHRIG, TIME_BASE_REAL
from processing.load import read_messages, scan
from tests.device_contract import DeviceContract
from tests.kinect_synth import LAYOUTS
from tests.test_kinect_calibration import made_up_json
from tests.test_kinect_mkv import frame_time_us, make_k4a_mkv

FIXTURE = (Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "azure-kinect"
           / "recording.mkv")
#: The fixture's DateUTC, 2020-08-31T15:20:37Z, in ns since the epoch.
FIXTURE_START_NS = 1_598_887_237_000_000_000


@pytest.fixture(scope="module")
def fixture_path() -> Path:
    if not FIXTURE.is_file():
        pytest.skip(f"the Azure Kinect fixture {FIXTURE} is absent")
    return FIXTURE


@pytest.fixture
def registered() -> None:
    """The plugin comes from the registry as installed (nothing is registered here)."""
    assert "kinect-recording" in registry.plugin_names()


@pytest.fixture(scope="module")
def imported(fixture_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("import") / "session.mcap"
    report = import_recording(fixture_path, out)
    assert report.path == out and report.complete
    assert report.messages == 6
    return out


# -- the importer ---------------------------------------------------------------------------------


def test_the_session_file_has_every_stream_under_its_schema(imported: Path) -> None:
    s = scan(imported)
    assert s.finalized and s.truncated_at is None
    streams = {st.topic: st for st in s.streams}
    assert {t: st.schema for t, st in streams.items()} == {
        "/kinect/color": "foxglove.CompressedImage",
        "/kinect/depth": "foxglove.RawImage",
        "/kinect/ir": "foxglove.RawImage",
        "/kinect/imu": "touchrig.KinectImu",
        "/kinect/calibration": "foxglove.CameraCalibration",
    }
    assert {t: st.count for t, st in streams.items()} == {
        "/kinect/color": 1, "/kinect/depth": 1, "/kinect/ir": 1, "/kinect/imu": 1,
        "/kinect/calibration": 2}
    assert streams["/kinect/depth"].nominal_rate_hz == 5.0
    assert s.duration_s == pytest.approx(0.463945)  # IMU at the start, the capture at its end
    assert s.attachments == ["kinect/calibration.json"]
    src = s.metadata["kinect/source"]
    assert src["start_offset_us"] == "336277" and src["length_us"] == "463945"
    assert src["color_format"] == "MJPG" and src["depth_mode"] == "NFOV_UNBINNED"
    assert src["serial_number"] == "001514394512"
    assert s.metadata["kinect/import"]["complete"] == "true"
    assert s.metadata[MD_TOUCHRIG]["time_base"] == TIME_BASE_REAL  # recorded on real time
    assert "DateUTC" in s.metadata[MD_TOUCHRIG]["timestamps"]
    assert s.metadata["device/kinect"]["plugin"] == "kinect-recording"


def test_payloads_are_the_recorded_data_with_device_time_as_publish_time(
        imported: Path, fixture_path: Path) -> None:
    rec = open_recording(fixture_path)
    cap = next(rec.captures())
    assert cap.color is not None and cap.depth is not None and cap.ir is not None
    msgs = {}
    for m in read_messages(imported):
        msgs.setdefault(m.topic, []).append(m)
    (color,) = msgs["/kinect/color"]
    assert color.message.format == "jpeg" and color.message.frame_id == "kinect_color"
    assert color.message.data == cap.color.data  # the JPEG as recorded, not re-encoded
    assert color.publish_time_ns == 800_222_000
    assert color.log_time_ns == FIXTURE_START_NS + 463_945_000
    assert color.message.timestamp.ToNanoseconds() == color.log_time_ns
    assert color.sequence == 2  # frame index: 463945 us / 200000 us
    (depth,) = msgs["/kinect/depth"]
    d = depth.message
    assert (d.width, d.height, d.encoding, d.step) == (640, 576, "16UC1", 1280)
    assert np.array_equal(np.frombuffer(d.data, "<u2").reshape(576, 640), cap.depth.depth_mm)
    assert d.frame_id == "kinect_depth" and depth.publish_time_ns == 800_222_000
    (ir,) = msgs["/kinect/ir"]
    assert np.array_equal(np.frombuffer(ir.message.data, "<u2").reshape(576, 640),
                          cap.ir.ir_counts)
    (imu,) = msgs["/kinect/imu"]
    assert imu.message["acc_time_us"] == 336277 and imu.publish_time_ns == 336_277_000
    assert imu.log_time_ns == FIXTURE_START_NS
    assert imu.message["acc_mps2"] == pytest.approx([-2.888193, -0.193805, -9.437137],
                                                    abs=1e-6)
    assert imu.message["temperature_c"] is None
    cals = {m.message.frame_id: m.message for m in msgs["/kinect/calibration"]}
    assert set(cals) == {"kinect_depth", "kinect_color"}
    assert (cals["kinect_depth"].width, cals["kinect_depth"].height) == (640, 576)
    k_depth, k_color = list(cals["kinect_depth"].K), list(cals["kinect_color"].K)
    assert (k_depth[0], k_color[2]) == pytest.approx((504.6076, 639.3043), abs=1e-4)
    assert cals["kinect_color"].distortion_model == "rational_polynomial"


def test_the_raw_calibration_json_is_attached(imported: Path, fixture_path: Path) -> None:
    from mcap.records import Attachment

    from processing.load import iter_records

    (att,) = [r for r in iter_records(imported) if isinstance(r, Attachment)]
    assert att.name == "kinect/calibration.json" and att.media_type == "application/json"
    assert att.data == open_recording(fixture_path).calibration_json


def test_log_time_anchor_is_the_recordings_utc_start() -> None:
    assert log_time_anchor_ns("2020-08-31T15:20:37.000000Z") == FIXTURE_START_NS
    assert log_time_anchor_ns("2020-08-31T17:20:37+02:00") == FIXTURE_START_NS
    assert log_time_anchor_ns("") == 0 and log_time_anchor_ns("yesterday") == 0
    when = dt.datetime(2024, 1, 2, 3, 4, 5, 678901, tzinfo=dt.UTC)
    assert log_time_anchor_ns(when.isoformat()) == int(when.timestamp()) * 10**9 + 678901000


def test_nothing_is_overwritten_and_a_folder_gets_the_recordings_name(
        fixture_path: Path, tmp_path: Path) -> None:
    target = tmp_path / "taken.mcap"
    target.write_bytes(b"precious")
    with pytest.raises(FileExistsError, match="taken.mcap exists"):
        import_recording(fixture_path, target)
    assert target.read_bytes() == b"precious"
    report = import_recording(fixture_path, tmp_path)
    assert report.path == tmp_path / "recording.mcap" and report.path.is_file()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        import_recording(fixture_path, tmp_path / "no" / "such.mcap")


def test_a_truncated_recording_imports_what_is_whole(fixture_path: Path,
                                                     tmp_path: Path) -> None:
    data = fixture_path.read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[:1_000_000])  # inside the IR block
    report = import_recording(cut, tmp_path / "cut.mcap")
    assert not report.complete
    assert report.counts == {"color": 1, "depth": 1, "ir": 0, "imu": 1, "calibration": 2}
    s = scan(report.path)
    assert s.finalized
    meta = s.metadata["kinect/import"]
    assert meta["complete"] == "false" and int(meta["broken_at_byte"]) < 1_000_000
    assert "IR block" in meta["problems"]
    assert "INCOMPLETE" in report.summary()


@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_foreign_file_writes_nothing(tmp_path: Path, layout: str) -> None:
    src = make_k4a_mkv(tmp_path / "other.mkv", k4a_tags=False, frames=1, layout=layout)
    out = tmp_path / "other.mcap"
    with pytest.raises(KinectRecordingError, match="other.mkv"):
        import_recording(src, out)
    assert not out.exists()


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize(("color", "encoding", "step"), [("yuyv422", "yuyv", 2560),
                                                         ("nv12", "rgb8", 3840)])
def test_raw_colour_recordings_import_as_raw_images(tmp_path: Path, color: str, encoding: str,
                                                    step: int, layout: str) -> None:
    src = make_k4a_mkv(tmp_path / f"{color}.mkv", color=color, frames=2,
                       calibration=json.dumps(made_up_json()).encode(), layout=layout)
    report = import_recording(src, tmp_path / f"{color}.mcap", device="cam")
    assert report.complete, report.summary()
    msgs = list(read_messages(report.path, ["/cam/color"]))
    assert [m.schema_name for m in msgs] == ["foxglove.RawImage"] * 2
    img = msgs[1].message
    assert (img.width, img.height, img.encoding, img.step) == (1280, 720, encoding, step)
    assert len(img.data) == step * 720
    if encoding == "rgb8":  # converted from NV12: the colour survives
        rgb = np.frombuffer(img.data, np.uint8).reshape(720, 1280, 3)
        assert abs(int(rgb[..., 0].mean()) - 40) <= 6 and abs(int(rgb[..., 1].mean()) - 128) <= 6
    assert [m.publish_time_ns for m in msgs] == [
        1_000_000_000 + frame_time_us(i, 30, layout) * 1000 for i in (0, 1)]


# -- the plugin -----------------------------------------------------------------------------------


class TestKinectRecordingContract(DeviceContract):
    """The shared device contract, on the fixture played as fast as possible and looping."""

    PLUGIN = "kinect-recording"
    URL = str(FIXTURE)
    SETTINGS = {"speed": 0, "loop": True}
    READ_S = 1.0

    @pytest.fixture(autouse=True)
    def _plugin(self, registered: None, fixture_path: Path) -> None:
        return None


def _plugin_cls(registered: None) -> type:
    return registry.get_plugin("kinect-recording")


def _read_until_idle(dev: object, limit: int = 100, timeout_s: float = 0.3) -> list:
    out = []
    while len(out) < limit and (s := dev.read(timeout_s)) is not None:  # type: ignore[attr-defined]
        out.append(s)
    return out


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_playback_is_paced_by_device_time(registered: None, fixture_path: Path,
                                          speed: float) -> None:
    cls = _plugin_cls(registered)
    with cls("cam", fixture_path.as_uri(), {"speed": speed}) as dev:
        dev.start()
        samples = _read_until_idle(dev, limit=6, timeout_s=1.0)
    by = {s.stream: s for s in samples}
    assert [s.stream for s in samples] == ["calibration", "calibration", "imu", "color",
                                           "depth", "ir"]
    assert by["color"].device_time_ns == 800_222_000 and by["imu"].device_time_ns == 336_277_000
    wall_s = (by["color"].host_time_ns - by["imu"].host_time_ns) / 1e9
    assert wall_s == pytest.approx(0.463945 / speed, abs=0.04)


def test_looping_keeps_device_time_and_frame_indices_increasing(registered: None,
                                                                fixture_path: Path) -> None:
    cls = _plugin_cls(registered)
    with cls("cam", str(fixture_path), {"speed": 0, "loop": True}) as dev:
        dev.start()
        samples = _read_until_idle(dev, limit=3 * 4 + 2)
    color = [s for s in samples if s.stream == "color"]
    span_us = 463945 + 200000  # length + one frame period
    assert [s.device_time_ns for s in color] == [(800222 + k * span_us) * 1000
                                                 for k in range(3)]
    assert [s.seq for s in color] == [2, 6, 9]  # round(track time / 200 ms)
    assert [s.seq for s in samples if s.stream == "imu"] == [0, 1, 2]
    assert sum(s.stream == "calibration" for s in samples) == 2  # once, not per pass


def test_the_end_and_damage_of_a_recording_are_device_events(registered: None,
                                                             fixture_path: Path,
                                                             tmp_path: Path) -> None:
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(fixture_path.read_bytes()[:500_000])
    cls = _plugin_cls(registered)
    with cls("cam", str(cut), {"speed": 0}) as dev:
        dev.start()
        samples = _read_until_idle(dev)
        events = dev.pop_events()
        assert dev.read(0.05) is None  # stays at the end
        assert dev.pop_events() == []
    assert [s.stream for s in samples] == ["calibration", "calibration", "imu", "color"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["recording_damaged", "recording_end"]
    assert "DEPTH block" in events[0]["report"] and str(cut) in events[0]["report"]
    assert dev.calibration_files()["calibration.json"].startswith(b"{")


def test_bad_urls_and_streams_are_refused(registered: None, fixture_path: Path,
                                          tmp_path: Path) -> None:
    cls = _plugin_cls(registered)
    with pytest.raises(DeviceError, match="no options"):
        cls("cam", fixture_path.as_uri() + "?speed=2")
    with pytest.raises(DeviceError, match="not a recording path"):
        cls("cam", "tcp://127.0.0.1:5000")
    with pytest.raises(DeviceError, match="needs the recording's path"):
        cls("cam", None)
    dev = cls("cam", str(fixture_path), {"streams": ["depth", "calibration"]})
    assert [s.name for s in dev.describe()] == ["depth", "calibration"]
    no_imu = make_k4a_mkv(tmp_path / "no_imu.mkv", frames=1,
                          calibration=json.dumps(made_up_json()).encode())
    with pytest.raises(DeviceError, match="no imu track") as info:
        cls("cam", str(no_imu)).describe()
    assert "settings.streams" in str(info.value)


def test_a_rig_records_the_recording_as_its_camera(registered: None, fixture_path: Path,
                                                   tmp_path: Path) -> None:
    from acquire.config import parse_rig
    from acquire.session import Session

    rig = parse_rig(textwrap.dedent(f"""
        name: replayed
        session: {{flush_interval_s: 0.2}}
        devices:
          - name: cam
            plugin: kinect-recording
            url: {fixture_path}
            settings: {{speed: 2.0}}
        protocol:
          blocks:
            - {{gesture: tap, levels: [low], repeats: 1, duration_s: 0.7}}
    """))
    t0 = time.monotonic()
    res = Session(rig, out_dir=tmp_path, auto=True).run()
    assert res.ok, res
    assert time.monotonic() - t0 < 10
    s = scan(res.path)
    counts = {st.topic: st.count for st in s.streams}
    assert counts["/cam/color"] == counts["/cam/depth"] == counts["/cam/ir"] == 1
    assert counts["/cam/calibration"] == 2 and counts["/cam/imu"] == 1
    assert "cam/calibration.json" in s.attachments
    assert any(e["kind"] == "recording_end" and e.get("device") == "cam" for e in s.events)
    (color,) = read_messages(res.path, ["/cam/color"])
    assert color.publish_time_ns == 800_222_000


def test_the_fast_imu_json_is_the_schemas_own_encoding(tmp_path: Path) -> None:
    from acquire.importers.kinect import imu_json
    from devices.kinect.recording import stream_specs

    src = make_k4a_mkv(tmp_path / "imu.mkv", frames=1, layout="k4arecorder",
                       calibration=json.dumps(made_up_json()).encode())
    (spec,) = stream_specs(open_recording(src).info, device="k", streams=["imu"])
    payload = {"acc_time_us": 336277, "gyro_time_us": 336377,
               "acc_mps2": [-2.888193130493164, -0.19380511343479156, -9.43713665008545],
               "gyro_radps": [-0.0010146003914996982, 0.0, 1e-7], "temperature_c": None}
    t_ns = 1_598_887_237_336_277_001
    fast = imu_json(payload, t_ns)
    assert fast is not None
    # the same message, every float the same double (17 digits where json has the shortest)
    assert json.loads(fast) == json.loads(spec.schema.encode(payload, t_ns, "k_imu"))
    assert list(json.loads(fast)) == list(json.loads(spec.schema.encode(payload, t_ns, "k_imu")))
    assert json.loads(fast)["timestamp"] == {"sec": 1_598_887_237, "nsec": 336_277_001}
    assert imu_json({**payload, "acc_mps2": [float("nan"), 0.0, 0.0]}, t_ns) is None


def test_an_imu_runs_json_is_each_samples_own(tmp_path: Path) -> None:
    from acquire.importers.kinect import imu_json, imu_run_json
    from devices.kinect.frames import IMU_RECORD, ImuRun

    rng = np.random.default_rng(3)
    rec = np.zeros(40, IMU_RECORD)
    rec["acc_timestamp_ns"] = 1_000_000_000 + 625_000 * np.arange(40) + rng.integers(0, 999, 40)
    rec["gyro_timestamp_ns"] = rec["acc_timestamp_ns"] + 100_000
    rec["acc_mps2"] = rng.normal(0, 5, (40, 3)).astype(np.float32)
    rec["gyro_radps"] = rng.normal(0, 1, (40, 3)).astype(np.float32)
    rec["gyro_radps"][7, 1] = np.nan  # not JSON: the fallback encodes it
    run = ImuRun(rec, np.arange(40, dtype=np.int64), np.arange(40, dtype=np.int64) * 90)
    offset = 1_598_887_236_000_000_000
    calls = []

    def fallback(payload: dict[str, object], log_ns: int, frame_id: str) -> bytes:
        calls.append((payload, log_ns, frame_id))
        return b"fallback"

    datas, logs, pubs = imu_run_json(run, offset, fallback, "k_imu")
    for i, s in enumerate(run.samples()):
        payload = {"acc_time_us": s.acc_time_us, "gyro_time_us": s.gyro_time_us,
                   "acc_mps2": list(s.acc_mps2), "gyro_radps": list(s.gyro_radps),
                   "temperature_c": None}
        assert pubs[i] == s.acc_time_us * 1000 and logs[i] == offset + pubs[i]
        if i == 7:
            assert datas[i] == b"fallback" and imu_json(payload, logs[i]) is None
        else:
            assert datas[i] == imu_json(payload, logs[i])  # byte for byte
    assert len(calls) == 1 and calls[0][1:] == (logs[7], "k_imu")
    assert calls[0][0]["acc_time_us"] == run.samples()[7].acc_time_us


def test_every_imu_sample_of_a_recording_is_one_message_in_order(tmp_path: Path) -> None:
    """The IMU goes through the importer as runs of samples: each still becomes its own
    message, with its own sequence, times and values, between the images as in the file."""
    src = make_k4a_mkv(tmp_path / "imu.mkv", frames=5, layout="k4arecorder",
                       calibration=json.dumps(made_up_json()).encode())
    samples = list(open_recording(src).imu_samples())
    res = import_recording(src, tmp_path / "imu.mcap")
    got = list(read_messages(res.path, ["/kinect/imu"]))
    assert res.counts["imu"] == len(got) == len(samples) > 100
    for i, (m, s) in enumerate(zip(got, samples, strict=True)):
        assert m.sequence == i and m.publish_time_ns == s.acc_time_us * 1000
        assert m.log_time_ns == res.log_time_anchor_ns + \
            (s.acc_time_us - open_recording(src).info.start_offset_us) * 1000
        assert m.message["acc_mps2"] == list(s.acc_mps2)  # the same doubles
        assert m.message["gyro_radps"] == list(s.gyro_radps)
        assert m.message["gyro_time_us"] == s.gyro_time_us
        assert m.message["timestamp"] == {"sec": m.log_time_ns // 10**9,
                                          "nsec": m.log_time_ns % 10**9}


_F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(acc=st.lists(_F32, min_size=3, max_size=3), gyro=st.lists(_F32, min_size=3, max_size=3),
       t_ns=st.integers(0, 2**63 - 1), acc_us=st.integers(0, 2**40))
def test_the_fast_imu_json_gives_back_every_float32_exactly(
        acc: list[float], gyro: list[float], t_ns: int, acc_us: int) -> None:
    from acquire.importers.kinect import imu_json
    from devices.kinect.recording import _imu_schema

    payload = {"acc_time_us": acc_us, "gyro_time_us": acc_us + 100, "acc_mps2": acc,
               "gyro_radps": gyro, "temperature_c": None}
    fast = imu_json(payload, t_ns)
    assert fast is not None
    got = json.loads(fast)
    assert got == json.loads(_imu_schema().encode(payload, t_ns, "k_imu"))
    assert [np.float32(v) for v in got["acc_mps2"] + got["gyro_radps"]] == \
        [np.float32(v) for v in acc + gyro]


@pytest.mark.parametrize("shape", [(576, 640), (4, 3, 3), (1, 200)])
def test_raw_images_framed_directly_parse_as_the_protobuf_message(shape: tuple[int, ...]) -> None:
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from devices.schemas import raw_image

    dtype = np.uint16 if len(shape) == 2 else np.uint8
    arr = (np.arange(np.prod(shape)) % 251).astype(dtype).reshape(shape)
    got = RawImage.FromString(raw_image().encode(arr, 1_500_000_000_123, "cam_depth"))
    want = RawImage(frame_id="cam_depth", width=shape[1], height=shape[0],
                    encoding="16UC1" if dtype == np.uint16 else
                    ("rgb8" if len(shape) == 3 else "mono8"),
                    step=shape[1] * (shape[2] if len(shape) == 3 else 1) * arr.itemsize,
                    data=arr.tobytes())
    want.timestamp.FromNanoseconds(1_500_000_000_123)
    assert got == want
    assert np.array_equal(np.frombuffer(got.data, dtype).reshape(shape), arr)


def test_images_handed_over_as_header_and_pixels_parse_as_the_message() -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from acquire.importers.kinect import with_data_field

    pixels = (np.arange(576 * 640) % 4099).astype(np.uint16).reshape(576, 640)
    head = RawImage(frame_id="k_depth", width=640, height=576, encoding="16UC1", step=1280)
    head.timestamp.FromNanoseconds(1_598_887_237_800_222_000)
    fields, view = with_data_field(head, pixels)
    assert view.obj is pixels or np.shares_memory(np.asarray(view), pixels)  # not copied
    got = RawImage.FromString(fields + bytes(view))
    want = RawImage()
    want.CopyFrom(head)
    want.data = pixels.tobytes()
    assert got == want
    jpeg = b"\xff\xd8" + bytes(range(256)) * 3 + b"\xff\xd9"
    head_c = CompressedImage(frame_id="k_color", format="jpeg")
    fields, view = with_data_field(head_c, jpeg)
    assert CompressedImage.FromString(fields + bytes(view)) == CompressedImage(
        frame_id="k_color", format="jpeg", data=jpeg)
