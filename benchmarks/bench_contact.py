"""Benchmarks of processing.contact (figures recorded in benchmarks/README.md).

Usage::

    PYTHONPATH=$PWD python benchmarks/bench_contact.py [--session SIM.mcap] [--frames N]

1. Per-frame attributes (nearest neighbours, contact test, depth, area; velocity): our
   vectorised ``paper_frame`` / ``sdf_frame`` against a straightforward open3d
   implementation of the same equations (``KDTreeFlann.search_knn_vector_3d`` per hand
   vertex), in the same run, on one core, on an arm cloud extracted from an emulator frame
   and hand meshes posed in contact with it.
2. Forearm extraction (``extract_forearm`` on an emulator frame: ROI, voxels, RANSAC plane,
   normals, region growing): median time.
3. With ``--session``: ``touchrig contact --hand marker`` on a whole session (wall and CPU
   time, frames/s, where the time goes).
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from typing import Any

import numpy as np


def _one_core() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _scene_frame(t: float = 0.5) -> tuple[Any, Any, np.ndarray]:
    from devices.kinect.calibration import KinectCalibration
    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON, Config, KinectEmulator

    emu = KinectEmulator({"seed": 2})
    cap = emu.render_capture(Config(), 0, 0, 0, t, t)
    cal = KinectCalibration.from_json(FIXTURE_CALIBRATION_JSON, depth_mode="NFOV_UNBINNED",
                                      color_resolution="720P")
    assert cap.depth is not None
    return emu, cal, cap.depth


def bench_attributes(frames: int) -> dict[str, float]:
    """Frames/s of the per-frame attributes, ours and open3d's."""
    from devices.sim.scene import TrialSpec
    from processing.contact import cloud
    from processing.contact.attributes import paper_frame, sdf_frame
    from processing.contact.equations import ArmCloud, paper_velocity
    from processing.contact.handmodel import HandModel

    emu, cal, depth = _scene_frame()
    fa = cloud.extract_forearm(cloud.depth_points(cal, depth))
    assert fa is not None
    arm = ArmCloud.build(fa.points_mm, fa.normals)
    arm.patch_area_mm2 = fa.patch_areas_mm2()
    sc = emu.scene
    sc.begin_trial(TrialSpec(0, "press", "high", params={"fingers": "multi"}, duration_s=3.0),
                   at=1.0)
    ts = [t for t in np.arange(1.0, 4.0, 1 / 30) if sc.contact(float(t)).contact]
    m = sc.placement
    poses = [sc.joints(float(t)) @ m.rotation.T + m.translation_mm for t in ts[:10]]
    models = [HandModel(j) for j in poses]
    meshes = [h.mesh(2.5).vertices_mm for h in models]
    n_v = int(np.mean([len(v) for v in meshes]))
    # ours: paper
    t0 = time.process_time()
    for k in range(frames):
        paper_frame(arm, meshes[k % len(meshes)])
    ours_paper = frames / (time.process_time() - t0)
    # ours: sdf (hand model built per frame, as the pipeline does)
    t0 = time.process_time()
    for k in range(frames):
        sdf_frame(arm, HandModel(poses[k % len(poses)]))
    ours_sdf = frames / (time.process_time() - t0)
    # velocity, per frame (eq. 4-9 on the session's MCP track, amortised)
    mcp = np.cumsum(np.random.default_rng(0).normal(0, 1, (frames, 3)), axis=0)
    t0 = time.process_time()
    paper_velocity(mcp, np.arange(frames) / 30.0, (0, -0.4, -0.9))
    vel = frames / max(time.process_time() - t0, 1e-9)
    # open3d, straightforward: a KDTreeFlann, one knn search per hand vertex
    o3d = cloud.open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(arm.points_mm))
    tree = o3d.geometry.KDTreeFlann(pc)
    n_o3d = max(3, frames // 100)
    t0 = time.process_time()
    for k in range(n_o3d):
        v = meshes[k % len(meshes)]
        idx = np.empty(len(v), dtype=np.int64)
        d2 = np.empty(len(v))
        for i, p in enumerate(v):
            _, ii, dd = tree.search_knn_vector_3d(p, 1)
            idx[i], d2[i] = ii[0], dd[0]
        under = np.einsum("ij,ij->i", v - arm.points_mm[idx], arm.normals[idx]) <= 0
        n_c = int(under.sum())
        if n_c:
            _ = np.sqrt(d2[under]).sum() / (2 * n_c), 3 * n_c * arm.spacing_mm ** 2
    o3d_paper = n_o3d / (time.process_time() - t0)
    return {"arm_points": len(arm.points_mm), "hand_vertices": n_v,
            "paper_fps": round(ours_paper, 1), "sdf_fps": round(ours_sdf, 1),
            "velocity_fps": round(vel, 1), "open3d_paper_fps": round(o3d_paper, 1)}


def bench_forearm(repeats: int = 7) -> dict[str, float]:
    """Median CPU ms of the forearm extraction of one frame."""
    from processing.contact import cloud

    _, cal, depth = _scene_frame()
    pts = cloud.depth_points(cal, depth)
    cloud.extract_forearm(pts)  # warm up open3d
    times, times2 = [], []
    for _ in range(repeats):
        t0 = time.process_time()
        cloud.extract_forearm(pts)
        times.append(time.process_time() - t0)
        t0 = time.process_time()
        cloud.extract_forearm(cloud.depth_points(cal, depth, stride=2))
        times2.append(time.process_time() - t0)
    t0 = time.perf_counter()
    cloud.depth_points(cal, depth)
    return {"extract_ms": round(1e3 * float(np.median(times)), 1),
            "extract_stride2_ms": round(1e3 * float(np.median(times2)), 1),
            "depth_points_ms": round(1e3 * (time.perf_counter() - t0), 1),
            "points_in": len(pts)}


def bench_session(path: str, hand: str, method: str, jobs: int) -> dict[str, Any]:
    """``touchrig contact`` on a whole session."""
    import tempfile

    from processing.contact.cli import run_contact

    with tempfile.TemporaryDirectory() as tmp:
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        s = run_contact(path, method=method, hand=hand, out=f"{tmp}/out.contact.mcap",
                        jobs=jobs)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime
           + c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime)
    return {"frames": s["frames"], "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
            "frames_per_s_wall": round(s["frames"] / wall, 1), "timing_s": s["timing_s"],
            "statuses": {k: v for k, v in s["statuses"].items() if v}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--session", default=None)
    ap.add_argument("--hand", default="marker")
    ap.add_argument("--method", default="paper")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    _one_core()
    print("attributes (one core, CPU time):", bench_attributes(args.frames))
    print("forearm extraction:", bench_forearm())
    if args.session:
        print(f"session ({args.hand}, {args.method}, jobs {args.jobs}):",
              bench_session(args.session, args.hand, args.method, args.jobs))


if __name__ == "__main__":
    main()
