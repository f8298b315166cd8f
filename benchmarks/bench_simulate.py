"""Simulated rigs on virtual time (``touchrig simulate``): wall time per virtual second, and
where the time goes.

Per rig: the wall-clock-to-virtual ratio of a whole run (start-up included) and of the
recording alone, and CPU seconds per virtual second by role:

- ``render``: ray casting the depth and colour images (open3d) and the depth noise;
- ``encode``: the colour image's MJPEG (``cv2.imencode``), in the render worker;
- ``emulators``: the other emulator threads (protocol loops, the scene's physics);
- ``read+parse``: the device readers (drivers' parsers, the truth device's contact geometry);
- ``write``: the writer thread (payload encoding, zstd, MCAP);
- ``other``: the trial runner, the scene's trial scripting, start-up.

Baseline, measured in the same run: rendering and encoding the same camera's frames in a
loop with nothing else running (the least a camera rig can cost per virtual second).

    PYTHONPATH=$PWD python benchmarks/bench_simulate.py [--duration 60] [--rigs sim-area ...]
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import psutil

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from acquire.config import load_rig  # noqa: E402
from acquire.simulation import simulate  # noqa: E402


class ThreadSampler:
    """Cumulative CPU seconds of every thread of the process, by role, sampled in the
    background (threads that end keep their last reading)."""

    def __init__(self, interval_s: float = 0.2) -> None:
        self.proc = psutil.Process()
        self.interval_s = interval_s
        self.cpu: dict[int, float] = {}
        self.names: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bench-sampler", daemon=True)

    def _sample(self) -> None:
        for t in threading.enumerate():
            if t.native_id is not None:
                self.names[t.native_id] = t.name
        for t in self.proc.threads():
            self.cpu[t.id] = t.user_time + t.system_time

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def start(self) -> None:
        self._sample()
        self._thread.start()

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join()
        self._sample()
        out: dict[str, float] = defaultdict(float)
        for tid, cpu in self.cpu.items():
            out[_role(self.names.get(tid, ""))] += cpu
        return dict(out)


def _role(name: str) -> str:
    if name.startswith("render-"):
        return "render"
    if name.startswith("emulator-"):
        return "emulators"
    if name.startswith("read-"):
        return "read+parse"
    if name == "writer":
        return "write"
    if name == "bench-sampler":
        return "sampler"
    return "other"


class EncodeTimer:
    """CPU seconds spent in ``cv2.imencode`` (wrapped for the run)."""

    def __init__(self) -> None:
        import cv2

        self.cv2 = cv2
        self.original = cv2.imencode
        self.seconds = 0.0
        self.calls = 0

    def __enter__(self) -> EncodeTimer:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.thread_time()
            try:
                return self.original(*args, **kwargs)
            finally:
                self.seconds += time.thread_time() - t0
                self.calls += 1

        self.cv2.imencode = timed
        return self

    def __exit__(self, *exc: object) -> None:
        self.cv2.imencode = self.original


def baseline_camera(frames: int = 60) -> float:
    """CPU seconds per frame of rendering + encoding one emulated capture (720p colour,
    NFOV unbinned depth) of a touching hand, alone in a loop."""
    import devices.kinect.emulator as ke
    from devices.cues import TrialSpec
    from devices.sim.scene import Scene

    scene = Scene(seed=8)
    scene.begin_trial(TrialSpec(0, "press", "medium", None, 5.0, {"fingers": "multi"}), at=0.0)
    emu = ke.KinectEmulator({"seed": 8}, sim=scene, device="kinect")
    cfg = ke.Config(color_resolution=ke.ColorResolution.RES_720P,
                    depth_mode=ke.DepthMode.NFOV_UNBINNED, camera_fps=ke.FPS.FPS_30)
    emu.prepare(cfg)
    t0 = time.thread_time()
    for k in range(frames):
        t = 0.5 + k / 30
        emu.render_capture(cfg, k, 0, 0, t, t)
    return (time.thread_time() - t0) / frames


def run_rig(name: str, duration_s: float) -> dict[str, Any]:
    rig = load_rig(REPO / "rigs" / f"{name}.yaml")
    with tempfile.TemporaryDirectory() as out, EncodeTimer() as enc:
        sampler = ThreadSampler()
        sampler.start()
        run = simulate(rig, out_dir=out, duration_s=duration_s,
                       start_utc=dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
        cpu = sampler.stop()
        size_mb = run.result.path.stat().st_size / 1e6
    assert run.error is None and run.result.ok, (run.error, run.result.failures)
    frames = sum(s.count for st in run.result.statuses for k, s in st.streams.items()
                 if k == "color")
    cpu["render"] = cpu.get("render", 0.0) - enc.seconds
    cpu["encode"] = enc.seconds
    return {"rig": name, "virtual_s": run.virtual_s, "wall_s": run.wall_s,
            "ratio": run.ratio, "cpu": cpu, "frames": frames, "mb": size_mb}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="virtual seconds per rig")
    ap.add_argument("--rigs", nargs="+",
                    default=["sim-area", "sim-velocity", "sim-depth", "sim-demo"])
    args = ap.parse_args(argv)
    print(f"machine: {psutil.cpu_count()} cores, load {psutil.getloadavg()[0]:.1f}")
    per_frame = baseline_camera()
    print(f"baseline: render + encode of one capture alone: {per_frame * 1000:.1f} ms CPU "
          f"-> {per_frame * 30:.2f} CPU s per virtual s at 30 fps")
    roles = ["render", "encode", "emulators", "read+parse", "write", "other"]
    print(f"{'rig':<13} {'virtual s':>9} {'wall s':>7} {'wall/virt':>9} {'frames':>6} "
          f"{'MB':>6} | CPU s per virtual s: " + " ".join(f"{r:>10}" for r in roles))
    for name in args.rigs:
        r = run_rig(name, args.duration)
        v = r["virtual_s"]
        cells = " ".join(f"{r['cpu'].get(k, 0.0) / v:>10.2f}" for k in roles)
        print(f"{name:<13} {v:>9.1f} {r['wall_s']:>7.1f} {r['ratio']:>9.2f} {r['frames']:>6} "
              f"{r['mb']:>6.0f} | {'':20} {cells}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
