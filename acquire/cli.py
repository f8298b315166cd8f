"""The ``touchrig`` command line.

Commands: ``devices``, ``check``, ``record``, ``simulate``, ``info``, ``recover``, ``sync``,
``contact``, ``report``, ``demo`` (which ends with the report of its session, its path printed
last), ``import``, ``import-mat``. Exit codes: 0 success; 1 the session was recorded but a
device failed; 2 bad input (invalid rig, unwritable folder, unknown file, a rig that cannot be
simulated); 3 the session file could not be written (disk full); 4 a simulation stalled (its
file is finalized up to the stall); 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import logging
import math
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias, TypeVar

from acquire import __version__
from devices.sessionfile import MD_TOUCHRIG, TIME_BASE_REAL, TIME_BASE_VIRTUAL

if TYPE_CHECKING:  # the CLI imports acquire.config only when a command needs it
    from acquire.config import LoadedRig

_T = TypeVar("_T")
log = logging.getLogger("touchrig")

__all__ = ["main"]

REPO_RIGS = Path(__file__).resolve().parent.parent / "rigs"


def _err(msg: str) -> None:
    print(f"touchrig: {msg}", file=sys.stderr)


#: Largest |offset| import-mat accepts, s (about 116 days: far beyond any clock mismatch,
#: and well inside the ns timestamps of the file).
_MAX_OFFSET_S = 1e7


def _positive_seconds(text: str) -> float:
    """argparse type of ``--duration``: a positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a positive, finite number of seconds (e.g. 10 or 2.5)")
    return value


