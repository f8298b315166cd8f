"""Recorder CPU while ``sim-signal`` runs at 1.5 kHz plus a 30 Hz ~1 MB frame stream.

Two runs of the same source, side by side:

- ``driver only``: a bare loop calling ``Device.read()`` (the baseline: parsing and the
  transport, nothing stored);
- ``session``: a full :class:`acquire.session.Session` (reader thread, clock models,
  encoding, zstd MCAP writing, events, flushes).

The emulator runs in the same process, so CPU is split per thread (``/proc`` thread times
through psutil): ``emulator-*`` threads are the simulated instrument, everything else is the
recorder. CPU is in percent of one core. Run: ``python benchmarks/bench_record_cpu.py``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from typing import Any

import psutil
from threadcpu import ThreadCpu

from acquire.config import parse_rig
from acquire.session import Session
from devices.registry import get_plugin

URL = "sim://sim-signal?seed=1&drop_prob=0&burst_max_ms=4&link={link}"
SETTINGS = {"rate_hz": 1500, "channels": 3, "frame_rate_hz": 30, "frame_width": 724,
            "frame_height": 724}  # 724 x 724 x 2 B = 1.05 MB a frame




def driver_only(seconds: float, link: str) -> dict[str, Any]:
    dev = get_plugin("sim-signal")("sig", URL.format(link=link), SETTINGS)
    counts = {"signal": 0, "frame": 0}
    with dev:
        dev.start()
        cpu = ThreadCpu()
        cpu.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            s = dev.read(0.1)
            if s is not None:
                counts[s.stream] += 1
        figures = cpu.stop()
    return {**figures, **counts}


def session(seconds: float, link: str) -> dict[str, Any]:
    rig = parse_rig(f"""
name: bench
devices:
  - name: sig
    plugin: sim-signal
    url: "{URL.format(link=link)}"
    settings: {SETTINGS}
""")
    with tempfile.TemporaryDirectory() as tmp:
        s = Session(rig, out_dir=tmp, duration_s=seconds + 1.0, auto=True)
        cpu = ThreadCpu()
        figures: dict[str, float] = {}

        def tick(sess: Session) -> None:
            e = sess.elapsed_s()
            if e >= 1.0 and not cpu.t0:
                cpu.start()
            if e >= seconds + 0.5 and not figures and cpu.t0:
                figures.update(cpu.stop())

        res = s.run(on_tick=tick)
        st = res.statuses[0]
        return {**figures, "signal": st.streams["signal"].count,
                "frame": st.streams["frame"].count, "queue_drops": st.queue_drops,
                "dropped": st.streams["signal"].dropped + st.streams["frame"].dropped,
                "file_mb": res.path.stat().st_size / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--link", choices=["tcp", "pty"], default="tcp")
    args = ap.parse_args()
    base = driver_only(args.seconds, args.link)
    full = session(args.seconds, args.link)
    print(f"sim-signal 1.5 kHz x 3 ch + 30 Hz 724x724 16UC1 over {args.link}, "
          f"{args.seconds:g} s, {psutil.cpu_count()} cores")
    print("| run | recorder CPU % | emulator CPU % | signal samples | frames | lost |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| driver only (baseline) | {base['recorder']:.1f} | {base['emulator']:.1f} | "
          f"{base['signal']} | {base['frame']} | - |")
    print(f"| full session | {full['recorder']:.1f} | {full['emulator']:.1f} | "
          f"{full['signal']} | {full['frame']} | {full['dropped']} source, "
          f"{full['queue_drops']} queue |")
    print(f"session file: {full['file_mb']:.1f} MB")


if __name__ == "__main__":
    main()
