"""Record a rig for a while and report CPU per thread group and drops per stream.

``python benchmarks/bench_rig.py RIG.yaml --seconds 600``

Runs a real :class:`acquire.session.Session` (devices, emulators, clock models, the MCAP
store) and splits the process's CPU by thread: each device's reader (``read-<device>``), each
emulator (``emulator-<plugin>``), the writer, and the rest (main thread, scene preparation).
CPU is in percent of one core over the measured window (the first second is skipped). The
baseline printed beside it is the same rig's devices read by bare driver loops, with no session
and no store, for ``--baseline-seconds``.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import psutil
from threadcpu import ThreadCpu, by_role

from acquire.config import load_rig
from acquire.session import Session
from devices.factory import make_device
from processing.load import scan


def baseline(rig_path: str, seconds: float) -> dict[str, float]:
    """Bare driver loops, one thread per device, no store."""
    cfg = load_rig(rig_path).config
    cpu = ThreadCpu(by_role)
    devices = [make_device(d.plugin, d.name, d.url, d.settings) for d in cfg.devices]
    stop = threading.Event()
    counts: dict[str, int] = defaultdict(int)

    def loop(dev: Any) -> None:
        while not stop.is_set():
            if dev.read(0.1) is not None:
                counts[dev.name] += 1

    for d in devices:
        d.open()
        d.start()
    threads = [threading.Thread(target=loop, args=(d,), name=f"read-{d.name}") for d in devices]
    for t in threads:
        t.start()
    time.sleep(1.0)
    c0, t0 = cpu.sample(), time.monotonic()
    time.sleep(seconds)
    c1, wall = cpu.sample(), time.monotonic() - t0
    stop.set()
    for t in threads:
        t.join()
    for d in devices:
        d.close()
    return {k: 100 * (c1[k] - c0.get(k, 0.0)) / wall for k in c1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rig")
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--baseline-seconds", type=float, default=20.0)
    args = ap.parse_args()
    base = baseline(args.rig, args.baseline_seconds)
    rig = load_rig(args.rig)
    cpu = ThreadCpu(by_role)
    window: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        s = Session(rig, out_dir=tmp, duration_s=args.seconds + 1.0, auto=True)

        def tick(sess: Session) -> None:
            e = sess.elapsed_s()
            if e >= 1.0 and "c0" not in window:
                window.update(c0=cpu.sample(), t0=time.monotonic())
            if e >= args.seconds + 0.5 and "c1" not in window and "c0" in window:
                window.update(c1=cpu.sample(), t1=time.monotonic())

        res = s.run(on_tick=tick)
        summary = scan(res.path)
        size_mb = Path(res.path).stat().st_size / 1e6
    wall = window["t1"] - window["t0"]
    full = {k: 100 * (window["c1"][k] - window["c0"].get(k, 0.0)) / wall
            for k in window["c1"]}
    print(f"rig {rig.config.name}: {args.seconds:g} s recorded, {psutil.cpu_count()} cores, "
          f"file {size_mb:.1f} MB, stopped by: {res.stopped_by}")
    print("| thread group | session CPU % | bare driver loop CPU % (baseline) |")
    print("|---|---:|---:|")
    for k in sorted(set(full) | set(base)):
        print(f"| {k} | {full.get(k, 0.0):.1f} | {base.get(k, 0.0):.1f} |")
    print("| stream | count | rate Hz | nominal Hz | dropped |")
    print("|---|---:|---:|---:|---:|")
    for st in summary.streams:
        if st.nominal_rate_hz:
            print(f"| {st.topic} | {st.count} | {st.rate_hz:.2f} | {st.nominal_rate_hz:g} | "
                  f"{st.dropped} |")
    print("queue drops: " + ", ".join(f"{d.name} {d.queue_drops}" for d in res.statuses))


if __name__ == "__main__":
    main()
