"""Import a Chameleon TVR CSV export of a TactArray into a session, aligned to its time base.

A mat recorded with the vendor's software was recorded on another computer's clock. The
import reads the export (:class:`~devices.tactarray.protocol.CsvLayout`: header lines, time
column and units, element column order, rows x columns, value units), calibrates it as the
live driver would (:mod:`devices.tactarray.calibration`, :mod:`devices.tactarray.geometry`),
aligns its time to the session and writes a *new* session file: every record of the original
plus ``/<device>/pressure`` (``foxglove.Grid``) and ``/<device>/summary``, a metadata record
``import/<device>`` saying how it was aligned and what was wrong with the export, and the
geometry (and calibration) as attachments. The original file is only read.

Alignment (``align``):

- a number: the session time (s since the session started) at which the CSV's clock reads
  zero, i.e. ``t_session = t_csv + offset_s``;
- ``"auto"``: the offset that maximises the cross-correlation of the mat's contact area (or
  total force, ``quantity``) with a stream of the session (``reference``, e.g.
  ``/truth/contact:area_mm2`` or a camera's contact area), both resampled on a common grid
  and normalised, refined to a fraction of a grid step; with ``fit_drift`` the offset is also
  measured in windows along the recording and a clock rate error (ppm) is fitted when the
  windows agree. Dynamic time warping then checks the residual: the warping path between the
  aligned signals gives, at every active instant, how far the best match still is (median
  and 95th percentile, in s and in mat frames). The cross-correlation, the drift fit and
  DTW are :mod:`processing.align` and :mod:`processing.clockfit` (DTW: dtaidistance's C).

Defects of the export (missing cells, short or long lines, unreadable times, times that do not
increase, gaps in the frame index) are counted and reported, never silently dropped; an
export whose lines have another number of element columns than the layout is an error.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import logging
from collections import Counter
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from devices.errors import TouchrigError
from devices.schemas import grid
from devices.tactarray.calibration import KPA_PER_UNIT, PSI_KPA, Calibration, load_calibration
from devices.tactarray.device import GRID_FIELDS, SUMMARY_SCHEMA, SUMMARY_UNITS, TactArraySettings
from devices.tactarray.geometry import mat_geometry, summarise_many, summary_row
from devices.tactarray.protocol import CsvLayout

log = logging.getLogger(__name__)

__all__ = ["Alignment", "CsvFrames", "CsvImportError", "ImportReport", "align_signals",
           "dtw_residual", "import_csv", "read_csv"]

_MAX_EXAMPLES = 20


class CsvImportError(TouchrigError, ValueError):
    """An import that cannot be done: names the file, the setting and the fix."""

    def __init__(self, file: str | Path, problem: str, *, setting: str | None = None,
                 fix: str | None = None) -> None:
        msg = f"{file}: {problem}"
        if setting:
            msg += f" (setting: {setting})"
        if fix:
            msg += f". {fix}"
        super().__init__(msg)
        self.file, self.problem, self.setting, self.fix = str(file), problem, setting, fix


# -- reading the export -----------------------------------------------------------------------

@dataclass
class CsvFrames:
    """The frames of an export.

    Attributes
    ----------
    time_s
        (n,) frame times on the export's clock, s, increasing.
    index
        (n,) frame index (the index column, or the line's position among data lines).
    values
        (n, rows, cols) element values in the layout's units, NaN where a cell was missing.
    lines
        Data lines read.
    defects
        Counts by kind.
    examples
        A few defects with their line numbers.
    """

    time_s: np.ndarray
    index: np.ndarray
    values: np.ndarray
    lines: int
    defects: Counter[str] = field(default_factory=Counter)
    examples: list[str] = field(default_factory=list)

    def note(self, kind: str, n: int, example: str) -> None:
        self.defects[kind] += n
        if len(self.examples) < _MAX_EXAMPLES:
            self.examples.append(example)


def read_csv(path: str | Path, layout: CsvLayout | None = None) -> CsvFrames:
    """Read a Chameleon TVR CSV export.

    Parameters
    ----------
    path
        The export.
    layout
        Its layout (defaults: :class:`CsvLayout`).

    Raises
    ------
    CsvImportError
        When the file cannot be read, has no data, or its lines have another number of
        element columns than the layout's rows x columns.
    """
    lay = layout or CsvLayout()
    path = Path(path)
    try:
        with open(path, encoding="utf-8-sig", errors="replace", newline="") as f:
            all_lines = list(csv.reader(f, delimiter=lay.delimiter))
    except OSError as err:
        raise CsvImportError(path, f"cannot read the export: {err.strerror or err}",
                           fix="Check the path of the CSV file") from err
    data = all_lines[lay.header_rows:]
    first = lay.first_element_column
    n_el = lay.elements
    numbered = [(lay.header_rows + 1 + i, cells) for i, cells in enumerate(data)
                if any(c.strip() for c in cells)]
    if not numbered:
        raise CsvImportError(path, f"no data lines after {lay.header_rows} header line(s)",
                           setting="layout.header_rows",
                           fix="Check layout.header_rows and that the export is not empty")
    for _, cells in numbered:  # a trailing separator leaves one empty cell
        if len(cells) > first + n_el and not cells[-1].strip():
            cells.pop()
    counts = Counter(len(cells) - first for _, cells in numbered)
    typical, _ = counts.most_common(1)[0]
    if typical != n_el:
        raise CsvImportError(
            path, f"its lines have {typical} element columns (from column "
            f"{first}), the layout expects {lay.rows} x {lay.cols} = {n_el}: the export is "
            "of another mat or another layout", setting="layout.rows, layout.cols",
            fix="Set layout.rows, layout.cols and layout.first_element_column to the export's "
            "layout")
    out = CsvFrames(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, lay.rows, lay.cols)),
                    len(numbered))
    times: list[float] = []
    index: list[int] = []
    rows: list[np.ndarray] = []
    unit_s = lay.seconds_per_time_unit
    last_t = -np.inf
    seen_index: list[int] = []
    for k, (line_no, cells) in enumerate(numbered):
        where = f"{path.name}:{line_no}"
        if lay.index_column is not None:
            with contextlib.suppress(ValueError, IndexError):
                seen_index.append(int(float(cells[lay.index_column])))
        if lay.time_column is None:
            t = k / lay.rate_hz
        else:
            try:
                t = float(cells[lay.time_column]) * unit_s
            except (ValueError, IndexError):
                out.note("bad_time_lines", 1, f"{where}: no readable time; line skipped")
                continue
        if not t > last_t:
            out.note("time_not_increasing", 1, f"{where}: time {t:.6f} s does not increase "
                     f"past {last_t:.6f} s; line skipped")
            continue
        idx = k
        if lay.index_column is not None:
            try:
                idx = int(float(cells[lay.index_column]))
            except (ValueError, IndexError):
                out.note("bad_index", 1, f"{where}: no readable frame index")
        cell_values = cells[first:first + n_el]
        if len(cells) - first > n_el:
            out.note("long_lines", 1, f"{where}: {len(cells) - first - n_el} extra cells "
                     "ignored")
        try:
            vals = np.array(cell_values, dtype=np.float64)
            if len(vals) != n_el:
                raise ValueError
        except ValueError:
            vals = np.full(n_el, np.nan)
            missing = bad = 0
            for i, cell in enumerate(cell_values):
                if not cell.strip():
                    missing += 1
                    continue
                try:
                    vals[i] = float(cell)
                except ValueError:
                    bad += 1
            short = n_el - len(cell_values)
            if short:
                out.note("short_lines", 1, f"{where}: {short} cells missing at the end")
            if missing + short:
                out.note("missing_cells", missing + short,
                         f"{where}: {missing + short} element cells missing")
            if bad:
                out.note("bad_cells", bad, f"{where}: {bad} cells are not numbers")
        times.append(t)
        index.append(idx)
        rows.append(vals)
        last_t = t
    if not rows:
        raise CsvImportError(path, "no line has a readable time", setting="layout.time_column",
                           fix="Check layout.time_column and layout.time_units")
    out.time_s = np.array(times)
    out.index = np.array(index, dtype=np.int64)
    out.values = lay.to_grid(np.array(rows))
    gaps = np.diff(np.unique(seen_index))
    if np.any(gaps > 1):
        out.note("index_gaps", int((gaps[gaps > 1] - 1).sum()),
                 f"{path.name}: the frame index skips {int((gaps > 1).sum())} time(s): "
                 "frames missing from the export")
    return out


# -- alignment ----------------------------------------------------------------------------------

@dataclass
class Alignment:
    """How an export was put on session time: ``t_session = t_csv + offset_s + skew * (t_csv
    - ref_csv_s)``, session time in s since the session started."""

    method: str
    offset_s: float
    skew_ppm: float = 0.0
    ref_csv_s: float = 0.0
    reference: str = ""
    quantity: str = ""
    correlation: float | None = None
    grid_hz: float | None = None
    windows: list[dict[str, float]] = field(default_factory=list)
    dtw: dict[str, Any] = field(default_factory=dict)

    def to_session_s(self, t_csv_s: np.ndarray) -> np.ndarray:
        """Session time (s since start) of export times (s)."""
        t = np.asarray(t_csv_s, dtype=np.float64)
        return np.asarray(t + self.offset_s + self.skew_ppm * 1e-6 * (t - self.ref_csv_s))


def _uniform(t: np.ndarray, v: np.ndarray, dt: float) -> tuple[float, np.ndarray]:
    grid_t = np.arange(t[0], t[-1], dt)
    return float(t[0]), np.interp(grid_t, t, v)


def _zscore(v: np.ndarray) -> np.ndarray:
    s = v.std()
    return (v - v.mean()) / s if s > 0 else v * 0.0


def _runner_up(a: np.ndarray, b: np.ndarray, lags: np.ndarray, best: float,
               exclude: int) -> tuple[float, float]:
    """The best lag at least ``exclude`` samples from ``best``, and its Pearson correlation
    (an alignment is ambiguous when another offset agrees nearly as well)."""
    from processing.align import pearson_at, xcorr_lag

    far = lags[np.abs(lags - best) > exclude]
    if not len(far):
        return 0.0, 0.0
    lag, _ = xcorr_lag(b, a, far)
    return lag, pearson_at(b, a, round(lag))


def align_signals(t_mat_s: np.ndarray, mat: np.ndarray, t_ref_s: np.ndarray, ref: np.ndarray,
                  *, grid_hz: float = 100.0, max_lag_s: float | None = None,
                  min_overlap: float = 0.5, fit_drift: bool = True, window_s: float = 30.0,
                  min_correlation: float = 0.5) -> tuple[float, float, float, float,
                                                         list[dict[str, float]]]:
    """Offset (s) that maps mat times onto reference times, by cross-correlation.

    Parameters
    ----------
    t_mat_s, mat
        Mat signal on its own clock (s).
    t_ref_s, ref
        Reference signal on session time (s).
    grid_hz
        Resampling rate of both signals, Hz.
    max_lag_s
        Largest difference between the start of the two recordings, s (None: any with
        enough overlap).
    min_overlap
        Smallest overlap accepted, as a fraction of the shorter signal.
    fit_drift
        Also fit a clock rate error from windows along the recording.
    window_s
        Length of those windows, s.
    min_correlation
        Windows with a weaker peak are not used for the drift.

    Returns
    -------
    tuple
        (offset_s, skew_ppm, ref_mat_s, correlation, windows): ``t_ref = t_mat + offset_s +
        skew_ppm * 1e-6 * (t_mat - ref_mat_s)``; ``windows[0]`` is the best offset more than
        a second away from the chosen one (``runner_up_offset_s``, ``runner_up_correlation``),
        the others the windows of the drift fit (``t_mat_s``, ``offset_s``, ``correlation``).
    """
    from processing.align import xcorr_lag
    from processing.clockfit import fit_drift as fit_offset_drift

    dt = 1.0 / grid_hz
    m0, mu = _uniform(t_mat_s, mat, dt)
    r0, ru = _uniform(t_ref_s, ref, dt)
    a, b = _zscore(ru), _zscore(mu)
    need = int(min_overlap * min(len(a), len(b)))
    lags = np.arange(-(len(b) - 1 - need), len(a) - need)
    if max_lag_s is not None:  # lag * dt: how much later the mat started than the reference
        lags = lags[np.abs(lags) * dt <= max_lag_s]
    lag, corr = xcorr_lag(b, a, lags)  # a[j] ~ b[j - lag]
    lag2, corr2 = _runner_up(a, b, lags, lag, int(grid_hz))
    offset = r0 - m0 + lag * dt
    windows: list[dict[str, float]] = [{"runner_up_offset_s": float(r0 - m0 + lag2 * dt),
                                        "runner_up_correlation": float(corr2)}]
    skew_ppm, ref_mat = 0.0, float(t_mat_s[0] + t_mat_s[-1]) / 2
    span = t_mat_s[-1] - t_mat_s[0]
    if fit_drift and span >= 3 * window_s:
        n_win = int(span // window_s)
        search = max(2, int(0.5 * grid_hz))
        for w in range(n_win):
            lo = int(w * window_s * grid_hz)
            hi = int((w + 1) * window_s * grid_hz)
            seg = mu[lo:hi]
            if seg.std() == 0:
                continue
            # the reference around where this window lands with the global offset
            start = (m0 + lo * dt + offset - r0) / dt
            j0 = int(np.floor(start)) - search
            j1 = j0 + len(seg) + 2 * search
            if j0 < 0 or j1 > len(ru):
                continue
            ref_seg = ru[j0:j1]
            if ref_seg.std() == 0:
                continue
            lw, cw = xcorr_lag(_zscore(seg), _zscore(ref_seg), np.arange(0, 2 * search + 1))
            if cw < min_correlation:
                continue
            local = r0 + (j0 + lw) * dt - (m0 + lo * dt)
            windows.append({"t_mat_s": float(m0 + (lo + hi) / 2 * dt),
                            "offset_s": float(local), "correlation": float(cw)})
        fit = windows[1:]
        if len(fit) >= 3:
            tw = np.array([w_["t_mat_s"] for w_ in fit])
            ow = np.array([w_["offset_s"] for w_ in fit])
            ww = np.array([w_["correlation"] for w_ in fit])
            offset, skew_ppm, ref_mat = fit_offset_drift(tw, ow, ww)
    return float(offset), skew_ppm, ref_mat, corr, windows


def dtw_residual(mat: np.ndarray, ref: np.ndarray, rate_hz: float, *, window_s: float = 0.5,
                 backend: Literal["auto", "dtaidistance", "numpy"] = "auto") -> dict[str, Any]:
    """Residual misalignment of two signals sampled on the same grid, by DTW.

    Parameters
    ----------
    mat, ref
        Signals on the same session-time grid at ``rate_hz``, already aligned.
    rate_hz
        Their sampling rate, Hz.
    window_s
        Sakoe-Chiba band: the largest residual considered, s.
    backend
        ``dtaidistance`` or ``auto``: :func:`processing.align.dtw` (dtaidistance's C
        implementation); ``numpy`` is refused (the banded numpy copy was removed).

    Returns
    -------
    dict
        ``backend``; ``residual_median_s`` (signed: reference time minus mat time of the
        samples DTW matches, over the samples where either signal moves), the 95th percentile
        of its absolute value ``residual_p95_abs_s``, both also in frames of ``rate_hz``;
        ``samples`` used and ``window_s``.
    """
    from processing.align import dtw

    if backend == "numpy":
        raise ValueError("the numpy DTW is gone: processing.align.dtw runs dtaidistance's C "
                         "implementation (backend='dtaidistance' or 'auto')")
    a, b = _zscore(np.asarray(mat, float)), _zscore(np.asarray(ref, float))
    window = max(1, int(np.ceil(window_s * rate_hz)))
    used = "dtaidistance"
    al = dtw(a, b, window=window)
    lag = np.full(len(a), np.nan)
    off = al.offsets()
    lag[: off.size] = off
    # where either signal moves: on flat stretches any warping matches equally well
    active = ((np.abs(np.gradient(a)) > 0.05) | (np.abs(np.gradient(b)) > 0.05)) \
        & ~np.isnan(lag)
    res = lag[active] / rate_hz if active.any() else np.zeros(1)
    med = float(np.median(res))
    p95 = float(np.percentile(np.abs(res), 95))
    return {"backend": used, "residual_median_s": med, "residual_p95_abs_s": p95,
            "residual_median_frames": med * rate_hz, "residual_p95_abs_frames": p95 * rate_hz,
            "samples": int(active.sum()), "window_s": window_s}


# -- the session ----------------------------------------------------------------------------

_REFERENCE_FIELDS = {"area": ("area_mm2", "contact_area_mm2"),
                     "force": ("total_force_n", "force_n")}


def _session_index(path: Path) -> tuple[int, dict[str, list[str]], set[str]]:
    """Session start (ns), JSON fields of each JSON topic (first message), all topics."""
    from mcap.records import Channel, Message

    from processing.load import iter_records

    start: int | None = None
    first_log: int | None = None
    channels: dict[int, Channel] = {}
    fields: dict[str, list[str]] = {}
    for r in iter_records(path):
        if isinstance(r, Channel):
            channels.setdefault(r.id, r)
        elif isinstance(r, Message):
            ch = channels.get(r.channel_id)
            first_log = r.log_time if first_log is None else min(first_log, r.log_time)
            if ch is None:
                continue
            if ch.topic == "/session/events" and start is None and b"session_start" in r.data:
                start = r.log_time
            if ch.message_encoding == "json" and ch.topic not in fields:
                try:
                    doc = json.loads(r.data)
                except ValueError:
                    continue
                fields[ch.topic] = [k for k, v in doc.items() if isinstance(v, int | float)
                                    and not isinstance(v, bool)]
    if first_log is None:
        raise CsvImportError(path, "the session has no messages",
                           fix="Give the session file the export belongs to")
    topics = {c.topic for c in channels.values()}
    return (start if start is not None else first_log), fields, topics


def _reference_series(path: Path, topic: str, key: str, start_ns: int) \
        -> tuple[np.ndarray, np.ndarray]:
    from processing.load import read_messages

    t, v = [], []
    for m in read_messages(path, [topic]):
        value = m.message.get(key) if isinstance(m.message, dict) else None
        if isinstance(value, int | float):
            ts = m.message.get("timestamp")
            ns = ts["sec"] * 1_000_000_000 + ts["nsec"] if isinstance(ts, dict) \
                else m.log_time_ns
            t.append((ns - start_ns) / 1e9)
            v.append(float(value))
    order = np.argsort(t, kind="stable")
    return np.array(t)[order], np.array(v)[order]


def _choose_reference(path: Path, reference: str | None, quantity: str,
                      fields: dict[str, list[str]], device: str) -> tuple[str, str]:
    if reference:
        topic, sep, key = reference.partition(":")
        if not sep or not key:
            raise CsvImportError(path, f"reference {reference!r}: use TOPIC:FIELD, e.g. "
                               "/truth/contact:area_mm2", setting="reference")
        if topic not in fields or key not in fields[topic]:
            have = ", ".join(f"{t}:{k}" for t, ks in sorted(fields.items()) for k in ks
                             if any(w in k for w in ("area", "force")))
            raise CsvImportError(path, f"the session has no numeric field {key!r} on "
                               f"{topic}", setting="reference",
                               fix=f"Candidates: {have or 'none'}")
        return topic, key
    wanted = _REFERENCE_FIELDS[quantity]
    found = [(t, k) for t, ks in sorted(fields.items()) for k in ks if k in wanted
             and not t.startswith(f"/{device}/")]
    if len(found) != 1:
        raise CsvImportError(
            path, f"{'no' if not found else 'several'} session stream(s) with a {quantity} "
            f"field to align to{': ' + ', '.join(f'{t}:{k}' for t, k in found) if found else ''}",
            setting="reference", fix="Give reference=TOPIC:FIELD (e.g. /truth/contact:area_mm2) "
            "or a known offset with align=SECONDS")
    return found[0]


# -- the import ---------------------------------------------------------------------------------

@dataclass
class ImportReport:
    """What :func:`import_csv` did (also written as the metadata record ``import/<device>``)."""

    csv_path: str
    session_path: str
    out_path: str
    device: str
    lines: int
    frames: int
    csv_sha256: str
    value_units: str
    calibration: str
    defects: dict[str, int]
    examples: list[str]
    alignment: Alignment

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def import_csv(
    csv_path: str | Path,
    session_path: str | Path,
    out_path: str | Path,
    layout: CsvLayout | Mapping[str, Any] | None = None,
    *,
    align: float | Literal["auto"] = "auto",
    device: str = "mat",
    settings: Mapping[str, Any] | None = None,
    reference: str | None = None,
    quantity: Literal["area", "force"] = "area",
    max_lag_s: float | None = None,
    fit_drift: bool = True,
    drift_window_s: float = 30.0,
    grid_hz: float = 100.0,
    dtw_backend: Literal["auto", "dtaidistance", "numpy"] = "auto",
) -> ImportReport:
    """Import a Chameleon TVR CSV export into a copy of a session, aligned.

    Parameters
    ----------
    csv_path
        The export.
    session_path
        The session it belongs to (only read).
    out_path
        The new session file (refused if it exists).
    layout
        The export's layout (:class:`~devices.tactarray.protocol.CsvLayout` or a mapping).
    align
        ``"auto"`` (cross-correlation with ``reference``) or the offset in s: the session time
        (s since the session started) at which the export's clock reads 0.
    device
        Device name of the imported streams: ``/<device>/pressure``, ``/<device>/summary``.
    settings
        ``tactarray`` settings for calibration, geometry and contact threshold (``rows`` and
        ``cols`` come from the layout).
    reference
        ``TOPIC:FIELD`` of the session stream to align to (None: the one stream with an area
        or force field).
    quantity
        What of the mat is compared with it: ``area`` (contact area) or ``force``.
    max_lag_s
        Largest difference between the starts of the two recordings searched, s.
    fit_drift
        Fit a clock rate error too, from windows along the recording (when it spans at least
        three windows).
    drift_window_s
        Length of those windows, s.
    grid_hz
        Resampling rate of the cross-correlation, Hz.
    dtw_backend
        DTW used for the residual check.

    Raises
    ------
    CsvImportError
        Bad export, an export of another mat, nothing to align to, an alignment that found
        no agreement, an existing output file, streams already in the session.
    SettingsError
        Bad settings or calibration file (naming the setting).
    """
    from mcap.writer import CompressionType, Writer

    from processing.load import copy_records

    csv_path, session_path, out_path = Path(csv_path), Path(session_path), Path(out_path)
    lay = layout if isinstance(layout, CsvLayout) else CsvLayout.model_validate(
        dict(layout or {}))
    given = dict(settings or {})
    for key in ("rows", "cols"):
        if key in given and given[key] != getattr(lay, key):
            raise CsvImportError(csv_path, f"settings.{key} = {given[key]} but the layout has "
                               f"{getattr(lay, key)}", setting=f"settings.{key}",
                               fix="Leave rows and cols to the layout")
    given.update(rows=lay.rows, cols=lay.cols, rate_hz=lay.rate_hz)
    from devices.tactarray.device import TactArray

    st: TactArraySettings = TactArray.validate_settings(given, device=device)
    if out_path.exists():
        raise CsvImportError(out_path, "exists; the import writes a new file and overwrites "
                           "nothing", setting="out_path", fix="Choose another output path")
    start_ns, fields, topics = _session_index(session_path)
    for stream in ("pressure", "summary"):
        if f"/{device}/{stream}" in topics:
            raise CsvImportError(session_path, f"already has /{device}/{stream}",
                               setting="device", fix="Import under another device name")

    frames = read_csv(csv_path, lay)
    geometry = mat_geometry(lay.rows, lay.cols, st.geometry, device=device)
    cal: Calibration
    if st.calibration:
        cal = load_calibration(st.calibration, rows=lay.rows, cols=lay.cols,
                               units=st.calibration_units, order=st.calibration_order,
                               device=device)
    else:
        cal = Calibration.linear(lay.rows, lay.cols, st.kpa_per_count, st.zero_counts)
    if lay.value_units == "counts":
        raw = frames.values
        pressure = cal.apply(raw)
    else:
        raw = np.full(frames.values.shape, np.nan)
        pressure = frames.values * KPA_PER_UNIT[lay.value_units]
        pressure[:, cal.status == 2] = np.nan
    summ = summarise_many(pressure, geometry, threshold_kpa=st.contact_threshold_kpa,
                          saturation_kpa=st.range_psi * PSI_KPA)

    # alignment
    if align == "auto":
        topic, key = _choose_reference(session_path, reference, quantity, fields, device)
        t_ref, v_ref = _reference_series(session_path, topic, key, start_ns)
        if len(t_ref) < 10:
            raise CsvImportError(session_path, f"{topic}:{key} has {len(t_ref)} samples; too "
                               "few to align to", setting="reference",
                               fix="Give another reference or align=SECONDS")
        mat_sig = summ["contact_area_mm2"] if quantity == "area" else summ["total_force_n"]
        if np.std(mat_sig) == 0:
            raise CsvImportError(csv_path, f"the mat's {quantity} never changes: nothing to "
                               "align on", setting="align",
                               fix="Give the offset (align=SECONDS), or check the units and "
                               "the contact threshold")
        offset, skew, ref_mat, corr, windows = align_signals(
            frames.time_s, mat_sig, t_ref, v_ref, grid_hz=grid_hz, max_lag_s=max_lag_s,
            fit_drift=fit_drift, window_s=drift_window_s)
        if corr < 0.5:
            raise CsvImportError(
                csv_path, f"the mat's {quantity} and {topic}:{key} agree at best with "
                f"correlation {corr:.2f}; the alignment would be a guess", setting="align",
                fix="Check that the export belongs to this session, choose another reference, "
                "or give the offset (align=SECONDS)")
        runner = windows[0]
        if runner["runner_up_correlation"] > corr - 0.1:
            raise CsvImportError(
                csv_path, f"ambiguous alignment: offsets {offset:.3f} s and "
                f"{runner['runner_up_offset_s']:.3f} s agree with {topic}:{key} about as well "
                f"(correlation {corr:.2f} and {runner['runner_up_correlation']:.2f}); the "
                "export has too few distinct events for this session", setting="align",
                fix="Give the offset (align=SECONDS), or max_lag_s to narrow the search")
        alignment = Alignment("xcorr", offset, skew, ref_mat, f"{topic}:{key}", quantity, corr,
                              grid_hz, windows)
        # the residual, by DTW on the mat's grid over the overlap
        t_sess = alignment.to_session_s(frames.time_s)
        lo, hi = max(t_sess[0], t_ref[0]), min(t_sess[-1], t_ref[-1])
        g = np.arange(lo, hi, 1.0 / lay.rate_hz)
        if len(g) > 10:
            alignment.dtw = dtw_residual(np.interp(g, t_sess, mat_sig),
                                         np.interp(g, t_ref, v_ref), lay.rate_hz,
                                         backend=dtw_backend)
    else:
        alignment = Alignment("offset", float(align))
    t_session = alignment.to_session_s(frames.time_s)
    log_ns = start_ns + np.round(t_session * 1e9).astype(np.int64)
    log.info("%s: %d frames aligned by %s, offset %.4f s, skew %.1f ppm", csv_path.name,
             len(t_session), alignment.method, alignment.offset_s, alignment.skew_ppm)

    report = ImportReport(
        str(csv_path), str(session_path), str(out_path), device, frames.lines,
        len(frames.time_s), hashlib.sha256(csv_path.read_bytes()).hexdigest(),
        lay.value_units, cal.source, dict(frames.defects), list(frames.examples), alignment)

    grid_schema = grid()
    cells = np.stack([pressure, raw], -1).astype(np.float32)
    row_pitch, col_pitch = geometry.pitch_mm
    with open(out_path, "xb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        copy_records(session_path, w, library="touchrig import")
        ids = {}
        for stream, schema, units, frame_id in (
                ("pressure", grid_schema, {"pressure_kpa": "kPa", "raw_counts": "counts"},
                 device), ("summary", SUMMARY_SCHEMA, SUMMARY_UNITS, "arm")):
            sid = w.register_schema(schema.name, schema.encoding, schema.data)
            ids[stream] = w.register_channel(
                f"/{device}/{stream}", schema.message_encoding, sid,
                {"device": device, "plugin": "tactarray", "stream": stream,
                 "nominal_rate_hz": repr(float(lay.rate_hz)), "units": json.dumps(units),
                 "frame_id": frame_id, "imported_from": csv_path.name,
                 "description": f"imported from {csv_path.name}, aligned by "
                 f"{alignment.method}"})
        for i in range(len(log_ns)):
            t = int(log_ns[i])
            pub = max(0, round(float(frames.time_s[i]) * 1e9))
            seq = int(frames.index[i]) & 0xFFFFFFFF
            w.add_message(ids["pressure"], t, grid_schema.encode(
                {"values": cells[i], "cell_size_mm": (col_pitch, row_pitch),
                 "fields": GRID_FIELDS}, t, device), pub, seq)
            row = summary_row(summ, i)
            row["counter"] = int(frames.index[i])
            w.add_message(ids["summary"], t, SUMMARY_SCHEMA.encode(row, t, "arm"), pub, seq)
        t0 = int(log_ns[0])
        w.add_attachment(t0, t0, f"{device}/geometry.json", "application/json",
                         json.dumps(geometry.describe()).encode())
        if cal.text:
            w.add_attachment(t0, t0, f"{device}/calibration.txt", "text/plain", cal.text)
        w.add_metadata(f"import/{device}", {"report": json.dumps(report.as_dict(),
                                                                  default=_jsonable)})
        w.finish()  # type: ignore[no-untyped-call]
    return report


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(type(obj).__name__)
