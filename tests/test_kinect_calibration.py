"""Azure Kinect geometry in numpy against libk4a's, and its own round trips.

The reference values were computed by libk4a (``k4a_calibration_2d_to_3d`` /
``k4a_calibration_3d_to_2d`` through ``pyk4a-bundle`` 1.5.0.1) from the fixture's calibration,
in a throwaway virtual environment; libk4a works in float32, this module in float64, hence the
tolerances. Tests that need no fixture use a made-up calibration JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devices.kinect.calibration import (
    COLOR_MODE_GEOMETRY,
    DEPTH_MODE_GEOMETRY,
    CalibrationError,
    KinectCalibration,
)
from devices.kinect.mkv import open_recording

FIXTURE = (Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "azure-kinect"
           / "recording.mkv")

#: libk4a, fixture calibration: (depth pixel u, v, depth mm) -> point in the depth frame (mm),
#: the same point in the colour frame (mm), and its colour pixel.
SDK_POINTS = [
    ((320.0, 288.0, 1000.0), (-25.459815979003906, -121.14813995361328, 1000.0),
     (-58.13453674316406, -36.71359634399414, 1010.5889892578125),
     (604.0896606445312, 343.60882568359375)),
    ((100.5, 50.25, 500.0), (-289.8759765625, -372.5849609375, 500.0),
     (-322.6235656738281, -329.9942626953125, 533.9671630859375),
     (253.46856689453125, -28.89605712890625)),
    ((639.0, 575.0, 2500.0), (1918.809814453125, 1416.6513671875, 2500.0),
     (1887.27880859375, 1622.392822265625, 2373.58056640625),
     (1147.21435546875, 802.5359497070312)),
    ((0.0, 0.0, 1000.0), (-1025.5367431640625, -1075.05810546875, 1000.0),
     (-1059.337890625, -985.936767578125, 1092.229248046875),
     (23.5955810546875, -207.361328125)),
    ((600.0, 20.0, 2500.0), (1802.1671142578125, -2216.828125, 2500.0),
     (1766.34228515625, -1997.439453125, 2686.576416015625),
     (1060.53759765625, -110.78021240234375)),
    ((332.78, 348.83, 500.0), (-0.001058362191542983, 0.00027208292158320546, 500.0),
     (-32.30855941772461, 40.87506103515625, 502.0242614746094),
     (599.88037109375, 415.73858642578125)),
]
#: libk4a: colour pixel at 1000 mm -> point in the colour frame (mm).
SDK_COLOR_POINTS = [
    ((0.0, 0.0), (-1007.6867065429688, -576.4280395507812, 1000.0)),
    ((640.0, 360.0), (1.1371062994003296, -9.564562797546387, 1000.0)),
    ((1279.0, 719.0), (1009.1644287109375, 557.110107421875, 1000.0)),
    ((100.0, 600.0), (-842.5552368164062, 365.9051818847656, 1000.0)),
]


@pytest.fixture(scope="module")
def fixture_cal() -> KinectCalibration:
    if not FIXTURE.is_file():
        pytest.skip(f"the Azure Kinect fixture {FIXTURE} is absent")
    return open_recording(FIXTURE).calibration()


def made_up_json(*, color_rotation_deg: float = 5.0) -> dict[str, Any]:
    """A plausible calibration that belongs to no device."""
    a = math.radians(color_rotation_deg)
    rot = [1.0, 0.0, 0.0, 0.0, math.cos(a), math.sin(a), 0.0, -math.sin(a), math.cos(a)]

    def cam(loc: str, params: list[float], radius: float, r: list[float],
            t: list[float]) -> dict[str, Any]:
        return {"Intrinsics": {"ModelParameterCount": 14, "ModelParameters": params,
                               "ModelType": "CALIBRATION_LensDistortionModelBrownConrady"},
                "Location": loc, "MetricRadius": radius,
                "Rt": {"Rotation": r, "Translation": t}}

    eye = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    return {"CalibrationInformation": {
        "Cameras": [
            cam("CALIBRATION_CameraLocationD0",
                [0.51, 0.52, 0.49, 0.49, 0.6, -0.05, 0.0, 0.95, 0.05, 0.0, 0.0, 0.0, -5e-5, 3e-5],
                1.74, eye, [0.0, 0.0, 0.0]),
            cam("CALIBRATION_CameraLocationPV0",
                [0.5, 0.505, 0.48, 0.64, 0.1, -0.1, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, -1e-4, -1e-4],
                0.0, rot, [-0.032, -0.002, 0.004]),
        ],
        "InertialSensors": [
            {"SensorType": "CALIBRATION_InertialSensorType_Gyro",
             "Rt": {"Rotation": eye, "Translation": [0.0, 0.0, 0.0]}},
            {"SensorType": "CALIBRATION_InertialSensorType_Accelerometer",
             "Rt": {"Rotation": eye, "Translation": [-0.05, 0.0, 0.0]}},
        ]}}


@pytest.fixture(scope="module")
def made_up_cal() -> KinectCalibration:
    return KinectCalibration.from_json(json.dumps(made_up_json()), depth_mode="NFOV_UNBINNED",
                                       color_resolution="720P", source="made-up")


@pytest.fixture(scope="module", params=["made-up", "fixture"])
def cal(request: pytest.FixtureRequest) -> KinectCalibration:
    name = "made_up_cal" if request.param == "made-up" else "fixture_cal"
    result: KinectCalibration = request.getfixturevalue(name)
    return result


# -- the fixture's calibration equals libk4a's ---------------------------------------------------


def test_intrinsics_equal_the_fixture_readme_and_libk4a(fixture_cal: KinectCalibration) -> None:
    d, c = fixture_cal.depth, fixture_cal.color
    assert (d.width_px, d.height_px, c.width_px, c.height_px) == (640, 576, 1280, 720)
    assert (d.fx_px, d.fy_px, d.cx_px, d.cy_px) == pytest.approx(
        (504.6076, 504.7325, 332.7811, 348.8297), abs=1e-4)  # README
    assert (c.fx_px, c.fy_px, c.cx_px, c.cy_px) == pytest.approx(
        (611.7953, 611.9270, 639.3043, 365.8529), abs=1e-4)
    assert d.camera_matrix()[:2].ravel().tolist() == pytest.approx(  # libk4a, float32
        [504.6076354980469, 0.0, 332.78106689453125, 0.0, 504.7325134277344,
         348.8297119140625], abs=1e-4)
    assert d.distortion().tolist() == pytest.approx(
        [0.5479397773742676, -0.020971370860934258, 2.0557534298859537e-05,
         -7.210415787994862e-05, -0.002652231603860855, 0.8896790742874146,
         0.08613020926713943, -0.013910384848713875], rel=1e-6)
    assert c.distortion().tolist() == pytest.approx(
        [0.33012130856513977, -2.489396572113037, -0.00016178244550246745,
         -0.00012944525224156678, 1.453670859336853, 0.20891207456588745,
         -2.302915096282959, 1.3751275539398193], rel=1e-6)
    assert d.metric_radius == pytest.approx(1.74, abs=1e-5)
    assert c.metric_radius == 1.7  # the JSON has 0; libk4a uses 1.7


def test_extrinsics_equal_libk4as(fixture_cal: KinectCalibration) -> None:
    e = fixture_cal.extrinsics("depth", "color")
    raw = fixture_cal.raw["CalibrationInformation"]["Cameras"][1]["Rt"]
    assert e.rotation.ravel().tolist() == pytest.approx(raw["Rotation"], abs=1e-12)
    assert e.translation_mm.tolist() == pytest.approx(
        [v * 1000 for v in raw["Translation"]], abs=1e-9)
    back = fixture_cal.extrinsics("color", "depth")
    assert back.translation_mm.tolist() == pytest.approx(
        [32.07877, 2.56970, -3.69361], abs=1e-4)  # libk4a, in m there
    assert np.allclose(back.as_matrix() @ e.as_matrix(), np.eye(4), atol=1e-6)
    acc = fixture_cal.extrinsics("accel", "color")
    assert acc.rotation.ravel().tolist() == pytest.approx(
        [0.00251067, -0.99999535, -0.00173974, 0.02241927, -0.00168302, 0.99974722,
         -0.99974549, -0.00254904, 0.02241495], abs=1e-7)
    assert acc.translation_mm.tolist() == pytest.approx(
        [-28.48082, -2.38397, -47.10748], abs=1e-4)


@pytest.mark.parametrize(("pixel", "in_depth", "in_color", "color_px"), SDK_POINTS)
def test_depth_pixel_to_point_to_colour_pixel_equal_libk4a(
        fixture_cal: KinectCalibration, pixel: tuple[float, float, float],
        in_depth: tuple[float, ...], in_color: tuple[float, ...],
        color_px: tuple[float, float]) -> None:
    u, v, z = pixel
    p, ok = fixture_cal.pixel_to_point(np.array([u, v]), z, camera="depth")
    assert bool(ok)
    assert p.tolist() == pytest.approx(in_depth, abs=5e-3)
    pc, ok = fixture_cal.pixel_to_point(np.array([u, v]), z, camera="depth", target="color")
    assert pc.tolist() == pytest.approx(in_color, abs=5e-3)
    uv, ok = fixture_cal.point_to_pixel(pc, camera="color")
    assert bool(ok)
    assert uv.tolist() == pytest.approx(color_px, abs=2e-3)


def test_colour_pixel_to_point_equals_libk4a(fixture_cal: KinectCalibration) -> None:
    uv = np.array([p for p, _ in SDK_COLOR_POINTS])
    pts, ok = fixture_cal.pixel_to_point(uv, 1000.0, camera="color")
    assert ok.all()
    assert pts.ravel().tolist() == pytest.approx(
        [v for _, q in SDK_COLOR_POINTS for v in q], abs=5e-3)


def test_validity_edges_equal_libk4as(fixture_cal: KinectCalibration) -> None:
    # libk4a: depth projections valid to radius 1.72, not 1.74; colour to 1.70, not 1.72
    for cam, good, bad in (("depth", 1.72, 1.74), ("color", 1.70, 1.72)):
        pts = np.array([[good * 1000, 0.0, 1000.0], [bad * 1000, 0.0, 1000.0]])
        _uv, ok = fixture_cal.point_to_pixel(pts, camera=cam)
        assert ok.tolist() == [True, False], cam
    uv, ok = fixture_cal.point_to_pixel(np.array([1720.0, 0.0, 1000.0]), camera="depth")
    assert uv.tolist() == pytest.approx([843.1668701171875, 348.86041259765625], abs=2e-3)
    _p, ok = fixture_cal.pixel_to_point(
        np.array([[-50.0, -50.0], [700.0, 600.0], [1000.0, 1000.0]]), 1000.0)
    assert ok.tolist() == [False, True, False]  # as libk4a
    _p, ok = fixture_cal.pixel_to_point(np.array([2000.0, 360.0]), 1000.0, camera="color")
    assert not bool(ok)
    _p, ok = fixture_cal.pixel_to_point(np.array([320.0, 288.0]), 0.0)
    assert not bool(ok)  # no depth, no point
    _uv, ok = fixture_cal.point_to_pixel(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, -5.0]]))
    assert not ok.any()  # at or behind the camera


# -- round trips (no fixture needed) --------------------------------------------------------------


def test_every_depth_pixel_goes_to_a_point_and_back_within_a_hundredth_of_a_pixel(
        cal: KinectCalibration) -> None:
    d = cal.depth
    u, v = np.meshgrid(np.arange(d.width_px, dtype=float), np.arange(d.height_px, dtype=float))
    uv = np.stack([u, v], -1)
    depth = 500.0 + 3.0 * u  # any depth: the ray does not depend on it
    pts, ok = cal.pixel_to_point(uv, depth, camera="depth")
    assert ok.mean() > 0.95
    back, ok2 = cal.point_to_pixel(pts, camera="depth")
    assert ok2[ok].all()
    err = np.hypot(*(back[ok] - uv[ok]).T)
    assert err.max() < 0.01
    assert np.allclose(pts[ok][:, 2], depth[ok])


def test_colour_pixels_go_to_points_and_back(cal: KinectCalibration) -> None:
    c = cal.color
    u, v = np.meshgrid(np.linspace(0, c.width_px - 1, 97), np.linspace(0, c.height_px - 1, 61))
    uv = np.stack([u, v], -1)
    pts, ok = cal.pixel_to_point(uv, 1500.0, camera="color", target="depth")
    assert ok.mean() > 0.95
    back, ok2 = cal.point_to_pixel(pts, camera="color", source="depth")
    assert np.hypot(*(back[ok & ok2] - uv[ok & ok2]).T).max() < 0.01


def test_points_and_point_clouds_agree(cal: KinectCalibration) -> None:
    rng = np.random.default_rng(3)
    depth = rng.integers(400, 3000, size=(cal.depth.height_px, cal.depth.width_px),
                         dtype=np.uint16)
    depth[::7, ::5] = 0
    cloud = cal.depth_to_points(depth, frame="color")
    assert cloud.shape == (*depth.shape, 3) and cloud.dtype == np.float32
    assert np.isnan(cloud[0, 0]).all() and np.isnan(cloud[7, 5]).all()
    vs, us = np.array([100, 300, 500]), np.array([50, 320, 600])
    pts, _ok = cal.pixel_to_point(np.stack([us, vs], -1).astype(float),
                                  depth[vs, us].astype(float), camera="depth", target="color")
    assert np.allclose(cloud[vs, us], pts, atol=1e-3)


# -- registration ---------------------------------------------------------------------------------


def _plane_depth(cal: KinectCalibration, normal: np.ndarray, dist_mm: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Depth image of the plane n . p = d, seen by the depth camera (and its exact z)."""
    rays, ok = cal.depth.ray_table()
    r = np.concatenate([rays, np.ones((*rays.shape[:2], 1))], -1)
    z = dist_mm / (r @ normal)
    z = np.where(ok & (z > 300) & (z < 5000), z, 0.0)
    return np.rint(z).astype(np.uint16), z


