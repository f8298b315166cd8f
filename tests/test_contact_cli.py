"""`touchrig contact` end to end on a small session written here from emulator frames, the
hand backends' contracts, and bad input."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devices.sessionfile import CH_DEVICE, CH_FRAME_ID, CH_NOMINAL_RATE_HZ, CH_UNITS

FPS = 30.0


def _write_session(path: Path, frames: list[dict[str, Any]], *, calibration: bool = True,
                   camera: bool = True, scene: Any = None) -> None:
    """A session file as the Azure Kinect driver and the truth device write it."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap.writer import Writer
    from mcap_protobuf.schema import build_file_descriptor_set

    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="touchrig test")
        if camera:
            sr = w.register_schema("foxglove.RawImage", "protobuf",
                                   build_file_descriptor_set(RawImage).SerializeToString())
            sc = w.register_schema("foxglove.CompressedImage", "protobuf",
                                   build_file_descriptor_set(CompressedImage)
                                   .SerializeToString())
            md = {CH_DEVICE: "kinect", CH_NOMINAL_RATE_HZ: str(FPS)}
            ch_d = w.register_channel("/kinect/depth", "protobuf", sr,
                                      {**md, CH_UNITS: json.dumps({"data": "mm"}),
                                       CH_FRAME_ID: "kinect/depth"})
            ch_c = w.register_channel("/kinect/color", "protobuf", sc,
                                      {**md, CH_UNITS: json.dumps({"data": "MJPG"}),
                                       CH_FRAME_ID: "kinect/color"})
        sj = w.register_schema("touchrig.truth.Hand", "jsonschema", b"{}")
        ch_h = w.register_channel("/truth/hand", "json", sj,
                                  {CH_DEVICE: "truth", CH_FRAME_ID: "arm"})
        ss = w.register_schema("touchrig.truth.Scene", "jsonschema", b"{}")
        ch_s = w.register_channel("/truth/scene", "json", ss,
                                  {CH_DEVICE: "truth", CH_FRAME_ID: "arm"})
        t0 = 1_000_000_000_000
        if scene is not None:
            w.add_message(ch_s, log_time=t0, publish_time=t0, data=json.dumps(
                {"scene": scene.describe()}).encode())
        for k, fr in enumerate(frames):
            t = t0 + round(fr["t"] * 1e9)
            if camera:
                d = RawImage(width=640, height=576, encoding="16UC1", step=1280,
                             frame_id="kinect/depth", data=fr["depth"].tobytes())
                d.timestamp.FromNanoseconds(t)
                c = CompressedImage(format="jpeg", frame_id="kinect/color",
                                    data=fr["jpeg"])
                c.timestamp.FromNanoseconds(t)
                w.add_message(ch_d, log_time=t, publish_time=t, sequence=k,
                              data=d.SerializeToString())
                w.add_message(ch_c, log_time=t, publish_time=t, sequence=k,
                              data=c.SerializeToString())
            for dt, j in fr["joints"]:
                tj = t + round(dt * 1e9)
                w.add_message(ch_h, log_time=tj, publish_time=tj, data=json.dumps(
                    {"joints_mm": j.tolist()}).encode())
        if calibration:
            w.add_attachment(t0, t0, "kinect/calibration.json", "application/json",
                             FIXTURE_CALIBRATION_JSON.encode())
        w.add_metadata("device/kinect", {"plugin": "azure-kinect", "settings": json.dumps(
            {"depth_mode": "NFOV_UNBINNED", "color_resolution": "720P"})})
        w.finish()  # type: ignore[no-untyped-call]


