"""Per-element calibration of the mat: raw counts to pressure, and unused elements.

File format (the Chameleon TVR ``<profile>-cal.txt`` layout observed for a PPS FingerTPS;
assumed, not confirmed, to be what a TactArray profile uses)::

    Calibration
    12264\t0\t12264\t0.935302\t13350\t1.42757\t13617\t...
    2357\t
    65535\t

- line 1 is the word ``Calibration``;
- then one line per element, tab-separated (trailing tabs allowed): a raw count, then
  ``(calibrated value, raw count)`` pairs, the points of that element's curve;
- a line with a single value is an *uncalibrated* element (its value is a raw reference
  count); ``65535`` alone is an *unused* element.

Pressure is the piecewise-linear curve through the points, extended linearly beyond the
first and last point. Uncalibrated and unused elements have no pressure (NaN) and take no
part in contact area, force or centre of pressure; their raw counts are still recorded.

The order of the lines (``row-major``: row 0 column 0, row 0 column 1, ...), the unit of the
calibrated values (``psi`` by default) and the mat's rows x columns are settings, because no
TactArray file has been seen.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from devices.errors import SettingsError

log = logging.getLogger(__name__)

__all__ = [
    "KPA_PER_UNIT",
    "PSI_KPA",
    "UNUSED",
    "Calibration",
    "CalibrationFileError",
    "format_calibration",
    "load_calibration",
    "parse_calibration",
]

#: kPa per psi.
PSI_KPA = 6.894757293168361
#: kPa per unit of every pressure unit a bridge or a file may use.
KPA_PER_UNIT: dict[str, float] = {"kPa": 1.0, "psi": PSI_KPA, "mmHg": 0.1333223684,
                                  "N/cm2": 10.0}
#: Raw value marking an unused element.
UNUSED = 65535

PressureUnit = Literal["kPa", "psi", "mmHg", "N/cm2"]
ElementOrder = Literal["row-major", "column-major"]


class CalibrationFileError(SettingsError):
    """A calibration file that cannot be used: it names the file, the line and the fix."""


@dataclass(frozen=True)
class Calibration:
    """Raw counts to pressure for every element of one mat.

    Attributes
    ----------
    rows, cols
        Shape of the mat.
    status
        (rows, cols) ``0`` calibrated, ``1`` uncalibrated, ``2`` unused.
    source
        The file it came from, or ``linear`` for a uniform gain.
    text
        The file's bytes (attached to the session), empty for a linear calibration.
    """

    rows: int
    cols: int
    status: np.ndarray
    source: str
    text: bytes = b""
    _raw: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))
    _kpa: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))
    _npts: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, int))

    @staticmethod
    def linear(rows: int, cols: int, kpa_per_count: float, zero_counts: float = 0.0) \
            -> Calibration:
        """A uniform calibration: ``pressure_kpa = (raw - zero_counts) * kpa_per_count``."""
        n = rows * cols
        raw = np.tile([zero_counts, zero_counts + 1000.0], (n, 1))
        kpa = np.tile([0.0, 1000.0 * kpa_per_count], (n, 1))
        return Calibration(rows, cols, np.zeros((rows, cols), np.int8), "linear", b"",
                           raw, kpa, np.full(n, 2))

    @property
    def used(self) -> np.ndarray:
        """(rows, cols) True where the element has a calibration curve."""
        return np.asarray(self.status == 0)

    def counts(self) -> dict[str, int]:
        """How many elements are calibrated, uncalibrated and unused."""
        s = self.status
        return {"calibrated": int((s == 0).sum()), "uncalibrated": int((s == 1).sum()),
                "unused": int((s == 2).sum())}

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """Pressure (kPa) of raw counts.

        Parameters
        ----------
        raw
            (..., rows, cols) raw counts.

        Returns
        -------
        numpy.ndarray
            float64 pressure in kPa of the same shape, NaN where the element is uncalibrated
            or unused.
        """
        r = np.asarray(raw, dtype=np.float64)
        lead = r.shape[:-2]
        flat = r.reshape(-1, self.rows * self.cols)  # (frames, elements)
        pts_raw, pts_kpa, npts = self._raw, self._kpa, self._npts
        k = pts_raw.shape[1]
        if k > 2:
            inner = pts_raw[None, :, 1:k - 1]  # (1, elements, k-2)
            seg = (flat[..., None] >= inner).sum(-1)
            seg = np.minimum(seg, np.maximum(npts - 2, 0)[None, :])
        else:
            seg = np.zeros(flat.shape, dtype=np.intp)
        idx = np.arange(flat.shape[1])[None, :]
        x0, x1 = pts_raw[idx, seg], pts_raw[idx, seg + 1]
        y0, y1 = pts_kpa[idx, seg], pts_kpa[idx, seg + 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            p = y0 + (flat - x0) * (y1 - y0) / (x1 - x0)
        p[:, ~self.used.reshape(-1)] = np.nan
        out: np.ndarray = p.reshape(*lead, self.rows, self.cols)
        return out


def _order_index(rows: int, cols: int, order: ElementOrder) -> np.ndarray:
    """Flat row-major element index of each line of a file written in ``order``."""
    grid = np.arange(rows * cols).reshape(rows, cols)
    return grid.reshape(-1) if order == "row-major" else grid.T.reshape(-1)


def _element_curve(ln: str, line_no: int, scale: float, source: str,
                   device: str) -> tuple[int, np.ndarray, np.ndarray]:
    """(status, raw counts, kPa) of one element line of a calibration file: status 0 with its
    curve, 1 uncalibrated or 2 unused with an empty one."""
    setting = "settings.calibration"
    cells = [c.strip() for c in ln.replace(",", "\t").split("\t")]
    cells = [c for c in cells if c]
    try:
        nums = [float(c) for c in cells]
    except ValueError:
        raise CalibrationFileError(
            device, f"{source}:{line_no}: not a number in {ln.strip()[:60]!r}",
            setting=setting, fix="Check that the file is a calibration file") from None
    if len(nums) == 1:
        return (2 if nums[0] == UNUSED else 1), np.zeros(0), np.zeros(0)
    if len(nums) % 2 == 0:
        raise CalibrationFileError(
            device, f"{source}:{line_no}: {len(nums)} values; expected a raw count and "
            "then (calibrated value, raw count) pairs", setting=setting,
            fix="Check that the file is complete")
    values = np.array(nums[1::2]) * scale
    raws = np.array(nums[2::2])
    order_ = np.argsort(raws, kind="stable")
    raws, values = raws[order_], values[order_]
    if len(raws) < 2:
        return 1, np.zeros(0), np.zeros(0)
    if np.any(np.diff(raws) <= 0):
        raise CalibrationFileError(
            device, f"{source}:{line_no}: two calibration points with the same raw count",
            setting=setting, fix="Recalibrate the element or mark it unused (65535)")
    return 0, raws, values


def parse_calibration(text: str, *, rows: int, cols: int, units: PressureUnit = "psi",
                      order: ElementOrder = "row-major", source: str = "<text>",
                      device: str = "tactarray") -> Calibration:
    """Parse a calibration file's text.

    Parameters
    ----------
    text
        The file's content.
    rows, cols
        The mat's shape; the file must have exactly ``rows * cols`` element lines.
    units
        Unit of the calibrated values in the file.
    order
        Order of the element lines.
    source
        File name for messages.
    device
        Device name for messages.

    Raises
    ------
    CalibrationFileError
        For a file of another mat (a different element count), a missing header, a
        malformed line or a curve whose raw counts do not increase; the message names the
        file and line.
    """
    setting = "settings.calibration"
    lines = text.splitlines()
    if not lines or lines[0].strip().lower() != "calibration":
        raise CalibrationFileError(
            device, f"{source}: line 1 should be 'Calibration', found "
            f"{(lines[0][:40] if lines else '')!r}", setting=setting,
            fix="Give the Chameleon TVR '<profile>-cal.txt' file of this mat")
    body = [ln for ln in lines[1:] if ln.strip()]
    n = rows * cols
    if len(body) != n:
        raise CalibrationFileError(
            device, f"{source} has {len(body)} element lines, this mat has {rows} x {cols} = "
            f"{n} elements: it is the calibration of another mat or profile", setting=setting,
            fix="Give the calibration file of this mat, or set settings.rows and "
            "settings.cols to the mat's layout")
    scale = KPA_PER_UNIT[units]
    status = np.zeros(n, np.int8)
    curves: list[tuple[np.ndarray, np.ndarray]] = []
    for line_no, ln in enumerate(lines[1:], start=2):
        if not ln.strip():
            continue
        status[len(curves)], raws, values = _element_curve(ln, line_no, scale, source, device)
        curves.append((raws, values))
    k = max([len(c[0]) for c in curves] + [2])
    pts_raw = np.full((n, k), np.inf)
    pts_kpa = np.zeros((n, k))
    npts = np.zeros(n, int)
    pts_raw[:, 0], pts_raw[:, 1] = 0.0, 1.0  # placeholders for elements without a curve
    for e, (raws, values) in enumerate(curves):
        if len(raws):
            pts_raw[e, :len(raws)] = raws
            pts_kpa[e, :len(raws)] = values
            npts[e] = len(raws)
        else:
            npts[e] = 2
    # lines are in file order; reorder to row-major elements
    where = _order_index(rows, cols, order)
    inv = np.empty(n, int)
    inv[where] = np.arange(n)
    cal = Calibration(rows, cols, status[inv].reshape(rows, cols), source, text.encode(),
                      pts_raw[inv], pts_kpa[inv], npts[inv])
    c = cal.counts()
    log.info("%s: calibration %s: %d calibrated, %d uncalibrated, %d unused elements",
             device, source, c["calibrated"], c["uncalibrated"], c["unused"])
    return cal


def load_calibration(path: str | Path, *, rows: int, cols: int, units: PressureUnit = "psi",
                     order: ElementOrder = "row-major", device: str = "tactarray") \
        -> Calibration:
    """Read and parse a calibration file (see :func:`parse_calibration`).

    Raises
    ------
    CalibrationFileError
        When the file cannot be read or parsed.
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise CalibrationFileError(
            device, f"cannot read calibration file {p}: {err.strerror or err}",
            setting="settings.calibration",
            fix="Give the path of the mat's '<profile>-cal.txt' (relative to the working "
            "directory)") from err
    return parse_calibration(text, rows=rows, cols=cols, units=units, order=order,
                             source=str(p), device=device)


def format_calibration(reference_counts: np.ndarray, points: list[list[tuple[float, float]]]
                       | None, *, status: np.ndarray | None = None,
                       order: ElementOrder = "row-major") -> str:
    """Write a calibration file's text (what the emulator ships with its mat).

    Parameters
    ----------
    reference_counts
        (rows, cols) raw reference count of each element.
    points
        Per element in row-major order, its ``(calibrated value, raw count)`` points; None
        or an empty list for an uncalibrated element.
    status
        (rows, cols) ``2`` marks unused elements (written as 65535).
    order
        Order of the element lines.
    """
    ref = np.asarray(reference_counts)
    rows, cols = ref.shape
    st = np.zeros((rows, cols), int) if status is None else np.asarray(status)
    out = ["Calibration"]
    for e in _order_index(rows, cols, order):
        r, c = divmod(int(e), cols)
        if st[r, c] == 2:
            out.append(f"{UNUSED}\t")
            continue
        cells = [f"{round(float(ref[r, c]))}"]
        for value, raw in (points[e] if points else None) or []:
            cells += [f"{value:.6g}", f"{round(raw)}"]
        out.append("\t".join(cells) + "\t")
    return "\n".join(out) + "\n"
