"""The Kinect's Brown-Conrady model against OpenCV and a value worked by hand; no fixture.

The 14 ``ModelParameters`` are written in the order the Azure Kinect SDK documents
(``k4a_calibration_intrinsic_parameters_t``: cx, cy, fx, fy, k1..k6, codx, cody, p2, p1), and
OpenCV's rational model (``cv2.projectPoints`` with ``[k1, k2, p1, p2, k3, k4, k5, k6]``) is
the same projection when the centre of distortion is 0: the camera matrix and the coefficient
vector are built here, not taken from the module.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from devices.kinect.calibration import CameraIntrinsics

SIZE = 1024
# a wide-angle lens with strong rational radial terms and visible tangential terms
CX, CY, FX, FY = 0.5012, 0.5097, 0.4921, 0.4924
K1, K2, K3, K4, K5, K6 = 0.61, -2.78, 1.63, 0.49, -2.61, 1.55
P1, P2 = 0.0021, -0.0043


def _intrinsics(p1: float = P1, p2: float = P2, k: tuple[float, ...] = (K1, K2, K3, K4, K5, K6)
                ) -> CameraIntrinsics:
    params = [CX, CY, FX, FY, *k, 0.0, 0.0, p2, p1]  # the SDK's order: ..., codx, cody, p2, p1
    return CameraIntrinsics.from_parameters(
        params, metric_radius=1.7, model="brown_conrady",
        geometry=((SIZE, SIZE), (0, 0), (SIZE, SIZE)))


def _points() -> np.ndarray:
    g = np.linspace(-0.9, 0.9, 9)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel() * 800, y.ravel() * 800, np.full(x.size, 800.0)], axis=-1)


def test_projection_is_opencvs_rational_model_with_the_sdks_parameter_order() -> None:
    pts = _points()
    camera = np.array([[FX * SIZE, 0.0, CX * SIZE - 0.5],
                       [0.0, FY * SIZE, CY * SIZE - 0.5],
                       [0.0, 0.0, 1.0]])
    dist = np.array([K1, K2, P1, P2, K3, K4, K5, K6])
    expected, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), camera, dist)
    uv, valid = _intrinsics().project_points(pts)
    assert valid.all()
    np.testing.assert_allclose(uv, expected.reshape(-1, 2), atol=1e-6)


def test_tangential_terms_worked_by_hand() -> None:
    """k = 0, p1 = 0.01, p2 = 0.02 at (x, y) = (0.3, 0.2): r^2 = 0.13, 2xy = 0.12.

    x_d = 0.3 + (0.13 + 2 * 0.09) * 0.02 + 0.12 * 0.01 = 0.3074
    y_d = 0.2 + (0.13 + 2 * 0.04) * 0.01 + 0.12 * 0.02 = 0.2045
    """
    intr = _intrinsics(p1=0.01, p2=0.02, k=(0.0,) * 6)
    uv, valid = intr.project_points(np.array([[0.3 * 500, 0.2 * 500, 500.0]]))
    assert valid.all()
    u = 0.3074 * FX * SIZE + CX * SIZE - 0.5
    v = 0.2045 * FY * SIZE + CY * SIZE - 0.5
    assert uv[0] == pytest.approx([u, v], abs=1e-9)


def test_unprojection_inverts_opencvs_projection() -> None:
    pts = _points()
    camera = np.array([[FX * SIZE, 0.0, CX * SIZE - 0.5],
                       [0.0, FY * SIZE, CY * SIZE - 0.5],
                       [0.0, 0.0, 1.0]])
    dist = np.array([K1, K2, P1, P2, K3, K4, K5, K6])
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), camera, dist)
    back, valid = _intrinsics().unproject_pixels(uv.reshape(-1, 2), pts[:, 2])
    assert valid.all()
    np.testing.assert_allclose(back, pts, atol=1e-3)  # mm at 800 mm
