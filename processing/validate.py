"""Cross-device validation: the comparisons a rig declares in its ``validation`` section.

Each entry ``{name, reference, measured, quantity, tolerance}`` compares what two devices of
the session measured of one contact attribute, per trial, gesture and level (from
``/session/events``), the way the paper's section 4 did:

velocity (mm/s; paper 4.1.3)
    The absolute velocity and the absolute value of its vertical, longitudinal and lateral
    components. The EM tracker's positions are put in the arm frame with the tracker's
    ``transform`` stream (transmitter to arm), differentiated (Savitzky-Golay, window
    ``smooth_s``), then resampled onto the slower device's frames (the camera's);
area (mm^2; 4.2.3)
    The pressure mat's contact area against the camera's (or the truth's);
depth (mm; 4.3.3)
    The laser's displacement from its zero-contact reference (the laser distance at the first
    contact onset of each trial: the paper's "zero contact" touch before each gesture) against
    the camera's indentation depth; tap trials are matched by dynamic time warping
    (``processing.align.dtw``) before the errors are taken. With the mat on one side, its
    total force (N) against the other's depth, as a correlation only (paper Figure 8F-G).

Samples are compared during contact only. The contact flag comes from the comparison's
device that measures contact (the camera's attributes, else the truth, else the mat), or,
when neither does, from another device of the session (in the same order).

In a simulated session (a ``truth`` device), every instrument and the camera is also compared
with the truth (``declared: False`` in the results), so the report says how far each device
is from the truth, not only from each other.

Nothing is invented: a missing device, devices that do not overlap in time, a trial without
contact give a result whose ``status`` says so and whose numbers are ``None``.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

__all__ = [
    "ATTRIBUTES",
    "UNITS",
    "AttributeResult",
    "ComparisonSpec",
    "Measurement",
    "Trial",
    "compare",
    "correct_camera_latency",
    "specs_from_rig",
    "validate",
]

FloatArray = NDArray[np.float64]

#: Attributes compared per quantity, with their titles.
ATTRIBUTES: dict[str, tuple[tuple[str, str], ...]] = {
    "velocity": (("velocity_abs_mm_s", "absolute velocity"),
                 ("velocity_vertical_mm_s", "vertical velocity"),
                 ("velocity_longitudinal_mm_s", "longitudinal velocity"),
                 ("velocity_lateral_mm_s", "lateral velocity")),
    "area": (("area_mm2", "contact area"),),
    "depth": (("depth_mm", "indentation depth"),),
    "force": (("force_n", "total force"),),
}
#: Unit of each quantity (the tolerance is in it).
UNITS = {"velocity": "mm/s", "area": "mm^2", "depth": "mm", "force": "N"}

CAMERA_PLUGINS = frozenset({"azure-kinect", "oak", "kinect-recording"})
KIND_OF_PLUGIN = {"trakstar": "em", "tactarray": "mat", "ild1402": "laser", "truth": "truth"}
#: What each kind of device measures.
MEASURES = {"em": {"velocity"}, "mat": {"area", "force"}, "laser": {"depth"},
            "truth": {"velocity", "area", "depth"}, "camera": {"velocity", "area", "depth"}}
#: Which kind's contact flag is used, best first.
CONTACT_PRIORITY = ("camera", "truth", "mat")


@dataclass(frozen=True)
class Trial:
    """One trial of ``/session/events``, on session time (ns)."""

    trial: int
    gesture: str
    level: str
    label: str
    start_ns: int
    stop_ns: int


@dataclass
class Measurement:
    """What one device measured, on its own timestamps (session time, ns).

    ``values`` maps attribute names (:data:`ATTRIBUTES`) to arrays (NaN where the device had
    no valid value); ``contact`` is the device's own contact flag where it has one;
    ``onsets_ns`` are touch onsets it knows more finely than its frames (the truth's).
    """

    device: str
    kind: str
    t_ns: NDArray[np.int64]
    values: dict[str, FloatArray]
    contact: NDArray[np.bool_] | None = None
    onsets_ns: NDArray[np.int64] | None = None
    rate_hz: float = 0.0
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ComparisonSpec:
    """One comparison: ``measured`` scored against ``reference``."""

    name: str
    reference: str
    measured: str
    quantity: str
    tolerance: float | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    declared: bool = True


@dataclass
class AttributeResult:
    """The comparison of one attribute; every number is None where it cannot be computed."""

    spec: ComparisonSpec
    attribute: str
    title: str
    units: str
    mode: str = "agreement"  # or "correlation" (different units: force against depth)
    status: str = "ok"
    problem: str = ""
    overall: dict[str, Any] = field(default_factory=dict)
    per_group: list[dict[str, Any]] = field(default_factory=list)
    per_trial: list[dict[str, Any]] = field(default_factory=list)
    tests: list[dict[str, Any]] = field(default_factory=list)
    within_tolerance: bool | None = None
    #: Matched samples: reference time, measured time (ns), trial index, both values.
    t_ref_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    t_meas_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    trial: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    reference: FloatArray = field(default_factory=lambda: np.zeros(0))
    measured: FloatArray = field(default_factory=lambda: np.zeros(0))
    #: Whole trials on the common grid (for the time-series figure): trial -> (t, ref, meas).
    traces: dict[int, tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]] = \
        field(default_factory=dict)
    reference_units: str = ""
    measured_units: str = ""

    @property
    def id(self) -> str:
        """A stable identifier (HTML ids, CSV names): ``<name>-<attribute>``."""
        return f"{self.spec.name}-{self.attribute}".replace("_", "-").lower()


# -- comparisons of a rig ---------------------------------------------------------------------


def specs_from_rig(validation: Iterable[Mapping[str, Any]], kinds: Mapping[str, str]) \
        -> list[ComparisonSpec]:
    """The declared comparisons, plus each device against the truth in a simulated session.

    A device's comparison with the truth takes the tolerance of the first declared comparison
    that measures the same device and quantity with one (the camera's velocity against the EM
    tracker's 20 mm/s holds for the camera against the truth too); without one it has none.

    Parameters
    ----------
    validation
        The rig's ``validation`` entries (dicts as in the resolved rig).
    kinds
        Device name -> kind (``em``, ``mat``, ``laser``, ``camera``, ``truth``, or other).
    """
    specs: list[ComparisonSpec] = []
    for v in validation:
        ref, meas = str(v["reference"]), str(v["measured"])
        quantity = v.get("quantity") or _guess_quantity(kinds.get(ref, ""), kinds.get(meas, ""))
        specs.append(ComparisonSpec(str(v["name"]), ref, meas, str(quantity),
                                    v.get("tolerance"), dict(v.get("options") or {})))
    truths = [d for d, k in kinds.items() if k == "truth"]
    if truths:
        truth = truths[0]
        have = {(s.reference, s.measured, s.quantity) for s in specs}
        have |= {(s.measured, s.reference, s.quantity) for s in specs}
        for dev, kind in kinds.items():
            if kind in {"truth", ""} or kind not in MEASURES:
                continue
            for q in sorted(MEASURES[kind] & MEASURES["truth"]):
                if (truth, dev, q) not in have:
                    tol = next((s.tolerance for s in specs if s.declared and s.measured == dev
                                and s.quantity == q and s.tolerance is not None), None)
                    specs.append(ComparisonSpec(f"{dev}-{q}-truth", truth, dev, q, tol,
                                                declared=False))
    return specs


def _guess_quantity(ref_kind: str, meas_kind: str) -> str:
    common = MEASURES.get(ref_kind, set()) & MEASURES.get(meas_kind, set())
    for q in ("velocity", "area", "depth"):
        if q in common:
            return q
    if "mat" in (ref_kind, meas_kind) and "depth" in MEASURES.get(
            meas_kind if ref_kind == "mat" else ref_kind, set()):
        return "depth"
    return "unknown"


# -- statistics (processing.metrics) ----------------------------------------------------------


def _stats(reference: FloatArray, measured: FloatArray, mode: str) -> dict[str, Any]:
    from processing.metrics import agreement

    a = agreement(reference, measured)
    out: dict[str, Any] = {"n": int(a.n), "mae": a.mae, "rmse": a.rmse, "bias": a.bias,
           "loa_low": a.loa_low, "loa_high": a.loa_high, "pearson_r": a.pearson_r,
           "spearman_r": a.spearman_r}
    ok = np.isfinite(reference) & np.isfinite(measured)
    out["mean_reference"] = float(np.mean(reference[ok])) if ok.any() else None
    out["mean_measured"] = float(np.mean(measured[ok])) if ok.any() else None
    if mode == "correlation":  # different units: differences mean nothing
        for k in ("mae", "rmse", "bias", "loa_low", "loa_high"):
            out[k] = None
    return {k: _clean(v) for k, v in out.items()}


_STAT_KEYS = ("n", "mae", "rmse", "bias", "loa_low", "loa_high", "pearson_r", "spearman_r",
              "mean_reference", "mean_measured")


def _clean(v: Any) -> Any:
    """NaN and inf become None (JSON has neither; a report never shows a made-up number)."""
    if isinstance(v, float | np.floating):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def stars(p: float | None) -> str:
    """Significance marks as the paper prints them (``****`` p < 0.0001 ... ``ns``)."""
    if p is None or not np.isfinite(p):
        return ""
    for limit, mark in ((1e-4, "****"), (1e-3, "***"), (1e-2, "**"), (0.05, "*")):
        if p < limit:
            return mark
    return "ns"


def _tests(values: FloatArray, groups: Sequence[str]) -> list[dict[str, Any]]:
    """Mann-Whitney U between consecutive groups of the measured values (paper Figs 6-8 D)."""
    from processing.metrics import mann_whitney

    names = list(dict.fromkeys(groups))
    g = np.asarray(groups, dtype=object)
    out = []
    for a, b in itertools.pairwise(names):
        xa, xb = values[g == a], values[g == b]
        xa, xb = xa[np.isfinite(xa)], xb[np.isfinite(xb)]
        if len(xa) < 2 or len(xb) < 2:
            out.append({"a": a, "b": b, "n_a": len(xa), "n_b": len(xb), "u": None, "p": None,
                        "stars": "", "problem": "fewer than 2 samples in a group"})
            continue
        r = mann_whitney(xa, xb)
        out.append({"a": a, "b": b, "n_a": len(xa), "n_b": len(xb), "u": _clean(r.u),
                    "p": _clean(r.p), "stars": stars(r.p)})
    return out


# -- the comparison of two measurements -------------------------------------------------------


@dataclass
class _Grid:
    """Both devices on the slower one's frames, with the contact mask."""

    t_ns: NDArray[np.int64]
    ref: dict[str, FloatArray]
    meas: dict[str, FloatArray]
    contact: NDArray[np.bool_]
    contact_from: str


def _rate(t_ns: NDArray[np.int64]) -> float:
    if len(t_ns) < 2:
        return 0.0
    span = (t_ns[-1] - t_ns[0]) / 1e9
    return (len(t_ns) - 1) / span if span > 0 else 0.0


def _onto(m: Measurement, t_ref_ns: NDArray[np.int64], *, gap_s: float) -> dict[str, FloatArray]:
    from processing.resample import resample

    if len(m.t_ns) < 2:
        return {k: np.full(len(t_ref_ns), np.nan) for k in m.values}
    same = len(m.t_ns) == len(t_ref_ns) and bool(np.all(m.t_ns == t_ref_ns))
    out = {}
    for k, v in m.values.items():
        out[k] = v.astype(float) if same else np.asarray(
            resample(m.t_ns, v, t_ref_ns, kind="linear", antialias=True, max_gap_s=gap_s),
            dtype=float)
    return out


def _contact_onto(m: Measurement, t_ref_ns: NDArray[np.int64], gap_s: float) \
        -> NDArray[np.bool_]:
    from processing.resample import resample

    assert m.contact is not None
    c = resample(m.t_ns, m.contact.astype(float), t_ref_ns, kind="nearest", antialias=False,
                 max_gap_s=gap_s)
    flag: NDArray[np.bool_] = np.nan_to_num(np.asarray(c, dtype=float), nan=0.0) > 0.5
    return flag


def _grid(ref: Measurement, meas: Measurement, extra_contact: Sequence[Measurement],
          gap_s: float) -> _Grid:
    slow, fast = (ref, meas) if _rate(ref.t_ns) <= _rate(meas.t_ns) else (meas, ref)
    lo = max(ref.t_ns[0], meas.t_ns[0])
    hi = min(ref.t_ns[-1], meas.t_ns[-1])
    t = slow.t_ns[(slow.t_ns >= lo) & (slow.t_ns <= hi)]
    vals_slow = _onto(slow, t, gap_s=gap_s)
    vals_fast = _onto(fast, t, gap_s=gap_s)
    r, m = (vals_slow, vals_fast) if slow is ref else (vals_fast, vals_slow)
    contact = np.ones(len(t), dtype=bool)
    source = "none (every sample of the trial)"
    # the comparison's own devices first, then the session's others
    for group in ((ref, meas), tuple(extra_contact)):
        candidates = [x for x in group if x.contact is not None]
        found = [x for kind in CONTACT_PRIORITY for x in candidates if x.kind == kind]
        if found:
            contact = _contact_onto(found[0], t, gap_s)
            source = f"{found[0].device} ({found[0].kind})"
            break
    return _Grid(t, r, m, contact, source)


def _zero_reference(laser: Measurement, trials: Sequence[Trial], onsets_ns: NDArray[np.int64],
                    ) -> tuple[FloatArray, list[str]]:
    """Laser depth (mm): distance minus its value at the first contact onset of each trial,
    floored at 0 (above the zero-contact level the hand is in the air)."""
    dist = laser.values["distance_mm"]
    depth = np.full(len(dist), np.nan)
    notes = []
    for tr in trials:
        inside = (laser.t_ns >= tr.start_ns) & (laser.t_ns <= tr.stop_ns)
        on = onsets_ns[(onsets_ns >= tr.start_ns) & (onsets_ns <= tr.stop_ns)]
        if not len(on):
            notes.append(f"trial {tr.trial}: no contact onset, so no zero-contact reference "
                         "for the laser")
            continue
        near = np.abs(laser.t_ns - on[0]) <= 2_000_000  # +-2 ms of the onset
        ok = near & np.isfinite(dist)
        if not ok.any():
            notes.append(f"trial {tr.trial}: no valid laser value at the contact onset")
            continue
        # above the zero-contact level the hand is in the air: no indentation (0, not < 0)
        depth[inside] = np.maximum(dist[inside] - float(np.median(dist[ok])), 0.0)
    return depth, notes


def _onsets(m: Measurement, grid_contact: NDArray[np.bool_] | None = None,
            t_ns: NDArray[np.int64] | None = None) -> NDArray[np.int64]:
    if m.onsets_ns is not None:
        return m.onsets_ns
    if m.contact is not None:
        c, t = m.contact, m.t_ns
    elif grid_contact is not None and t_ns is not None:
        c, t = grid_contact, t_ns
    else:
        return np.zeros(0, np.int64)
    rise = np.flatnonzero(c[1:] & ~c[:-1]) + 1
    return np.asarray(t[rise], dtype=np.int64)


def compare(spec: ComparisonSpec, measurements: Mapping[str, Measurement],
            trials: Sequence[Trial], missing: Mapping[str, str] | None = None,
            ) -> list[AttributeResult]:
    """Compare ``spec.measured`` with ``spec.reference``, one result per attribute.

    Parameters
    ----------
    spec
        The comparison.
    measurements
        Every device's measurement, by device name (missing ones give a ``missing_device``
        result).
    trials
        The session's trials; samples outside every trial are not compared.
    missing
        Why a device has no measurement (said in the result), by device name.
    """
    q = spec.quantity
    mode = "agreement"
    attrs = ATTRIBUTES.get(q)
    ref, meas = measurements.get(spec.reference), measurements.get(spec.measured)
    correlation = q == "depth" and ((ref is not None and ref.kind == "mat")
                                    or (meas is not None and meas.kind == "mat"))
    if correlation:
        mode = "correlation"
        attrs = (("depth_mm", "total force against indentation depth"),)

    def fail(status: str, problem: str) -> list[AttributeResult]:
        log.warning("comparison %s: %s", spec.name, problem)
        return [AttributeResult(spec, a, t, UNITS.get(q, ""), mode, status, problem)
                for a, t in (attrs or (("unknown", q),))]

    if attrs is None:
        return fail("unknown_quantity", f"quantity '{q}' is not one of "
                    f"{', '.join(ATTRIBUTES)}; set quantity in the rig's validation entry")
    for role, dev, m in (("reference", spec.reference, ref), ("measured", spec.measured, meas)):
        if m is None:
            have = ", ".join(sorted(measurements)) or "none"
            if (missing or {}).get(dev):
                return fail("missing_device", f"no data of the {role} device '{dev}': "
                            f"{(missing or {})[dev]}")
            return fail("missing_device", f"the session has no data of the {role} device "
                        f"'{dev}' (devices with data: {have})")
        if len(m.t_ns) == 0:
            return fail("missing_device", f"the {role} device '{dev}' recorded no samples")
    assert ref is not None and meas is not None
    if correlation:
        mat, other = (ref, meas) if ref.kind == "mat" else (meas, ref)
        if "depth_mm" not in other.values:
            return fail("not_measured", f"'{other.device}' ({other.kind}) gives no "
                        "indentation depth to correlate with the mat's force")
        ref = Measurement(mat.device, mat.kind, mat.t_ns, {"depth_mm": mat.values["force_n"]},
                          mat.contact)
        meas = Measurement(other.device, other.kind, other.t_ns,
                           {"depth_mm": other.values["depth_mm"]}, other.contact)
    for role, m in (("reference", ref), ("measured", meas)):
        absent = [a for a, _ in attrs if a not in m.values and not
                  (m.kind == "laser" and a == "depth_mm")]
        if absent:
            return fail("not_measured", f"the {role} device '{m.device}' ({m.kind}) does not "
                        f"measure {q}")
    if ref.t_ns[-1] < meas.t_ns[0] or meas.t_ns[-1] < ref.t_ns[0]:
        return fail("no_overlap", f"'{ref.device}' recorded from {ref.t_ns[0] / 1e9:.3f} to "
                    f"{ref.t_ns[-1] / 1e9:.3f} s and '{meas.device}' from "
                    f"{meas.t_ns[0] / 1e9:.3f} to {meas.t_ns[-1] / 1e9:.3f} s (session time): "
                    "they do not overlap")
    return _compare_overlapping(spec, ref, meas, measurements, trials, attrs, mode)


def _compare_overlapping(spec: ComparisonSpec, ref: Measurement, meas: Measurement,
                         measurements: Mapping[str, Measurement], trials: Sequence[Trial],
                         attrs: Sequence[tuple[str, str]], mode: str) -> list[AttributeResult]:
    q = spec.quantity
    gap_s = float(spec.options.get("max_gap_s", 0.25))
    others = [m for d, m in measurements.items() if d not in {ref.device, meas.device}]
    notes: list[str] = []
    gestures = spec.options.get("gestures")
    if gestures is None and "laser" in (ref.kind, meas.kind) and mode == "agreement" and \
            any(t.gesture == "tap" for t in trials):
        gestures = ["tap"]
        notes.append("the laser sees one point: compared on tap trials only, as the paper "
                     "did (set options.gestures to change)")
    if gestures is not None:
        trials = [t for t in trials if t.gesture in set(gestures)]
    # the laser needs its zero-contact reference before it can be resampled as a depth
    for role in ("ref", "meas"):
        m = ref if role == "ref" else meas
        if m.kind == "laser" and "depth_mm" not in m.values:
            other = meas if role == "ref" else ref
            onset_src = [x for x in (other, *others) if x.onsets_ns is not None] or \
                [x for x in (other, *others) if x.contact is not None]
            onsets = _onsets(onset_src[0]) if onset_src else np.zeros(0, np.int64)
            depth, n = _zero_reference(m, trials, onsets)
            notes += n
            if onset_src:
                notes.append(f"laser zero-contact reference at the contact onsets of "
                             f"'{onset_src[0].device}'")
            m = Measurement(m.device, m.kind, m.t_ns, {"depth_mm": depth}, None)
            if role == "ref":
                ref = m
            else:
                meas = m
    g = _grid(ref, meas, others, gap_s)
    use_dtw = spec.options.get("dtw", "taps")
    results = []
    for attr, title in attrs:
        res = AttributeResult(spec, attr, title, UNITS.get(q, ""), mode,
                              reference_units="N" if mode == "correlation" else UNITS[q],
                              measured_units=UNITS[q])
        if notes:
            res.problem = "; ".join(notes)
        _fill(res, g, trials, attr, use_dtw, float(spec.options.get("dtw_window_s", 0.25)))
        results.append(res)
    return results


def _dtw_pairs(a: FloatArray, b: FloatArray, window: int) -> tuple[NDArray[np.intp],
                                                                    NDArray[np.intp]]:
    from processing.align import dtw

    ok_a, ok_b = np.isfinite(a), np.isfinite(b)
    ia, ib = np.flatnonzero(ok_a), np.flatnonzero(ok_b)
    if len(ia) < 2 or len(ib) < 2:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    al = dtw(a[ia], b[ib], window=window)
    path = np.asarray(al.path)
    return ia[path[:, 0]], ib[path[:, 1]]


def _match_trial(res: AttributeResult, g: _Grid, tr: Trial, attr: str, use_dtw: Any,
                 window: int) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """Indices (reference, measured) on the grid matched in one trial; fills its row."""
    r_all, m_all = g.ref[attr], g.meas[attr]
    idx = np.flatnonzero((g.t_ns >= tr.start_ns) & (g.t_ns <= tr.stop_ns))
    row: dict[str, Any] = {"trial": tr.trial, "gesture": tr.gesture, "level": tr.level,
                           "label": tr.label, "n": 0, "status": "ok"}
    res.per_trial.append(row)
    if not len(idx):
        row.update(status="no_data", problem="no samples of both devices in this trial")
        return None
    c = g.contact[idx]
    res.traces[tr.trial] = ((g.t_ns[idx] - tr.start_ns) / 1e9, r_all[idx], m_all[idx], c)
    if not c.any():
        row.update(status="no_contact", problem=f"no contact in this trial (contact from "
                   f"{g.contact_from})")
        return None
    dtw_here = use_dtw is True or (use_dtw == "taps" and res.spec.quantity == "depth"
                                   and tr.gesture == "tap" and res.mode == "agreement")
    if dtw_here:
        ia, ib = _dtw_pairs(r_all[idx], m_all[idx], window)
        keep = c[ia] | c[ib]
        ia, ib = idx[ia[keep]], idx[ib[keep]]
        row["matched_by"] = "dtw"
    else:
        ia = ib = idx[c]
    pair_ok = np.isfinite(r_all[ia]) & np.isfinite(m_all[ib])
    ia, ib = ia[pair_ok], ib[pair_ok]
    if not len(ia):
        row.update(status="no_valid", problem="contact, but no valid value of both devices")
        return None
    row.update(_stats(r_all[ia], m_all[ib], res.mode))
    return ia, ib


def _fill(res: AttributeResult, g: _Grid, trials: Sequence[Trial], attr: str, use_dtw: Any,
          dtw_window_s: float) -> None:
    rate = _rate(g.t_ns) or 30.0
    window = max(1, round(dtw_window_s * rate))
    pairs = []
    for tr in trials:
        got = _match_trial(res, g, tr, attr, use_dtw, window)
        if got is not None:
            pairs.append((tr.trial, *got))
    if not pairs:
        res.status = "no_samples"
        res.problem = "; ".join(x for x in [res.problem, "no trial has contact samples of both "
                                            f"devices (contact from {g.contact_from})"] if x)
        return
    ia = np.concatenate([p[1] for p in pairs])
    ib = np.concatenate([p[2] for p in pairs])
    res.t_ref_ns, res.t_meas_ns = g.t_ns[ia], g.t_ns[ib]
    res.reference, res.measured = g.ref[attr][ia], g.meas[attr][ib]
    res.trial = np.concatenate([np.full(len(p[1]), p[0], np.int64) for p in pairs])
    res.overall = _stats(res.reference, res.measured, res.mode)
    res.overall["contact_from"] = g.contact_from
    by_trial = {t.trial: t for t in trials}
    keys = [(by_trial[int(k)].gesture, by_trial[int(k)].level) for k in res.trial]
    for gk in dict.fromkeys([(t.gesture, t.level) for t in trials]):
        sel = np.array([k == gk for k in keys])
        if not sel.any():  # said so, with no number
            res.per_group.append({"gesture": gk[0], "level": gk[1], "n": 0,
                                  **dict.fromkeys(k for k in _STAT_KEYS if k != "n"),
                                  "problem": "no contact samples of both devices"})
            continue
        res.per_group.append({"gesture": gk[0], "level": gk[1],
                              **_stats(res.reference[sel], res.measured[sel], res.mode)})
    group_by = "level" if res.spec.quantity == "depth" else "gesture"
    labels = [k[1] if group_by == "level" else k[0] for k in keys]
    res.tests = [{"between": group_by, **t} for t in _tests(res.measured, labels)]
    tol = res.spec.tolerance
    if tol is not None and res.mode == "agreement" and res.overall.get("mae") is not None:
        res.within_tolerance = bool(res.overall["mae"] <= tol)


def validate(specs: Sequence[ComparisonSpec], measurements: Mapping[str, Measurement],
             trials: Sequence[Trial], missing: Mapping[str, str] | None = None,
             ) -> list[AttributeResult]:
    """Every comparison, in order; see :func:`compare`."""
    out: list[AttributeResult] = []
    for s in specs:
        out.extend(compare(s, measurements, trials, missing))
    return out


# -- measurements from a session --------------------------------------------------------------


def device_kinds(session: Any) -> dict[str, str]:
    """Device name -> kind (``em``, ``mat``, ``laser``, ``truth``, ``camera`` or ``""``), from
    the session's ``device/<name>`` metadata records."""
    from devices.sessionfile import MD_DEVICE_PREFIX

    out: dict[str, str] = {}
    for key, rec in session.metadata.items():
        if not key.startswith(MD_DEVICE_PREFIX):
            continue
        plugin = str(rec.get("plugin", ""))
        kind = KIND_OF_PLUGIN.get(plugin, "camera" if plugin in CAMERA_PLUGINS else "")
        out[key[len(MD_DEVICE_PREFIX):]] = kind
    return out


def _get(stream: Any, name: str) -> FloatArray | None:
    fields = getattr(stream, "fields", None)
    if fields is not None and name in fields:
        return np.asarray(fields[name])
    try:
        return np.asarray(stream[name])
    except (KeyError, TypeError, IndexError):
        return None


def _floats(stream: Any, name: str, n: int) -> FloatArray:
    v = _get(stream, name)
    if v is None:
        return np.full(n, np.nan)
    return np.array([np.nan if x is None else x for x in v], dtype=float) \
        if v.dtype == object else v.astype(float)


#: The EM tracker's velocity derivative: Savitzky-Golay window (s) and order.
EM_SMOOTH_S, EM_ORDER = 0.15, 4


def em_velocity(t_ns: NDArray[np.int64], position_arm_mm: FloatArray, *,
                smooth_s: float = EM_SMOOTH_S, order: int = EM_ORDER) -> dict[str, FloatArray]:
    """Velocity attributes (mm/s) from EM positions in the arm frame (mm), per sample.

    The derivative is a Savitzky-Golay filter of ``order`` over ``smooth_s``: differencing the
    tracker's 1.4 mm RMS position noise sample by sample at 240 Hz would give ~100 mm/s of
    velocity noise. Order 4 over 0.15 s keeps a 6 Hz shake (order 2 over 0.1 s, the previous
    default, lost a third of its speed: MAE against the truth 36-49 mm/s on shaking, 15-22
    with these) at 3-9 mm/s of noise on holds and presses; all gestures, three seeds: 9.8-10.5
    mm/s against 13.8-15.3. Components in the arm axes: lateral x, longitudinal y, vertical z; the
    components are compared as absolute values (the paper's "absolute mean value of each
    velocity attribute").
    """
    from scipy.signal import savgol_filter

    n = len(t_ns)
    if n < 5:
        return {a: np.full(n, np.nan) for a, _ in ATTRIBUTES["velocity"]}
    dt = float(np.median(np.diff(t_ns))) / 1e9
    win = max(order + 3, round(smooth_s / dt)) | 1
    win = min(win, n if n % 2 else n - 1)
    if win <= order:
        return {a: np.full(n, np.nan) for a, _ in ATTRIBUTES["velocity"]}
    v = savgol_filter(position_arm_mm, win, order, deriv=1, delta=dt, axis=0)
    return {"velocity_abs_mm_s": np.linalg.norm(v, axis=1),
            "velocity_vertical_mm_s": np.abs(v[:, 2]),
            "velocity_longitudinal_mm_s": np.abs(v[:, 1]),
            "velocity_lateral_mm_s": np.abs(v[:, 0])}


def _em(session: Any, dev: str, options: Mapping[str, Any]) -> Measurement | None:
    from scipy.spatial.transform import Rotation

    from devices.sessionfile import device_topic

    topic = device_topic(dev, "pose")
    if topic not in session.topics:
        return None
    s = session.stream(topic)
    n = len(s.t_ns)
    p = np.stack([_floats(s, f"pose.position.{a}", n) for a in "xyz"], axis=1) * 1000.0
    rot, trans = Rotation.identity(), np.zeros(3)
    tt = device_topic(dev, "transform")
    notes = []
    if tt in session.topics:
        tr = session.stream(tt)
        if len(tr.t_ns):
            trans = np.array([np.nan_to_num(_floats(tr, f"translation.{a}", len(tr.t_ns))[-1])
                              for a in "xyz"]) * 1000.0
            q = [_floats(tr, f"rotation.{a}", len(tr.t_ns))[-1] for a in "xyzw"]
            q = [0.0 if not np.isfinite(x) else x for x in q]
            rot = Rotation.from_quat(q) if np.linalg.norm(q) > 0 else Rotation.identity()
    else:
        notes.append(f"{dev}: no transform stream, the transmitter is taken as the arm frame")
    p_arm = rot.apply(p) + trans
    ok = np.all(np.isfinite(p_arm), axis=1)
    t = np.asarray(s.t_ns, dtype=np.int64)[ok]
    vals = em_velocity(t, p_arm[ok], smooth_s=float(options.get("smooth_s", EM_SMOOTH_S)))
    return Measurement(dev, "em", t, vals, rate_hz=_rate(t), notes=notes)


def _truth(session: Any, dev: str, options: Mapping[str, Any]) -> Measurement | None:
    from devices.sessionfile import device_topic

    topic = device_topic(dev, "contact")
    if topic not in session.topics:
        return None
    s = session.stream(topic)
    n = len(s.t_ns)
    t = np.asarray(s.t_ns, dtype=np.int64)
    depth_field = "depth_mean_mm" if options.get("truth_depth") == "mean" else "depth_max_mm"
    vals = _contact_values(s, n, depth_field)
    contact = np.nan_to_num(_floats(s, "contact", n)) > 0.5
    onsets = None
    tt = device_topic(dev, "touch")
    if tt in session.topics:
        touch = session.stream(tt)
        m = len(touch.t_ns)
        if m:
            # the message is stamped at the touch's end (refined to 1 ms); scene seconds map
            # to session seconds one to one (the truth clock is exact)
            dur = _floats(touch, "duration_s", m)
            onsets = np.sort(np.asarray(touch.t_ns, dtype=np.int64)
                             - np.round(dur * 1e9).astype(np.int64))
    return Measurement(dev, "truth", t, vals, contact, onsets, _rate(t))


def _mat(session: Any, dev: str) -> Measurement | None:
    from devices.sessionfile import device_topic

    topic = device_topic(dev, "summary")
    if topic not in session.topics:
        return None
    s = session.stream(topic)
    n = len(s.t_ns)
    t = np.asarray(s.t_ns, dtype=np.int64)
    area = _floats(s, "contact_area_mm2", n)
    return Measurement(dev, "mat", t, {"area_mm2": area,
                                       "force_n": _floats(s, "total_force_n", n)},
                       np.nan_to_num(area) > 0, rate_hz=_rate(t))


def _laser(session: Any, dev: str) -> Measurement | None:
    from devices.sessionfile import device_topic

    topic = device_topic(dev, "distance")
    if topic not in session.topics:
        return None
    s = session.stream(topic)
    t = np.asarray(s.t_ns, dtype=np.int64)
    return Measurement(dev, "laser", t, {"distance_mm": _floats(s, "distance_mm", len(t))},
                       rate_hz=_rate(t))


#: Topics of a contact-attributes file (``touchrig contact``).
CONTACT_ATTRIBUTES_TOPIC = "/contact/attributes"
CONTACT_TOUCHES_TOPIC = "/contact/touches"


def _contact_values(s: Any, n: int, depth_field: str) -> dict[str, FloatArray]:
    """Area, depth (from ``depth_field``) and the velocities as absolute values, of a stream
    of contact attributes (the camera's or the truth's: the same field names)."""
    vals = {"area_mm2": _floats(s, "area_mm2", n), "depth_mm": _floats(s, depth_field, n)}
    for a, _ in ATTRIBUTES["velocity"]:
        vals[a] = np.abs(_floats(s, a, n))
    return vals


def camera_measurement(contact: Any, dev: str) -> Measurement | None:
    """The camera's contact attributes from a ``touchrig contact`` file (an opened session);
    frames whose ``status`` is not ``ok`` are NaN."""
    if CONTACT_ATTRIBUTES_TOPIC not in contact.topics:
        return None
    s = contact.stream(CONTACT_ATTRIBUTES_TOPIC)
    n = len(s.t_ns)
    t = np.asarray(s.t_ns, dtype=np.int64)
    status = _get(s, "status")
    ok = np.ones(n, bool) if status is None else np.array([x == "ok" for x in status])
    vals = _contact_values(s, n, "depth_mm")
    for v in vals.values():
        v[~ok] = np.nan
    contact_flag = (np.nan_to_num(_floats(s, "contact", n)) > 0.5) & ok
    onsets: NDArray[np.int64] | None = None
    if CONTACT_TOUCHES_TOPIC in contact.topics:
        touches = contact.stream(CONTACT_TOUCHES_TOPIC)
        start_s = _get(touches, "start_s")
        frame_s = _get(s, "t_s")
        if start_s is not None and len(start_s):
            # touches are on the attributes' t_s; t_ns - t_s maps them onto session time
            shift = float(np.median(t - frame_s.astype(float) * 1e9)) \
                if frame_s is not None and n else 0.0
            onsets = np.sort(np.round(start_s.astype(float) * 1e9 + shift).astype(np.int64))
    return Measurement(dev, "camera", t, vals, contact_flag, onsets, _rate(t),
                       notes=[f"{dev}: {int((~ok).sum())} of {n} frames without attributes"]
                       if (~ok).any() else [])


def measurements(session: Any, kinds: Mapping[str, str], *, contact: Any = None,
                 options: Mapping[str, Mapping[str, Any]] | None = None,
                 refit: Mapping[str, Any] | None = None) -> dict[str, Measurement]:
    """Every device's measurement that the comparisons can use, by device name.

    Parameters
    ----------
    session
        The opened session (:func:`processing.load.open_session`).
    kinds
        From :func:`device_kinds`.
    contact
        The opened contact-attributes file of the session's camera, if any.
    options
        Per device, extraction options (``smooth_s`` for the EM tracker, ``truth_depth``).
    refit
        Topic -> refitted session times (ns) of every sample (:func:`processing.sync.
        sync_session`'s ``t_fit_ns``), used instead of the recorded timestamps.
    """
    options = options or {}
    session = _Refitted(session, refit or {}, _topics_of(session, kinds))
    out: dict[str, Measurement] = {}
    for dev, kind in kinds.items():
        opts = options.get(dev, {})
        m: Measurement | None = None
        if kind == "em":
            m = _em(session, dev, opts)
        elif kind == "truth":
            m = _truth(session, dev, opts)
        elif kind == "mat":
            m = _mat(session, dev)
        elif kind == "laser":
            m = _laser(session, dev)
        elif kind == "camera" and contact is not None and _contact_is_of(contact, dev):
            m = camera_measurement(contact, dev)
        if m is not None:
            out[dev] = m
    return out


#: Motion references for a camera's latency, in order of preference: a real instrument
#: first (what a lab has), the truth of a simulated session only when there is none.
LATENCY_REFERENCES = ("em", "truth")
#: Largest camera latency searched, s, and the least correlation at which it is applied.
LATENCY_MAX_S = 0.25
LATENCY_MIN_R = 0.6


def correct_camera_latency(ms: Mapping[str, Measurement], *, max_lag_s: float = LATENCY_MAX_S,
                           min_r: float = LATENCY_MIN_R) -> list[dict[str, Any]]:
    """Estimate each camera's constant timestamp latency from motion and take it out.

    A camera's frame timestamps are its device clock mapped onto session time by the lower
    envelope of the arrivals (:mod:`processing.sync`): they carry the constant part of the
    delay from exposure to the host (readout, depth engine, USB), which no clock fit can see
    (35 ms in the Azure Kinect emulator). The paper's comparisons are frame by frame, so a
    camera 35 ms late against the EM tracker reads as a velocity error of 35 ms times the
    acceleration: tens of mm/s on taps and shaking. The latency is estimated as the lag that
    best correlates the camera's hand speed with the reference's (:func:`processing.align.
    lag_at_times`, over the whole session, within ``max_lag_s``), the reference being the
    first of :data:`LATENCY_REFERENCES` present; when the correlation reaches ``min_r`` and
    the lag is inside the search range, the camera's times (and touch onsets) are moved back
    by it, in place.

    Returns
    -------
    list of dict
        Per camera: ``device``, ``against``, ``latency_ms`` (None when not estimated),
        ``correlation``, ``applied`` and ``problem`` (why it was not applied, else "").
    """
    from processing.align import lag_at_times

    speed = ATTRIBUTES["velocity"][0][0]
    refs = [m for kind in LATENCY_REFERENCES for m in ms.values()
            if m.kind == kind and np.isfinite(m.values.get(speed, np.zeros(0))).any()]
    out = []
    for cam in (m for m in ms.values() if m.kind == "camera"):
        row: dict[str, Any] = {"device": cam.device, "against": None, "latency_ms": None,
                               "correlation": None, "applied": False, "problem": ""}
        out.append(row)
        if not refs:
            row["problem"] = "no motion reference (an EM tracker or the truth) in the session"
            continue
        ref = refs[0]
        row["against"] = ref.device
        t0 = int(min(ref.t_ns[0], cam.t_ns[0])) if len(ref.t_ns) and len(cam.t_ns) else 0
        try:
            lag = lag_at_times((ref.t_ns - t0) / 1e9, ref.values[speed],
                               (cam.t_ns - t0) / 1e9, cam.values[speed], max_lag_s)
        except ValueError as err:
            row["problem"] = f"not estimated: {err}"
            continue
        row["latency_ms"], row["correlation"] = lag.lag_s * 1e3, lag.correlation
        if lag.correlation < min_r:
            row["problem"] = (f"not applied: the hand speeds correlate at r = "
                              f"{lag.correlation:.2f} only (at least {min_r} needed)")
        elif abs(lag.lag_s) >= max_lag_s - 0.002:
            row["problem"] = (f"not applied: the best lag is at the edge of the search "
                              f"(+-{max_lag_s * 1e3:.0f} ms)")
        else:
            shift = round(lag.lag_s * 1e9)
            cam.t_ns = cam.t_ns - shift
            if cam.onsets_ns is not None:
                cam.onsets_ns = cam.onsets_ns - shift
            row["applied"] = True
            cam.notes.append(f"{cam.device}: timestamps {lag.lag_s * 1e3:+.1f} ms late against "
                             f"{ref.device}'s motion (r = {lag.correlation:.2f}); corrected in "
                             "every comparison")
    return out


def _contact_is_of(contact: Any, dev: str) -> bool:
    """Whether a contact file is of camera ``dev`` (its ``contact`` metadata names the depth
    topic it read, ``/<device>/depth``); a file that does not say is taken as the camera's."""
    topic = str(getattr(contact, "metadata", {}).get("contact", {}).get("camera", ""))
    return not topic or topic.split("/")[1:2] == [dev]


#: The topics (by stream name) that each kind of device's measurement reads.
_STREAMS_OF_KIND: dict[str, tuple[str, ...]] = {
    "em": ("pose", "transform"), "truth": ("contact", "touch"), "mat": ("summary",),
    "laser": ("distance",)}


def _topics_of(session: Any, kinds: Mapping[str, str]) -> list[str]:
    """Every topic of the session that :func:`measurements` will read."""
    from devices.sessionfile import device_topic

    have = set(session.topics)
    return [t for dev, kind in kinds.items() for name in _STREAMS_OF_KIND.get(kind, ())
            if (t := device_topic(dev, name)) in have]


class _Refitted:
    """A session whose streams carry the offline refit's times in ``t_ns``.

    ``topics``, when the session has ``streams`` (:meth:`processing.session.Session.
    streams`), are read up front in one pass over the file's chunks instead of one pass per
    topic; each is handed out once.
    """

    def __init__(self, session: Any, refit: Mapping[str, Any],
                 topics: Sequence[str] = ()) -> None:
        self._s, self._refit = session, refit
        self.topics = session.topics
        self.metadata = session.metadata
        many = getattr(session, "streams", None)
        self._read: dict[str, Any] = dict(many(list(topics))) \
            if topics and callable(many) else {}

    def stream(self, topic: str) -> Any:
        s = self._read.pop(topic, None)
        if s is None:
            s = self._s.stream(topic)
        t = self._refit.get(topic)
        if t is not None and len(t) == len(s.t_ns):
            s.t_ns = np.round(np.asarray(t)).astype(np.int64)
        return s


def trials_of(session: Any) -> list[Trial]:
    """The session's trials (``Session.trials``) as :class:`Trial` rows."""
    out = []
    for r in session.trials:
        get = r.get if isinstance(r, Mapping) else lambda k, d=None, r=r: getattr(r, k, d)
        start, stop = get("start_ns"), get("stop_ns")
        if start is None or stop is None:
            continue
        out.append(Trial(int(get("trial") or 0), str(get("gesture") or ""), str(get("level") or ""),
                         str(get("label") or ""), int(start), int(stop)))
    return out
