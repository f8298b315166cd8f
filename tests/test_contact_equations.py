"""The paper's equations 1-10 on hand-worked geometry (a plane and points at known heights)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from processing.contact import (
    arm_axes,
    mean_spacing_mm,
    paper_contact,
    paper_velocity,
    smoothed_velocity,
    touches,
)


def _plane(spacing_mm: float = 2.0, n: int = 21) -> tuple[np.ndarray, np.ndarray]:
    g = (np.arange(n) - n // 2) * spacing_mm
    x, y = np.meshgrid(g, g)
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    return pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))


def test_spacing_of_a_grid_is_its_pitch() -> None:
    pts, _ = _plane(2.0)
    assert mean_spacing_mm(pts) == pytest.approx(2.0)


def test_contact_depth_and_area_by_hand() -> None:
    pts, nrm = _plane(2.0)
    # above grid points (so the nearest arm point is the one straight below)
    hand = np.array([[0.0, 0.0, 5.0], [2.0, 0.0, -1.0], [4.0, 2.0, -3.0], [-2.0, 2.0, 2.0],
                     [6.0, 6.0, 0.0]])
    r = paper_contact(pts, nrm, hand)
    assert r.mask.tolist() == [False, True, True, False, True]  # dot <= 0 counts (eq. 1)
    assert r.contact and r.n_contact == 3
    # eq. 2: (1 + 3 + 0) / (2 * 3)
    assert r.depth_mm == pytest.approx(4.0 / 6.0)
    # eq. 3: 3 * N_C * 2^2
    assert r.area_mm2 == pytest.approx(3 * 3 * 4.0)


def test_no_vertex_under_is_no_contact_and_no_depth() -> None:
    pts, nrm = _plane(2.0)
    hand = np.array([[0.0, 0.0, 5.0], [1.0, 1.0, 0.5]])
    r = paper_contact(pts, nrm, hand)
    assert not r.contact and r.n_contact == 0 and r.area_mm2 == 0.0
    assert math.isnan(r.depth_mm)


def test_inward_normals_invert_the_test() -> None:
    """The sign bug of a previous port: with normals into the arm, hovering reads as contact."""
    pts, nrm = _plane(2.0)
    hover = np.array([[0.0, 0.0, 10.0], [2.0, 2.0, 8.0]])
    assert not paper_contact(pts, nrm, hover).contact
    assert paper_contact(pts, -nrm, hover).n_contact == 2


def test_velocity_components_camera_looking_down() -> None:
    # camera looking straight down: up is -z; camera y is the longitudinal axis
    t = np.arange(5) / 30.0
    v = np.array([10.0, 20.0, -5.0])
    p = np.array([100.0, 50.0, 600.0]) + t[:, None] * v
    r = paper_velocity(p, t, vertical=(0.0, 0.0, -1.0))
    assert math.isnan(r.v_abs[0])
    np.testing.assert_allclose(r.v_abs[1:], math.sqrt(525.0))
    np.testing.assert_allclose(r.v_vt[1:], 5.0)       # -5 along z is +5 upward
    np.testing.assert_allclose(r.v_lg[1:], 20.0)
    # i_lt = i_lg x i_vt = (0,1,0) x (0,0,-1) = (-1,0,0)
    np.testing.assert_allclose(r.v_lt[1:], -10.0)


def test_longitudinal_axis_is_camera_y_projected_off_a_tilted_vertical() -> None:
    a = math.radians(30)
    vt, lg, lt = arm_axes((0.0, -math.sin(a), -math.cos(a)))
    np.testing.assert_allclose(lg, [0.0, math.cos(a), -math.sin(a)], atol=1e-12)
    np.testing.assert_allclose([vt @ lg, vt @ lt, lg @ lt], 0.0, atol=1e-12)
    t = np.array([0.0, 0.1])
    p = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # 10 mm/s along camera y
    r = paper_velocity(p, t, (0.0, -math.sin(a), -math.cos(a)))
    assert r.v_lg[1] == pytest.approx(10 * math.cos(a))
    assert r.v_vt[1] == pytest.approx(-10 * math.sin(a))


def test_velocity_uses_actual_frame_times_and_gaps() -> None:
    t = np.array([0.0, 1 / 30, 3 / 30, 4 / 30])  # frame 2 dropped
    p = np.array([[0, 0, 0], [1, 0, 0], [np.nan] * 3, [4, 0, 0]], dtype=float)
    p[2] = [3, 0, 0]
    r = paper_velocity(p, t, (0, 0, -1))
    np.testing.assert_allclose(r.v_abs[1:], [30.0, 30.0, 30.0])
    p[2] = np.nan
    r = paper_velocity(p, t, (0, 0, -1))
    assert np.isnan(r.v_abs[2]) and np.isnan(r.v_abs[3])


def test_smoothed_velocity_is_exact_on_a_cubic_and_has_no_lag() -> None:
    # a cubic path is reproduced exactly by the cubic Savitzky-Golay fit: its derivative, at
    # every frame including the ends of the run
    t = np.arange(20) / 30.0
    p = np.stack([5 + 30 * t - 40 * t**2 + 25 * t**3, 2 * t, np.full(t.size, 600.0)], axis=1)
    r = smoothed_velocity(p, t, vertical=(0.0, 0.0, -1.0))
    v = np.stack([30 - 80 * t + 75 * t**2, np.full(t.size, 2.0), np.zeros(t.size)], axis=1)
    np.testing.assert_allclose(r.v_abs, np.linalg.norm(v, axis=1), rtol=1e-9, atol=1e-9)
    # a 3 Hz oscillation: the value at the frame's own time, where eq. 4 is half a frame late
    t = np.arange(90) / 30.0
    x = 15.0 * np.sin(2 * np.pi * 3 * t)
    p = np.stack([x, np.zeros(t.size), np.zeros(t.size)], axis=1)
    true = 15.0 * 2 * np.pi * 3 * np.cos(2 * np.pi * 3 * t)
    sg = smoothed_velocity(p, t, (0.0, 0.0, -1.0)).v_lt
    bd = paper_velocity(p, t, (0.0, 0.0, -1.0)).v_lt
    # i_lt = (-1, 0, 0) for a camera looking down: the lateral component is -dx/dt
    err_sg = np.abs(-sg[5:-5] - true[5:-5]).mean()
    err_bd = np.abs(-bd[5:-5] - true[5:-5]).mean()
    assert err_sg < 0.1 * np.abs(true).mean() < err_bd


def test_smoothed_velocity_runs_split_at_missing_and_dropped_frames() -> None:
    t = np.array([0, 1, 2, 3, 4, 5, 6, 8, 9, 10, 11]) / 30.0  # frame 7 dropped
    p = np.zeros((t.size, 3))
    p[:, 0] = 90.0 * t  # 90 mm/s along x
    p[3] = np.nan  # the hand lost in frame 3
    r = smoothed_velocity(p, t, (0.0, 0.0, -1.0))
    assert np.isnan(r.v_abs[3])
    # three runs (frames 0-2, 4-6 and the four after the dropped one), each too short for the
    # 5-frame minimum of a cubic fit, so differentiated by np.gradient: exact on a straight
    # line, and the dropped frame's wider step is not read as a faster hand
    np.testing.assert_allclose(np.delete(r.v_abs, 3), 90.0, rtol=1e-9)
    lone = p.copy()
    lone[1] = np.nan
    assert np.isnan(smoothed_velocity(lone, t, (0.0, 0.0, -1.0)).v_abs[0])  # a lone frame
    with pytest.raises(ValueError, match="window"):
        smoothed_velocity(p, t, (0.0, 0.0, -1.0), window=6)


def test_touch_durations_eq10() -> None:
    c = np.array([0, 1, 1, 0, 1, 1, 1, 0], dtype=bool)
    t = np.arange(8) / 30.0
    ts = touches(c, t, 30.0)
    assert [x.n_frames for x in ts] == [2, 3]
    assert ts[0].duration_s == pytest.approx(2 / 30) and ts[1].start_s == pytest.approx(4 / 30)
    # an unknown frame inside a touch neither ends it nor counts
    valid = np.ones(8, dtype=bool)
    valid[3] = False
    ts = touches(c, t, 30.0, valid)
    assert [x.n_frames for x in ts] == [5]
