"""Azure Kinect MKV reading: PyAV's demux floor, the reader (CRC-32 on and off), the SDK.

In one run, on the fixture and on a real-layout 30 fps recording with its IMU track
(``tests.kinect_synth.write_k4arecorder_mkv``: the fixture's capture, varied per frame, one
CRC'd cluster per capture, IMU at 1.6 kHz), each kind measured in ``--rounds`` fresh
processes taken in turn (floor, reader with CRC-32, without, SDK, then again), best of
``--repeat`` passes each (files in page cache):

- ``PyAV demux (floor)``: ``av.open`` and every packet copied out as ``bytes`` (nothing
  converted, nothing checked);
- ``reader``: :meth:`devices.kinect.mkv.MkvRecording.frames` with ``verify_crc=True`` and
  ``False``: every depth and IR image converted from the recorded big-endian ``b16g`` to a
  native uint16 array (the reader always does this), every colour JPEG copied out as
  ``bytes``, every IMU sample unpacked; then one pixel of each image and one byte of each
  colour frame read (``depth_mm[0, 0]``, ``ir_counts[0, 0]``, ``data[0]``);
- ``SDK playback``: Microsoft's libk4arecord through pyk4a-bundle, run by
  ``benchmarks/sdk_playback.py`` with the Python of ``--sdk-python`` (a virtual environment
  with ``pip install pyk4a-bundle "numpy<2"``; the row says so when it is absent): every
  capture (libk4arecord converts depth and IR to native uint16 and copies the colour out of
  the block, as the reader does), the same pixel and byte read, then every IMU sample. The
  first capture's depth, IR, colour and device timestamps are compared on both sides
  (digest).

Minor page faults (``ru_minflt``) of the best pass are printed beside each time.

Run: ``python benchmarks/bench_kinect_read.py [--repeat 5] [--rounds 3] [--seconds 3]
[--sdk-python .venv-sdk/bin/python]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the repository, for tests/
FIXTURE = ROOT.parent / "shared" / "fixtures" / "azure-kinect" / "recording.mkv"


def demux_only(path: Path) -> str:
    import av

    n = 0
    with av.open(str(path)) as c:
        for p in c.demux():
            n += len(bytes(p))
    return ""


def reader_pass(path: Path, verify_crc: bool) -> str:
    from devices.kinect.frames import ColorFrame, DepthFrame, IrFrame
    from devices.kinect.mkv import open_recording

    rec = open_recording(path, verify_crc=verify_crc)
    digest = ""
    first: list[object] = []
    touched = 0
    for f in rec.frames():
        if isinstance(f, DepthFrame):
            touched += int(f.depth_mm[0, 0])
        elif isinstance(f, IrFrame):
            touched += int(f.ir_counts[0, 0])
        elif isinstance(f, ColorFrame):
            touched += f.data[0]
        if len(first) < 3 and f.kind != "imu":
            first.append(f)
    if not rec.report.complete:
        raise SystemExit(rec.report.summary())
    by = {f.kind: f for f in first}  # type: ignore[attr-defined]
    h = hashlib.sha256()
    for kind in ("depth", "ir"):
        img = by[kind].depth_mm if kind == "depth" else by[kind].ir_counts  # type: ignore
        h.update(np.asarray(img).astype("<u2").tobytes())
    h.update(by["color"].data)  # type: ignore[attr-defined]
    h.update(str((by["depth"].device_time_us, by["color"].device_time_us)).encode())  # type: ignore
    digest = h.hexdigest()
    return digest


def one(kind: str, path: Path, repeat: int) -> None:
    """Child process: time ``kind`` on ``path``; print JSON."""
    runs: dict[str, Callable[[], str]] = {
        "floor": lambda: demux_only(path), "crc": lambda: reader_pass(path, True),
        "nocrc": lambda: reader_pass(path, False)}
    fn = runs[kind]
    best, faults, digest, cpu = float("inf"), 0, "", float("inf")
    for _ in range(repeat):
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        t0, c0 = time.perf_counter(), time.process_time()
        digest = fn()
        t = time.perf_counter() - t0
        cpu = min(cpu, time.process_time() - c0)
        if t < best:
            best, faults = t, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    print(json.dumps({"seconds": best, "cpu_seconds": cpu, "minflt": faults,
                      "digest": digest}))


def measure(python: str, script: Path, args: list[str]) -> dict[str, object] | None:
    try:
        out = subprocess.run([python, str(script), *args], capture_output=True, text=True,
                             check=True, timeout=600, cwd=ROOT)
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
        sys.stderr.write(f"{script.name} {' '.join(args)}: {err}\n")
        return None
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def build_real_layout(src: Path, out: Path, seconds: float) -> Path:
    """A 30 fps MJPG 720p + NFOV unbinned + IMU recording in k4arecorder's layout."""
    from devices.kinect.mkv import open_recording
    from tests.kinect_synth import SynthCapture, write_k4arecorder_mkv

    rec = open_recording(src)
    cap = next(rec.captures())
    assert cap.color is not None and cap.depth is not None and cap.ir is not None
    rng = np.random.default_rng(0)
    depth, ir = cap.depth.depth_mm, cap.ir.ir_counts

    def caps() -> list[SynthCapture]:
        out = []
        for _ in range(round(seconds * 30)):
            noise = rng.integers(0, 3, size=depth.shape, dtype=np.uint16)
            out.append(SynthCapture(cap.color.data if cap.color else None,
                                    depth + noise * (depth > 0), ir // 2 + noise))
        return out

    return write_k4arecorder_mkv(out, caps(), fps=30.0, calibration=rec.calibration_json,
                                 start_offset_ns=rec.info.start_offset_us * 1000)


def _best(a: dict[str, object] | None, b: dict[str, object] | None) -> dict[str, object] | None:
    """The faster of two measurements (its CPU time the lower of both)."""
    if a is None or b is None:
        return a or b
    best = dict(a if float(a["seconds"]) <= float(b["seconds"]) else b)  # type: ignore[arg-type]
    best["cpu_seconds"] = min(float(a["cpu_seconds"]), float(b["cpu_seconds"]))  # type: ignore[arg-type]
    return best


def table(label: str, path: Path, repeat: int, sdk_python: Path | None,
          rounds: int) -> list[str]:
    me = Path(__file__).resolve()
    rows = []
    res: dict[str, dict[str, object] | None] = dict.fromkeys(("floor", "crc", "nocrc", "sdk"))
    for _ in range(rounds):  # every kind once a round: a burst of load hits all alike
        for k in ("floor", "crc", "nocrc"):
            res[k] = _best(res[k], measure(sys.executable, me,
                                           ["--one", k, str(path), str(repeat)]))
        if sdk_python is not None and sdk_python.exists():
            res["sdk"] = _best(res["sdk"], measure(str(sdk_python), me.parent / "sdk_playback.py",
                                                   [str(path), str(repeat)]))
    sdk = res["sdk"]
    floor = res["floor"]
    assert floor is not None
    floor_s = float(floor["seconds"])  # type: ignore[arg-type]
    floor_c = float(floor["cpu_seconds"])  # type: ignore[arg-type]
    for name, r in (("PyAV demux (floor)", floor), ("reader, CRC-32 checked", res["crc"]),
                    ("reader, verify_crc=False", res["nocrc"]), ("SDK playback", sdk)):
        if r is None:
            why = ("absent: no --sdk-python (pip install pyk4a-bundle 'numpy<2' in a venv)"
                   if name == "SDK playback" else "failed")
            rows.append(f"| {label} | {name} | {why} | | | | | | |")
            continue
        t = float(r["seconds"])  # type: ignore[arg-type]
        c = float(r["cpu_seconds"])  # type: ignore[arg-type]
        vs_sdk = vs_sdk_c = "-"
        if sdk is not None:
            vs_sdk = f"{t / float(sdk['seconds']):.2f}"  # type: ignore[arg-type]
            vs_sdk_c = f"{c / float(sdk['cpu_seconds']):.2f}"  # type: ignore[arg-type]
        rows.append(f"| {label} | {name} | {t * 1000:.1f} | {c * 1000:.1f} | {r['minflt']} "
                    f"| {t / floor_s:.2f} | {vs_sdk} | {c / floor_c:.2f} | {vs_sdk_c} |")
    if sdk is not None and res["crc"] is not None:
        same = sdk["digest"] == res["crc"]["digest"]
        rows.append(f"| {label} | first capture equal to the SDK's (depth, IR, colour, times) "
                    f"| {'yes' if same else 'NO'} | | | | | | |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--one", nargs=3, metavar=("KIND", "PATH", "REPEAT"), help=argparse.SUPPRESS)
    ap.add_argument("--mkv", type=Path, default=FIXTURE)
    ap.add_argument("--repeat", type=int, default=5, help="passes per process (best is kept)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="fresh processes per kind, taken in turn (best is kept)")
    ap.add_argument("--seconds", type=float, default=3.0,
                    help="length of the real-layout 30 fps recording (0: none)")
    ap.add_argument("--sdk-python", type=Path, default=ROOT / ".venv-sdk" / "bin" / "python",
                    help="a Python with pyk4a-bundle and numpy<2")
    args = ap.parse_args()
    if args.one:
        one(args.one[0], Path(args.one[1]), int(args.one[2]))
        return
    if not args.mkv.is_file():
        raise SystemExit(f"{args.mkv} does not exist; give --mkv RECORDING.mkv")
    sdk_python = args.sdk_python if args.sdk_python.exists() else None
    with tempfile.TemporaryDirectory() as tmp:
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
        print(f"Azure Kinect MKV reading, best of {args.rounds} fresh processes per kind (taken "
              f"in turn) of {args.repeat} passes each; load average before: {load}")
        print("floor: every packet copied out as bytes; reader and SDK: depth and IR converted "
              "to native uint16, colour copied out, IMU unpacked, one pixel/byte of each read")
        print("| recording | run | ms per pass | CPU ms per pass | minor page faults | "
              "time vs floor | time vs SDK | CPU vs floor | CPU vs SDK |")
        print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
        for row in table("fixture (1 capture)", args.mkv, args.repeat, sdk_python,
                         args.rounds):
            print(row, flush=True)
        if args.seconds > 0:
            long = build_real_layout(args.mkv, Path(tmp) / "real30.mkv", args.seconds)
            label = (f"k4arecorder layout, 30 fps + IMU, {args.seconds:g} s "
                     f"({long.stat().st_size / 1e6:.0f} MB)")
            for row in table(label, long, args.repeat, sdk_python, args.rounds):
                print(row, flush=True)
        print("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
