"""Session file to finished validation report, and where the time goes.

    PYTHONPATH=$PWD python benchmarks/bench_report.py [--session S.mcap] [--keep DIR]

Without ``--session`` it first simulates ``benchmarks/rigs/sim-report.yaml`` for 10 minutes of
virtual time (``touchrig simulate``; not timed). Then, in one run:

- baseline: reading every stream the report uses into arrays (``open_session`` +
  ``Session.stream``), the floor of any report of this session;
- ``build_report`` in process, per stage (read, sync, validate, figures, write);
- ``touchrig report`` as a user runs it (a fresh interpreter: imports included), best of 1.

Contact attributes are included when the session has a camera and a contact file exists
beside it (``SESSION.contact.mcap``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RIG = REPO / "benchmarks" / "rigs" / "sim-report.yaml"
TOUCHRIG = [sys.executable, "-m", "acquire.cli"]


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def simulate(out: Path, duration_s: float) -> Path:
    t0 = time.perf_counter()
    p = subprocess.run([*TOUCHRIG, "simulate", str(RIG), "--out", str(out), "--duration",
                        str(duration_s), "--start", "2026-01-01T00:00:00Z"], cwd=REPO,
                       env=_env(), capture_output=True, text=True, check=True)
    path = Path(p.stdout.strip().splitlines()[-1])
    print(f"setup: simulated {duration_s:.0f} s of {RIG.name} in {time.perf_counter() - t0:.1f} s"
          f" -> {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return path


def baseline(path: Path) -> tuple[float, int]:
    """Seconds to read every stream the report compares into arrays, and their samples."""
    from processing.session import open_session

    t0 = time.perf_counter()
    s = open_session(path)
    n = 0
    for topic in s.topics:
        if topic.split("/")[-1] in {"pose", "transform", "summary", "distance", "contact",
                                    "touch"} or topic == "/session/events":
            n += len(s.stream(topic))
    return time.perf_counter() - t0, n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, help="an existing session (default: simulate one)")
    ap.add_argument("--duration", type=float, default=600.0, help="virtual s to simulate")
    ap.add_argument("--keep", type=Path, help="folder for the session and reports (default: "
                    "a temporary one)")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_report_"))
    work.mkdir(parents=True, exist_ok=True)
    session = args.session or simulate(work, args.duration)
    from processing.report import build_report

    base_s, samples = baseline(session)
    t0 = time.perf_counter()
    res = build_report(session, work / "inproc")
    total = time.perf_counter() - t0
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([*TOUCHRIG, "report", str(session), "--out", str(work / "cli")],
                       cwd=REPO, env=_env(), capture_output=True, text=True, check=True)
    cli_s = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cli_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    comps = res.metrics["comparisons"]
    ok = sum(c["status"] == "ok" for c in comps)
    figs = res.html.read_text().count("<figure")
    print(f"session {session.name}: {samples} samples in the compared streams, "
          f"{len(comps)} compared attributes ({ok} computed), {figs} figures, report "
          f"{res.html.stat().st_size / 1e6:.2f} MB")
    print(f"{'what':<44} {'s':>8} {'x baseline':>10}")
    print(f"{'baseline: read the compared streams':<44} {base_s:8.2f} {1.0:10.2f}")
    for stage, secs in res.timings_s.items():
        print(f"{'  build_report: ' + stage:<44} {secs:8.2f} {secs / base_s:10.2f}")
    print(f"{'build_report, total (in process)':<44} {total:8.2f} {total / base_s:10.2f}")
    print(f"{'touchrig report (fresh interpreter)':<44} {cli_s:8.2f} {cli_s / base_s:10.2f}")
    print(f"{'  its CPU time (user + sys, with workers)':<44} {cli_cpu:8.2f}")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"goal: under 60 s on two cores: {'met' if cli_s < 60 else 'NOT met'}")
    print(p.stdout.strip().splitlines()[-1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
