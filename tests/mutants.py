"""Apply each mutant of issue 16 in turn, run the tests meant to catch it, restore the file.

Run from the repository root (it edits the working tree and restores every file it touched,
also on Ctrl-C)::

    PYTHONPATH=$PWD .venv/bin/python tests/mutants.py [--only NAME]

A mutant is *killed* when its tests fail with it applied and pass without it (the baseline
is run too). A mutant whose text is no longer in the source is reported ``not applied``:
the source changed and the mutant must be rewritten here.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    """One textual change to one source file and the tests that must fail on it."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


CS = "tests/test_clock_segments.py"
WF = "tests/test_wire_figures.py"
RT = "tests/test_registry_table.py"
DR = "tests/test_distortion_reference.py"

MUTANTS = (
    Mutant("clock: long-silence split (gap_s) removed", "devices/clockfit.py",
           "\n                    or y - self._last_y > self.gap_ns):", "):",
           (f"{CS}::test_a_silence_longer_than_gap_s_starts_a_new_segment",)),
    Mutant("clock: jump split (reset_threshold) removed", "devices/clockfit.py",
           "abs(y - predicted) > self.reset_threshold_ns", "False",
           (f"{CS}::test_a_jump_beyond_reset_threshold_starts_a_new_segment",)),
    Mutant("clock: SessionClock.now() reads the wall clock", "acquire/clock.py",
           "return timebase.now_ns() + self.offset_ns", "return __import__('time').time_ns()",
           (f"{CS}::test_a_wall_clock_step_does_not_move_session_time",
            f"{CS}::test_a_wall_clock_step_during_a_session_leaves_its_times_continuous")),
    Mutant("clock: to_session() re-anchors on the wall clock", "acquire/clock.py",
           "return host_ns + self.offset_ns",
           "return host_ns + __import__('time').time_ns() - __import__('time').monotonic_ns()",
           (f"{CS}::test_a_wall_clock_step_during_a_session_leaves_its_times_continuous",)),
    Mutant("ild1402: count constant 16368 -> 16383", "devices/ild1402/protocol.py",
           "COUNTS = 16368", "COUNTS = 16383",
           (f"{WF}::test_ild1402_distances_are_the_manuals_formula_of_the_bytes_on_the_line",)),
    Mutant("trakstar: inch 25.4 -> 25.0 mm (encoder and decoder)",
           "devices/trakstar/protocol.py", "INCH_MM = 25.4", "INCH_MM = 25.0",
           (f"{WF}::test_trakstar_positions_are_the_bird_words_on_the_line",)),
    Mutant("tactarray: psi 6.894757 -> 6.9 kPa (emulator and driver)",
           "devices/tactarray/calibration.py", "PSI_KPA = 6.894757293168361", "PSI_KPA = 6.9",
           (f"{WF}::test_tactarray_reads_a_hand_made_frame_in_kpa",)),
    Mutant("registry: `oak` deleted from the built-in table", "devices/registry.py",
           '    "oak": "devices.oak.device:OakCamera",\n', "",
           (RT, "tests/test_camera_oak.py")),
    Mutant("registry: `kinect-recording` deleted from the built-in table",
           "devices/registry.py",
           '    "kinect-recording": "devices.kinect.recording:KinectRecordingDevice",\n', "",
           (RT,)),
    Mutant("transport: `udp` deleted from the schemes", "devices/urls.py",
           '    "udp": {"rcvbuf_bytes"},', "",
           (RT, "tests/test_tactarray_device.py::"
                "test_a_udp_rig_validates_against_the_transport_table_as_it_is")),
    Mutant("kinect: Brown-Conrady p1/p2 swapped in the projection",
           "devices/kinect/calibration.py",
           "        xd = x * d + (rs + 2.0 * xx) * p2 + tang * xy_ * p1\n"
           "        yd = y * d + (rs + 2.0 * yy) * p1 + tang * xy_ * p2",
           "        xd = x * d + (rs + 2.0 * xx) * p1 + tang * xy_ * p2\n"
           "        yd = y * d + (rs + 2.0 * yy) * p2 + tang * xy_ * p1",
           (DR,)),
    Mutant("kinect: p1/p2 read in the wrong order from ModelParameters",
           "devices/kinect/calibration.py",
           "k4, k5, k6, codx, cody, p2, p1 = (", "k4, k5, k6, codx, cody, p1, p2 = (",
           (DR,)),
    Mutant("schemas: PoseInFrame written in dm, not m (the contract's payload check)",
           "devices/schemas.py",
           'x, y, z = (float(v) / 1000.0 for v in p["position_mm"])',
           'x, y, z = (float(v) / 100.0 for v in p["position_mm"])',
           ("tests/test_trakstar_device.py::TestTrakStarContract",)),
    Mutant("schemas: JSON messages lose the timestamp's ns (the contract's payload check)",
           "devices/schemas.py",
           'doc = {"timestamp": {"sec": sec, "nsec": nsec}, **payload}',
           'doc = {"timestamp": {"sec": sec, "nsec": 0}, **payload}',
           ("tests/test_truth_contract.py",)),
    Mutant("schemas: Grid cells big-endian (the contract's payload check)",
           "devices/schemas.py",
           'values = np.ascontiguousarray(p["values"], dtype="<f4")',
           'values = np.ascontiguousarray(p["values"], dtype=">f4")',
           ("tests/test_tactarray_device.py::TestTactArrayTcp",)),
)


def _pytest(tests: tuple[str, ...]) -> int:
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, check=False).returncode


def run(m: Mutant) -> tuple[str, str]:
    """(baseline, with the mutant): ``pass`` / ``fail`` / ``not applied``."""
    path = ROOT / m.path
    original = path.read_text(encoding="utf-8")
    if original.count(m.old) != 1:
        return "-", "not applied"
    base = "pass" if _pytest(m.tests) == 0 else "fail"
    try:
        path.write_text(original.replace(m.old, m.new), encoding="utf-8")
        mutated = "pass" if _pytest(m.tests) == 0 else "fail"
    finally:
        path.write_text(original, encoding="utf-8")
    return base, mutated


def main() -> int:
    """Run the mutants and print a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="run the mutants whose name contains this")
    args = ap.parse_args()
    rows = []
    for m in MUTANTS:
        if args.only and args.only not in m.name:
            continue
        base, mutated = run(m)
        verdict = "killed" if base == "pass" and mutated == "fail" else "NOT KILLED"
        rows.append(f"| {m.name} | `{m.path}` | {'<br>'.join(f'`{t}`' for t in m.tests)} "
                    f"| {base} | {mutated} | {verdict} |")
        print(rows[-1], flush=True)
    return 0 if all(r.endswith("| killed |") for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
