"""Store path against a bare ``mcap.writer.Writer`` writing the same bytes, in one run.

For a depth-sized message (640 x 576 uint16, 737 KB, ``foxglove.RawImage``) and a
laser-sized one (a JSON distance sample, about 90 B), it times:

- ``bare``: ``Writer.add_message`` with bytes encoded beforehand (the baseline);
- ``ours, bytes``: ``SessionWriter.write`` with the same bytes (the store's own overhead:
  flush timer, counters, error guard);
- ``ours, encode``: ``SessionWriter.write_topic`` from the payload (numpy array or dict),
  which is what a session does (encoding included).

All three write zstd chunks of 4 MiB to a file in a temporary folder. Each figure is the best
of ``--repeat`` runs. Run: ``python benchmarks/bench_store.py``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from acquire.store import SessionWriter
from devices.base import StreamSpec
from devices.schemas import json_schema, raw_image

CHUNK = 4 * 2**20


def depth_frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:576, 0:640]
    base = 600 + 0.2 * yy + 40 * np.exp(-((xx - 320) ** 2 + (yy - 288) ** 2) / 8000.0)
    return [(base + rng.normal(0, 2, base.shape)).astype(np.uint16) for _ in range(n)]


def laser_payloads(n: int) -> list[dict[str, object]]:
    rng = np.random.default_rng(1)
    d = 100 + np.cumsum(rng.normal(0, 0.01, n))
    return [{"distance_mm": round(float(x), 4), "status": "ok", "raw": int(x * 160)}
            for x in d]


def timed(fn: Callable[[Path], int], repeat: int) -> tuple[float, int]:
    best = float("inf")
    size = 0
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "b.mcap"
            t0 = time.perf_counter()
            fn(path)
            best = min(best, time.perf_counter() - t0)
            size = os.path.getsize(path)
    return best, size


def run_case(name: str, spec: StreamSpec, payloads: list, repeat: int) -> list[str]:
    schema = spec.schema
    encoded = [schema.encode(p, 1_000 + i, spec.frame_id) for i, p in enumerate(payloads)]
    n = len(encoded)
    payload_mb = sum(map(len, encoded)) / 1e6

    def bare(path: Path) -> int:
        with open(path, "wb") as f:
            w = Writer(f, chunk_size=CHUNK, compression=CompressionType.ZSTD)
            w.start(profile="", library="bench")
            sid = w.register_schema(schema.name, schema.encoding, schema.data)
            cid = w.register_channel("/dev/s", schema.message_encoding, sid, {})
            for i, data in enumerate(encoded):
                w.add_message(cid, 1_000 + i, data, 1_000 + i, i)
            w.finish()
        return n

    def ours_bytes(path: Path) -> int:
        with SessionWriter(path, chunk_size_bytes=CHUNK) as w:
            cid = w.add_stream("dev", "bench", spec)
            for i, data in enumerate(encoded):
                w.write(cid, data, log_time_ns=1_000 + i, publish_time_ns=1_000 + i, sequence=i)
        return n

    def ours_encode(path: Path) -> int:
        with SessionWriter(path, chunk_size_bytes=CHUNK) as w:
            w.add_stream("dev", "bench", spec)
            topic = f"/dev/{spec.name}"
            for i, p in enumerate(payloads):
                w.write_topic(topic, p, log_time_ns=1_000 + i, publish_time_ns=1_000 + i,
                              sequence=i, frame_id=spec.frame_id)
        return n

    t_bare, size = timed(bare, repeat)
    t_bytes, _ = timed(ours_bytes, repeat)
    t_enc, _ = timed(ours_encode, repeat)
    rows = []
    for label, t in (("bare mcap Writer", t_bare), ("ours, same bytes", t_bytes),
                     ("ours, encoding", t_enc)):
        rows.append(f"| {name} | {label} | {n} | {n / t:,.0f} | {payload_mb / t:,.1f} | "
                    f"{t_bare / t:.2f} |")
    rows.append(f"| {name} | (file {size / 1e6:.1f} MB for {payload_mb:.1f} MB of payload) "
                "| | | | |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depth-frames", type=int, default=150)
    ap.add_argument("--laser-samples", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    depth_spec = StreamSpec("depth", raw_image(), 30.0, frame_id="kinect")
    laser_spec = StreamSpec("distance", json_schema(
        "touchrig.LaserDistance", {"distance_mm": {"type": "number"},
                                   "status": {"type": "string"}, "raw": {"type": "integer"}}),
        1500.0)
    print("| message | writer | messages | messages/s | MB/s | speed vs bare |")
    print("|---|---|---:|---:|---:|---:|")
    for row in run_case("depth 640x576 16UC1", depth_spec, depth_frames(args.depth_frames),
                        args.repeat):
        print(row)
    for row in run_case("laser JSON", laser_spec, laser_payloads(args.laser_samples),
                        args.repeat):
        print(row)


if __name__ == "__main__":
    main()
