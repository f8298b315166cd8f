"""Session file to finished validation report, and where the time goes.

    PYTHONPATH=$PWD python benchmarks/bench_report.py [--session S.mcap] [--keep DIR]

Without ``--session`` it first simulates ``--rig`` (default ``benchmarks/rigs/sim-report.yaml``)
for ``--duration`` (10 minutes) of virtual time (``touchrig simulate``; not timed). Then, in
one run, each on the old reading path (``benchmarks/oldpath.py``: one pass over the chunks
per topic, no chunk cache) and on the current one (``Session.streams``: one pass for all
topics, chunks cached per Session):

- reading every stream the report uses into arrays, the floor of any report of this session;
- ``build_report`` in process, per stage (read, sync, validate, figures, write);
- ``touchrig report`` as a user runs it (a fresh interpreter: imports included), best of 1,
  with its CPU time and peak RSS.

``--no-old`` skips the old path.

When the session has a camera (``benchmarks/rigs/sim-report-camera.yaml``), ``touchrig
contact`` runs first in a fresh interpreter, timed, and writes ``SESSION.contact.mcap`` beside
the session, which the report runs then read; the goal is checked on contact + report.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
RIG = REPO / "benchmarks" / "rigs" / "sim-report.yaml"
TOUCHRIG = [sys.executable, "-m", "acquire.cli"]


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def simulate(out: Path, duration_s: float, rig: Path = RIG) -> Path:
    t0 = time.perf_counter()
    p = subprocess.run([*TOUCHRIG, "simulate", str(rig), "--out", str(out), "--duration",
                        str(duration_s), "--start", "2026-01-01T00:00:00Z"], cwd=REPO,
                       env=_env(), capture_output=True, text=True, check=True)
    path = Path(p.stdout.strip().splitlines()[-1])
    print(f"setup: simulated {duration_s:.0f} s of {rig.name} in {time.perf_counter() - t0:.1f} s"
          f" -> {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return path


def read_compared(path: Path, old: bool) -> tuple[float, int]:
    """Seconds to read every stream the report compares into arrays, and their samples."""
    from oldpath import open_old

    from processing.session import open_session

    t0 = time.perf_counter()
    s = open_old(path) if old else open_session(path)
    topics = [t for t in s.topics if t.split("/")[-1] in {
        "pose", "transform", "summary", "distance", "contact", "touch"}
        or t == "/session/events"]
    n = sum(len(st) for st in s.streams(topics).values())
    return time.perf_counter() - t0, n


def stage_cpu(session: Path, old: bool) -> tuple[float, float, float]:
    """CPU s of this process for the report's reading stages, as ``build_report`` runs
    them: open + trials, ``sync_session``, ``validate.measurements`` (refitted times)."""
    from oldpath import open_old

    from processing import validate as V  # noqa: N812
    from processing.session import open_session
    from processing.sync import sync_session

    c0 = time.process_time()
    s = open_old(session) if old else open_session(session)
    _ = s.trials
    c1 = time.process_time()
    r = sync_session(s)
    c2 = time.process_time()
    V.measurements(s, V.device_kinds(s), refit={x.topic: x.t_fit_ns for x in r.streams})
    return c1 - c0, c2 - c1, time.process_time() - c2


def stages(session: Path, repeat: int) -> None:
    """:func:`stage_cpu` on both paths, alternating, best of ``repeat`` each."""
    best: dict[bool, list[float]] = {}
    for i in range(2 * repeat):
        old = bool(i % 2)
        got = stage_cpu(session, old)
        best[old] = [min(a, b) for a, b in zip(best.get(old, got), got, strict=True)]
    print(f"reading stages, CPU s (best of {repeat}, alternating): {'old':>8} {'new':>8} "
          f"{'new / old':>9}")
    for k, what in enumerate(["open + trials", "sync_session", "validate.measurements"]):
        print(f"  {what:<44} {best[True][k]:8.2f} {best[False][k]:8.2f} "
              f"{best[False][k] / best[True][k]:9.2f}")
    o, n = sum(best[True]), sum(best[False])
    print(f"  {'all three':<44} {o:8.2f} {n:8.2f} {n / o:9.2f}")


def in_process(session: Path, out: Path, old: bool) -> tuple[float, Any, float]:
    """``build_report`` in this process: wall s, the result, CPU s of this process (the
    forked figure workers not included)."""
    from oldpath import old_path

    from processing.report import build_report

    t0, c0 = time.perf_counter(), time.process_time()
    with old_path() if old else contextlib.nullcontext():
        res = build_report(session, out)
    return time.perf_counter() - t0, res, time.process_time() - c0


def cli(session: Path, out: Path, old: bool) -> tuple[float, float, float, str]:
    """``touchrig report`` in a fresh interpreter: wall s, CPU s (user + sys, workers
    included), peak RSS MB of its main process, its last line."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, __file__, "--run-cli", "old" if old else "new",
                        str(session), str(out)], cwd=REPO, env=_env(), capture_output=True,
                       text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    lines = p.stdout.strip().splitlines()
    rss = float(next(x for x in lines if x.startswith("maxrss_kb ")).split()[1]) / 1024
    return wall, cpu, rss, next(x for x in reversed(lines) if not x.startswith("maxrss"))


