"""Analytic checks of the virtual scene's truth."""

from __future__ import annotations

import numpy as np
import pytest

from acquire.config import load_rig
from acquire.trials import plan_trials
from devices.sim import Arm, ArmSurface, Hand, HandPose, Scene, TrialSpec, measure_contact
from devices.sim.gestures import LEVELS
from devices.sim.hand import JOINT_NAMES
from tests.conftest import REPO


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(seed=5)


def test_flat_press_of_known_footprint_gives_its_area() -> None:
    flat = ArmSurface.flat((-50, 50), (-50, 50), 0.5)
    box = lambda p: np.max(np.abs(p - [0, 0, 8]) - [15, 10, 10], axis=-1)  # noqa: E731
    c = measure_contact(flat, box)
    assert c.contact and c.area_mm2 == pytest.approx(30 * 20, rel=0.01)
    assert c.depth_max_mm == pytest.approx(2.0, abs=0.01)
    # a sphere of radius r pressed d deep: a cap of radius sqrt(2rd - d^2)
    r, d = 10.0, 3.0
    sphere = lambda p: np.linalg.norm(p - [0, 0, r - d], axis=-1) - r  # noqa: E731
    c = measure_contact(flat, sphere)
    assert c.area_mm2 == pytest.approx(np.pi * (2 * r * d - d * d), rel=0.02)
    assert c.depth_max_mm == pytest.approx(d, abs=0.02)
    away = lambda p: np.linalg.norm(p - [0, 0, 15], axis=-1) - r  # noqa: E731
    c = measure_contact(flat, away)
    assert not c.contact and c.clearance_mm == pytest.approx(5.0, abs=0.6)


def test_arm_geometry() -> None:
    arm = Arm()
    a0, b0 = arm.semi_axes(0.0)
    a1, b1 = arm.semi_axes(arm.length_mm)
    assert np.sqrt(a0 * b0) == pytest.approx(35.0) and np.sqrt(a1 * b1) == pytest.approx(25.0)
    assert a0 / b0 == pytest.approx(1.2)
    s = arm.surface(1.0)
    # outward unit normals; total area close to the tube's lateral area (Ramanujan perimeter)
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    radial = s.points_mm[:, [0, 2]]
    assert np.all(np.sum(s.normals[:, [0, 2]] * radial, axis=1) > 0)
    y = np.linspace(0, arm.length_mm, 2001)
    a, b = arm.semi_axes(y)
    perim = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))
    assert s.areas_mm2.sum() == pytest.approx(np.trapezoid(perim, y), rel=0.01)


def test_hand_has_21_joints_in_order_and_a_closed_surface() -> None:
    hand = Hand()
    pose = HandPose.palm_down(np.array([0.0, 125.0, 80.0]))
    j = hand.joints(pose)
    assert j.shape == (21, 3) and len(JOINT_NAMES) == 21
    assert np.allclose(j[9], [0, 125, 80])  # the middle MCP is the hand's origin
    # each finger's joints get further from the wrist
    for base in (1, 5, 9, 13, 17):
        dist = np.linalg.norm(j[base:base + 4] - j[0], axis=1)
        assert np.all(np.diff(dist) > 0)
    # joints are inside the surface, far points outside, so it is closed around them
    assert np.all(hand.sdf(j[1:], pose) < 0)
    assert np.all(hand.sdf(j[9] + np.array([[200, 0, 0], [0, 200, 0], [0, 0, 200]]), pose) > 100)


def test_stroke_speed_along_the_arm_and_none_across(scene: Scene) -> None:
    for level, speed in LEVELS["stroke_speed_mm_s"].items():
        m = scene.begin_trial(TrialSpec(1, "stroke", level, "longitudinal", 6.0), at=100.0)
        g0, g1 = m.contact_window
        t = np.arange(g0 + 0.3, g1 - 0.3, 0.01)
        v = np.array([m.velocity(x) for x in t])
        steady = np.abs(v[:, 1]) > 0.98 * speed  # away from the turnarounds
        assert steady.mean() > 0.5
        assert np.abs(v[steady, 1]) == pytest.approx(speed, rel=0.02)
        assert np.max(np.abs(v[:, 0])) < 1.0  # lateral
        contact = [scene.contact(100.0 + x).contact for x in t[::10]]
        assert all(contact), "a stroke stays in contact"
    m = scene.begin_trial(TrialSpec(2, "stroke", "medium", "lateral", 6.0), at=200.0)
    t = np.arange(m.contact_window[0] + 0.3, m.contact_window[1] - 0.3, 0.01)
    v = np.array([m.velocity(x) for x in t])
    assert np.max(np.abs(v[:, 0])) == pytest.approx(100.0, rel=0.02)
    assert np.max(np.abs(v[:, 1])) < 1.0


