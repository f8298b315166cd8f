"""Processing benchmarks, each figure beside its baseline measured in the same run.

1. Reading a 10-minute laser stream (900 000 samples) into arrays (``open_session(...)
   .stream(topic)``) against a bare loop of mcap's reader with the same decoding (one
   ``json.loads`` per message, fields appended to lists, lists to arrays).
   Goal: at least 0.8 of the bare loop's speed, under 2 s.
2. Resampling those 900 000 samples to 30 Hz camera frames (``resample``, anti-aliased)
   against plain ``np.interp`` (aliased). Goal: under 50 ms.
3. ``processing.align.dtw`` against dtaidistance called directly on the same series
   (``warping_path_fast(..., include_distance=True)``, and ``distance_fast``).
   Goal: at most 1.1x.
4. ``touchrig sync`` of a 10-minute session with all instruments, built synthetically with
   ``SessionWriter`` (see :func:`write_full_session`), against reading the same file's
   messages with mcap's reader (no decoding), and beside the old reading path
   (``benchmarks/oldpath.py``: no chunk cache; the truth clocks' pass decompressed the file
   again). Goal: under 10 s.
5. Every topic of that session into arrays: ``Session.streams(topics)`` (one pass over the
   chunks) against the old path (``stream(topic)`` per topic, one pass each, no cache);
   then the same topics again from the same Session (the chunk cache).

Run: ``PYTHONPATH=$PWD python benchmarks/bench_processing.py [--minutes 10] [--keep DIR]``
"""

from __future__ import annotations

import argparse
import gc
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from acquire.store import SessionWriter  # noqa: E402
from devices.base import StreamSpec  # noqa: E402
from devices.ild1402.device import DISTANCE_SCHEMA  # noqa: E402
from devices.schemas import event, grid, json_schema, pose_in_frame, raw_image  # noqa: E402
from devices.sessionfile import EVENTS_TOPIC  # noqa: E402

try:  # the decoding processing uses, so the baseline decodes the same way
    from orjson import loads as decode_json
except ImportError:
    decode_json = json.loads

S0_NS = 1_800_000_000_000_000_000
CLOCK = json_schema("touchrig.truth.Clock", {"offset_s": {"type": "number"},
                                             "drift_ppm": {"type": "number"}})
HAND = json_schema("touchrig.truth.Hand", {"mcp_mm": {"type": "array"}})
SIGNAL = json_schema("touchrig.Signal", {"values": {"type": "array"}})
SUMMARY = json_schema("touchrig.tactarray.Summary", {"contact_area_mm2": {"type": "number"},
                                                     "total_force_n": {"type": "number"}})
STATUS = json_schema("touchrig.trakstar.Status", {"cycle": {"type": "integer"}})


def best_of(fn: Callable[[], Any], n: int = 3) -> tuple[float, Any]:
    """Shortest wall time of ``n`` runs, s, and the last result."""
    best, out = float("inf"), None
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def bursty(t_s: np.ndarray, rng: np.random.Generator, lo_ms: float = 1.0,
           hi_ms: float = 16.0, latency_ms: float = 0.5) -> np.ndarray:
    """Arrival times (s) of samples taken at ``t_s`` through USB-serial bursts."""
    if hi_ms <= 0:
        return t_s + latency_ms / 1000
    ready = t_s + latency_ms / 1000
    bursts = np.cumsum(rng.uniform(lo_ms, hi_ms, int(ready[-1] / (lo_ms / 1000)) + 10) / 1000)
    return bursts[np.searchsorted(bursts, ready)]


