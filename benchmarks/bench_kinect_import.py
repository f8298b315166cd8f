"""Azure Kinect MKV import speed, in times real time, beside its floor in the same run.

For each recording it times, best of ``--best-of`` runs of ``--repeat`` passes each:

- ``PyAV demux (floor)``: ``av.open`` and every packet's bytes, nothing else: the least any
  PyAV-based reader can cost;
- ``reader``: :class:`devices.kinect.mkv.MkvRecording` ``frames()``: demux, the structure
  and CRC-32 check, depth and IR to uint16, IMU parsing;
- ``before``: the importer's messages (the same reader and encoding) written by
  ``mcap.writer.Writer``, which compresses each chunk in the calling thread: as it comes
  (zstd level 3, one thread, 4 MiB chunks), and with the compressor the importer used before
  (zstd level 1 with a 4096-entry hash table, 2 threads, 16 MiB chunks, put into mcap's
  writer the way ``acquire/store.py`` used to, by replacing its ``zstandard`` module);
- ``import``: :func:`acquire.importers.kinect.import_recording` to a session file in a
  temporary folder (reader, encoding, chunks compressed and written by their own threads):
  the default (zstd 1, two chunks compressed at once, 4 MiB chunks), 16 MiB chunks, one
  chunk at a time, zstd -1, lz4 and no compression.

Every row starts with one untimed pass. Each output is deleted after its pass (the page
cache reuses its pages, as when a lab machine imports recording after recording). "x real
time" is the recording's length over the wall time of one pass; "per CPU s" over this
process's CPU time, which moves less on a shared machine; "MB out" the session file's size.
Two recordings:

- the fixture (``shared/fixtures/azure-kinect/recording.mkv``): 0.464 s with one capture and
  one IMU sample, so fixed costs (opening, calibration, metadata) dominate;
- ``--seconds`` of a 30 fps recording in k4arecorder's layout built from the fixture's own
  capture (its JPEG bytes, depth and IR images, varied per frame, K4A tags and calibration,
  IMU at 1.6 kHz; ``bench_kinect_read.build_real_layout``): what a real NFOV unbinned + 720p
  MJPG recording costs per second.

Run: ``python benchmarks/bench_kinect_import.py [--repeat 5] [--best-of 3] [--seconds 3]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
import types
from collections.abc import Callable, Iterator
from pathlib import Path

import mcap.writer
import zstandard
from isal.isal_zlib import crc32
from mcap.writer import CompressionType, Writer

from acquire.importers.kinect import _encoded, import_recording, log_time_anchor_ns
from devices.kinect.mkv import MkvRecording, open_recording
from devices.kinect.recording import STREAMS, stream_specs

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


@contextlib.contextmanager
def mcap_zstd(zc: zstandard.ZstdCompressor | None) -> Iterator[None]:
    """mcap's writer compressing with ``zc`` and checking chunks with ISA-L's CRC-32 (as
    store.py had it before), or as it comes."""
    if zc is None:
        yield
        return
    saved = mcap.writer.zstandard, mcap.writer.zlib  # type: ignore[attr-defined]
    mcap.writer.zstandard = types.SimpleNamespace(compress=zc.compress)  # type: ignore[attr-defined]
    mcap.writer.zlib = types.SimpleNamespace(crc32=crc32)  # type: ignore[attr-defined]
    try:
        yield
    finally:
        mcap.writer.zstandard, mcap.writer.zlib = saved  # type: ignore[attr-defined]


def through_mcap_writer(path: Path, out: Path, chunk_mb: float,
                        zc: zstandard.ZstdCompressor | None) -> int:
    """The importer's messages written by ``mcap.writer.Writer`` (chunks compressed in the
    calling thread): the importer before, less its metadata records."""
    rec = MkvRecording(path)
    info = rec.info
    wanted = [s for s in STREAMS if s == "calibration" or s in info.tracks]
    specs = stream_specs(info, device="kinect", streams=wanted)
    with open(out, "xb") as f, mcap_zstd(zc):
        w = Writer(f, chunk_size=int(chunk_mb * 2**20), compression=CompressionType.ZSTD)
        w.start(profile="", library="bench")
        ids = {}
        for s in specs:
            sid = w.register_schema(s.schema.name, s.schema.encoding, s.schema.data)
            ids[s.name] = w.register_channel(f"/kinect/{s.name}", s.schema.message_encoding,
                                             sid)
        offset = log_time_anchor_ns(info.creation_time_utc) - info.start_offset_us * 1000
        n = 0
        for stream, datas, logs, pubs, seq in _encoded(rec, specs, "kinect", wanted, offset):
            for i, (data, log_ns, publish_ns) in enumerate(zip(datas, logs, pubs, strict=True)):
                blob = b"".join(data) if isinstance(data, tuple) else data
                w.add_message(ids[stream], log_ns, blob, publish_ns, seq + i)
                n += 1
        w.finish()  # type: ignore[no-untyped-call]
    return n


def best_time(fn: Callable[[], object], repeat: int, best_of: int) -> tuple[float, float]:
    """(wall s, CPU s of this process) per pass, each the best of ``best_of`` runs, after one
    untimed pass (the previous row's memory and the page cache settle)."""
    fn()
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
    out_mb: dict[str, float] = {}

    def output(name: str, write: Callable[[Path], object]) -> Callable[[], None]:
        def run() -> None:
            n[0] += 1
            out = tmp / f"{n[0]}.mcap"
            write(out)
            out_mb[name] = out.stat().st_size / 1e6
            out.unlink()
        return run

    def importing(compression: str, level: int = 1, threads: int = 2,
                  chunk_mb: float = 4.0) -> Callable[[Path], object]:
        return lambda out: import_recording(path, out, compression=compression,
                                            compression_level=level,
                                            compression_threads=threads, chunk_mb=chunk_mb)

    before_zc = zstandard.ZstdCompressor(compression_params=zstandard.ZstdCompressionParameters
                                         .from_level(1, threads=2, hash_log=12))
    runs: list[tuple[str, Callable[[Path], object] | None]] = [
        ("PyAV demux (floor)", None),
        ("reader", None),
        ("before: mcap.writer.Writer as it comes (zstd 3, 1 thread, 4 MiB)",
         lambda out: through_mcap_writer(path, out, 4.0, None)),
        ("before: mcap.writer.Writer + the old zstd (1, 2 threads, 16 MiB)",
         lambda out: through_mcap_writer(path, out, 16.0, before_zc)),
        ("import, zstd 1, 2 threads, 4 MiB (default)", importing("zstd")),
        ("import, zstd 1, 2 threads, 16 MiB", importing("zstd", chunk_mb=16.0)),
        ("import, zstd 1, 1 thread", importing("zstd", threads=1)),
        ("import, zstd -1", importing("zstd", -1)),
        ("import, lz4", importing("lz4")),
        ("import, no compression", importing("none")),
    ]
    rows = []
    floor, floor_cpu = best_time(lambda: demux_only(path), repeat, best_of)
    for name, write in runs:
        if name.startswith("PyAV"):
            t, c = floor, floor_cpu
        elif name == "reader":
            t, c = best_time(lambda: reader_only(path), repeat, best_of)
        else:
            assert write is not None
            t, c = best_time(output(name, write), repeat, best_of)
        mb = f"{out_mb[name]:.1f}" if name in out_mb else ""
        rows.append(f"| {label} | {name} | {t * 1000:.1f} | {length_s / t:.1f} | "
                    f"{length_s / c:.1f} | {size_mb / t:.0f} | {t / floor:.2f} | {mb} |")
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
        print(f"Azure Kinect import, best of {args.best_of} x {args.repeat} passes; "
              f"load average before: {os.getloadavg()[0]:.2f}")
        print("| recording | run | ms per pass | x real time | x real time per CPU s | "
              "MB/s of MKV | time vs floor | MB out |")
        print("|---|---|---:|---:|---:|---:|---:|---:|")
        for row in bench("fixture (0.464 s, 1 capture)", args.mkv, args.repeat,
                         args.best_of, tmp):
            print(row, flush=True)
        if args.seconds > 0:
            long = build_real_layout(args.mkv, tmp / "30fps.mkv", args.seconds)
            label = (f"k4arecorder layout, 30 fps + IMU, {args.seconds:g} s "
                     f"({long.stat().st_size / 1e6:.0f} MB)")
            for row in bench(label, long, max(1, args.repeat // 5), args.best_of, tmp):
                print(row, flush=True)
        print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
