"""``touchrig contact SESSION.mcap``: the seven contact attributes of a session.

Writes ``SESSION.contact.mcap`` beside the session (``--out`` to choose; the recording itself
is never opened for writing). Exit status: 0 done; 2 the session cannot be processed (no
colour + depth camera, no calibration, a hand backend that cannot run, an output that would
overwrite the session).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from processing.contact.equations import arm_axes, paper_velocity, smoothed_velocity, touches
from processing.contact.hands import BackendError, FrameView, HandBackend, parse_backend
from processing.contact.pipeline import STATUSES, ContactProcessor, FrameResult, Options
from processing.contact.session import CameraFrame, ContactSession, JointTrack, SessionError

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_METHOD", "DEFAULT_VELOCITY", "METHODS", "VELOCITIES", "add_arguments",
           "main_contact", "run_contact"]

#: Contact methods: the signed-distance one (the default: its area is the contact patch on the
#: arm, eq. 3 counts hand vertices and overestimates it several times over) and the paper's.
METHODS = ("sdf", "paper")
DEFAULT_METHOD = "sdf"
#: Velocity estimators: a centred Savitzky-Golay derivative (default: no half-frame lag, noise
#: averaged) and eq. 4's backward difference (README, "Contact attributes: accuracy").
VELOCITIES = ("savgol", "paper")
DEFAULT_VELOCITY = "savgol"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command's arguments (registered by ``acquire.cli``)."""
    p.add_argument("session", help="session .mcap file with a colour + depth camera")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                   help="sdf: the hand's signed distance at the arm points (area = the arm's "
                   "contact patch); paper: eq. 1-3 on hand vertices (default: sdf)")
    p.add_argument("--velocity", choices=VELOCITIES, default=DEFAULT_VELOCITY,
                   help="savgol: centred Savitzky-Golay derivative of the MCP over 7 frames; "
                   "paper: eq. 4's backward difference (default: savgol)")
    p.add_argument("--hand", default="marker",
                   help="marker | joints[:TOPIC] | onnx:MODEL.onnx | mediapipe[:MODEL.task] "
                   "(default: marker)")
    p.add_argument("--joint-noise-mm", type=float, default=0.0,
                   help="Gaussian noise added to each joint (joints backend), mm")
    p.add_argument("--template-topic", default=None,
                   help="joint stream giving the marker backend's hand posture (default: "
                   "/truth/hand when the session has it)")
    p.add_argument("--seed", type=int, default=0, help="seed of the joint noise")
    p.add_argument("--viz-every", type=int, default=10,
                   help="write the hand mesh and contact region every N frames (0: never)")
    p.add_argument("--out", default=None, help="output file (default: SESSION.contact.mcap)")
    p.add_argument("--jobs", type=int, default=2,
                   help="processes decoding colour and finding markers (marker backend; "
                   "default 2)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")


def _output_path(session: Path, out: str | None) -> Path:
    if out:
        return Path(out)
    name = session.name[:-5] if session.name.endswith(".mcap") else session.name
    return session.with_name(f"{name}.contact.mcap")


def _rows(results: list[FrameResult], rate_hz: float,
          velocity: str = DEFAULT_VELOCITY) -> tuple[list[dict[str, Any]], Any]:
    """Attribute rows with velocities (eq. 4-9; ``velocity``: ``savgol`` or ``paper``) and
    the touches (eq. 10)."""
    t = np.array([r.t_s for r in results])
    ok = np.array([r.status == "ok" for r in results], dtype=bool)
    mcp = np.array([r.mcp_mm if r.status == "ok" else np.full(3, np.nan) for r in results])
    vert = np.array([r.vertical for r in results])
    good = np.all(np.isfinite(vert), axis=1)
    if not np.any(good):
        vert[:] = (0.0, 0.0, -1.0)
    else:
        vert[~good] = vert[good][0]
    estimate = smoothed_velocity if velocity == "savgol" else paper_velocity
    vel = estimate(mcp, t, vert) if len(t) > 1 else None
    rows = []
    for i, r in enumerate(results):
        row: dict[str, Any] = {"frame": r.index, "t_s": r.t_s, "status": r.status,
                               "contact": r.contact if r.status in {"ok", "hand_out_of_reach"}
                               else None,
                               "n_contact": r.n_contact if r.contact is not None else None,
                               "area_mm2": r.area_mm2 if r.status == "ok" else None,
                               "depth_mm": r.depth_mm, "depth_max_mm": r.depth_max_mm}
        for key, name in (("v_abs", "velocity_abs_mm_s"), ("v_vt", "velocity_vertical_mm_s"),
                          ("v_lg", "velocity_longitudinal_mm_s"),
                          ("v_lt", "velocity_lateral_mm_s")):
            row[name] = float(getattr(vel, key)[i]) if vel is not None and ok[i] else None
        rows.append(row)
    contact = np.array([bool(r.contact) for r in results])
    valid = np.array([r.contact is not None for r in results])
    return rows, touches(contact, t, rate_hz, valid)


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    p = Progress("contact", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                 transient=True)
    p.start()
    return p, p.add_task("frames", total=total)


