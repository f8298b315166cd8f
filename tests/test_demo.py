"""The main job: `touchrig demo` (the paper's system, simulated on virtual time), and its truth
checked analytically."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from processing.load import read_messages, scan
from processing.truth import summarise_truth
from tests.conftest import REPO, TOUCHRIG


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                             Path]:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO)
    out = tmp_path_factory.mktemp("demo")
    p = subprocess.run([*TOUCHRIG, "demo", "--out", str(out)], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    return p, Path(lines[-2])  # the session; the last line is its report


def test_demo_ends_with_its_validation_report(demo) -> None:
    import json

    p, path = demo
    report = Path(p.stdout.strip().splitlines()[-1])
    assert report.name == "report.html" and report.is_file()
    assert report.parent == path.with_name(path.stem + ".report")
    metrics = json.loads((report.parent / "metrics.json").read_text())
    comps = {c["id"]: c for c in metrics["comparisons"]}
    assert 'id="summary"' in report.read_text()
    # the instruments against the truth, within the rig's stated tolerances (virtual time:
    # the same numbers on any machine)
    for cid in ("em-velocity-velocity-abs-mm-s", "laser-depth-depth-mm", "mat-area-area-mm2"):
        assert comps[cid]["within_tolerance"] is True, (cid, comps[cid]["overall"])
    # the camera's comparisons are made, and the camera agrees with the instruments within
    # the rig's tolerances (velocity 20 mm/s, area 600 mm^2, depth 2 mm: issue 12)
    for cid in ("velocity-velocity-abs-mm-s", "area-area-mm2", "depth-depth-mm",
                "force-depth-depth-mm", "kinect-area-truth-area-mm2"):
        assert comps[cid]["status"] == "ok", (cid, comps[cid]["problem"])
        assert comps[cid]["overall"]["n"] > 0
    for cid in ("velocity-velocity-abs-mm-s", "velocity-velocity-vertical-mm-s",
                "velocity-velocity-longitudinal-mm-s", "velocity-velocity-lateral-mm-s",
                "area-area-mm2", "depth-depth-mm"):
        assert comps[cid]["within_tolerance"] is True, (cid, comps[cid]["overall"])
    # ... and with the truth, by the same tolerances (taken over from those comparisons)
    for cid, tol in (("kinect-velocity-truth-velocity-abs-mm-s", 20.0),
                     ("kinect-area-truth-area-mm2", 600.0),
                     ("kinect-depth-truth-depth-mm", 2.0)):
        assert comps[cid]["tolerance"] == tol
        assert comps[cid]["within_tolerance"] is True, (cid, comps[cid]["overall"])
        assert comps[cid]["overall"]["mae"] <= tol
    # the camera's constant latency (the emulator declares 35 ms after mid-exposure) was
    # found from the hand's motion against the EM tracker and taken out
    (lat,) = metrics["sync"]["camera_latency"]
    assert lat["device"] == "kinect" and lat["against"] == "em" and lat["applied"] is True
    assert 20.0 < lat["latency_ms"] < 45.0 and lat["correlation"] > 0.8
    html = report.read_text()
    assert 'id="camera-latency"' in html
    shown = re.search(r'data-key="sync\.camera_latency\.0\.latency_ms" data-value="([^"]+)"',
                      html)
    assert shown is not None and float(shown.group(1)) == lat["latency_ms"]


def test_demo_writes_a_session_and_describes_it(demo) -> None:
    p, path = demo
    assert path.is_file()
    assert "What the virtual toucher did" in p.stdout
    assert "wall-clock-to-virtual ratio" in p.stderr
    assert "time base virtual" in p.stdout
    s = scan(path)
    assert s.finalized
    topics = {x.topic: x for x in s.streams}
    for t in ("/truth/hand", "/truth/contact", "/truth/touch", "/truth/scene",
              "/truth/clock/kinect", "/kinect/color", "/kinect/depth", "/em/pose",
              "/laser/distance", "/mat/pressure"):
        assert topics[t].count > 0, t
    for t in ("/truth/contact", "/truth/hand", "/kinect/color", "/kinect/depth", "/em/pose",
              "/laser/distance", "/mat/pressure"):
        assert topics[t].dropped == 0, t
    # every frame at 30 fps from the first the session read (the SDK's queue keeps the last
    # four while the other devices start) to the end
    color = topics["/kinect/color"]
    span_s = (color.last_log_ns - color.first_log_ns) / 1e9
    assert color.count == pytest.approx(span_s * 30 + 1, abs=1)
    assert span_s > s.duration_s - 1.5


def test_demo_truth_passes_the_analytic_checks(demo) -> None:
    _, path = demo
    rows = {t.label: t for t in summarise_truth(path)}
    stroke = rows["Stroke, longitudinal, medium velocity"]
    assert 80 < stroke.v_longitudinal_mm_s < 101 and stroke.v_lateral_mm_s < 2
    assert stroke.depth_max_mm == pytest.approx(1.5, abs=0.1)
    tap = rows["Tap, vertical, medium force"]
    assert tap.touches == 4 and tap.v_vertical_mm_s > 30
    assert tap.depth_max_mm <= 3.0 + 0.05  # sampled at 30 Hz: the peak may be missed
    press = rows["Single-finger pressing, high"]
    assert press.depth_max_mm == pytest.approx(6.0, abs=0.3)
    hold = rows["Hold, medium force"]
    assert hold.depth_mm == pytest.approx(3.0, abs=0.3)
    assert hold.area_mm2 > 10 * press.area_mm2
    shake = rows["Shaking, irregular"]
    assert shake.v_longitudinal_mm_s > 50 and shake.v_lateral_mm_s > 50


def test_truth_clock_and_the_sessions_clock_model_agree(demo) -> None:
    """The camera's true drift (truth) against the session's online estimate."""
    _, path = demo
    truth = [m.message for m in read_messages(path, ["/truth/clock/kinect"])]
    drift_ppm = truth[-1]["drift_ppm"]
    assert truth[-1]["registered"] and abs(drift_ppm) > 1.0
    est = [m.message for m in read_messages(path, ["/clock/kinect"])
           if m.message["stream"] == "color"]
    # a device clock d ppm fast: host time per device time is 1 / (1 + d) - 1, about -d ppm
    # (on virtual time the delivery latency is exactly constant: the fit is exact)
    assert est[-1]["skew_ppm"] == pytest.approx((1 / (1 + drift_ppm * 1e-6) - 1) * 1e6,
                                                abs=0.5)
