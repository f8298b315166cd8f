"""Small session files made with SessionWriter for the processing tests (known contents)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from acquire.store import SessionWriter
from devices.base import StreamSpec
from devices.schemas import event, json_schema, pose_in_frame, raw_image
from devices.sessionfile import EV_TRIAL_START, EV_TRIAL_STOP, EVENTS_TOPIC, MD_SUMMARY

T0_NS = 1_800_000_000_000_000_000
LASER_HZ = 1500.0
N_LASER = 3000
N_POSE = 480
N_IMG = 6

LASER = json_schema("test.Distance", {"distance_mm": {"type": ["number", "null"]},
                                      "status": {"type": "string"},
                                      "raw": {"type": "integer"}})


def laser_value(k: int) -> float | None:
    """The laser's k-th distance (None every 97th sample: status not ok)."""
    return None if k % 97 == 5 else round(100.0 + 10.0 * np.sin(k / 50.0), 6)


def write_session(path: Path, *, chunk_size_bytes: int = 8192, finish: bool = True) -> Path:
    """A two-second session: a laser at 1.5 kHz (JSON), a pose at 240 Hz (protobuf), six
    16-bit images, two trials and a summary record written last."""
    w = SessionWriter(path, chunk_size_bytes=chunk_size_bytes, compression="zstd",
                      flush_interval_s=1e9)
    w.add_channel(EVENTS_TOPIC, event())
    cl = w.add_stream("laser", "ild1402", StreamSpec(
        "distance", LASER, LASER_HZ, {"distance_mm": "mm", "raw": "counts"}, "laser"))
    cp = w.add_stream("em", "trakstar", StreamSpec("pose", pose_in_frame(), 240.0,
                                                   {"position": "m"}, "transmitter"))
    ci = w.add_stream("cam", "sim", StreamSpec("depth", raw_image(), 3.0, {"data": "mm"},
                                               "cam"))
    del cl, cp, ci
    w.write_topic(EVENTS_TOPIC, {"start_ns": T0_NS, "end_ns": T0_NS, "metadata": {
        "kind": "session_start"}}, log_time_ns=T0_NS)
    trials = [(1, 0.2, 0.9, "yes"), (2, 1.0, 1.8, "no")]
    events = []
    for k, a, b, done in trials:
        meta = {"trial": k, "block": k - 1, "label": f"Trial {k}", "gesture": "stroke",
                "level": "medium", "direction": "longitudinal"}
        sa, sb = T0_NS + int(a * 1e9), T0_NS + int(b * 1e9)
        events.append((sa, {"start_ns": sa, "end_ns": sa,
                            "metadata": {"kind": EV_TRIAL_START, **meta}}))
        events.append((sb, {"start_ns": sa, "end_ns": sb,
                            "metadata": {"kind": EV_TRIAL_STOP, "completed": done, **meta}}))
    out: list[tuple[int, str, object, int, int, int]] = []
    for k in range(N_LASER):
        t = T0_NS + round(k * 1e9 / LASER_HZ)
        v = laser_value(k)
        out.append((t + 3_000_000, "/laser/distance",
                    {"distance_mm": v, "status": "ok" if v is not None else "no_target",
                     "raw": k}, t, k * 666_667, k))
    for k in range(N_POSE):
        t = T0_NS + round(k * 1e9 / 240)
        out.append((t + 1_000_000, "/em/pose",
                    {"position_mm": (k, 2.0 * k, -k), "orientation_xyzw": (0, 0, 0, 1)},
                    t, k * 4_166_667, k))
    for k in range(N_IMG):
        t = T0_NS + round(k * 1e9 / 3)
        out.append((t + 20_000_000, "/cam/depth", image(k), t, k, k))
    out.sort(key=lambda r: r[0])
    ei = 0
    for log_ns, topic, payload, ts, pub, seq in out:
        while ei < len(events) and events[ei][0] <= log_ns:
            w.write_topic(EVENTS_TOPIC, events[ei][1], log_time_ns=events[ei][0])
            ei += 1
        w.write_topic(topic, payload, log_time_ns=log_ns, publish_time_ns=pub,
                      timestamp_ns=ts, sequence=seq)
    w.add_metadata(MD_SUMMARY, {"stopped_by": "test", "messages": str(len(out))})
    if finish:
        w.finish()
    else:
        w.flush()
    return path


def image(k: int) -> np.ndarray:
    """The k-th 16-bit test image (8 x 12)."""
    return (np.arange(96, dtype=np.uint16).reshape(8, 12) * (k + 1)).astype(np.uint16)


def chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(offset, length) of each chunk, from the file's own chunk index (mcap's reader)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def corrupt(src: Path, dst: Path, offset: int, value: int | None = None) -> Path:
    """A copy of ``src`` with the byte at ``offset`` flipped (or set to ``value``)."""
    data = bytearray(src.read_bytes())
    data[offset] = (data[offset] ^ 0xFF) if value is None else value
    dst.write_bytes(bytes(data))
    return dst