def test_depth_registered_to_colour_is_the_plane_seen_by_the_colour_camera(
        cal: KinectCalibration) -> None:
    n = np.array([0.25, -0.1, 1.0])
    n /= np.linalg.norm(n)
    depth, _z = _plane_depth(cal, n, 1200.0)
    reg = cal.depth_to_color(depth)
    assert reg.shape == (cal.color.height_px, cal.color.width_px) and reg.dtype == np.uint16
    # the same plane in the colour frame: n_c . p_c = d + n_c . t
    e = cal.extrinsics("depth", "color")
    n_c = e.rotation @ n
    d_c = 1200.0 + n_c @ e.translation_mm
    c = cal.color
    u, v = np.meshgrid(np.arange(0, c.width_px, 3, dtype=float),
                       np.arange(0, c.height_px, 3, dtype=float))
    reg = reg[::3, ::3]
    xy, ok = c.undistort(np.stack([u, v], -1))
    rc = np.concatenate([xy, np.ones((*xy.shape[:2], 1))], -1)
    z_true = d_c / (rc @ n_c)
    # colour pixels that see the plane where the depth camera sees it too
    pts = rc * z_true[..., None]
    duv, dok = cal.point_to_pixel(pts, camera="depth", source="color")
    seen = ok & dok & (duv[..., 0] > 2) & (duv[..., 0] < cal.depth.width_px - 3) & \
        (duv[..., 1] > 2) & (duv[..., 1] < cal.depth.height_px - 3)
    assert seen.sum() > 40_000
    covered = reg[seen] > 0
    assert covered.mean() > 0.998  # no holes
    err = np.abs(reg[seen][covered] - z_true[seen][covered])
    assert np.percentile(err, 99) < 1.5 and err.max() < 3.0
    assert not reg[~(ok & dok)].any() or (reg[~(ok & dok)] > 0).mean() < 0.01


