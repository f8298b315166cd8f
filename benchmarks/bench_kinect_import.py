"""Azure Kinect MKV import speed, in times real time, beside its floor in the same run.

For each recording it times, best of ``--best-of`` runs of ``--repeat`` passes each:

- ``PyAV demux (floor)``: ``av.open`` and every packet's bytes, nothing else: the least any
  PyAV-based reader can cost;
- ``reader``: :class:`devices.kinect.mkv.MkvRecording` ``frames()``: demux, the structure
  and CRC-32 check, depth and IR to uint16, IMU parsing;
- ``import``: :func:`acquire.importers.kinect.import_recording` to a session file in a
  temporary folder (reader, protobuf/JSON encoding, MCAP chunks): zstd as before (level 3,
  one thread, 4 MiB chunks), zstd as now (level 1, 2 threads, 16 MiB: the default), zstd
  level -1, and lz4.

"x real time" is the recording's length over the wall time of one pass; "per CPU s" over this
process's CPU time, which moves less on a shared machine. Two recordings:

- the fixture (``shared/fixtures/azure-kinect/recording.mkv``): 0.464 s with one capture and
  one IMU sample, so fixed costs (opening, calibration, metadata) dominate;
- ``--seconds`` of a 30 fps recording in k4arecorder's layout built from the fixture's own
  capture (its JPEG bytes, depth and IR images, varied per frame, K4A tags and calibration,
  IMU at 1.6 kHz; ``bench_kinect_read.build_real_layout``): what a real NFOV unbinned + 720p
  MJPG recording costs per second.

Run: ``python benchmarks/bench_kinect_import.py [--repeat 5] [--seconds 3]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from acquire.importers.kinect import import_recording
from devices.kinect.mkv import open_recording

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for tests/
from benchmarks.bench_kinect_read import build_real_layout

FIXTURE = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "azure-kinect" \
    / "recording.mkv"


def demux_only(path: Path) -> int:
    import av

    n = 0
    with av.open(str(path)) as c:
        for p in c.demux():
            n += len(bytes(p))
    return n


def reader_only(path: Path) -> int:
    rec = open_recording(path)
    return sum(1 for _ in rec.frames())


def best_time(fn: Callable[[], object], repeat: int, best_of: int) -> tuple[float, float]:
    """(wall s, CPU s of this process) per pass, each the best of ``best_of`` runs."""
    wall = cpu = float("inf")
    for _ in range(best_of):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(repeat):
            fn()
        wall = min(wall, (time.perf_counter() - t0) / repeat)
        cpu = min(cpu, (time.process_time() - c0) / repeat)
    return wall, cpu


def bench(label: str, path: Path, repeat: int, best_of: int, tmp: Path) -> list[str]:
    rec = open_recording(path)
    length_s = rec.info.length_us / 1e6
    if length_s <= 0:
        raise SystemExit(f"{path}: no length")
    size_mb = path.stat().st_size / 1e6
    n = [0]

    def do_import(compression: str, level: int = 1, threads: int = 2,
                  chunk_mb: float = 16.0) -> None:
        n[0] += 1
        out = tmp / f"{n[0]}.mcap"
        import_recording(path, out, compression=compression, compression_level=level,
                         compression_threads=threads, chunk_mb=chunk_mb)
        out.unlink()

    rows = []
    floor, floor_cpu = best_time(lambda: demux_only(path), repeat, best_of)
    for name, fn in (("PyAV demux (floor)", lambda: demux_only(path)),
                     ("reader", lambda: reader_only(path)),
                     ("import, zstd 3, 1 thread, 4 MiB (before)",
                      lambda: do_import("zstd", 3, 0, 4.0)),
                     ("import, zstd 1, 2 threads, 16 MiB (default)", lambda: do_import("zstd")),
                     ("import, zstd -1, 2 threads, 16 MiB", lambda: do_import("zstd", -1)),
                     ("import, lz4", lambda: do_import("lz4"))):
        t, c = (floor, floor_cpu) if name.startswith("PyAV") else best_time(fn, repeat,
                                                                            best_of)
        rows.append(f"| {label} | {name} | {t * 1000:.1f} | {length_s / t:.1f} | "
                    f"{length_s / c:.1f} | {size_mb / t:.0f} | {t / floor:.2f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mkv", type=Path, default=FIXTURE)
    ap.add_argument("--repeat", type=int, default=5, help="passes per timing")
    ap.add_argument("--best-of", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0,
                    help="length of the 30 fps recording built from the fixture (0: none)")
    args = ap.parse_args()
    if not args.mkv.is_file():
        raise SystemExit(f"{args.mkv} does not exist; give --mkv RECORDING.mkv")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        print(f"Azure Kinect import, best of {args.best_of} x {args.repeat} passes")
        print("| recording | run | ms per pass | x real time | x real time per CPU s | "
              "MB/s of MKV | time vs floor |")
        print("|---|---|---:|---:|---:|---:|---:|")
        for row in bench("fixture (0.464 s, 1 capture)", args.mkv, args.repeat,
                         args.best_of, tmp):
            print(row)
        if args.seconds > 0:
            long = build_real_layout(args.mkv, tmp / "30fps.mkv", args.seconds)
            label = (f"k4arecorder layout, 30 fps + IMU, {args.seconds:g} s "
                     f"({long.stat().st_size / 1e6:.0f} MB)")
            for row in bench(label, long, max(1, args.repeat // 5), args.best_of, tmp):
                print(row)


if __name__ == "__main__":
    main()
