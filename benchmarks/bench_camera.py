"""Recording the emulated Azure Kinect (colour MJPEG 720p + depth NFOV unbinned, 30 fps).

Four figures, side by side:

- ``render``: ms per frame of the renderer, the per-frame method (cached forearm and cushion,
  only the hand's box cast, coarse to fine) against casting every pixel against every mesh
  (what the renderer did before it kept a background);
- ``emulator alone`` (the baseline): the emulated camera's captures taken and dropped, through
  the pyk4a-like interface, nothing decoded or stored;
- ``driver only``: the ``azure-kinect`` plugin's read loop (captures to samples), nothing
  stored;
- ``full session``: a real :class:`acquire.session.Session` (reader thread, clock models,
  protobuf encoding, zstd MCAP, flushes).

The hand strokes the forearm (a longitudinal stroke trial, scripted before each run starts)
during every run, so the hand's box moves.

CPU is split per thread (``/proc`` thread times through psutil), in percent of one core:
``emulator`` is the threads named ``emulator-*`` plus the native threads Python does not
know (open3d's ray-casting workers and OpenCV's), ``recorder`` is every Python thread of
touchrig (main, reader, writer). Run::

    .venv/bin/python benchmarks/bench_camera.py --seconds 20
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from typing import Any

import numpy as np
import psutil
from threadcpu import ThreadCpu

from devices import registry

log = logging.getLogger("bench_camera")

# until the registry line lands (a no-op once it has)
registry.BUILTIN.setdefault("azure-kinect", "devices.kinect.device:AzureKinect")

URL = "sim://azure-kinect?seed=1"




def _stroke(scene: Any, seconds: float) -> None:
    from devices.sim.scene import TrialSpec

    scene.begin_trial(TrialSpec(0, "stroke", "medium", "longitudinal", duration_s=seconds))


def bench_render(frames: int = 40) -> dict[str, float]:
    """ms per frame: per-frame method against a full cast of every pixel and every mesh."""
    import json

    from devices.kinect.emulator import FIXTURE_CALIBRATION_JSON, camera_models
    from devices.sim.render import Renderer
    from devices.sim.scene import Scene

    scene = Scene(seed=1)
    _stroke(scene, 6.0)
    r = Renderer(scene)
    dcam, ccam = camera_models(json.loads(FIXTURE_CALIBRATION_JSON), "NFOV_UNBINNED", "720P")
    assert dcam is not None and ccam is not None
    out: dict[str, float] = {}
    ts = np.linspace(0.5, 5.5, frames)
    for name, cam, kw in (("depth", dcam, {"colour": False}),
                          ("colour", ccam, {"geometry": False, "hand_step": 2})):
        r.render_frame(0.0, cam, **kw)
        t0 = time.perf_counter()
        for t in ts:
            r.render_frame(float(t), cam, **kw)
        out[f"{name}_ms"] = (time.perf_counter() - t0) / frames * 1000
        bg = r._background(cam)
        flat = bg.dirs.reshape(-1, 3)
        n = max(3, frames // 8)
        t0 = time.perf_counter()
        for t in ts[:n]:
            verts, faces = r.hand_mesh(float(t))
            r._cast([r._arm, r._cushion, (verts, faces)], bg.origin, flat)
        out[f"{name}_full_ms"] = (time.perf_counter() - t0) / n * 1000
    return out


def emulator_alone(seconds: float) -> dict[str, Any]:
    from devices.kinect.emulator import KinectEmulator
    from devices.sim.scene import Scene

    scene = Scene(seed=1, devices=["kinect"])
    emu = KinectEmulator({"seed": 1}, sim=scene, device="kinect")
    k4a = emu.pyk4a()
    cam = k4a.PyK4A(k4a.Config(color_format=k4a.ImageFormat.COLOR_MJPG))
    cam.start()
    _stroke(scene, seconds + 5)
    time.sleep(1.0)
    run = emu.last_run
    assert run is not None
    skipped0, dropped0 = run.skipped, run.dropped_by_queue
    while True:  # what queued up during the warm-up
        try:
            cam.get_capture(0)
        except k4a.K4ATimeoutException:
            break
    cpu = ThreadCpu()
    cpu.start()
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            cam.get_capture(100)
            n += 1
        except k4a.K4ATimeoutException:
            pass
    figures = cpu.stop()
    cam.stop()
    return {**figures, "frames": n, "fps": n / figures["wall_s"],
            "skipped": run.skipped - skipped0, "sdk_queue_drops": run.dropped_by_queue - dropped0}


def driver_only(seconds: float) -> dict[str, Any]:
    from devices.kinect.device import AzureKinect
    from devices.sim.scene import Scene

    scene = Scene(seed=1, devices=["kinect"])
    dev = AzureKinect("kinect", URL, {"fps": 30}, sim=scene)
    counts = {"color": 0, "depth": 0}
    last: dict[str, int] = {}
    gaps = 0
    with dev:
        dev.start()
        _stroke(scene, seconds + 5)
        time.sleep(1.0)
        while dev.read(0.0) is not None:
            pass
        cpu = ThreadCpu()
        cpu.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            s = dev.read(0.1)
            if s is None or s.stream not in counts:
                continue
            counts[s.stream] += 1
            if s.stream in last:
                gaps += max(0, s.seq - last[s.stream] - 1)
            last[s.stream] = s.seq
        figures = cpu.stop()
    return {**figures, **counts, "fps": counts["color"] / figures["wall_s"], "dropped": gaps}


def session(seconds: float) -> dict[str, Any]:
    from acquire.config import parse_rig
    from acquire.session import Session
    from devices.sim.scene import Scene

    rig = parse_rig(f"""