def test_depth_to_colour_to_depth_is_consistent_on_the_recording(
        fixture_cal: KinectCalibration) -> None:
    rec = open_recording(FIXTURE)
    depth = next(rec.captures()).depth
    assert depth is not None
    reg = fixture_cal.depth_to_color(depth.depth_mm)
    assert (reg > 0).mean() > 0.5
    vs, us = np.nonzero(reg)
    pts, ok = fixture_cal.pixel_to_point(np.stack([us, vs], -1).astype(float),
                                         reg[vs, us].astype(float), camera="color",
                                         target="depth")
    uvd, okd = fixture_cal.point_to_pixel(pts, camera="depth")
    ui, vi = np.rint(uvd[:, 0]).astype(int), np.rint(uvd[:, 1]).astype(int)
    inside = ok & okd & (ui >= 0) & (ui < 640) & (vi >= 0) & (vi < 576)
    assert inside.mean() > 0.99
    err = np.abs(pts[inside, 2] - depth.depth_mm[vi[inside], ui[inside]])
    assert np.median(err) < 1.0 and np.percentile(err, 95) < 3.0  # edges make the tail


def test_colour_to_depth_takes_the_colour_pixel_each_depth_point_lands_on(
        cal: KinectCalibration) -> None:
    c = cal.color
    v, u = np.mgrid[0:c.height_px, 0:c.width_px]
    coded = np.stack([u, v], -1).astype(np.uint16)  # each colour pixel knows where it is
    depth, _ = _plane_depth(cal, np.array([0.0, 0.0, 1.0]), 1500.0)
    out = cal.color_to_depth(coded, depth)
    assert out.shape == (*depth.shape, 2) and out.dtype == np.uint16
    uv, ok = cal.point_to_pixel(cal.depth_to_points(depth), camera="color", source="depth")
    ui, vi = np.rint(uv[..., 0]), np.rint(uv[..., 1])
    inside = ok & (ui >= 0) & (ui < c.width_px) & (vi >= 0) & (vi < c.height_px) & (depth > 0)
    assert inside.sum() > 100_000
    du = out[inside][:, 0].astype(int) - ui[inside]
    dv = out[inside][:, 1].astype(int) - vi[inside]
    # exact but for points within float32 rounding of a pixel boundary (the cloud is float32)
    assert (du != 0).mean() < 1e-3 and (dv != 0).mean() < 1e-3
    assert np.abs(du).max() <= 1 and np.abs(dv).max() <= 1
    assert not out[~inside & ~ok].any() and not out[depth == 0].any()