def run_contact(session_path: str | Path, *, method: str = DEFAULT_METHOD,
                velocity: str = DEFAULT_VELOCITY, hand: str = "marker",
                joint_noise_mm: float = 0.0, template_topic: str | None = None, seed: int = 0,
                out: str | Path | None = None, viz_every: int = 10, progress: bool = False,
                options: Options | None = None, jobs: int = 1) -> dict[str, Any]:
    """Process a session; returns the summary (see ``--json``).

    Raises
    ------
    SessionError, BackendError
        When the session cannot be processed.
    """
    src = Path(session_path)
    dst = _output_path(src, str(out) if out else None)
    if dst.resolve() == src.resolve():
        raise SessionError(f"{dst}: the output would overwrite the session; give another --out")
    sess = ContactSession(src)
    try:
        opt = options or Options()
        opt.method, opt.velocity = method, velocity
        return _run(sess, dst, hand, joint_noise_mm, template_topic, seed, viz_every,
                    progress, opt, jobs)
    finally:
        sess.close()


def _joint_track(sess: ContactSession, backend: HandBackend) -> JointTrack | None:
    topic = backend.joints_topic
    if topic is None:
        return None
    if backend.name == "joints" or sess.topic_exists(topic):
        return sess.joints(topic)
    return None


def _detect_part(job: tuple[str, int, int, int]) -> dict[int, dict[str, Any]]:
    """Worker: the hand and arm markers of the frames in one time window."""
    from processing.contact import cloud
    from processing.contact.hands import MarkerDetector

    path, a, b, reduce = job
    sess = ContactSession(path)
    try:
        hand = MarkerDetector(sess.calibration, cloud.HAND_MARKER_HSV)
        arm = MarkerDetector(sess.calibration, cloud.ARM_MARKER_HSV, window_px=60, every=15)
        out = {}
        for fr in sess.frames(reduce, a, b):
            if fr.depth_mm is None:
                continue
            rgb = fr.rgb()
            out[fr.time_ns] = {"hand": hand.detect(rgb, fr.depth_mm, reduce),
                               "arm": arm.detect(rgb, fr.depth_mm, reduce)}
        return out
    finally:
        sess.close()