@pytest.fixture(scope="module")
def sim_frames() -> dict[str, Any]:
    """Eight frames of a single-finger press rendered by the camera emulator, with the
    scene's truth contact at each."""
    import cv2

    from devices.kinect.emulator import Config, KinectEmulator
    from devices.sim.scene import TrialSpec

    emu = KinectEmulator({"seed": 4})
    scene = emu.scene
    scene.begin_trial(TrialSpec(0, "press", "high", params={"fingers": "single"},
                                duration_s=3.0), at=0.0)
    ts = np.arange(0.0, 3.0, 1 / FPS)
    states = [scene.contact(float(t)).contact for t in ts]
    first = states.index(True)
    # frames: two before any contact (the arm's shape), then around the press
    pick = [0, 1, first - 2, first - 1, first + 5, first + 15, first + 25]
    frames, truth = [], []
    for k, i in enumerate(pick):
        t = float(ts[i])
        cap = emu.render_capture(Config(), k, 0, 0, t, t)
        assert cap.color is not None and cap.depth is not None
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(cap.color, cv2.COLOR_BGRA2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok
        joints = [(dt, scene.joints(t + dt)) for dt in (-0.01, 0.0, 0.01)]
        # time them as consecutive 30 fps frames (a shape every 2 s is not due in between)
        frames.append({"t": k / FPS * 30.0, "depth": cap.depth, "jpeg": buf.tobytes(),
                       "joints": joints})
        truth.append(scene.contact(t))
    return {"frames": frames, "truth": truth, "scene": scene}


def _session(tmp_path: Path, sim_frames: dict[str, Any], **kw: Any) -> Path:
    p = tmp_path / "s.mcap"
    _write_session(p, sim_frames["frames"], scene=sim_frames["scene"], **kw)
    return p


@pytest.mark.parametrize("method", ["paper", "sdf"])
def test_contact_command_on_a_press(tmp_path: Path, sim_frames: dict[str, Any], method: str,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    from acquire.cli import main
    from processing.load import read_messages

    src = _session(tmp_path, sim_frames)
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    code = main(["contact", str(src), "--method", method, "--hand", "joints", "--json",
                 "--viz-every", "1"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    out = tmp_path / "s.contact.mcap"
    assert summary["out"] == str(out) and out.is_file()
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before  # never modified
    rows = [m.message for m in read_messages(out, ["/contact/attributes"])]
    assert len(rows) == len(sim_frames["frames"])     # one row per camera frame
    truth = [s.contact for s in sim_frames["truth"]]
    assert any(truth) and not all(truth)
    assert [r["status"] for r in rows] == ["ok"] * len(rows)
    assert [r["contact"] for r in rows] == truth
    for r, s in zip(rows, sim_frames["truth"], strict=True):
        if s.contact:
            assert r["area_mm2"] > 0 and r["depth_mm"] > 0
        else:
            assert r["area_mm2"] == 0 and r["depth_mm"] is None
    if method == "sdf":
        # the true penetration: within 1 mm of the scene's largest indentation
        for r, s in zip(rows, sim_frames["truth"], strict=True):
            if s.contact:
                assert abs(r["depth_max_mm"] - s.depth_max_mm) < 1.0
    # the Foxglove messages decode with Foxglove's schemas
    kinds = {m.topic: m.schema_name for m in read_messages(out)}
    assert kinds["/contact/arm"] == "foxglove.PointCloud"
    assert kinds["/contact/hand"] == "foxglove.SceneUpdate"
    assert kinds["/contact/region"] == "foxglove.PointCloud"
    assert kinds["/contact/transform"] == "foxglove.FrameTransform"
    assert kinds["/contact/touches"] == "touchrig.contact.Touch"
    hand = next(m.message for m in read_messages(out, ["/contact/hand"])
                if m.message.entities)
    tri = hand.entities[0].triangles[0]
    assert len(tri.indices) % 3 == 0 and len(tri.points) > 1000


def test_missing_joints_are_no_hand(tmp_path: Path, sim_frames: dict[str, Any],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    from acquire.cli import main

    frames = [dict(f) for f in sim_frames["frames"]]
    frames[4]["joints"] = []
    frames[5]["joints"] = []
    p = tmp_path / "gap.mcap"
    _write_session(p, frames, scene=sim_frames["scene"])
    assert main(["contact", str(p), "--hand", "joints", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["statuses"]["no_hand"] == 2 and s["statuses"]["ok"] == len(frames) - 2


def test_session_without_camera_or_calibration_exits_2(
        tmp_path: Path, sim_frames: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    from acquire.cli import main

    p = tmp_path / "nocam.mcap"
    _write_session(p, sim_frames["frames"][:1], camera=False)
    assert main(["contact", str(p)]) == 2
    assert "no depth camera" in capsys.readouterr().err
    p = tmp_path / "nocal.mcap"
    _write_session(p, sim_frames["frames"][:1], calibration=False)
    assert main(["contact", str(p)]) == 2
    assert "calibration" in capsys.readouterr().err
    assert main(["contact", str(p), "--hand", "sonar"]) == 2


def _tiny_onnx(path: Path, out: np.ndarray) -> None:
    """A model honouring the onnx backend's contract: [1,3,32,32] in, [1,21,3] out (a
    constant plus 0 x the image mean, so that it reads its input)."""
    onnx = pytest.importorskip("onnx", reason="the onnx package builds the test model")
    from onnx import TensorProto, helper, numpy_helper

    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 32, 32])
    y = helper.make_tensor_value_info("joints", TensorProto.FLOAT, [1, 21, 3])
    const = numpy_helper.from_array(out.astype(np.float32).reshape(1, 21, 3), "k")
    zero = numpy_helper.from_array(np.zeros((1,), np.float32), "zero")
    nodes = [helper.make_node("ReduceMean", ["image"], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["m0"]),
             helper.make_node("Add", ["k", "m0"], ["joints"])]
    g = helper.make_graph(nodes, "tiny_hand", [x], [y], [const, zero])
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())


def test_onnx_backend_places_joints_with_depth(tmp_path: Path) -> None:
    from devices.kinect.calibration import KinectCalibration
    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON
    from processing.contact.hands import FrameView, OnnxBackend

    cal = KinectCalibration.from_json(FIXTURE_CALIBRATION_JSON, depth_mode="NFOV_UNBINNED",
                                      color_resolution="720P")
    out = np.zeros((21, 3))
    out[:, 0] = np.linspace(0.45, 0.55, 21)
    out[:, 1] = 0.5
    out[:, 2] = np.linspace(-10, 10, 21)  # mm relative to the middle MCP
    out[9, 2] = 0.0
    model = tmp_path / "tiny.onnx"
    _tiny_onnx(model, out)
    be = OnnxBackend(model, cal)
    rgb = np.zeros((720, 1280, 3), np.uint8)
    np.testing.assert_allclose(be.run(rgb), out, atol=1e-6)
    depth = np.full((576, 640), 600, np.uint16)  # a wall 600 mm from the depth camera
    est = be.estimate(FrameView(0.0, depth, lambda: rgb, None))
    assert est.status == "ok" and est.joints_mm is not None
    # every joint projects back to the model's pixel, at MCP depth + its offset
    uv, _ = cal.point_to_pixel(est.joints_mm, camera="color", source="depth")
    np.testing.assert_allclose(uv, out[:, :2] * [1280, 720], atol=0.05)
    zc = cal.extrinsics("depth", "color").apply(est.joints_mm)[:, 2]
    np.testing.assert_allclose(zc - zc[9], out[:, 2], atol=1e-6)
    assert abs(est.joints_mm[9, 2] - 600.0) < 2.0
    # no depth under the MCP: a depth hole, not a made-up position
    hole = be.estimate(FrameView(0.0, np.zeros_like(depth), lambda: rgb, None))
    assert hole.status == "depth_hole" and hole.joints_mm is None


def test_mediapipe_backend_needs_a_model() -> None:
    from devices.kinect.calibration import KinectCalibration
    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON
    from processing.contact.hands import BackendError, parse_backend

    cal = KinectCalibration.from_json(FIXTURE_CALIBRATION_JSON, depth_mode="NFOV_UNBINNED",
                                      color_resolution="720P")
    with pytest.raises(BackendError, match="no such model file"):
        parse_backend("mediapipe:/nonexistent/hand_landmarker.task", cal)
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        with pytest.raises(BackendError, match="optional extra"):
            parse_backend("mediapipe", cal)
        pytest.skip("mediapipe is not installed here (optional extra; its wheels ship no "
                    "hand model and none may be downloaded): only the loader's errors run")


def test_processing_contact_imports_no_driver_transport_or_acquire() -> None:
    import subprocess
    import sys

    code = ("import sys\n"
            "import processing.contact.cli, processing.contact.session\n"
            "import devices.kinect.calibration\n"
            "bad = [m for m in sys.modules if m.startswith(('acquire', 'devices.sim')) or\n"
            "       m in ('devices.transport', 'devices.emulator', 'devices.kinect.live',\n"
            "             'devices.kinect.emulator') or m.endswith('.device')]\n"
            "print(','.join(bad))\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=root, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
                         check=True)
    assert out.stdout.strip() == ""


def test_contact_on_a_killed_session_without_its_summary(
        tmp_path: Path, sim_frames: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    """A recording cut off before its summary (a killed recorder) is read sequentially
    (processing.session) and gives the same attributes as the finalized file."""
    from acquire.cli import main

    full = _session(tmp_path, sim_frames)
    data = full.read_bytes()
    summary_start = int.from_bytes(data[-28:-20], "little")  # the Footer's summary_start
    assert 0 < summary_start < len(data)
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[:summary_start - 3])  # into the DataEnd record: a broken tail
    outs = []
    for src in (full, cut):
        out = tmp_path / f"{src.stem}.contact.mcap"
        assert main(["contact", str(src), "--hand", "joints", "--json", "--out",
                     str(out)]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert outs[1]["frames"] == outs[0]["frames"] == len(sim_frames["frames"])
    assert outs[1]["statuses"] == outs[0]["statuses"]
    assert outs[1]["contact_frames"] == outs[0]["contact_frames"] > 0


def test_the_arm_shape_does_not_pile_up_displaced_copies(sim_frames: dict[str, Any]) -> None:
    """A new shape keeps the old one only where it could not see the arm: with the held shape
    moved by 6 mm (an arm marker seen off its centre), re-taking the shape of the same,
    unobstructed view must not add the displaced copy (it used to: 2 400 arm points grew to
    9 400 in 28 s of a session, and the contact area with them)."""
    from devices.kinect.calibration import KinectCalibration
    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON
    from processing.contact.hands import parse_backend
    from processing.contact.pipeline import ContactProcessor, Options

    cal = KinectCalibration.from_json(FIXTURE_CALIBRATION_JSON, depth_mode="NFOV_UNBINNED",
                                      color_resolution="720P")
    proc = ContactProcessor(cal, parse_backend("joints", cal), Options(track_arm_marker=False))
    depth = sim_frames["frames"][0]["depth"]  # before any contact: the arm in plain view
    assert proc._update_shape(0.0, depth, None, None)
    assert proc.arm is not None
    first = len(proc.arm.points_mm)
    assert first > 1000
    for k in range(1, 4):
        proc.offset = np.array([6.0, 0.0, 0.0])
        assert proc._update_shape(float(k), depth, None, None)
        # a few points a time at the depth holes of the arm's edges, where nothing is seen;
        # keeping every displaced point added 30 % at the first re-take
        assert len(proc.arm.points_mm) < (1 + 0.1 * k) * first
    # what the view cannot show is kept: the arm's points behind a nearer object
    hidden = depth.copy()
    hidden[200:300, 250:400] = np.where(hidden[200:300, 250:400] > 0,
                                        hidden[200:300, 250:400] - 100, 0)  # 10 cm in front
    before = proc.arm.points_mm.copy()
    proc.offset = np.zeros(3)
    assert proc._update_shape(5.0, hidden, None, None)
    kept = proc._hidden(before, hidden, None)
    assert kept.any() and not kept.all()
