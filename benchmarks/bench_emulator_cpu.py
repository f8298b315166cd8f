"""CPU of two emulators while a driver reads them (moved here from the tests).

``PYTHONPATH=$PWD python benchmarks/bench_emulator_cpu.py [--seconds 5]``

- ILD1402 at 1500 Hz: the emulator thread's CPU (percent of one core) and scene evaluations per
  second while the hand taps, beside the same emulator with the hand at rest (the baseline,
  same run);
- the TactArray reference sender (``python -m devices.tactarray.emulator``, a process of its
  own): its CPU while the driver reads it, beside the driver's (this process).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import psutil

from devices.registry import get_plugin
from devices.sim.scene import TrialSpec

REPO = Path(__file__).resolve().parents[1]


def _read(dev: Any, seconds: float) -> int:
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        if dev.read(0.1) is not None:
            n += 1
    return n


def ild1402(seconds: float, tap: bool) -> tuple[float, float, int]:
    """(emulator CPU % of a core, scene evaluations per s, samples read)."""
    dev = get_plugin("ild1402")("laser", "sim://ild1402?seed=14&boot_ms=0", {})
    with dev:
        em = dev.transport.emulator
        dev.start()
        if tap:
            em.scene.begin_trial(TrialSpec(0, "tap", "medium", duration_s=seconds + 2))
        native = em._thread.native_id

        def cpu_s() -> float:
            (th,) = [t for t in psutil.Process().threads() if t.id == native]
            return float(th.user_time + th.system_time)

        c0, w0, e0 = cpu_s(), time.monotonic(), em.scene_evaluations
        n = _read(dev, seconds)
        wall = time.monotonic() - w0
        return 100 * (cpu_s() - c0) / wall, (em.scene_evaluations - e0) / wall, n


def tactarray_sender(seconds: float) -> tuple[float, float, int]:
    """(sender process CPU %, this process's CPU %, frames read)."""
    from tests.tactarray_sender import reference_sender

    with reference_sender(seconds + 20) as sender, sender.device as dev:
        me = psutil.Process()
        proc = psutil.Process(sender.proc.pid)
        dev.start()
        s0, m0, t0 = proc.cpu_times(), me.cpu_times(), time.monotonic()
        n = _read(dev, seconds)
        s1, m1, wall = proc.cpu_times(), me.cpu_times(), time.monotonic() - t0
    return (100 * (s1.user + s1.system - s0.user - s0.system) / wall,
            100 * (m1.user + m1.system - m0.user - m0.system) / wall, n)


def main() -> None:
    """Print both tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    print("| ILD1402 emulator at 1500 Hz | CPU % of a core | scene evaluations/s | samples |")
    print("|---|---:|---:|---:|")
    for label, tap in (("hand at rest (baseline)", False), ("hand tapping", True)):
        cpu, evals, n = ild1402(args.seconds, tap)
        print(f"| {label} | {cpu:.1f} | {evals:.0f} | {n} |")
    cpu_sender, cpu_driver, n = tactarray_sender(args.seconds)
    print()
    print("| TactArray at 29.3 Hz | CPU % of a core | samples (pressure + summary) |")
    print("|---|---:|---:|")
    print(f"| driver reading (this process, baseline) | {cpu_driver:.1f} | {n} |")
    print(f"| reference sender (its own process) | {cpu_sender:.1f} | - |")


if __name__ == "__main__":
    main()