def _offset_seconds(text: str) -> float:
    """argparse type of ``--offset``: a finite number of seconds within +-1e7."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and abs(value) <= _MAX_OFFSET_S):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a finite number of seconds within +-{_MAX_OFFSET_S:g}")
    return value


def _output_problem(out: Path) -> str | None:
    """Why ``out`` cannot be written as a new file (None when it can), before any work, so
    that an output problem is never reported as a problem of the source."""
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        return None  # import writes into a folder
    if not parent.exists():
        return f"cannot write {out}: the folder {parent} does not exist"
    if not parent.is_dir():
        return f"cannot write {out}: {parent} is a file, not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot write {out}: the folder {parent} is not writable"
    return None


@contextlib.contextmanager
def _no_partial_output(out: Path) -> Iterator[None]:
    """Remove ``out`` when the command fails after creating it (no 0-byte or unfinalized
    file is left behind; an existing file is never touched)."""
    existed = out.exists()
    ok = False
    try:
        yield
        ok = True
    finally:
        if not ok and not existed and out.is_file():
            with contextlib.suppress(OSError):
                out.unlink()


# -- devices --------------------------------------------------------------------------------


def _attached() -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """Serial ports and USB devices attached, with problems met while listing."""
    problems: list[str] = []
    ports: list[dict[str, Any]] = []
    try:
        from serial.tools import list_ports

        for p in list_ports.comports():
            ports.append({"port": p.device, "description": p.description,
                          "vid": p.vid, "pid": p.pid, "serial_number": p.serial_number})
    except Exception as err:
        problems.append(f"serial ports could not be listed: {err}")
    found: list[dict[str, Any]] = []
    try:
        import libusb_package
        import usb.core

        for d in usb.core.find(find_all=True, backend=libusb_package.get_libusb1_backend()):
            found.append({"vid": d.idVendor, "pid": d.idProduct,
                        "bus": d.bus, "address": d.address})
    except Exception as err:
        problems.append(f"USB devices could not be listed: {err}")
    return ports, found, problems


@contextlib.contextmanager
def _native_stdout_to_stderr() -> Iterator[None]:
    """Send what native libraries print on file descriptor 1 (depthai's logger, for one) to
    standard error, so that standard output stays machine-readable."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def cmd_devices(args: argparse.Namespace) -> int:
    from devices.registry import iter_plugins

    with _native_stdout_to_stderr():
        plugins = iter_plugins()
        ports, usb, problems = _attached()
    known = {(vid, pid): (p.name, label) for p in plugins for vid, pid, label in p.usb_ids}
    for item in (*ports, *usb):
        match = known.get((int(item.get("vid") or -1), int(item.get("pid") or -1)))
        item["matches"] = f"{match[0]} ({match[1]})" if match else None
    if args.json:
        print(json.dumps({
            "plugins": [{"name": p.name, "target": p.target, "origin": p.origin,
                         "available": p.available, "reason": p.reason,
                         "emulator": p.has_emulator} for p in plugins],
            "serial_ports": ports, "usb_devices": usb, "problems": problems,
        }, indent=2))
        return 0
    print("Plugins:")
    for p in plugins:
        mark = "yes" if p.available else "NO "
        emu = " emulator: sim://" + p.name if p.has_emulator else ""
        print(f"  {p.name:<14} runs here: {mark}  {p.reason}{emu}  [{p.origin}]")
    print("Serial ports:" if ports else "Serial ports: none found")
    for item in ports:
        vid = f" {item['vid']:04x}:{item['pid']:04x}" if item.get("vid") is not None else ""
        print(f"  {item['port']}{vid} {item['description']}"
              + (f"  -> {item['matches']}" if item["matches"] else ""))
    print("USB devices:" if usb else "USB devices: none found")
    for item in usb:
        print(f"  {item['vid']:04x}:{item['pid']:04x} bus {item['bus']} address "
              f"{item['address']}" + (f"  -> {item['matches']}" if item["matches"] else ""))
    for msg in problems:
        print(f"  note: {msg}")
    return 0


# -- check ----------------------------------------------------------------------------------


def cmd_check(args: argparse.Namespace) -> int:
    from acquire.config import RigError, load_rig
    from acquire.trials import plan_trials

    try:
        rig = load_rig(args.rig)
    except RigError as err:
        for issue in err.issues:
            print(str(issue), file=sys.stderr)
        _err(f"{args.rig} is invalid ({len(err.issues)} problem"
             f"{'s' if len(err.issues) != 1 else ''}); nothing was started")
        return 2
    cfg = rig.config
    print(f"{args.rig}: rig '{cfg.name}' is valid")
    print("Devices (started in this order):")
    for d in cfg.devices:
        print(f"  {d.name:<10} {d.plugin:<14} {d.url or '(plugin default)'}")
    trials = plan_trials(cfg.protocol)
    total = sum(t.duration_s or 0 for t in trials)
    paced = sum(1 for t in trials if t.duration_s is None)
    print(f"Trial plan: {len(trials)} trials, {total:g} s timed"
          + (f" + {paced} operator-paced" if paced else ""))
    for t in trials:
        length = f"{t.duration_s:g} s" if t.duration_s is not None else "operator-paced"
        print(f"  {t.index:3d}. {t.label}: trial {t.repeat} of {t.repeats} ({length})")
    for v in cfg.validation:
        print(f"Validation: {v.name}: {v.measured} against {v.reference}"
              + (f" ({v.quantity})" if v.quantity else ""))
    return 0


# -- record ---------------------------------------------------------------------------------


class TerminalOperator:
    """Cues on standard error, answers from standard input."""

    def __init__(self, display: Any = None) -> None:
        self.display = display

    def say(self, text: str) -> None:
        if self.display is not None and self.display.tty:
            self.display.pause()
        print(text, file=sys.stderr, flush=True)

    def ask(self, text: str) -> str | None:
        if self.display is not None:
            self.display.pause()
        print(text, file=sys.stderr, flush=True, end=" " if text.endswith(":") else "\n> ")
        from acquire.live import read_operator_line

        return read_operator_line()


def _load_rig_or_say(rig_path: str | Path) -> LoadedRig | None:
    """The loaded rig, or None after its problems are printed (nothing is started)."""
    from acquire.config import RigError, load_rig

    try:
        return load_rig(rig_path)
    except RigError as err:
        for issue in err.issues:
            print(str(issue), file=sys.stderr)
        _err(f"{rig_path} is invalid; nothing was started (run `touchrig check {rig_path}`)")
        return None


def record(rig_path: str | Path, *, out: str | None, duration_s: float | None, auto: bool,
           status_stream: Any = None) -> tuple[int, Path | None]:
    """Record a rig; returns (exit code, session path)."""
    from acquire.faults import StopSignals
    from acquire.live import StatusDisplay
    from acquire.session import Session, SessionError

    rig = _load_rig_or_say(rig_path)
    if rig is None:
        return 2, None
    display = StatusDisplay(status_stream, interval_s=rig.config.session.status_interval_s)
    operator = TerminalOperator(display)
    current: list[Session] = []
    # SIGINT, SIGTERM, SIGHUP: the first stops the session; later ones (a second Ctrl-C)
    # cannot interrupt the finalizing of the file (issue 13 defect 2)
    with StopSignals(lambda: bool(current) and current[0].stopping.is_set()):
        try:
            session = Session(rig, out_dir=out, duration_s=duration_s, auto=auto,
                              operator=operator)
            current.append(session)
            print(f"recording {rig.config.name} to {session.path}", file=sys.stderr,
                  flush=True)
            result = session.run(on_tick=display.tick)
        except SessionError as err:
            display.close()
            _err(str(err))
            if err.path is not None and err.path.exists():
                _err(f"what was recorded is in {err.path}")
                print(err.path)
            return err.exit_code, err.path
        display.close()
        return _report(session, result)


def _report(session: Any, result: Any) -> tuple[int, Path | None]:
    """Print a finished session's summary and path; its exit code."""
    from acquire.live import status_lines

    for line in status_lines(session.elapsed_s(), result.statuses):
        print(line, file=sys.stderr)
    print(f"stopped: {result.stopped_by}", file=sys.stderr)
    for failure in result.failures:
        _err(f"device failure: {failure}")
    print(result.path, flush=True)
    if result.stopped_by.startswith("interrupted"):
        return 130, result.path
    return int(result.exit_code), result.path


def simulate(rig_path: str | Path, *, out: str | None, duration_s: float | None,
             seed: int | None = None, start: str | None = None) -> tuple[int, Path | None]:
    """Record a simulated rig on virtual time; returns (exit code, session path)."""
    from acquire.session import SessionError
    from acquire.simulation import simulate as run_simulation

    rig = _load_rig_or_say(rig_path)
    if rig is None:
        return 2, None
    start_utc = None
    if start is not None:
        try:
            start_utc = dt.datetime.fromisoformat(start)
        except ValueError:
            _err(f"--start {start!r} is not an ISO 8601 time (2026-01-31T09:00:00Z)")
            return 2, None
        if start_utc.tzinfo is None:
            start_utc = start_utc.replace(tzinfo=dt.UTC)
    print(f"simulating {rig.config.name} on virtual time", file=sys.stderr, flush=True)
    try:
        run = run_simulation(rig, out_dir=out, duration_s=duration_s, seed=seed,
                             start_utc=start_utc)
    except SessionError as err:
        _err(str(err))
        if err.path is not None and err.path.exists():
            _err(f"what was recorded is in {err.path}")
            print(err.path)
        return err.exit_code, err.path
    result = run.result
    from acquire.live import status_lines

    for line in status_lines(run.virtual_s, result.statuses):
        print(line, file=sys.stderr)
    print(f"stopped: {result.stopped_by}", file=sys.stderr)
    print(f"simulated {run.virtual_s:.3f} s in {run.wall_s:.3f} s of wall time "
          f"(wall-clock-to-virtual ratio {run.ratio:.2f})", file=sys.stderr)
    for failure in result.failures:
        _err(f"device failure: {failure}")
    code = result.exit_code
    if run.error is not None:
        _err(f"the simulation stalled: {run.error}")
        code = 4
    print(result.path, flush=True)
    return code, result.path


def cmd_simulate(args: argparse.Namespace) -> int:
    code, _ = simulate(args.rig, out=args.out, duration_s=args.duration, seed=args.seed,
                       start=args.start)
    return code


def cmd_record(args: argparse.Namespace) -> int:
    code, _ = record(args.rig, out=args.out, duration_s=args.duration, auto=args.auto)
    return code


# -- info / recover -------------------------------------------------------------------------


def _fmt_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).isoformat(timespec="milliseconds")