@pytest.mark.parametrize(("gesture", "params"), [
    ("hold", {}), ("press", {"fingers": "single"}), ("press", {"fingers": "multi"}),
    ("tap", {}), ("tap", {"posture": "palm"}), ("tap", {"posture": "four-fingers"}),
])
def test_indentation_matches_the_scripted_depth(scene: Scene, gesture, params) -> None:
    for level, depth in LEVELS["depth_mm"].items():
        m = scene.begin_trial(TrialSpec(3, gesture, level, None, 5.0, params), at=300.0)
        g0, g1 = m.contact_window
        t = np.arange(g0, g1, 0.002 if gesture == "tap" else 0.05)
        depths = np.array([scene.contact(300.0 + x).depth_max_mm for x in t])
        if gesture == "tap":
            peaks = depths.max()
            assert peaks == pytest.approx(depth, abs=0.05)
        else:
            held = depths[(t > g0 + 0.6) & (t < g1 - 0.6)]
            tremor = 0.25  # the toucher's tremor
            assert np.all(np.abs(held - depth) < tremor + 0.05), (level, held.min(), held.max())


def test_areas_order_like_the_paper(scene: Scene) -> None:
    """Single-finger < multi-finger < holding (Figure 7C), and deeper is larger."""
    def mean_area(gesture: str, level: str, params: dict) -> float:
        m = scene.begin_trial(TrialSpec(4, gesture, level, None, 5.0, params), at=400.0)
        t = np.linspace(m.contact_window[0] + 0.8, m.contact_window[1] - 0.8, 5)
        return float(np.mean([scene.contact(400.0 + x).area_mm2 for x in t]))

    for level in ("low", "medium", "high"):
        sfp = mean_area("press", level, {"fingers": "single"})
        mfp = mean_area("press", level, {"fingers": "multi"})
        hold = mean_area("hold", level, {})
        assert 0 < sfp < mfp < hold
    assert mean_area("hold", "low", {}) < mean_area("hold", "high", {})


def test_tap_has_four_touches(scene: Scene) -> None:
    m = scene.begin_trial(TrialSpec(5, "tap", "high", "vertical", 4.0), at=500.0)
    t = np.arange(0, m.duration_s, 0.002)
    c = np.array([scene.contact(500.0 + x).contact for x in t])
    onsets = np.flatnonzero(np.diff(c.astype(int)) == 1)
    assert len(onsets) == 4
    vz = np.array([m.velocity(x)[2] for x in t])
    assert np.max(-vz) == pytest.approx(LEVELS["tap_speed_mm_s"]["high"], rel=0.03)


def test_determinism_by_seed() -> None:
    a, b, c = Scene(seed=1), Scene(seed=1), Scene(seed=2)
    spec = TrialSpec(7, "shake", None, None, 4.0)
    ma, mb, mc = (s.begin_trial(spec, at=0.0) for s in (a, b, c))
    assert np.array_equal(ma.position, mb.position)
    assert not np.allclose(ma.position, mc.position)
    assert a.default_clock("em") == b.default_clock("em") != c.default_clock("em")


def test_shake_moves_in_all_directions_in_contact(scene: Scene) -> None:
    m = scene.begin_trial(TrialSpec(8, "shake", None, None, 8.0), at=600.0)
    t = np.arange(m.contact_window[0] + 0.2, m.contact_window[1] - 0.2, 0.01)
    v = np.array([m.velocity(x) for x in t])
    rms = np.sqrt((v ** 2).mean(0))
    assert rms[0] > 40 and rms[1] > 40 and rms[2] > 2
    contact = np.mean([scene.contact(600.0 + x).contact for x in t[::20]])
    assert contact > 0.6


