"""Synthetic session files for the report tests: known signals, so expected metrics follow
from formulas rather than from the code under test."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquire.store import SessionWriter
from devices.schemas import event
from devices.sessionfile import (
    EV_SESSION_START,
    EV_SESSION_STOP,
    EV_TRIAL_START,
    EV_TRIAL_STOP,
    EVENTS_TOPIC,
    MD_DEVICE_PREFIX,
    MD_RIG,
    MD_TOUCHRIG,
)
from devices.sim.truth import CONTACT
from devices.tactarray.device import SUMMARY_SCHEMA

T0 = 1_800_000_000_000_000_000  # session time of the session start, ns
S = 1_000_000_000


@dataclass(frozen=True)
class SynthTrial:
    trial: int
    gesture: str
    level: str
    start_s: float
    stop_s: float
    #: contact during [start + on, start + off] s, with this area (mm^2); None: no contact
    contact: tuple[float, float, float] | None


def truth_area(trials: Sequence[SynthTrial], t_s: np.ndarray) -> np.ndarray:
    """The true area at session seconds ``t_s`` (a step: constant during each contact)."""
    out = np.zeros(len(t_s))
    for tr in trials:
        if tr.contact is None:
            continue
        on, off, area = tr.contact
        out[(t_s >= tr.start_s + on) & (t_s <= tr.start_s + off)] = area
    return out


def write_session(path: Path, trials: Sequence[SynthTrial], *, validation: list[dict],
                  truth_s: tuple[float, float] | None = (0.0, 14.0),
                  mat_s: tuple[float, float] | None = (0.0, 14.0),
                  mat_area: Callable[[np.ndarray], np.ndarray] | None = None,
                  rate_hz: float = 30.0, camera: str | None = None) -> Path:
    """A session with ``truth`` (contact at ``rate_hz``) and ``mat`` (summary at the same
    frames, over ``mat_s``); the mat's area is ``mat_area(truth area)``."""
    w = SessionWriter(path)
    data = event()  # the schema registered for the events (it encodes them)
    ev = w.add_channel(EVENTS_TOPIC, data)
    devices = {}
    if truth_s is not None:
        devices["truth"] = "truth"
        w.add_channel("/truth/contact", CONTACT)
    if mat_s is not None:
        devices["mat"] = "tactarray"
        w.add_channel("/mat/summary", SUMMARY_SCHEMA)
    if camera is not None:
        devices[camera] = "azure-kinect"  # its attributes come in a contact file
    rig = {"name": "synth", "description": "synthetic", "devices": [
        {"name": n, "plugin": p} for n, p in devices.items()], "validation": validation}
    w.add_metadata(MD_TOUCHRIG, {"version": "test", "host": "test", "time_base": "synthetic"})
    w.add_metadata(MD_RIG, {"name": "synth", "resolved": json.dumps(rig)})
    for n, p in devices.items():
        w.add_metadata(MD_DEVICE_PREFIX + n, {"plugin": p})

    def emit(kind: str, t_s: float, **meta: object) -> None:
        t = T0 + round(t_s * S)
        w.write(ev, data.encode({"metadata": {"kind": kind, **meta}, "start_ns": t,
                                 "end_ns": t}, t), log_time_ns=t, publish_time_ns=t)

    emit(EV_SESSION_START, 0.0, rig="synth")
    msgs: list[tuple[int, str, dict]] = []
    if truth_s is not None:
        t = np.arange(truth_s[0], truth_s[1], 1 / rate_hz)
        a = truth_area(trials, t)
        for ti, ai in zip(t, a, strict=True):
            msgs.append((T0 + round(ti * S), "/truth/contact", {
                "contact": bool(ai > 0), "area_mm2": float(ai), "depth_max_mm": 0.0,
                "depth_mean_mm": 0.0, "velocity_abs_mm_s": 0.0, "velocity_vertical_mm_s": 0.0,
                "velocity_longitudinal_mm_s": 0.0, "velocity_lateral_mm_s": 0.0,
                "trial": 0}))
    if mat_s is not None:
        t = np.arange(mat_s[0], mat_s[1], 1 / rate_hz)
        a = truth_area(trials, t)
        m = mat_area(a) if mat_area else a
        for ti, mi in zip(t, m, strict=True):
            msgs.append((T0 + round(ti * S), "/mat/summary", {
                "contact_area_mm2": float(mi), "total_force_n": float(mi) / 100,
                "cop_mm": None, "peak_pressure_kpa": 0.0, "contact_elements": 0,
                "saturated_elements": 0, "counter": 0}))
    events = []
    for tr in trials:
        meta = {"trial": tr.trial, "block": 0, "label": f"{tr.gesture} {tr.level}",
                "gesture": tr.gesture, "level": tr.level}
        events.append((tr.start_s, EV_TRIAL_START, meta))
        events.append((tr.stop_s, EV_TRIAL_STOP, {**meta, "completed": "yes"}))
    for t_s, kind, meta in sorted(events, key=lambda e: e[0]):
        msgs.append((T0 + round(t_s * S), "event", {"kind": kind, **meta}))
    seqs: dict[str, int] = {}
    for t, topic, payload in sorted(msgs, key=lambda m: m[0]):
        seq = seqs.get(topic, 0)
        seqs[topic] = seq + 1
        if topic == "event":
            kind = payload.pop("kind")
            emit(kind, (t - T0) / S, **payload)
        else:
            w.write_topic(topic, payload, log_time_ns=t, timestamp_ns=t, sequence=seq)
    end = max([m[0] for m in msgs], default=T0)
    emit(EV_SESSION_STOP, (end - T0) / S + 0.01, reason="done")
    w.finish()
    return path


def write_contact(path: Path, trials: Sequence[SynthTrial], *, camera_area: Callable[
        [np.ndarray], np.ndarray], bad: Callable[[np.ndarray], np.ndarray],
        span_s: tuple[float, float] = (0.0, 14.0), rate_hz: float = 30.0) -> Path:
    """A contact-attributes file as ``touchrig contact`` writes it (its own writer): frames at
    the truth's times, area ``camera_area(true area)``, frames where ``bad(t)`` without a hand
    (status ``no_hand``, no attributes)."""
    from processing.contact.writer import ContactWriter

    w = ContactWriter(path, "kinect/depth", {"method": "paper", "hand": "joints",
                                             "camera": "/kinect/depth"})
    t = np.arange(span_s[0], span_s[1], 1 / rate_hz)
    a = truth_area(trials, t)
    m = camera_area(a)
    b = bad(t)
    for k, (ti, ai, mi, bi) in enumerate(zip(t, a, m, b, strict=True)):
        ok = not bi
        w.attributes(T0 + round(ti * S), {
            "frame": k, "t_s": (T0 + round(ti * S)) / S, "status": "ok" if ok else "no_hand",
            "contact": bool(ai > 0) if ok else None, "n_contact": 10 if ai > 0 else 0,
            "area_mm2": float(mi) if ok else None, "depth_mm": 0.0, "depth_max_mm": 0.0,
            "velocity_abs_mm_s": 0.0, "velocity_vertical_mm_s": 0.0,
            "velocity_longitudinal_mm_s": 0.0, "velocity_lateral_mm_s": 0.0})
    w.close()
    return path
