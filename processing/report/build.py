"""A session's validation report: ``report.html``, ``metrics.json`` and one CSV per comparison.

:func:`build_report` reads the session (never modifying it), takes the camera's contact
attributes from ``--contact``, from ``SESSION.contact.mcap`` beside it, or computes them,
runs :mod:`processing.validate` and writes the three kinds of output into one folder.
"""

from __future__ import annotations

import csv
import json
import logging
import platform
import socket
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from processing import validate as V  # noqa: N812
from processing.report import figures as F  # noqa: N812
from processing.report.html import Cell, Report, Row, Section, fmt, png_base64

log = logging.getLogger(__name__)

__all__ = ["ReportResult", "build_report", "contact_path_for", "verdict"]


@dataclass
class ReportResult:
    """What :func:`build_report` wrote, with the metrics and where the time went (s)."""

    html: Path
    metrics_json: Path
    csv: list[Path]
    metrics: dict[str, Any]
    timings_s: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


class _Timer:
    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0


def contact_path_for(session: str | Path) -> Path:
    """Default contact-attributes file of a session: ``SESSION.contact.mcap`` beside it."""
    p = Path(session)
    return p.with_name(p.stem + ".contact.mcap")


def verdict(row: Mapping[str, Any]) -> str:
    """The summary's sentence for one compared attribute."""
    what = f"{row['measured']} against {row['reference']}"
    if row["status"] != "ok":
        return f"Not computed: {row['problem']}"
    o = row["overall"]
    if row["mode"] == "correlation":
        return (f"{what}: correlation only (different units), Pearson r = "
                f"{fmt(o.get('pearson_r'))} over {o['n']} samples.")
    mae = f"{fmt(o['mae'])} {row['units']}"
    if row["tolerance"] is None:
        return f"{what}: mean absolute error {mae}; no tolerance declared."
    tol = f"{fmt(row['tolerance'])} {row['units']}"
    if row["within_tolerance"]:
        return f"Within tolerance: mean absolute error {mae} is at most {tol}."
    return f"NOT within tolerance: mean absolute error {mae} exceeds {tol}."


# -- reading ----------------------------------------------------------------------------------


def _open(path: Path) -> Any:
    from processing.session import open_session

    return open_session(path)


def _rig(session: Any) -> dict[str, Any]:
    from devices.sessionfile import MD_RIG

    text = session.metadata.get(MD_RIG, {}).get("resolved")
    if not text:
        return {}
    try:
        return dict(json.loads(text))
    except json.JSONDecodeError:
        log.warning("the session's rig metadata is not JSON; no declared comparisons")
        return {}


