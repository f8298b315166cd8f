"""The procedural hand: exact primitive distances, a closed mesh, a rigid fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from processing.contact.handmodel import (
    HandModel,
    _polygon_distance_2d,
    _round_cones,
    edge_manifold,
    rigid_fit,
)


def _joints() -> np.ndarray:
    from devices.sim.hand import Hand

    return Hand().joints_local((0.2, 0.3, 0.3, 0.3, 0.3))


def test_round_cone_distances_worked_by_hand() -> None:
    a, b = np.array([[0.0, 0, 0]]), np.array([[10.0, 0, 0]])
    p = np.array([[15.0, 0, 0], [-3.0, 0, 0], [5.0, 7.0, 0.0], [5.0, 0.0, 0.0]])
    d = _round_cones(p, a, b, np.array([3.0]), np.array([3.0]))[:, 0]
    np.testing.assert_allclose(d, [2.0, 0.0, 4.0, -3.0], atol=1e-9)
    # tapered: beyond the thin end along the axis the distance is to the small sphere
    d = _round_cones(np.array([[15.0, 0, 0]]), a, b, np.array([3.0]), np.array([2.0]))
    assert d[0, 0] == pytest.approx(3.0)


def test_polygon_distance_unit_square() -> None:
    sq = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])
    d = _polygon_distance_2d(np.array([[0.5, 0.5], [2.0, 0.5], [2.0, 2.0]]), sq)
    np.testing.assert_allclose(d, [-0.5, 1.0, math.sqrt(2)], atol=1e-12)


def test_joints_are_inside_and_far_points_outside() -> None:
    j = _joints()
    m = HandModel(j)
    assert np.all(m.sdf(j) < -4.0)
    far = j[9] + np.array([0.0, 0.0, 200.0])
    assert m.sdf(far[None])[0] > 150.0


def test_mesh_is_closed_outward_and_on_the_surface() -> None:
    m = HandModel(_joints())
    mesh = m.mesh(2.0)
    manifold, euler = edge_manifold(mesh.faces)
    assert manifold                       # every edge has exactly two faces: no hole
    assert euler % 2 == 0 and euler <= 2  # a closed orientable surface
    f, v = mesh.faces, mesh.vertices_mm
    # consistently wound: every directed edge appears once
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert volume > 1e5                   # outward winding, a hand-sized volume (mm^3)
    assert np.abs(m.sdf(v)).max() < 0.5   # vertices lie on the zero set
    assert np.mean(m.sdf(v + 1.0 * mesh.normals) > 0) > 0.99
    try:
        from processing.contact.cloud import open3d

        o3d = open3d()
    except ImportError as err:  # pragma: no cover - open3d is a dependency
        pytest.skip(f"open3d not importable: {err}")
    tm = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                   o3d.utility.Vector3iVector(f))
    assert tm.is_watertight()


def test_rigid_fit_recovers_a_motion() -> None:
    j = _joints()
    a = math.radians(30)
    r = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    t = np.array([10.0, -20.0, 600.0])
    rr, tt, rms = rigid_fit(j, j @ r.T + t)
    np.testing.assert_allclose(rr, r, atol=1e-9)
    np.testing.assert_allclose(tt, t, atol=1e-6)
    assert rms < 1e-6