def _views(sess: ContactSession, backend: HandBackend, track: JointTrack | None, reduce: int,
           jobs: int) -> Iterator[tuple[CameraFrame, FrameView]]:
    """Frames with what the backends look at; with ``jobs`` > 1 and a colour backend the
    colour images are decoded and the markers found by ``jobs`` worker processes, a time
    window each in turn, while this process runs the rest on the windows already done."""
    def view(fr: CameraFrame, markers: dict[str, Any] | None) -> FrameView:
        depth = fr.depth_mm if fr.depth_mm is not None else np.zeros(0)
        return FrameView(fr.t_s, depth, fr.rgb, track.at(fr.t_s) if track is not None
                         else None, reduce, markers)

    if jobs <= 1 or backend.name != "marker":
        for fr in sess.frames(reduce=reduce):
            yield fr, view(fr, None)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    t0, t1 = sess.time_range_ns()
    n = 4 * jobs
    edges = [t0 + (t1 + 1 - t0) * k // n for k in range(n + 1)]
    parts = [(str(sess.path), edges[k], edges[k + 1], reduce) for k in range(n)]
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as ex:
        for (_, a, b, _), found in zip(parts, ex.map(_detect_part, parts), strict=True):
            for fr in sess.frames(reduce, a, b):
                yield fr, view(fr, found.get(fr.time_ns))


def _run(sess: ContactSession, dst: Path, hand: str, noise: float,
         template_topic: str | None, seed: int, viz_every: int, progress: bool,
         opt: Options, jobs: int = 1) -> dict[str, Any]:
    from processing.contact.writer import ContactWriter


    if template_topic is None and sess.topic_exists("/truth/hand"):
        template_topic = "/truth/hand"
    backend = parse_backend(hand, sess.calibration, noise_mm=noise, seed=seed,
                            template_topic=template_topic)
    track = _joint_track(sess, backend)
    opt.track_arm_marker = backend.needs_rgb
    proc = ContactProcessor(sess.calibration, backend, opt)
    reduce = 2 if backend.needs_rgb else 1
    t0 = time.perf_counter()
    results: list[FrameResult] = []
    bar = _progress(sess.n_frames, progress and sess.n_frames > 150)
    try:
        for i, (fr, view) in enumerate(_views(sess, backend, track, reduce, jobs)):
            viz = viz_every > 0 and i % viz_every == 0
            if fr.depth_mm is None:
                results.append(FrameResult(i, fr.t_s, fr.time_ns, "no_depth"))
            else:
                results.append(proc.process(view, i, fr.time_ns, viz=viz))
            if bar is not None:
                bar[0].advance(bar[1])
    finally:
        if bar is not None:
            bar[0].stop()
    t_proc = time.perf_counter() - t0
    if not results:
        raise SessionError(f"{sess.path}: the camera stream has no frames")
    rows, tch = _rows(results, sess.rate_hz, opt.velocity)
    meta = {k: json.dumps(v) if not isinstance(v, str) else v
            for k, v in proc.describe().items()}
    meta["source"] = str(sess.path)
    meta["camera"] = sess.depth_channel.topic
    cam_frame = sess.depth_channel.metadata.get("frame_id", "") or f"{sess.device}/depth"
    w = ContactWriter(dst, cam_frame, meta)
    try:
        _write(w, results, rows, tch)
    finally:
        w.close()
    counts = Counter(r.status for r in results)
    return {"session": str(sess.path), "out": str(dst), "method": opt.method,
            "velocity": opt.velocity, "hand": hand,
            "frames": len(results), "statuses": {s: counts.get(s, 0) for s in STATUSES},
            "contact_frames": int(sum(1 for r in results if r.contact)),
            "touches": [{"start_s": x.start_s, "stop_s": x.stop_s, "n_frames": x.n_frames,
                         "duration_s": x.duration_s} for x in tch],
            "timing_s": {"total": round(time.perf_counter() - t0, 3),
                         "frames": round(t_proc, 3),
                         **{k: round(v, 3) for k, v in proc.timing.items()}},
            "frames_per_s": round(len(results) / max(t_proc, 1e-9), 1),
            "shapes": proc.shapes, "meshes_built": proc.meshes_built}


def _write(w: Any, results: list[FrameResult], rows: list[dict[str, Any]], tch: Any) -> None:
    centroid = None
    for r, row in zip(results, rows, strict=True):
        w.attributes(r.time_ns, row)
        if r.arm_points_mm is not None:
            w.arm(r.time_ns, r.arm_points_mm)
            centroid = r.arm_points_mm.mean(axis=0)
        if centroid is not None and np.all(np.isfinite(r.vertical)):
            vt, lg, lt = arm_axes(r.vertical)
            w.transform(r.time_ns, centroid + r.arm_offset_mm, np.stack([lt, lg, vt]))
        if r.hand_vertices_mm is not None:
            w.hand(r.time_ns, r.hand_vertices_mm, r.hand_faces)
        if r.contact_points_mm is not None:
            w.region(r.time_ns, r.contact_points_mm)
    for k, x in enumerate(tch):
        w.touch(round(x.stop_s * 1e9), {"touch": k, "start_s": x.start_s,
                                              "stop_s": x.stop_s, "n_frames": x.n_frames,
                                              "duration_s": x.duration_s})


def main_contact(args: argparse.Namespace) -> int:
    """``touchrig contact``: exit 0 when done, 2 when the session cannot be processed."""
    try:
        summary = run_contact(args.session, method=args.method, velocity=args.velocity,
                              hand=args.hand,
                              joint_noise_mm=args.joint_noise_mm,
                              template_topic=args.template_topic, seed=args.seed,
                              out=args.out, viz_every=args.viz_every, jobs=args.jobs,
                              progress=not args.json and sys.stderr.isatty())
    except (SessionError, BackendError) as err:
        print(f"touchrig contact: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        st = ", ".join(f"{k} {v}" for k, v in summary["statuses"].items() if v)
        print(f"{summary['frames']} frames ({st}); {len(summary['touches'])} touches; "
              f"{summary['contact_frames']} contact frames; "
              f"{summary['frames_per_s']} frames/s", file=sys.stderr)
        print(summary["out"])
    return 0
