"""Offline clock refit: known offset and drift from bursty arrivals, segments, drops, truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from acquire.cli import main
from acquire.clock import ClockModel
from acquire.store import SessionWriter
from devices.base import StreamSpec
from devices.schemas import json_schema
from processing.clockfit import LowerEnvelope, fit_lower_envelope
from processing.sync import segment_bounds, sync_session, sync_stream

S0_NS = 1_800_000_000_000_000_000  # session time at scene time 0


def bursty_arrivals(t_s: np.ndarray, rng: np.random.Generator, *, latency_ms: float = 0.5,
                    lo_ms: float = 1.0, hi_ms: float = 16.0) -> np.ndarray:
    """USB-serial delivery: a sample waits for the next burst; bursts 1 to 16 ms apart."""
    ready = t_s + latency_ms / 1000
    gaps = rng.uniform(lo_ms, hi_ms, int(ready[-1] / (lo_ms / 1000)) + 10) / 1000
    bursts = np.cumsum(gaps)
    return bursts[np.searchsorted(bursts, ready)]


def device_stream(rate_hz: float, seconds: float, offset_s: float, drift_ppm: float,
                  seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(true session ns, arrival session ns, device ns, sequence) of a drifting device."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate_hz)) / rate_hz
    device_ns = np.round((offset_s + (1 + drift_ppm * 1e-6) * t) * 1e9).astype(np.int64)
    arrival = bursty_arrivals(t, rng)
    true_ns = S0_NS + np.round(t * 1e9).astype(np.int64)
    return true_ns, S0_NS + np.round(arrival * 1e9).astype(np.int64), device_ns, \
        np.arange(t.size)


def test_known_offset_and_drift_from_bursty_arrivals() -> None:
    true, arrival, dev, seq = device_stream(240.0, 300.0, 37.25, 50.0)
    st = sync_stream("/em/pose", arrival, dev, seq)
    (seg,) = st.segments
    # session = scene = (device - offset) / (1 + drift): the fitted slope is 1 / (1 + 50 ppm)
    assert seg.drift_ppm == pytest.approx(1e6 / (1 + 50e-6) - 1e6, abs=0.2)
    err_ms = (st.t_fit_ns - 0.5e6 - true) / 1e6  # less the constant 0.5 ms latency
    assert np.sqrt(np.mean(err_ms**2)) < 0.5 and np.max(np.abs(err_ms)) < 0.5
    # the offset at the first sample: session minus device time there, plus the latency
    assert seg.offset_ns / 1e6 == pytest.approx((S0_NS - 37.25e9 + 0.5e6) / 1e6, abs=0.5)
    # least squares on the same points is off by about the mean delay (several ms)
    ls = np.polyval(np.polyfit(dev - dev[0], arrival - arrival[0], 1), dev - dev[0])
    assert np.mean(ls + arrival[0] - 0.5e6 - true) / 1e6 > 3.0


def test_delay_spikes_do_not_move_the_fit() -> None:
    true, arrival, dev, seq = device_stream(1500.0, 60.0, 5.0, -50.0, seed=3)
    rng = np.random.default_rng(9)
    spiky = arrival.copy()
    # a loaded host: 30 stalls of 50 to 900 ms; what arrives during one waits until its end
    for start in rng.uniform(0, 60e9, 30).astype(np.int64) + int(arrival[0]):
        end = start + int(rng.uniform(50e6, 900e6))
        stalled = (spiky >= start) & (spiky < end)
        spiky[stalled] = end
    assert (spiky - arrival).max() > 40e6
    st = sync_stream("/laser/distance", spiky, dev, seq)
    err_ms = (st.t_fit_ns - 0.5e6 - true) / 1e6
    assert np.max(np.abs(err_ms)) < 0.5


def test_segments_at_reset_gap_and_sequence_restart() -> None:
    log = np.array([0, 10, 20, 30, 40, 10_000_000_050, 10_000_000_060, 10_000_000_070,
                    10_000_000_080], dtype=np.int64)
    pub = np.array([100, 110, 120, 130, 140, 5, 15, 25, 35], dtype=np.int64)  # reset
    assert segment_bounds(log, pub) == [(0, 5), (5, 9)]
    pub2 = log + 7
    assert segment_bounds(log, pub2, gap_s=5.0) == [(0, 5), (5, 9)]  # a 10 s silence
    assert segment_bounds(log, pub2, gap_s=20.0) == [(0, 9)]
    seq = np.array([0, 1, 2, 3, 4, 0, 1, 2, 3])
    assert segment_bounds(log, pub2, seq, gap_s=20.0) == [(0, 5), (5, 9)]
    wrap = np.array([2**32 - 3, 2**32 - 2, 2**32 - 1, 0, 1, 2, 3, 4, 5])
    assert segment_bounds(log, pub2, wrap, gap_s=20.0) == [(0, 9)]


def test_a_host_stall_is_a_delay_not_a_reset() -> None:
    true, arrival, dev, seq = device_stream(1500.0, 30.0, 5.0, 50.0, seed=6)
    late = arrival.copy()
    stall = (arrival > arrival[0] + 4e9) & (arrival < arrival[0] + 6.5e9)
    late[stall] = arrival[0] + int(6.5e9)  # 2.5 s of samples arrive at once
    st = sync_stream("/laser/distance", late, dev, seq)
    assert len(st.segments) == 1
    assert np.max(np.abs(st.t_fit_ns - 0.5e6 - true)) / 1e6 < 0.5
    # a device clock that jumps 1.5 s while its samples keep arriving is a reset
    dev2 = dev.copy()
    dev2[np.argmax(stall):] += int(1.5e9)
    assert len(sync_stream("/x", arrival, dev2, seq).segments) == 2


def test_drops_table() -> None:
    _, arrival, dev, seq = device_stream(240.0, 10.0, 0.0, 0.0)
    keep = (seq < 100) | (seq > 104)
    st = sync_stream("/em/pose", arrival[keep], dev[keep], seq[keep])
    (d,) = st.drops
    assert (d.topic, d.from_seq, d.to_seq, d.count) == ("/em/pose", 99, 105, 5)
    assert d.seconds == pytest.approx(5 / 240, rel=1e-3)
    assert st.dropped == 5 and len(st.segments) == 1


def test_batch_and_online_envelope_agree() -> None:
    rng = np.random.default_rng(4)
    x = np.sort(np.round(rng.uniform(0, 1e11, 5000)))
    y = 3e6 + (1 - 20e-6) * x + rng.exponential(4e6, x.size)
    env = LowerEnvelope()
    for a, b in zip(x.tolist(), y.tolist(), strict=True):
        env.add(a, b)
    f = fit_lower_envelope(x, y)
    assert (f.a, f.b, f.hull_points) == pytest.approx((*env.fit(), len(env.hx)))
    # the online clock model gives the same line (it delegates to the envelope)
    m = ClockModel()
    for a, b in zip(x.astype(np.int64).tolist(), y.astype(np.int64).tolist(), strict=True):
        m.add(a, b)
    g = fit_lower_envelope(x.astype(np.int64) - int(x[0]), y.astype(np.int64) - int(y[0]))
    assert m.estimate().skew_ppm == pytest.approx((g.b - 1) * 1e6, abs=1e-6)


CLOCK = json_schema("touchrig.truth.Clock", {"offset_s": {"type": "number"},
                                             "drift_ppm": {"type": "number"}})
SCENE = json_schema("touchrig.truth.Scene", {"k": {"type": "integer"}})
VALUE = json_schema("test.Value", {"v": {"type": "number"}})


def simulated_session(path: Path, offset_s: float = 12.5, drift_ppm: float = 50.0,
                      truth_drift_ppm: float | None = None) -> Path:
    """A truth stream (scene time in publish_time), the device's true clock and a 240 Hz
    stream arriving in 1-16 ms bursts."""
    _, arrival, dev, seq = device_stream(240.0, 120.0, offset_s, drift_ppm, seed=5)
    with SessionWriter(path, chunk_size_bytes=65536) as w:
        w.add_stream("truth", "truth", StreamSpec("scene", SCENE, None, {}))
        w.add_stream("truth", "truth", StreamSpec("clock/em", CLOCK, None, {}))
        w.add_stream("em", "trakstar", StreamSpec("pose", VALUE, 240.0, {"v": "mm"}))
        rows = [(int(a), "/em/pose", {"v": 1.0}, int(d), int(s))
                for a, d, s in zip(arrival, dev, seq, strict=True)]
        for k in range(121):
            t = S0_NS + k * 1_000_000_000
            rows.append((t, "/truth/scene", {"k": k}, k * 1_000_000_000, k))
            told = drift_ppm if truth_drift_ppm is None else truth_drift_ppm
            rows.append((t, "/truth/clock/em", {"offset_s": offset_s, "drift_ppm": told,
                                                "registered": True, "latency_ms": 0.5},
                         k * 1_000_000_000, k))
        rows.sort(key=lambda r: r[0])
        for log_ns, topic, payload, pub, s in rows:
            w.write_topic(topic, payload, log_time_ns=log_ns, publish_time_ns=pub,
                          sequence=s)
    return path


def test_sync_error_against_the_truth(tmp_path: Path) -> None:
    r = sync_session(simulated_session(tmp_path / "sim.mcap"))
    assert r.simulated
    (st,) = r.streams
    assert st.topic == "/em/pose" and st.latency_ms == 0.5
    assert st.sync_error_ms_rms is not None and st.sync_error_ms_rms < 0.5
    assert st.sync_error_ms_max is not None and st.sync_error_ms_max < 0.5
    # the error is measured, not assumed: a truth 10 ppm off shows over 120 s
    bad = sync_session(simulated_session(tmp_path / "bad.mcap", truth_drift_ppm=60.0))
    assert bad.streams[0].sync_error_ms_max is not None
    assert bad.streams[0].sync_error_ms_max > 0.5


def test_touchrig_sync_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = simulated_session(tmp_path / "sim.mcap")
    assert main(["sync", str(p), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (st,) = doc["streams"]
    assert {"topic", "segments", "offset_ms", "drift_ppm", "residual_ms_rms", "dropped",
            "sync_error_ms_rms", "sync_error_ms_max"} <= set(st)
    assert st["topic"] == "/em/pose" and st["dropped"] == 0
    assert st["drift_ppm"] == pytest.approx(-50.0, abs=0.5)
    assert main(["sync", str(p)]) == 0
    out = capsys.readouterr().out
    assert "/em/pose" in out and "err rms ms" in out
    assert main(["sync", str(tmp_path / "none.mcap")]) == 2


def test_touchrig_sync_on_a_killed_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) \
        -> None:
    p = simulated_session(tmp_path / "sim.mcap")
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size * 2 // 3])
    assert main(["sync", str(cut), "--json"]) == 0
    (st,) = json.loads(capsys.readouterr().out)["streams"]
    assert 0 < st["n"] < 240 * 120 and st["sync_error_ms_rms"] < 0.5