def contact(session: Path) -> tuple[float, float, int] | None:
    """``touchrig contact`` of the session's camera in a fresh interpreter (wall s, CPU s
    with its workers, frames), writing ``SESSION.contact.mcap`` beside it; None without a
    camera."""
    import json

    from processing.contact.session import ContactSession, SessionError

    try:  # the contact stage's own discovery of a colour + depth camera and its calibration
        ContactSession(session).close()
    except SessionError:
        return None
    out = session.with_name(session.name[:-5] + ".contact.mcap")
    out.unlink(missing_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([*TOUCHRIG, "contact", str(session), "--out", str(out), "--json"],
                       cwd=REPO, env=_env(), capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, int(json.loads(p.stdout)["frames"])


def run_cli(mode: str, session: str, out: str) -> int:
    """The child of :func:`cli`: ``touchrig report`` (on the old path when asked), then its
    own peak RSS (the forked figure workers are not in it)."""
    from oldpath import old_path

    from acquire.cli import main as touchrig

    with old_path() if mode == "old" else contextlib.nullcontext():
        code = touchrig(["report", session, "--out", out])
    # VmHWM, not ru_maxrss: the latter keeps the forking parent's peak across exec
    hwm = next(x for x in Path("/proc/self/status").read_text().splitlines()
               if x.startswith("VmHWM:"))
    print(f"maxrss_kb {hwm.split()[1]}")
    return code


def _results(session: Path, paths: list[bool], reads: dict[bool, tuple[float, int]],
             runs: dict[bool, Any], clis: dict[bool, Any], cam: tuple[float, float, int] | None,
             load: list[float], no_old: bool) -> None:
    """Print the run's table, the load and the goal."""
    name = {True: "old", False: "new"}
    res = runs[False][1]
    comps = res.metrics["comparisons"]
    ok = sum(c["status"] == "ok" for c in comps)
    figs = res.html.read_text().count("<figure")
    samples = reads[False][1]
    print(f"session {session.name} ({session.stat().st_size / 1e6:.1f} MB): {samples} samples "
          f"in the compared streams, {len(comps)} compared attributes ({ok} computed), "
          f"{figs} figures, report {res.html.stat().st_size / 1e6:.2f} MB")
    if not no_old:
        a, b = runs[True][1].metrics["comparisons"], comps
        same = [x["overall"] for x in a] == [x["overall"] for x in b]
        print(f"old and new paths give the same comparison figures: {same}")
    cols = "".join(f" {name[o] + ' s':>8}" for o in paths)
    print(f"{'what':<46}{cols} {'new / old':>9}")

    def row(what: str, vals: dict[bool, float]) -> None:
        ratio = f"{vals[False] / vals[True]:9.2f}" if vals.get(True) else ""
        print(f"{what:<46}" + "".join(f" {vals[o]:8.2f}" for o in paths) + f" {ratio}")

    row("read the compared streams", {o: reads[o][0] for o in paths})
    for stage in runs[False][1].timings_s:
        row("  build_report: " + stage,
            {o: runs[o][1].timings_s.get(stage, float("nan")) for o in paths})
    row("build_report, total (in process)", {o: runs[o][0] for o in paths})
    row("  its CPU time (this process; figure workers not in it)",
        {o: runs[o][2] for o in paths})
    row("touchrig report (fresh interpreter)", {o: clis[o][0] for o in paths})
    row("  its CPU time (user + sys, with workers)", {o: clis[o][1] for o in paths})
    row("  its peak RSS, MB (main process)", {o: clis[o][2] for o in paths})
    cli_s = clis[False][0]
    if cam is not None:
        print(f"{'touchrig contact (fresh interpreter)':<46} {cam[0]:8.2f}   "
              f"({cam[2]} frames, {cam[2] / cam[0]:.1f} frames/s)")
        print(f"{'  its CPU time (user + sys, with workers)':<46} {cam[1]:8.2f}")
        cli_s += cam[0]
        print(f"{'touchrig contact + touchrig report':<46} {cli_s:8.2f}")
    print(f"load average during the run: {load[0]:.1f} at the start, {load[1]:.1f} at the end, "
          f"on {os.cpu_count()} cores")
    print(f"goal: under 60 s on two cores{' (contact included)' if cam else ''}: "
          f"{'met' if cli_s < 60 else 'NOT met'}")


def main() -> int:
    if sys.argv[1:2] == ["--run-cli"]:
        return run_cli(*sys.argv[2:5])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, help="an existing session (default: simulate one)")
    ap.add_argument("--duration", type=float, default=600.0, help="virtual s to simulate")
    ap.add_argument("--rig", type=Path, default=RIG, help="rig to simulate (default: "
                    "benchmarks/rigs/sim-report.yaml; sim-report-camera.yaml adds the camera)")
    ap.add_argument("--keep", type=Path, help="folder for the session and reports (default: "
                    "a temporary one)")
    ap.add_argument("--no-old", action="store_true", help="skip the old reading path")
    ap.add_argument("--stages", type=int, metavar="N", help="only the reading stages' CPU "
                    "time on both paths, alternating, best of N")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_report_"))
    work.mkdir(parents=True, exist_ok=True)
    session = args.session or simulate(work, args.duration, args.rig)
    if args.stages:
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        stages(session, args.stages)
        return 0
    paths = [False] if args.no_old else [True, False]
    name = {True: "old", False: "new"}
    load = [os.getloadavg()[0]]
    cam = contact(session)
    reads = {old: read_compared(session, old) for old in paths}
    in_process(session, work / "warm-up", False)  # imports and page cache, not timed
    runs = {old: in_process(session, work / f"inproc-{name[old]}", old) for old in paths}
    clis = {old: cli(session, work / f"cli-{name[old]}", old) for old in paths[::-1]}
    load.append(os.getloadavg()[0])
    _results(session, paths, reads, runs, clis, cam, load, args.no_old)
    print(clis[False][3])
    return 0


if __name__ == "__main__":
    sys.exit(main())