def _read_session(p: Path, read: Callable[[Path], _T],
                  errors: tuple[type[BaseException], ...]) -> _T | None:
    """``read(p)``, or None after saying why the file is missing or unreadable."""
    if not p.is_file():
        _err(f"{p}: no such session file")
        return None
    try:
        return read(p)
    except errors as err:
        _err(f"{p} is not a readable MCAP session file: {err}")
        return None


def print_info(path: str | Path, as_json: bool) -> int:
    """Print a session's summary; 0, or 2 when the file cannot be read at all."""
    from processing.load import scan

    p = Path(path)
    s = _read_session(p, scan, (Exception,))
    if s is None:
        return 2
    if as_json:
        print(json.dumps(s.as_dict(), indent=2))
        return 0
    if s.damaged:
        got = (f"{s.messages} of {s.expected_messages} messages readable"
               if s.expected_messages is not None else f"{s.messages} messages readable")
        state = f"DAMAGED: {got}" + ("" if s.finalized else ", NOT FINALIZED")
    else:
        state = "finalized" if s.finalized else "NOT FINALIZED"
    print(f"session  {p}  ({state}; written by {s.library or 'unknown'})")
    time_base = s.metadata.get(MD_TOUCHRIG, {}).get("time_base")
    if time_base in (TIME_BASE_REAL, TIME_BASE_VIRTUAL):
        print(f"time base {time_base}" + ("  (simulated: recorded on virtual time by "
                                          "`touchrig simulate`)"
                                          if time_base == TIME_BASE_VIRTUAL else ""))
    for line in s.damaged:
        print(f"  damaged: {line}")
    if s.damaged and s.finalized:
        print(f"  `touchrig recover {p}` writes a copy with every intact record.")
    if not s.finalized:
        print(f"  reading stopped near byte {s.truncated_at}: {s.error or 'no footer'}; "
              f"everything before it is shown. `touchrig recover {p}` writes a finalized copy.")
    print(f"duration {s.duration_s:.3f} s   from {_fmt_time(s.start_ns)} to "
          f"{_fmt_time(s.end_ns)}")
    print(f"  {'topic':<28} {'schema':<26} {'count':>8} {'rate Hz':>9} {'nominal':>8}"
          f" {'dropped':>8}")
    for st in s.streams:
        nominal = f"{st.nominal_rate_hz:g}" if st.nominal_rate_hz else "-"
        print(f"  {st.topic:<28} {st.schema:<26} {st.count:>8} {st.rate_hz:>9.2f} "
              f"{nominal:>8} {st.dropped:>8}")
    print(f"events ({len(s.events)}):")
    t0 = s.start_ns or 0
    for e in s.events:
        extra = " ".join(f"{k}={v}" for k, v in e.items()
                         if k not in {"time_ns", "start_ns", "end_ns", "kind"})
        print(f"  {(e['time_ns'] - t0) / 1e9:+9.3f} s  {e['kind']:<20} {extra}")
    print("metadata: " + ", ".join(s.metadata) if s.metadata else "metadata: none")
    if s.attachments:
        print("attachments: " + ", ".join(s.attachments))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    return print_info(args.session, args.json)