name: bench-camera
scene: {{seed: 1}}
devices:
  - name: kinect
    plugin: azure-kinect
    url: "{URL}"
    settings: {{fps: 30}}
""")
    warm = 2.0
    # the stroke is scripted before the session starts (scripting is the scene's work, not
    # the recorder's: a protocol would script it on the session's threads)
    scene = Scene(seed=1, devices=["kinect"])
    _stroke(scene, seconds + warm + 10)
    with tempfile.TemporaryDirectory() as tmp:
        s = Session(rig, out_dir=tmp, duration_s=seconds + warm + 0.5, auto=True, sim=scene)
        cpu = ThreadCpu()
        figures: dict[str, float] = {}
        marks: dict[str, tuple[int, int, int, int]] = {}

        def snapshot(sess: Session) -> tuple[int, int, int, int]:
            r = sess.readers[0]
            c, d = r.status.streams["color"], r.status.streams["depth"]
            return c.count, d.count, c.dropped + d.dropped, r.status.queue_drops

        def tick(sess: Session) -> None:
            e = sess.elapsed_s()
            if e >= warm and not cpu.t0:
                cpu.start()
                marks["start"] = snapshot(sess)
            if e >= warm + seconds and not figures and cpu.t0:
                figures.update(cpu.stop())
                marks["stop"] = snapshot(sess)

        res = s.run(on_tick=tick)
        st = res.statuses[0]
        d = [b - a for a, b in zip(marks["start"], marks["stop"], strict=True)]
        return {**figures, "color": d[0], "depth": d[1], "fps": d[0] / figures["wall_s"],
                "dropped": d[2], "queue_drops": d[3],
                "dropped_total": st.streams["color"].dropped + st.streams["depth"].dropped,
                "file_mb": res.path.stat().st_size / 1e6,
                "total_color": st.streams["color"].count}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rend = bench_render()
    base = emulator_alone(args.seconds)
    drv = driver_only(args.seconds)
    full = session(args.seconds)
    load = psutil.getloadavg()
    print(f"azure-kinect emulator, 720p MJPEG + NFOV unbinned depth at 30 fps, "
          f"{args.seconds:g} s per run, {psutil.cpu_count()} cores, load average "
          f"{load[0]:.2f} {load[1]:.2f}")
    print()
    print("| render (per frame) | per-frame method | every pixel, every mesh |")
    print("|---|---:|---:|")
    print(f"| depth 640x576 | {rend['depth_ms']:.1f} ms | {rend['depth_full_ms']:.1f} ms |")
    print(f"| colour 1280x720 | {rend['colour_ms']:.1f} ms | {rend['colour_full_ms']:.1f} ms |")
    print()
    print("| run | fps (colour) | frames | dropped | recorder CPU % | emulator CPU % |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| emulator alone (baseline) | {base['fps']:.1f} | {base['frames']} | "
          f"{base['skipped']} skipped, {base['sdk_queue_drops']} SDK queue | "
          f"{base['recorder']:.1f} | {base['emulator']:.1f} |")
    print(f"| driver only | {drv['fps']:.1f} | {drv['color']} + {drv['depth']} depth | "
          f"{drv['dropped']} | {drv['recorder']:.1f} | {drv['emulator']:.1f} |")
    print(f"| full session | {full['fps']:.1f} | {full['color']} + {full['depth']} depth | "
          f"{full['dropped']} source, {full['queue_drops']} queue | {full['recorder']:.1f} | "
          f"{full['emulator']:.1f} |")
    print(f"session file: {full['file_mb']:.1f} MB for {full['total_color']} colour frames; "
          f"{full['dropped_total']} frames dropped over the whole session (with start-up)")


if __name__ == "__main__":
    main()