def test_colour_to_depth_hides_what_the_colour_camera_cannot_see(
        made_up_cal: KinectCalibration) -> None:
    cal = made_up_cal
    depth, _ = _plane_depth(cal, np.array([0.0, 0.0, 1.0]), 2000.0)
    box = (slice(250, 330), slice(280, 360))
    depth[box] = 800  # a box in front of a wall
    white = np.full((cal.color.height_px, cal.color.width_px, 3), 255, np.uint8)
    plain = cal.color_to_depth(white, depth)
    hidden = cal.color_to_depth(white, depth, occlusion_tolerance_mm=30.0)
    lost = plain.any(-1) & ~hidden.any(-1)
    assert hidden[box].all()  # the box itself is seen
    rows, _cols = np.nonzero(lost)
    assert lost.sum() > 0
    assert set(rows.tolist()) <= set(range(245, 335))  # beside the box, in its rows
    # the colour camera sits 32 mm to the side: the wall it cannot see behind the box is
    # f * b * (1/800 - 1/2000) = about 12 depth pixels wide
    width = lost.sum() / 80
    assert 6 < width < 20


# -- errors and exports ---------------------------------------------------------------------------


def test_bad_modes_and_incomplete_json_are_refused_by_source() -> None:
    doc = json.dumps(made_up_json())
    with pytest.raises(CalibrationError, match="cal.json: depth mode 'FAST'"):
        KinectCalibration.from_json(doc, depth_mode="FAST", color_resolution="720P",
                                    source="cal.json")
    with pytest.raises(CalibrationError, match="colour resolution '999P'"):
        KinectCalibration.from_json(doc, depth_mode="NFOV_UNBINNED", color_resolution="999P")
    with pytest.raises(CalibrationError, match="x.json: no CalibrationInformation"):
        KinectCalibration.from_json("{}", depth_mode="NFOV_UNBINNED", color_resolution="720P",
                                    source="x.json")
    broken = made_up_json()
    del broken["CalibrationInformation"]["Cameras"][1]
    with pytest.raises(CalibrationError, match="color camera"):
        KinectCalibration.from_json(broken, depth_mode="NFOV_UNBINNED",
                                    color_resolution="720P")


