"""Accuracy of ``touchrig contact`` against the simulation's truth, per gesture and level.

Usage::

    PYTHONPATH=$PWD python benchmarks/contact_accuracy.py SESSION.mcap [SESSION.mcap ...] \
        [--configs joints,joints2,marker] [--methods paper,sdf] [--json OUT.json]

Sessions are simulated ones (``touchrig simulate``, e.g. of ``benchmarks/rigs/acc-contact.yaml``)
with a camera and the truth device. For every configuration (``joints``: /truth/hand;
``joints2``: the same with 2 mm noise per joint; ``marker``: end to end) and method, each
camera frame's attributes are compared with ``/truth/contact`` resampled onto the moment the
frame shows (linear; the contact flag by nearest sample): its timestamp minus the camera's
constant latency that the emulator declares (``/truth/clock``, 35 ms), which no clock fit sees
and ``touchrig report`` estimates from motion; the joints of ``joints`` are looked up at that
moment too. Reported per gesture and level, pooled over sessions (seeds):

- F1 of the per-frame contact flag, and touches found / true touches;
- area MAE (mm^2) and depth bias (mm, against the truth's area-weighted mean penetration)
  over frames in contact in both;
- velocity MAE (mm/s) of the absolute velocity over frames in true contact with a hand, for
  the stage's default estimator (``savgol``) and eq. 4's backward difference (``paper``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from processing.contact.cli import _joint_track, _rows
from processing.contact.hands import FrameView, parse_backend
from processing.contact.pipeline import ContactProcessor, Options
from processing.contact.session import ContactSession
from processing.session import open_session

CONFIGS = {"joints": ("joints", 0.0), "joints2": ("joints", 2.0), "marker": ("marker", 0.0)}


def camera_latency_s(path: Path) -> float:
    """The camera's constant latency that the emulator declares (its first registered
    ``/truth/clock/<device>`` message), s; 0 when the session has none."""
    from devices.sessionfile import truth_clock_topic

    s = open_session(path)
    topic = truth_clock_topic(ContactSession(path).device)
    if topic not in s.topics:
        return 0.0
    for _, msg in s.messages(topic):
        if msg.get("registered", True):
            return float(msg.get("latency_ms", 0.0)) / 1000.0
    return 0.0


def run(path: Path, config: str, method: str, seed: int,
        latency_s: float = 0.0) -> dict[str, list[dict[str, Any]]]:
    """Per-frame rows of one session under one configuration, per velocity estimator."""
    hand, noise = CONFIGS[config]
    sess = ContactSession(path)
    try:
        be = parse_backend(hand, sess.calibration, noise_mm=noise, seed=seed,
                           template_topic="/truth/hand")
        track = _joint_track(sess, be)
        opt = Options(method=method, track_arm_marker=be.needs_rgb)
        proc = ContactProcessor(sess.calibration, be, opt)
        reduce = 2 if be.needs_rgb else 1
        res = [proc.process(FrameView(f.t_s, f.depth_mm, f.rgb,
                                      track.at(f.t_s - latency_s) if track else None, reduce),
                            f.index, f.time_ns)
               for f in sess.frames(reduce=reduce) if f.depth_mm is not None]
        return {v: _rows(res, sess.rate_hz, v)[0] for v in ("savgol", "paper")}
    finally:
        sess.close()


def truth_at(path: Path, t_s: np.ndarray) -> dict[str, np.ndarray]:
    """/truth/contact resampled onto frame times; trial labels per frame."""
    s = open_session(path)
    c = s.stream("/truth/contact")
    tt = c.log_time_ns * 1e-9
    out = {k: np.interp(t_s, tt, np.asarray(c[k], dtype=float))
           for k in ("area_mm2", "depth_mean_mm", "depth_max_mm", "velocity_abs_mm_s")}
    near = np.clip(np.searchsorted(tt, t_s), 0, len(tt) - 1)
    prev = np.clip(near - 1, 0, len(tt) - 1)
    pick = np.where(np.abs(tt[prev] - t_s) < np.abs(tt[near] - t_s), prev, near)
    out["contact"] = np.asarray(c["contact"], dtype=bool)[pick]
    label = np.full(len(t_s), "", dtype=object)
    for tr in s.trials:
        stop = tr.stop_ns if tr.stop_ns is not None else np.inf
        m = (t_s * 1e9 >= tr.start_ns) & (t_s * 1e9 < stop)
        label[m] = f"{tr.gesture}/{tr.level or '-'}"
    out["label"] = label
    return out


def _touch_runs(flag: np.ndarray) -> list[tuple[int, int]]:
    runs, start = [], -1
    for i, f in enumerate(flag):
        if f and start < 0:
            start = i
        elif not f and start >= 0:
            runs.append((start, i - 1))
            start = -1
    if start >= 0:
        runs.append((start, len(flag) - 1))
    return runs


def score(rows: list[dict[str, Any]], truth: dict[str, np.ndarray],
          acc: dict[str, dict[str, list[float]]],
          paper_rows: list[dict[str, Any]] | None = None) -> None:
    """Add one run's per-label errors to ``acc`` (``paper_rows``: the same frames with eq. 4's
    velocity)."""
    est_c = np.array([bool(r["contact"]) for r in rows])
    ok = np.array([r["status"] == "ok" for r in rows])

    def arr(key: str) -> np.ndarray:
        return np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=float)

    area, depth, vabs = arr("area_mm2"), arr("depth_mm"), arr("velocity_abs_mm_s")
    vpaper = np.array([np.nan if r["velocity_abs_mm_s"] is None else r["velocity_abs_mm_s"]
                       for r in paper_rows], dtype=float) if paper_rows else None
    tc = truth["contact"]
    for label in sorted(set(truth["label"]) - {""}):
        m = truth["label"] == label
        a = acc[label]
        a["tp"].append(float(np.sum(est_c & tc & m)))
        a["fp"].append(float(np.sum(est_c & ~tc & m)))
        a["fn"].append(float(np.sum(~est_c & tc & m)))
        both = m & est_c & tc & ok
        a["area_err"].extend((area[both] - truth["area_mm2"][both]).tolist())
        a["depth_err"].extend((depth[both] - truth["depth_mean_mm"][both]).tolist())
        v = m & tc & ok & np.isfinite(vabs)
        a["vel_err"].extend((vabs[v] - truth["velocity_abs_mm_s"][v]).tolist())
        if vpaper is not None:
            vp = m & tc & ok & np.isfinite(vpaper)
            a["vel_paper_err"].extend((vpaper[vp] - truth["velocity_abs_mm_s"][vp]).tolist())
        true_runs = _touch_runs(tc & m)
        a["touches"].append(float(len(true_runs)))
        a["found"].append(float(sum(1 for s0, s1 in true_runs if est_c[s0:s1 + 1].any())))


def table(acc: dict[str, dict[str, list[float]]]) -> list[dict[str, Any]]:
    """Summary rows per label."""
    out = []
    for label, a in sorted(acc.items()):
        tp, fp, fn = sum(a["tp"]), sum(a["fp"]), sum(a["fn"])
        f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else float("nan")

        def mae(k: str, a: dict[str, list[float]] = a) -> float:
            return float(np.mean(np.abs(a[k]))) if a[k] else float("nan")

        out.append({"label": label, "f1": round(f1, 3),
                    "touches": f"{int(sum(a['found']))}/{int(sum(a['touches']))}",
                    "area_mae_mm2": round(mae("area_err"), 1),
                    "depth_bias_mm": round(float(np.mean(a["depth_err"])), 2)
                    if a["depth_err"] else float("nan"),
                    "vel_mae_mm_s": round(mae("vel_err"), 1),
                    "vel_paper_mae_mm_s": round(mae("vel_paper_err"), 1)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--configs", default="joints,joints2,marker")
    ap.add_argument("--methods", default="paper,sdf")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    results: dict[str, list[dict[str, Any]]] = {}
    latencies: dict[str, float] = {}
    for config in args.configs.split(","):
        for method in args.methods.split(","):
            acc: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
            for k, path in enumerate(args.sessions):
                lat = latencies.setdefault(path, camera_latency_s(Path(path)))
                rows = run(Path(path), config, method, seed=k, latency_s=lat)
                t = np.array([r["t_s"] for r in rows["savgol"]]) - lat
                score(rows["savgol"], truth_at(Path(path), t), acc, rows["paper"])
            results[f"{config}/{method}"] = table(acc)
            print(f"## {config} / {method}", file=sys.stderr)
            for r in results[f"{config}/{method}"]:
                print("  ", r, file=sys.stderr)
    print("camera latency taken out (declared by the emulator): " + ", ".join(
        f"{Path(p).name} {s * 1e3:.1f} ms" for p, s in latencies.items()), file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