def test_instrument_queries(scene: Scene) -> None:
    m = scene.begin_trial(TrialSpec(9, "press", "high", None, 5.0, {"fingers": "multi"}),
                          at=700.0)
    mid = 700.0 + sum(m.contact_window) / 2
    pos, quat = scene.em_sensor(mid)
    mcp = scene.joints(mid)[9]
    assert 5 < np.linalg.norm(pos - mcp) < 40  # on the back of the hand over the MCP
    assert pos[2] > mcp[2]  # dorsal side is up for a palm-down hand
    assert np.linalg.norm(quat) == pytest.approx(1.0)
    # the beam far from the hand sees the arm top, then the cushion beside the arm
    top = float(scene.arm.top_z(0.0, 20.0))
    assert scene.laser_distance(mid, np.array([0.0, 20.0, top + 100.0])) == pytest.approx(
        100.0, abs=0.01)
    side = scene.laser_distance(mid, np.array([80.0, 20.0, 100.0]))
    assert side == pytest.approx(100.0 - scene.arm.bottom_z_mm, abs=0.01)
    # indentation at surface points under the fingers is the contact's depth
    pts = scene.surface.points_mm
    ind = scene.indentation_at(mid, pts)
    assert ind.max() == pytest.approx(scene.contact(mid).depth_max_mm, abs=1e-6)


@pytest.mark.parametrize("rig", ["sim-velocity", "sim-area", "sim-depth", "sim-demo"])
def test_every_gesture_of_the_validation_rigs_scripts_and_lands_in_range(rig: str) -> None:
    cfg = load_rig(REPO / "rigs" / f"{rig}.yaml").config
    scene = Scene(seed=cfg.scene.seed if cfg.scene else 0)
    seen = set()
    for trial in plan_trials(cfg.protocol):
        key = (trial.gesture, trial.level, trial.direction, tuple(sorted(trial.params.items())))
        if key in seen:
            continue
        seen.add(key)
        m = scene.begin_trial(TrialSpec(trial.index, trial.gesture, trial.level,
                                        trial.direction, trial.duration_s or 3.0,
                                        dict(trial.params)), at=0.0)
        s = m.scripted
        if "speed_mm_s" in s:
            assert s["speed_mm_s"] == LEVELS["stroke_speed_mm_s"][trial.level]
        if trial.gesture in {"tap", "hold", "press"}:
            assert s["depth_mm"] == LEVELS["depth_mm"][trial.level or "medium"]
        g0, g1 = m.contact_window
        t = np.linspace(g0, g1, 200 if trial.gesture == "tap" else 12)
        assert any(scene.contact(x).contact for x in t), f"{trial.label} never touches"
    assert seen


def test_render_hook_depth_and_colour_markers() -> None:
    from devices.sim.render import MARKERS, CameraModel, Renderer

    scene = Scene(seed=3)
    r = Renderer(scene)
    cam = CameraModel(160, 144, 126.0, 126.0, 80.0, 72.0)  # a quarter-size NFOV camera
    depth, colour = r.render(0.0, cam)  # the hand at rest above the arm
    # a pixel on the forearm away from the hand: depth = z of the arm surface point
    y = 20.0
    p_arm = np.array([0.0, y, float(scene.arm.top_z(0.0, y))])
    p_cam = scene.placement.arm_to_camera(p_arm)
    u = round(cam.cx + cam.fx * p_cam[0] / p_cam[2])
    v = round(cam.cy + cam.fy * p_cam[1] / p_cam[2])
    assert abs(int(depth[v, u]) - p_cam[2]) <= 2.0
    # the hand is nearer the camera than the arm, and its marker is visible on its back
    m = r.markers(0.0)["hand"]
    u, v = (round(cam.cx + cam.fx * m[0] / m[2]), round(cam.cy + cam.fy * m[1] / m[2]))
    assert abs(int(depth[v, u]) - m[2]) <= 3.0
    blue = np.all(colour == np.array(MARKERS["hand"][0], dtype=np.uint8), axis=-1)
    assert blue.sum() > 0 and blue[v - 1:v + 2, u - 1:u + 2].any()
    assert depth.dtype == np.uint16 and depth.shape == (144, 160)
