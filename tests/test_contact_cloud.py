"""Forearm extraction: synthetic geometry, an emulator-rendered frame and the real fixture."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from processing.contact import cloud

FIXTURE = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "azure-kinect" \
    / "recording.mkv"


def _table_and_cylinder(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A table at z = 700 mm (camera looking down +z) and a half cylinder of radius 30 mm
    lying on it along y; returns (points, true outward normals of the cylinder part)."""
    x, y = np.meshgrid(np.arange(-200, 200, 2.0), np.arange(-150, 150, 2.0))
    table = np.stack([x.ravel(), y.ravel(), np.full(x.size, 700.0)], 1)
    table = table[np.abs(table[:, 0]) > 32]  # hidden under the cylinder
    th, yy = np.meshgrid(np.linspace(0.05, np.pi - 0.05, 60), np.arange(-100, 100, 2.0))
    r = 30.0
    cyl = np.stack([r * np.cos(th).ravel(), yy.ravel(), 700.0 - r * np.sin(th).ravel()], 1)
    nrm = np.stack([np.cos(th).ravel(), np.zeros(th.size), -np.sin(th).ravel()], 1)
    pts = np.concatenate([table, cyl]) + rng.normal(0, 0.3, (len(table) + len(cyl), 3))
    return pts, np.concatenate([np.full((len(table), 3), np.nan), nrm])


def test_plane_removed_and_curved_arm_is_one_cluster() -> None:
    pts, _ = _table_and_cylinder(np.random.default_rng(1))
    kept, plane = cloud.remove_plane(pts, distance_mm=3.0)
    assert plane is not None
    np.testing.assert_allclose(plane[:3], [0, 0, -1], atol=0.01)  # towards the camera
    assert plane[3] == pytest.approx(700.0, abs=1.0)
    # what is left is the cylinder above 3 mm from the table
    assert np.all(kept[:, 2] < 697.5) and len(kept) > 0.8 * np.sum(pts[:, 2] < 697)
    normals, curv, check = cloud.estimate_normals(kept)
    assert check.ok
    # outward normals face the camera at the origin: dot with the view direction < 0
    assert np.all(np.einsum("ij,ij->i", normals, kept) < 0)
    loose = cloud.region_grow(kept, normals, curv, radius_mm=5.0, angle_deg=30.0,
                              curvature_max=1.0)
    assert np.mean(loose == 0) > 0.99
    # with a tight smoothness threshold the curved surface falls apart
    tight = cloud.region_grow(kept, normals, curv, radius_mm=5.0, angle_deg=1.0,
                              curvature_max=1.0)
    assert np.mean(tight == 0) < 0.5


def test_normals_match_the_true_cylinder() -> None:
    pts, true_n = _table_and_cylinder(np.random.default_rng(2))
    cyl = np.isfinite(true_n[:, 0])
    # the part a camera at the origin sees (a grazing rim faces away from it)
    cyl[cyl] = np.einsum("ij,ij->i", true_n[cyl], -pts[cyl]) > 0.2 * np.linalg.norm(
        pts[cyl], axis=1)
    n, _, _ = cloud.estimate_normals(pts[cyl])
    cos = np.einsum("ij,ij->i", n, true_n[cyl])
    assert np.median(cos) > 0.995 and np.all(cos > 0)


@pytest.fixture(scope="module")
def rendered() -> dict[str, Any]:
    import cv2

    from devices.kinect.calibration import KinectCalibration
    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON, Config, KinectEmulator

    emu = KinectEmulator({"seed": 3})
    cap = emu.render_capture(Config(), 0, 0, 0, 0.5, 0.5)
    assert cap.color is not None
    cal = KinectCalibration.from_json(FIXTURE_CALIBRATION_JSON, depth_mode="NFOV_UNBINNED",
                                      color_resolution="720P")
    return {"emu": emu, "depth": cap.depth, "rgb": cv2.cvtColor(cap.color, cv2.COLOR_BGRA2RGB),
            "cal": cal}


def test_forearm_from_a_rendered_frame(rendered: dict[str, Any]) -> None:
    emu, cal = rendered["emu"], rendered["cal"]
    pts = cloud.depth_points(cal, rendered["depth"])
    fa = cloud.extract_forearm(pts)
    assert fa is not None and fa.check.ok
    pl, arm = emu.scene.placement, emu.scene.arm
    local = pl.camera_to_arm(fa.points_mm)
    z = arm.top_z(local[:, 0], local[:, 1])
    assert np.mean(np.isfinite(z)) > 0.99               # arm points, not hand or cushion
    err = local[:, 2] - z
    assert np.percentile(np.abs(err[np.isfinite(err)]), 95) < 3.0
    # outward normals, from the geometry: gradient of the elliptic cross-section
    a, b = arm.semi_axes(local[:, 1])
    g = np.stack([local[:, 0] / a**2, np.zeros(len(local)), local[:, 2] / b**2], 1)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", fa.normals @ pl.rotation, g)
    assert np.median(cos) > 0.98 and np.mean(cos > 0) > 0.999
    # the support plane's normal is the arm frame's vertical
    assert fa.plane is not None
    assert float(fa.plane[:3] @ (pl.rotation @ [0, 0, 1.0])) > 0.999


def test_hand_marker_lifted_to_3d(rendered: dict[str, Any]) -> None:
    m = cloud.find_marker(rendered["rgb"], rendered["depth"], rendered["cal"],
                          cloud.HAND_MARKER_HSV)
    assert m is not None and m.has_depth
    true = rendered["emu"].renderer.markers(0.5)["hand"]
    assert np.linalg.norm(m.position_mm - true) < 3.0
    assert cloud.find_marker(np.zeros((720, 1280, 3), np.uint8), rendered["depth"],
                             rendered["cal"], cloud.HAND_MARKER_HSV) is None


@pytest.mark.skipif(not FIXTURE.exists(), reason=f"real camera fixture absent: {FIXTURE}")
def test_forearm_extraction_path_on_the_real_frame() -> None:
    """The real frame (a mug on a table, no arm): the code path runs on real depth with the
    recording's own calibration, finds the table and orients the normals."""
    from devices.kinect.mkv import open_recording

    rec = open_recording(FIXTURE)
    cal = rec.calibration()
    cap = next(iter(rec.captures()))
    assert cap.depth is not None
    pts = cloud.depth_points(cal, cap.depth.depth_mm)
    assert len(pts) > 100_000
    fa = cloud.extract_forearm(pts, voxel_mm=5.0, min_points=50)
    assert fa is not None and fa.plane is not None
    assert fa.check.facing_camera == 1.0 and fa.check.neighbour_agreement > 0.98
    # what was kept lies in front of the support plane
    assert np.all(fa.points_mm @ fa.plane[:3] + fa.plane[3] > 0)