def test_every_mode_gives_its_image_size(made_up_cal: KinectCalibration) -> None:
    doc = made_up_json()
    for mode, (_b, _o, size) in DEPTH_MODE_GEOMETRY.items():
        for res, (_cb, _co, csize) in COLOR_MODE_GEOMETRY.items():
            k = KinectCalibration.from_json(doc, depth_mode=mode, color_resolution=res)
            assert (k.depth.width_px, k.depth.height_px) == size
            assert (k.color.width_px, k.color.height_px) == csize
    binned = KinectCalibration.from_json(doc, depth_mode="NFOV_2X2BINNED",
                                         color_resolution="720P")
    # binning halves focal lengths; principal points follow the crop and pixel centres
    assert binned.depth.fx_px == pytest.approx(made_up_cal.depth.fx_px / 2)
    assert binned.depth.cx_px == pytest.approx((made_up_cal.depth.cx_px + 0.5) / 2 - 0.5)
    with pytest.raises(ValueError, match="not \\(576, 640\\)"):
        made_up_cal.depth_to_color(np.zeros((10, 10), np.uint16))


def test_foxglove_calibration_payloads(made_up_cal: KinectCalibration) -> None:
    fox = made_up_cal.foxglove_calibrations()
    d = fox["depth"]
    assert (d["width"], d["height"]) == (640, 576)
    assert d["distortion_model"] == "rational_polynomial" and len(d["D"]) == 8
    k = made_up_cal.depth
    assert d["K"] == [k.fx_px, 0.0, k.cx_px, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 1.0]
    assert d["P"][:3] == [k.fx_px, 0.0, k.cx_px] and len(d["P"]) == 12
    assert fox["color"]["width"] == 1280