def cmd_recover(args: argparse.Namespace) -> int:
    from processing.load import recover

    src = Path(args.session)
    if not src.is_file():
        _err(f"{src}: no such file")
        return 2
    dst = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    if dst.exists():
        _err(f"{dst} exists; give another --out (nothing is overwritten)")
        return 2
    if (problem := _output_problem(dst)) is not None:
        _err(problem)
        return 2
    try:
        with _no_partial_output(dst):
            rep = recover(src, dst)
    except FileExistsError:
        _err(f"{dst} exists; give another --out (nothing is overwritten)")
        return 2
    except OSError as err:
        _err(f"cannot write {dst}: {err.strerror or err}")
        return 2
    except Exception as err:
        _err(f"{src} could not be read as MCAP: {err}")
        return 2
    how = "was finalized" if rep.was_finalized else f"broke near byte {rep.truncated_at}"
    print(f"{src} {how}; kept {rep.messages} messages up to {_fmt_time(rep.last_log_ns)}",
          file=sys.stderr)
    print(dst)
    return 0


# -- sync -----------------------------------------------------------------------------------


def _f(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def print_sync(path: str | Path, as_json: bool) -> int:
    """Refit every stream's clock offline and print the figures; 0, or 2 when unreadable."""
    from processing.session import SessionError
    from processing.sync import sync_session

    p = Path(path)
    r = _read_session(p, sync_session, (SessionError, OSError, ValueError))
    if r is None:
        return 2
    if as_json:
        print(json.dumps(r.as_dict(), indent=2))
        return 0
    what = "; simulated: error against the truth" if r.simulated else ""
    print(f"session  {p}  (offline clock refit{what})")
    print(f"  {'topic':<24} {'n':>8} {'seg':>4} {'offset s':>18} {'drift ppm':>10}"
          f" {'resid ms':>9} {'dropped':>8} {'err rms ms':>11} {'err max ms':>11}"
          f" {'err mean':>9}")
    for st in r.streams:
        m = st.main
        print(f"  {st.topic:<24} {st.n:>8} {len(st.segments):>4} "
              f"{_f(m.offset_ns / 1e9 if m else None, '.6f'):>18} "
              f"{_f(m.drift_ppm if m else None, '.2f'):>10} {st.residual_ms_rms:>9.2f} "
              f"{st.dropped:>8} {_f(st.sync_error_ms_rms, '.3f'):>11} "
              f"{_f(st.sync_error_ms_max, '.3f'):>11} {_f(st.sync_error_ms_mean, '.3f'):>9}")
        if st.fit_from:
            print(f"    (too few samples: clock of {st.fit_from})")
    if r.drops:
        print(f"drops ({len(r.drops)} gaps):")
        for d in r.drops[:20]:
            print(f"  {d.topic:<24} {d.from_seq:>10} -> {d.to_seq:<10} {d.count:>6} lost "
                  f"({d.seconds * 1e3:.1f} ms)")
        if len(r.drops) > 20:
            print(f"  ... {len(r.drops) - 20} more (--json lists them all)")
    if r.simulated:
        print("error: refitted acquisition time minus the truth, after the emulators' declared "
              "constant latency (timestamps cannot observe it; see README, Processing)")
    return 0


def cmd_sync(args: argparse.Namespace) -> int:
    return print_sync(args.session, args.json)


# -- import ---------------------------------------------------------------------------------


def cmd_import(args: argparse.Namespace) -> int:
    from acquire.importers.kinect import import_recording
    from acquire.store import StoreError
    from devices.kinect.frames import KinectRecordingError

    out = Path(args.out)
    if (problem := _output_problem(out)) is not None:
        _err(f"import: {problem}")
        return 2
    try:
        with _no_partial_output(out):
            r = import_recording(args.recording, args.out, keep_damaged=args.keep_damaged)
    except (KinectRecordingError, FileExistsError, FileNotFoundError) as err:
        _err(f"import: {err}")
        return 2
    except StoreError as err:
        _err(f"import: {err}")
        return 3
    except OSError as err:
        _err(f"import: cannot write {out}: {err.strerror or err}")
        return 2
    print(r.summary(), file=sys.stderr)
    print(r.path)
    return 0 if r.complete else 1


def _layout(items: list[str]) -> dict[str, Any]:
    """``--layout KEY=VALUE`` items, checked against :class:`CsvLayout`.

    Raises
    ------
    ValueError
        Naming the item, the field and what it accepts.
    """
    from pydantic import ValidationError

    from devices.tactarray.protocol import CsvLayout

    layout: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--layout {item!r}: give KEY=VALUE (e.g. header_rows=1)")
        try:
            layout[key] = json.loads(value)
        except json.JSONDecodeError:
            layout[key] = value  # a word: a string field (delimiter, time_units...)
    try:
        CsvLayout.model_validate(layout)
    except ValidationError as err:
        e = err.errors()[0]
        key = ".".join(str(p) for p in e["loc"])
        fields = ", ".join(CsvLayout.model_fields)
        msg = "unknown field" if e["type"] == "extra_forbidden" else e["msg"]
        raise ValueError(f"--layout {key}={e.get('input')!r}: {msg}; layout fields: "
                         f"{fields}") from None
    return layout


def cmd_import_mat(args: argparse.Namespace) -> int:
    from acquire.importers.tactarray import import_csv
    from devices.errors import TouchrigError

    align: float | str = "auto" if args.offset is None else float(args.offset)
    out = Path(args.out)
    try:
        layout = _layout(args.layout or [])
    except ValueError as err:
        _err(f"import-mat: {err}")
        return 2
    if out.exists():
        _err(f"import-mat: {args.out} exists; give another --out (nothing is overwritten)")
        return 2
    if (problem := _output_problem(out)) is not None:
        _err(f"import-mat: {problem}")
        return 2
    try:
        with _no_partial_output(out):
            rep = import_csv(args.export, args.session, args.out, layout or None,
                             align=align,  # type: ignore[arg-type]
                             device=args.device, reference=args.reference,
                             quantity=args.quantity)
    except FileExistsError:
        _err(f"import-mat: {args.out} exists; give another --out (nothing is overwritten)")
        return 2
    except (TouchrigError, FileNotFoundError) as err:
        _err(f"import-mat: {err}")
        return 2
    except OSError as err:
        _err(f"import-mat: cannot write {out}: {err.strerror or err}")
        return 2
    except ValueError as err:  # the session is not an MCAP file, and the like
        _err(f"import-mat: {err}")
        return 2
    print(json.dumps(rep.as_dict(), indent=2, default=str), file=sys.stderr)
    print(rep.out_path)
    return 0


# -- demo -----------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    rig = REPO_RIGS / "sim-demo.yaml"
    if not rig.is_file():
        _err(f"the demo rig {rig} is missing; run the demo from a touchrig checkout")
        return 2
    code, path = simulate(rig, out=args.out, duration_s=args.duration)
    if path is None or not path.exists():
        return code or 1
    print_info(path, as_json=False)
    from processing.truth import HEADER, summarise_truth

    rows = [t.as_row() for t in summarise_truth(path)]
    if rows:
        print("\nWhat the virtual toucher did (truth, during contact):")
        widths = [max(len(r[i]) for r in [HEADER, *rows]) for i in range(len(HEADER))]
        for r in [HEADER, *rows]:
            print("  " + "  ".join(c.rjust(w) if i != 1 else c.ljust(w)
                                   for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    from processing.report.cli import default_out, main_report

    print(path)
    print(f"\nValidation report of {path.name}:", file=sys.stderr)
    rc = main_report(argparse.Namespace(session=str(path), contact=None,
                                        out=str(default_out(path)), json=False))
    return code or rc


# -- main -----------------------------------------------------------------------------------


# the `touchrig` subcommands: each adds its parser with an _add_<command>_parser
_Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def _add_devices_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("devices", help="installed plugins and attached instruments")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_devices)


def _add_check_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("check", help="validate a rig and print its trial plan")
    p.add_argument("rig", help="rig YAML file")
    p.set_defaults(func=cmd_check)


def _add_record_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("record", help="record a session of a rig")
    p.add_argument("rig", help="rig YAML file")
    p.add_argument("--out", help="output folder (overrides session.output)")
    p.add_argument("--duration", type=_positive_seconds, help="stop after this many seconds")
    p.add_argument("--auto", action="store_true",
                   help="run trials timed and unattended (simulated rigs, tests)")
    p.set_defaults(func=cmd_record)


def _add_simulate_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("simulate", help="record a simulated rig on virtual time: every "
                       "frame and sample, the same on any machine")
    p.add_argument("rig", help="rig YAML file (every device sim:// or truth)")
    p.add_argument("--out", help="output folder (overrides session.output)")
    p.add_argument("--duration", type=float, help="stop after this many virtual seconds")
    p.add_argument("--seed", type=int, help="the scene's seed (overrides scene.seed)")
    p.add_argument("--start", help="UTC of the virtual session's start, ISO 8601 "
                   "(default: now); the same rig, seed and start give the same messages")
    p.set_defaults(func=cmd_simulate)


def _add_contact_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("contact", help="contact attributes of a session's depth camera "
                       "(writes SESSION.contact.mcap)")
    from processing.contact.cli import add_arguments, main_contact

    add_arguments(p)
    p.set_defaults(func=main_contact)


def _add_info_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("info", help="summarise a session file")
    p.add_argument("session", help="session .mcap file")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_info)


def _add_recover_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("recover", help="rewrite an unfinalized session into a finalized one")
    p.add_argument("session", help="broken .mcap file")
    p.add_argument("--out", help="output file (default: NAME.recovered.mcap)")
    p.set_defaults(func=cmd_recover)


def _add_sync_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("sync", help="refit every stream's clock offline; drops; the sync "
                       "error against the truth in simulated sessions")
    p.add_argument("session", help="session .mcap file (only read)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_sync)


def _add_import_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("import", help="import an Azure Kinect recording (.mkv) into a session "
                       "file, without the SDK")
    p.add_argument("recording", help="k4arecorder .mkv")
    p.add_argument("--out", required=True, help="session file (or a folder) to write")
    p.add_argument("--keep-damaged", action="store_true",
                   help="also import frames from clusters that fail their CRC")
    p.set_defaults(func=cmd_import)


def _add_import_mat_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("import-mat", help="add a Chameleon TVR pressure-mat export to a "
                       "session, aligned")
    p.add_argument("export", help="the CSV export")
    p.add_argument("--session", required=True, help="the session it belongs to (only read)")
    p.add_argument("--out", required=True, help="the new session file")
    p.add_argument("--offset", type=_offset_seconds,
                   help="session time = export time + OFFSET s (default: find it by "
                   "cross-correlation)")
    p.add_argument("--reference", help="TOPIC:FIELD to align with (default: chosen)")
    p.add_argument("--quantity", choices=["area", "force"], default="area")
    p.add_argument("--device", default="mat", help="device name for the topics (mat)")
    p.add_argument("--layout", action="append", metavar="KEY=VALUE",
                   help="CSV layout field (header_rows=1, time_column=1, ...); repeatable")
    p.set_defaults(func=cmd_import_mat)


def _add_demo_parser(sub: _Subparsers) -> None:
    p = sub.add_parser("demo", help="record a short simulated session and describe it")
    p.add_argument("--out", default="sessions", help="output folder (default: sessions)")
    p.add_argument("--duration", type=_positive_seconds, default=None,
                   help="stop after this many seconds (default: the whole demo, about 25 s)")
    p.set_defaults(func=cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="touchrig",
        description="Record multi-instrument touch experiments into one MCAP file per session.")
    ap.add_argument("--version", action="version", version=f"touchrig {__version__}")
    ap.add_argument("-v", "--verbose", action="count", default=0,
                    help="more log output (-vv for debug)")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    _add_devices_parser(sub)
    _add_check_parser(sub)
    _add_record_parser(sub)
    _add_simulate_parser(sub)
    _add_contact_parser(sub)
    _add_info_parser(sub)
    _add_recover_parser(sub)
    _add_sync_parser(sub)
    _add_import_parser(sub)
    _add_import_mat_parser(sub)
    from processing.report.cli import add_parser as add_report

    add_report(sub)
    _add_demo_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``touchrig`` console script."""
    ap = build_parser()
    args = ap.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "command", None):
        ap.print_help()
        return 2
    try:
        code: int = args.func(args)
    except KeyboardInterrupt:
        _err("interrupted")
        return 130
    except BrokenPipeError:  # `touchrig info x.mcap | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return code


if __name__ == "__main__":
    sys.exit(main())