def _sync(session: Any, notes: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Synchronisation figures as ``touchrig sync --json`` gives them, and the refitted
    session times of each device stream (topic -> ns) that the comparisons use."""
    from processing.sync import sync_session

    try:
        r = sync_session(session)
    except Exception as err:  # a report of what can be compared beats no report
        log.warning("clock refit failed: %s", err)
        notes.append(f"the offline clock refit failed ({type(err).__name__}: {err}); the "
                     "recorded timestamps are used as they are")
        return {"streams": [], "error": str(err)}, {}
    refit = {st.topic: st.t_fit_ns for st in r.streams if len(st.t_fit_ns) == st.n}
    return r.as_dict(), refit


def _contact(session_path: Path, session: Any, kinds: Mapping[str, str],
             contact_path: Path | None, out_dir: Path, notes: list[str]) -> tuple[Any, str]:
    """The camera's contact attributes: the given file, the one beside the session, or
    computed now (``touchrig contact``'s defaults) into ``SESSION.contact.mcap`` beside the
    session (into the report folder when that is not writable)."""
    cameras = [d for d, k in kinds.items() if k == "camera"]
    path = contact_path or contact_path_for(session_path)
    if contact_path is not None or path.is_file():
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such contact-attributes file")
        c = _open(path)
        how = c.metadata.get("contact", {})
        return c, str(path) + (f" (method {how['method']}, hand {how['hand']}, velocity "
                               f"{how.get('velocity', 'paper')})"
                               if "method" in how and "hand" in how else "")
    if not cameras:
        return None, ""
    try:
        from processing.contact.cli import run_contact
        from processing.contact.hands import BackendError
        from processing.contact.session import SessionError as ContactError
    except ImportError as err:
        notes.append(f"the camera's contact attributes cannot be computed here ({err}); run "
                     "`touchrig contact` where processing.contact runs and give --contact")
        return None, ""
    if not _writable(path.parent):
        path = out_dir / path.name
    try:
        summary = run_contact(session_path, out=path)
    except (ContactError, BackendError, OSError) as err:
        notes.append(f"the camera's contact attributes could not be computed: {err}")
        return None, ""
    notes.append(f"contact attributes computed for this report ({summary.get('frames')} "
                 f"frames, hand backend {summary.get('hand')}, method {summary.get('method')}, "
                 f"velocity {summary.get('velocity')}) into {path}")
    return _open(path), f"{path} (computed)"


def _writable(folder: Path) -> bool:
    import os

    return os.access(folder, os.W_OK)


# -- output -----------------------------------------------------------------------------------


def _comparison_dict(r: V.AttributeResult, csv_name: str) -> dict[str, Any]:
    s = r.spec
    return {"id": r.id, "name": s.name, "attribute": r.attribute, "title": r.title,
            "quantity": s.quantity, "reference": s.reference, "measured": s.measured,
            "declared": s.declared, "mode": r.mode, "units": r.units,
            "reference_units": r.reference_units, "measured_units": r.measured_units,
            "tolerance": s.tolerance, "within_tolerance": r.within_tolerance,
            "status": r.status, "problem": r.problem, "overall": r.overall,
            "per_group": r.per_group, "per_trial": r.per_trial, "tests": r.tests,
            "csv": csv_name if len(r.reference) else None}


def _write_csv(path: Path, r: V.AttributeResult, t0_ns: int) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        ref_col = "force_n" if r.mode == "correlation" else r.attribute
        w.writerow(["time_s", "measured_time_s", "trial",
                    f"{r.spec.reference}_{ref_col}", f"{r.spec.measured}_{r.attribute}"])
        tr = (r.t_ref_ns - t0_ns) / 1e9
        tm = (r.t_meas_ns - t0_ns) / 1e9
        for a, b, k, x, y in zip(tr, tm, r.trial, r.reference, r.measured, strict=True):
            w.writerow([f"{a:.6f}", f"{b:.6f}", int(k), repr(float(x)), repr(float(y))])


_STAT_COLS = (("n", "n"), ("mae", "MAE"), ("rmse", "RMSE"), ("bias", "bias"),
              ("loa_low", "LoA low"), ("loa_high", "LoA high"), ("pearson_r", "r"),
              ("mean_reference", "mean ref."), ("mean_measured", "mean meas."))


def _stat_cells(d: Mapping[str, Any], prefix: str) -> list[Cell]:
    return [Cell.of(d.get(k), f"{prefix}.{k}") for k, _ in _STAT_COLS]


# -- sections ---------------------------------------------------------------------------------


def _provenance(rep: Report, meta: dict[str, Any], contact_from: str) -> None:
    sec = rep.section("provenance", "Provenance")
    s, sw = meta["session"], meta["software"]
    rows = [("session file", s["path"]), ("rig", s["rig"] or "(not recorded)"),
            ("rig description", s.get("rig_description", "")),
            ("recorded with", s.get("recorded_with", "")), ("recorded on host", s["host"]),
            ("started (UTC)", s["started_utc"]), ("time base", s["time_base"]),
            ("duration (s)", fmt(s["duration_s"])), ("trials", str(s["trials"])),
            ("devices", ", ".join(f"{d} ({k or 'other'})" for d, k in s["devices"].items())),
            ("contact attributes", contact_from or "none"),
            ("report written by", f"touchrig {sw['version']} on {sw['host']} "
                                  f"(Python {sw['python']})")]
    rep.add_table(sec, ["", ""], [Row([Cell(a), Cell(b)]) for a, b in rows], id_="provenance-table")


def _trial_table(rep: Report, trials: list[V.Trial], t0_ns: int,
                 results: list[V.AttributeResult]) -> None:
    sec = rep.section("trials", "Trials")
    header = ["trial", "label", "gesture", "level", "start (s)", "duration (s)"]
    firsts = {}
    for r in results:
        if r.status == "ok" and r.spec.name not in firsts:
            firsts[r.spec.name] = {row["trial"]: row for row in r.per_trial}
    header += [f"{n}: matched samples" for n in firsts]
    rows = []
    for t in trials:
        cells = [Cell.of(t.trial), Cell(t.label), Cell(t.gesture), Cell(t.level or "-"),
                 Cell.of(round((t.start_ns - t0_ns) / 1e9, 3)),
                 Cell.of(round((t.stop_ns - t.start_ns) / 1e9, 3))]
        for per in firsts.values():
            row = per.get(t.trial)
            if row is None:
                cells.append(Cell("not compared"))
            elif row["status"] == "ok":
                cells.append(Cell.of(row["n"]))
            else:
                cells.append(Cell(row.get("problem", row["status"])))
        rows.append(Row(cells))
    rep.add_table(sec, header, rows, id_="trial-table")
    if not trials:
        rep.add_text(sec, "The session has no trials in /session/events: nothing is compared "
                     "per trial.", cls="problem")


def _sync_section(rep: Report, sync: dict[str, Any]) -> None:
    sec = rep.section("sync", "Synchronization quality")
    if sync.get("error"):
        rep.add_text(sec, f"The clock refit failed: {sync['error']}", cls="problem")
    else:
        rep.add_text(sec, "Each device stream's clock refitted offline over the whole session "
                     "(lower envelope of arrival against device time); the comparisons use "
                     "the refitted times. In a simulated session the sync error is the "
                     "refitted time against the true one (/truth/clock).", cls="note")
    keys = [("segments", "segments"), ("offset_ms", "offset (ms)"),
            ("drift_ppm", "drift (ppm)"), ("residual_ms_rms", "residual RMS (ms)"),
            ("sync_error_ms_rms", "sync error RMS (ms)"),
            ("sync_error_ms_max", "sync error max (ms)"), ("dropped", "dropped")]
    rows = []
    for st in sync.get("streams", []):
        cells = [Cell(st["topic"])]
        for k, _ in keys:
            v = st.get(k)
            if isinstance(v, list):
                v = len(v)
            cells.append(Cell.of(v, f"sync.{st['topic']}.{k}"))
        if st.get("drops"):
            lost = sum(d["seconds"] for d in st["drops"])
            cells[-1] = Cell(f"{st['dropped']} in {len(st['drops'])} gaps ({fmt(lost)} s)")
        rows.append(Row(cells))
    rep.add_table(sec, ["stream", *(h for _, h in keys)], rows, id_="sync-table")
    _latency_table(rep, sec, sync)
    fig = F.sync_figure(sync.get("streams", []))
    if fig is not None:
        rep.add_figure(sec, fig, "Clock refit residual and sync error per stream",
                       id_="sync-figure")


def _latency_table(rep: Report, sec: Any, sync: dict[str, Any]) -> None:
    """Each camera's constant latency, estimated from the hand's motion (validate's
    ``correct_camera_latency``), beside what a simulated camera declares."""
    rows_in = sync.get("camera_latency") or []
    if not rows_in:
        return
    rep.add_text(sec, "A camera's timestamps carry the constant delay from exposure to the host, "
                 "which no clock refit sees; it is estimated as the lag that best correlates "
                 "the camera's hand speed with the reference's, and taken out of every "
                 "comparison of the camera.", cls="note")
    declared = {st["topic"].split("/")[1]: st.get("latency_ms")
                for st in sync.get("streams", []) if st.get("topic", "").count("/") >= 2}
    rows = []
    for i, r in enumerate(rows_in):
        rows.append(Row([Cell(r["device"]), Cell(r.get("against") or "-"),
                         Cell.of(r.get("latency_ms"), f"sync.camera_latency.{i}.latency_ms"),
                         Cell.of(r.get("correlation"), f"sync.camera_latency.{i}.correlation"),
                         Cell.of(declared.get(r["device"])),
                         Cell("yes" if r.get("applied") else "no"),
                         Cell(r.get("problem") or "")]))
    rep.add_table(sec, ["camera", "against", "latency (ms)", "correlation r",
                        "declared by the emulator (ms)", "corrected", "note"], rows,
                  id_="camera-latency")


def _summary(rep: Report, comps: list[dict[str, Any]]) -> None:
    sec = rep.section("summary", "Summary")
    rows = []
    for c in comps:
        cls = "none" if c["within_tolerance"] is None else (
            "pass" if c["within_tolerance"] else "fail")
        o = c["overall"]
        rows.append(Row([Cell(c["name"]), Cell(c["title"]),
                         Cell(f"{c['measured']} vs {c['reference']}"),
                         Cell("declared" if c["declared"] else "against the truth"),
                         Cell.of(o.get("n"), f"{c['id']}.overall.n"),
                         Cell.of(o.get("mae"), f"{c['id']}.overall.mae"),
                         Cell.of(o.get("pearson_r"), f"{c['id']}.overall.pearson_r"),
                         Cell.of(c["tolerance"], f"{c['id']}.tolerance"),
                         Cell(c["units"]), Cell(verdict(c))], cls))
    rep.add_table(sec, ["comparison", "attribute", "devices", "kind", "n", "MAE", "r",
                        "tolerance", "units", "verdict"], rows, id_="summary-table")
    if not comps:
        rep.add_text(sec, "The rig declares no comparison and the session has no truth: "
                     "nothing to compare.", cls="problem")


@dataclass
class _Job:
    """A figure to draw (in a worker process) and where it goes."""

    section: Section
    id: str
    title: str
    kind: str
    result: V.AttributeResult
    trials: dict[int, tuple[str, str]]


_FIGURE_TITLES = {"timeseries": "Time series of both systems, one trial per gesture and level",
                  "means": "Means per group with Mann-Whitney U marks",
                  "errors": "Error distribution per group"}


def _draw(job: tuple[str, V.AttributeResult, dict[int, tuple[str, str]]]) \
        -> tuple[str, int, int] | None:
    kind, r, trials = job
    fig = (F.timeseries_figure(r, trials) if kind == "timeseries" else
           F.means_figure(r) if kind == "means" else F.errors_figure(r))
    return None if fig is None else png_base64(fig)


def _draw_all(rep: Report, jobs: list[_Job]) -> None:
    """Draw the figures on every core (matplotlib is single-threaded; figures are
    independent), in order, into their sections."""
    import concurrent.futures as cf
    import multiprocessing as mp
    import os

    work = [(j.kind, j.result, j.trials) for j in jobs]
    workers = min(len(os.sched_getaffinity(0)), 4, max(1, len(jobs) // 3))
    pngs: list[tuple[str, int, int] | None]
    if workers > 1 and "fork" in mp.get_all_start_methods():
        with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
            pngs = list(pool.map(_draw, work, chunksize=max(1, len(work) // (4 * workers))))
    else:
        pngs = [_draw(w) for w in work]
    for j, png in zip(jobs, pngs, strict=True):
        if png is not None:
            rep.add_png(j.section, *png, j.title, id_=j.id)


def _comparison(rep: Report, r: V.AttributeResult, c: dict[str, Any],
                trials: dict[int, tuple[str, str]], jobs: list[_Job]) -> None:
    sec = rep.section(f"cmp-{r.id}", f"{r.spec.name}: {r.title} ({r.spec.measured} vs "
                      f"{r.spec.reference})")
    rep.add_text(sec, verdict(c), cls="problem" if r.status != "ok" or
                 r.within_tolerance is False else "", id_=f"cmp-{r.id}-verdict")
    if r.problem and r.status == "ok":
        rep.add_text(sec, r.problem, cls="note")
    if r.status != "ok":
        return
    rep.add_text(sec, f"Samples compared during contact (contact from "
                 f"{r.overall.get('contact_from', '?')}); units: {r.units}.", cls="note")
    header = ["gesture", "level", *(h for _, h in _STAT_COLS)]
    rows = [Row([Cell("all"), Cell(""), *_stat_cells(r.overall, f"{r.id}.overall")])]
    for i, g in enumerate(r.per_group):
        rows.append(Row([Cell(g["gesture"]), Cell(g["level"] or "-"),
                         *_stat_cells(g, f"{r.id}.per_group.{i}")]))
    rep.add_table(sec, header, rows, id_=f"cmp-{r.id}-table")
    bad = [row for row in r.per_trial if row["status"] != "ok"]
    for row in bad:
        rep.add_text(sec, f"Trial {row['trial']} ({row['label']}): {row['problem']}.",
                     cls="problem")
    if r.tests:
        rows = [Row([Cell(f"{t['a'] or '-'} vs {t['b'] or '-'}"), Cell.of(t["n_a"]),
                     Cell.of(t["n_b"]), Cell.of(t["u"]), Cell.of(t["p"]),
                     Cell(t["stars"] or t.get("problem", ""))]) for t in r.tests]
        rep.add_table(sec, [f"{r.tests[0]['between']}s ({r.spec.measured})", "n a", "n b",
                            "Mann-Whitney U", "p", "mark"], rows, id_=f"cmp-{r.id}-tests")
    for kind, title in _FIGURE_TITLES.items():
        jobs.append(_Job(sec, f"cmp-{r.id}-{kind}", title, kind, r, trials))


# -- the whole report -------------------------------------------------------------------------


@dataclass
class _Analysis:
    session: Any
    meta: dict[str, Any]
    trials: list[V.Trial]
    results: list[V.AttributeResult]
    sync: dict[str, Any]
    contact_from: str
    notes: list[str]


def _analyse(session_path: Path, contact_path: Path | None, out_dir: Path, timer: _Timer,
             say: Callable[[str], None], version: str) -> _Analysis:
    notes: list[str] = []
    with timer("read"):
        session = _open(session_path)
        kinds = V.device_kinds(session)
        rig = _rig(session)
        trials = V.trials_of(session)
    with timer("contact"):
        contact, contact_from = _contact(session_path, session, kinds, contact_path, out_dir,
                                         notes)
    specs = V.specs_from_rig(rig.get("validation", []), kinds)
    dev_opts: dict[str, dict[str, Any]] = {}
    for s in specs:
        for d in (s.reference, s.measured):
            dev_opts.setdefault(d, {}).update(s.options)
    say(f"{len(specs)} comparisons, {len(trials)} trials")
    with timer("sync"):
        sync, refit = _sync(session, notes)
    with timer("read"):
        ms = V.measurements(session, kinds, contact=contact, options=dev_opts, refit=refit)
        sync["camera_latency"] = V.correct_camera_latency(ms)
    for m in ms.values():
        notes += m.notes
    missing = {d: "its contact attributes were not computed (" + (
        "; ".join(n for n in notes if "contact" in n) or "no contact-attributes file") + ")"
        for d, k in kinds.items() if k == "camera" and d not in ms}
    with timer("validate"):
        results = V.validate(specs, ms, trials, missing)
    meta = _metadata(session_path, session, rig, kinds, trials, version)
    return _Analysis(session, meta, trials, results, sync, contact_from, notes)


def build_report(session_path: str | Path, out_dir: str | Path, *,
                 contact_path: str | Path | None = None,
                 progress: Callable[[str], None] | None = None) -> ReportResult:
    """Validate a session and write ``report.html``, ``metrics.json`` and the CSVs.

    Parameters
    ----------
    session_path
        The session file (only read).
    out_dir
        Folder to write into (created).
    contact_path
        The camera's contact attributes (``touchrig contact``); default
        ``SESSION.contact.mcap`` beside the session, computed when missing.
    progress
        Called with a short line per stage.

    Raises
    ------
    FileNotFoundError
        The session (or the given contact file) does not exist.
    """
    timer = _Timer()
    session_path = Path(session_path)
    if not session_path.is_file():
        raise FileNotFoundError(f"{session_path}: no such session file")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    __version__ = _version()
    a = _analyse(session_path, Path(contact_path) if contact_path else None, out, timer,
                 progress or (lambda s: None), __version__)
    t0_ns = a.meta["session"]["start_ns"] or (a.trials[0].start_ns if a.trials else 0)
    comps, csvs = [], []
    with timer("write"):
        for r in a.results:
            name = f"{r.id}.csv"
            comps.append(_comparison_dict(r, name))
            if len(r.reference):
                _write_csv(out / name, r, t0_ns)
                csvs.append(out / name)
    metrics = {"software": a.meta["software"], "session": a.meta["session"], "sync": a.sync,
               "notes": a.notes, "comparisons": comps}
    rep = Report(f"Validation report: {a.meta['session']['rig'] or session_path.stem}",
                 f"touchrig {__version__}")
    _provenance(rep, a.meta, a.contact_from)
    _summary(rep, comps)
    if a.notes:
        sec = rep.section("notes", "Notes")
        for n in a.notes:
            rep.add_text(sec, n, cls="note")
    _trial_table(rep, a.trials, t0_ns, a.results)
    with timer("figures"):
        _sync_section(rep, a.sync)
    by_trial = {t.trial: (t.gesture, t.level) for t in a.trials}
    jobs: list[_Job] = []
    for r, c in zip(a.results, comps, strict=True):
        _comparison(rep, r, c, by_trial, jobs)
    with timer("figures"):
        _draw_all(rep, jobs)
    with timer("write"):
        html = rep.save(out / "report.html")
        mpath = out / "metrics.json"
        mpath.write_text(json.dumps(metrics, indent=1, allow_nan=False, default=_json) + "\n")
    return ReportResult(html, mpath, csvs, metrics, timer.times, a.notes)


def _version() -> str:
    """touchrig's installed version (processing does not import acquire)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("touchrig")
    except PackageNotFoundError:
        return "0+unknown"


def _json(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON: {type(o).__name__}")


def _metadata(path: Path, session: Any, rig: Mapping[str, Any], kinds: Mapping[str, str],
              trials: list[V.Trial], version: str) -> dict[str, Any]:
    from devices.sessionfile import EV_SESSION_START, EV_SESSION_STOP, MD_TOUCHRIG

    md = session.metadata.get(MD_TOUCHRIG, {})
    times = {e["kind"]: int(e["time_ns"]) for e in session.events
             if e["kind"] in {EV_SESSION_START, EV_SESSION_STOP}}
    start, end = times.get(EV_SESSION_START), times.get(EV_SESSION_STOP)
    return {
        "software": {"name": "touchrig", "version": version, "python": platform.python_version(),
                     "platform": platform.platform(), "host": socket.gethostname()},
        "session": {"path": str(path), "rig": rig.get("name", ""),
                    "rig_description": rig.get("description", ""),
                    "recorded_with": f"touchrig {md['version']}" if md.get("version") else "",
                    "host": md.get("host", ""), "started_utc": md.get("started_utc", ""),
                    "time_base": md.get("time_base", ""), "start_ns": start, "end_ns": end,
                    "duration_s": (end - start) / 1e9 if start and end else None,
                    "trials": len(trials), "devices": dict(kinds),
                    "finalized": getattr(session, "finalized", None)},
    }