class _Dev:
    """One simulated instrument: its clock and its delivery."""

    def __init__(self, name: str, offset_s: float, drift_ppm: float, burst: tuple[float, float],
                 seed: int) -> None:
        self.name, self.offset_s, self.drift_ppm = name, offset_s, drift_ppm
        self.burst = burst
        self.rng = np.random.default_rng(seed)

    def times(self, rate_hz: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """(arrival on session time ns, device time ns) of a regular stream."""
        t = np.arange(int(seconds * rate_hz)) / rate_hz
        dev = np.round((self.offset_s + (1 + self.drift_ppm * 1e-6) * t) * 1e9)
        arr = bursty(t, self.rng, *self.burst)
        return S0_NS + np.round(arr * 1e9).astype(np.int64), dev.astype(np.int64)


def _acq_ns(dev_ns: np.ndarray, d: _Dev) -> np.ndarray:
    """The acquisition time on session time (what the payload's timestamp holds)."""
    t = (dev_ns / 1e9 - d.offset_s) / (1 + d.drift_ppm * 1e-6)
    return S0_NS + np.round(t * 1e9).astype(np.int64)


def write_full_session(path: Path, minutes: float) -> dict[str, int]:
    """A synthetic session of every instrument the rig has, ``minutes`` long.

    truth (hand 100 Hz, scene and clocks 1 Hz), laser 1500 Hz (JSON), EM tracker 240 Hz (pose
    protobuf + status JSON), sim-signal 1500 Hz, pressure mat 29.3 Hz (Grid 32 x 32 float32
    + summary), depth camera 30 Hz (RawImage 160 x 120 uint16: small frames, the sync reads
    times only but must decompress every chunk); every device clock 50 ppm off, serial
    devices in 1-16 ms bursts, the rest 0.5 ms late. Returns messages per topic.
    """
    seconds = minutes * 60
    devs = {"laser": _Dev("laser", 0.0, -50.0, (1, 16), 1), "em": _Dev("em", 3.0, 50.0, (1, 16), 2),
            "sig": _Dev("sig", 999.0, 50.0, (4, 4), 3), "mat": _Dev("mat", 17.0, 50.0, (0, 0), 4),
            "kinect": _Dev("kinect", 0.0, -50.0, (0, 0), 5)}
    rows: list[tuple[int, str, Any, int, int, int]] = []
    counts: dict[str, int] = {}

    def add(topic: str, log: np.ndarray, dev: np.ndarray, payload: Callable[[int], Any],
            clock: _Dev | None = None) -> None:
        ts = _acq_ns(dev, clock) if clock is not None else log
        for k in range(log.size):
            rows.append((int(log[k]), topic, payload(k), int(dev[k]), k, int(ts[k])))
        counts[topic] = int(log.size)

    lg, dv = devs["laser"].times(1500, seconds)
    add("/laser/distance", lg, dv, lambda k: {"distance_mm": 100.0 + (k % 100) * 0.01,
                                               "status": "ok", "raw": k % 16384}, devs["laser"])
    lg, dv = devs["em"].times(240, seconds)
    add("/em/pose", lg, dv, lambda k: {"position_mm": (k % 50, 2.0, 3.0),
                                        "orientation_xyzw": (0, 0, 0, 1)}, devs["em"])
    add("/em/status", lg, dv, lambda k: {"cycle": k}, devs["em"])
    lg, dv = devs["sig"].times(1500, seconds)
    add("/sig/signal", lg, dv, lambda k: {"values": [k % 7, 1.0, 2.0]}, devs["sig"])
    lg, dv = devs["mat"].times(29.3, seconds)
    cells = np.zeros((32, 32), dtype=np.float32)
    add("/mat/pressure", lg, dv, lambda k: {"values": cells, "cell_size_mm": (7.9, 7.9),
                                               "fields": ("pressure_kpa",)}, devs["mat"])
    add("/mat/summary", lg, dv, lambda k: {"contact_area_mm2": float(k % 30),
                                            "total_force_n": 1.0}, devs["mat"])
    lg, dv = devs["kinect"].times(30, seconds)
    depth = (np.arange(160 * 120, dtype=np.uint16) % 4000).reshape(120, 160)
    add("/kinect/depth", lg, dv, lambda k: depth, devs["kinect"])
    scene_ns = np.arange(int(seconds * 100)) * 10_000_000
    add("/truth/hand", S0_NS + scene_ns, scene_ns, lambda k: {"mcp_mm": [1.0, 2.0, 3.0]})
    sec = np.arange(int(seconds)) * 1_000_000_000
    for d in devs.values():
        info = {"offset_s": d.offset_s, "drift_ppm": d.drift_ppm, "registered": True,
                "latency_ms": 0.5}
        add(f"/truth/clock/{d.name}", S0_NS + sec, sec, lambda k, i=info: i)
    rows.sort(key=lambda r: r[0])
    specs = {
        "/laser/distance": ("laser", StreamSpec("distance", DISTANCE_SCHEMA, 1500.0, {})),
        "/em/pose": ("em", StreamSpec("pose", pose_in_frame(), 240.0, {})),
        "/em/status": ("em", StreamSpec("status", STATUS, 240.0, {})),
        "/sig/signal": ("sig", StreamSpec("signal", SIGNAL, 1500.0, {})),
        "/mat/pressure": ("mat", StreamSpec("pressure", grid(), 29.3, {})),
        "/mat/summary": ("mat", StreamSpec("summary", SUMMARY, 29.3, {})),
        "/kinect/depth": ("kinect", StreamSpec("depth", raw_image(), 30.0, {})),
        "/truth/hand": ("truth", StreamSpec("hand", HAND, 100.0, {})),
    }
    for d in devs:
        specs[f"/truth/clock/{d}"] = ("truth", StreamSpec(f"clock/{d}", CLOCK, None, {}))
    with SessionWriter(path) as w:
        w.add_channel(EVENTS_TOPIC, event())
        for _, (device, spec) in specs.items():
            w.add_stream(device, "bench", spec)
        for log_ns, topic, payload, pub, seq, ts in rows:
            w.write_topic(topic, payload, log_time_ns=log_ns, publish_time_ns=pub,
                          timestamp_ns=ts, sequence=seq)
    return counts


def bare_laser(path: Path, topic: str) -> dict[str, np.ndarray]:
    """The baseline: mcap's reader, one json.loads per message, lists to arrays."""
    from mcap.reader import make_reader

    lt: list[int] = []
    pt: list[int] = []
    sq: list[int] = []
    ts: list[int] = []
    dist: list[Any] = []
    raw: list[int] = []
    status: list[str] = []
    loads = decode_json
    with open(path, "rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=[topic]):
            d = loads(m.data)
            lt.append(m.log_time)
            pt.append(m.publish_time)
            sq.append(m.sequence)
            s = d["timestamp"]
            ts.append(s["sec"] * 1_000_000_000 + s["nsec"])
            dist.append(d["distance_mm"])
            raw.append(d["raw"])
            status.append(d["status"])
    return {"log": np.array(lt), "pub": np.array(pt), "seq": np.array(sq), "t": np.array(ts),
            "distance_mm": np.array(dist, dtype=float), "raw": np.array(raw),
            "status": np.array(status)}


def bare_times(path: Path) -> int:
    """Baseline of the sync: every message of the file through mcap's reader, undecoded."""
    from mcap.reader import make_reader

    n = 0
    with open(path, "rb") as f:
        for _ in make_reader(f).iter_messages():
            n += 1
    return n


def bench_sync(path: Path, out: Path, minutes: float) -> None:
    """4. ``touchrig sync --json``, on the old reading path and on the current one."""
    from oldpath import old_path

    from acquire.cli import main as touchrig

    def run_sync() -> int:
        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = touchrig(["sync", str(path), "--json"])
        out.write_text(buf.getvalue())
        return code

    with old_path():
        t_sync_old, code_old = best_of(run_sync, 1)
    old_doc = out.read_text()
    t_sync, code = best_of(run_sync, 1)
    t_all, n_all = best_of(lambda: bare_times(path), 1)
    doc = json.loads(out.read_text())
    worst = max(s.get("sync_error_ms_rms") or 0 for s in doc["streams"])
    same = json.loads(old_doc)["streams"] == doc["streams"]
    print(f"4. touchrig sync --json of the {minutes:g}-min session ({len(doc['streams'])} "
          f"streams): {t_sync:.2f} s (goal < 10 s, exit {code}); old reading path "
          f"{t_sync_old:.2f} s (exit {code_old}, same JSON: {same}) -> "
          f"{t_sync / t_sync_old:.2f} of it; mcap reader over its {n_all} messages, "
          f"undecoded: {t_all:.2f} s; worst sync error {worst:.3f} ms RMS")
    for s in doc["streams"]:
        print(f"   {s['topic']:<20} n={s['n']:>7} drift {s['drift_ppm']:8.3f} ppm  error "
              f"{s.get('sync_error_ms_rms', float('nan')):.3f} ms RMS, "
              f"{s.get('sync_error_ms_max', float('nan')):.3f} max")


def bench_all_topics(path: Path) -> None:
    """5. Every topic into arrays: ``streams`` against one pass per topic (old path)."""
    from oldpath import open_old

    from processing.session import open_session

    topics = [t for t in open_session(path).topics if t != "/kinect/depth"] + ["/kinect/depth"]
    def timed(fn: Callable[[], Any]) -> tuple[float, float, Any]:
        """(wall s, CPU s of this process, result) of one run."""
        gc.collect()
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        return time.perf_counter() - t0, time.process_time() - c0, out

    t_old, c_old, _ = timed(lambda: {t: open_old(path).streams([t])[t] for t in topics})
    sn = open_session(path)
    t_new, c_new, new = timed(lambda: sn.streams(topics))
    n_msgs = sum(len(v) for v in new.values())
    del new
    t_again, c_again, _ = timed(lambda: sn.streams(topics))
    c = sn._cache
    print(f"5. every topic ({len(topics)}, {n_msgs} messages) into arrays: streams() "
          f"{t_new:.2f} s ({c_new:.2f} s CPU); old path, one pass per topic {t_old:.2f} s "
          f"({c_old:.2f} s CPU) -> {t_new / t_old:.2f} of it ({c_new / c_old:.2f} in CPU); "
          f"again from the same Session {t_again:.2f} s ({c_again:.2f} s CPU; cache "
          f"{c.nbytes / 2**20:.0f} of {c.max_bytes / 2**20:.0f} MiB, {c.hits} hits, "
          f"{c.misses} misses, "
          f"{len(sn._chunks)} chunks)")


def bench_dtw() -> None:
    """3. ``processing.align.dtw`` against dtaidistance on the same series."""
    from dtaidistance import dtw as dtai

    from processing.align import dtw

    gc.collect()
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(size=3000))
    b = np.roll(a, 15) + rng.normal(scale=0.1, size=3000)
    for kw in ({"window": 100}, {}):
        t_d = t_c = t_f = float("inf")
        for i in range(30):  # interleaved, order alternating, so all see the same load
            runs = [("ours", lambda kw=kw: dtw(a, b, **kw)),
                    ("c", lambda kw=kw: dtai.warping_path_fast(a, b, include_distance=True,
                                                              **kw)),
                    ("fast", lambda kw=kw: dtai.distance_fast(a, b, **kw))]
            for name, fn in runs if i % 2 else runs[::-1]:
                t, got = best_of(fn, 1)
                if name == "ours":
                    t_d, al = min(t_d, t), got
                elif name == "c":
                    t_c, dist = min(t_c, t), got[1]
                else:
                    t_f, dist_f = min(t_f, t), got
        assert al.distance == dist == dist_f
        print(f"3. dtw 3000 x 3000 {kw or 'unconstrained'}: {t_d * 1e3:.1f} ms; dtaidistance "
              f"warping_path_fast {t_c * 1e3:.1f} ms -> {t_d / t_c:.3f}x (goal <= 1.1x); "
              f"distance_fast alone {t_f * 1e3:.1f} ms")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--keep", help="keep the synthetic session in this folder")
    ap.add_argument("--session", help="use this synthetic session (from --keep) instead")
    args = ap.parse_args()
    import os

    from processing.resample import resample
    from processing.session import open_session

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    tmp = Path(tempfile.mkdtemp(prefix="bench_processing_"))
    path = tmp / "full.mcap"
    if args.session:
        shutil.copy(args.session, path)
        print(f"synthetic session {args.session}: {path.stat().st_size / 1e6:.0f} MB")
    else:
        t0 = time.perf_counter()
        counts = write_full_session(path, args.minutes)
        print(f"synthetic session: {args.minutes:g} min, {sum(counts.values())} messages, "
              f"{path.stat().st_size / 1e6:.0f} MB, written in {time.perf_counter() - t0:.1f} s")

    bench_dtw()  # first, before the big reads leave a heap for the collector to walk

    topic = "/laser/distance"
    t_bare, bare = best_of(lambda: bare_laser(path, topic), 2)
    t_ours, st = best_of(lambda: open_session(path).stream(topic), 2)
    assert np.array_equal(st.sequence, bare["seq"]) and np.array_equal(st.t_ns, bare["t"])
    assert np.array_equal(st["distance_mm"], bare["distance_mm"])
    print(f"   (JSON decoded with {decode_json.__module__}.loads in both)")
    print(f"1. read {len(st)} laser samples into arrays: {t_ours:.2f} s; bare mcap loop "
          f"{t_bare:.2f} s -> speed {t_bare / t_ours:.2f} of the bare loop "
          f"(goal >= 0.8 and < 2 s)")

    ref = np.arange(st.t_ns[0], st.t_ns[-1], round(1e9 / 30), dtype=np.int64)
    t_res, y = best_of(lambda: resample(st.t_ns, st["distance_mm"], ref), 5)
    t_interp, _ = best_of(lambda: np.interp(ref, st.t_ns, st["distance_mm"]), 5)
    print(f"2. resample {len(st)} samples to {ref.size} frames at 30 Hz: {t_res * 1e3:.1f} ms "
          f"(goal < 50 ms); np.interp alone (aliased) {t_interp * 1e3:.1f} ms; "
          f"NaN {int(np.isnan(y).sum())}")

    bench_sync(path, tmp / "sync.json", args.minutes)
    bench_all_topics(path)
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
        shutil.move(str(path), Path(args.keep) / path.name)
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
