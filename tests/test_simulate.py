"""`touchrig simulate`: simulated rigs recorded in full on virtual time, the same on any load."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import pytest
from mcap.reader import make_reader

from acquire.config import load_rig, parse_rig
from acquire.simulation import simulate
from devices import timebase
from devices.base import Device, Sample, StreamSpec
from devices.schemas import json_schema
from devices.sessionfile import MD_TOUCHRIG, TIME_BASE_VIRTUAL
from processing.load import scan
from tests.conftest import REPO, TOUCHRIG

START = "2026-01-01T09:00:00Z"
CAMERA_FPS = 30

Message = tuple[int, int, int, str]


def messages(path: Path) -> dict[str, list[Message]]:
    """(log_time, publish_time, sequence, sha1 of the payload) of every message, per topic,
    in file order."""
    out: dict[str, list[Message]] = {}
    with path.open("rb") as f:
        for _schema, channel, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (m.log_time, m.publish_time, m.sequence, hashlib.sha1(m.data).hexdigest()))
    return out


def run_simulate(args: Sequence[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    p = subprocess.run([*TOUCHRIG, "simulate", *args], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return p


def check_rate(frames: list[Message], rate_hz: float) -> None:
    """One message per 1/rate_hz of device time (publish_time), first to last."""
    span_s = (frames[-1][1] - frames[0][1]) / 1e9
    assert len(frames) - 1 == pytest.approx(span_s * rate_hz, abs=1.0)


def check_camera(msgs: dict[str, list[Message]], stop_ns: int) -> int:
    """Colour and depth hold every frame from the camera's first to the session's stop
    (``stop_ns``, session time), at exactly 30 fps of the device clock, numbered without a
    gap; returns the count."""
    color, depth = msgs["/kinect/color"], msgs["/kinect/depth"]
    assert len(color) == len(depth)
    for frames in (color, depth):
        seqs = [m[2] for m in frames]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # 0 dropped
        span_ns = frames[-1][1] - frames[0][1]  # device time (publish_time)
        assert abs(span_ns - (len(frames) - 1) * 1e9 / CAMERA_FPS) <= 1000  # us-rounded
    n = len(color)
    # every frame delivered from the first to the stop (the readers hand over what arrives
    # while the session stops)
    expected = int((stop_ns - color[0][0]) / 1e9 * CAMERA_FPS) + 1
    assert expected - 1 <= n <= expected + 1, (n, expected)
    return n


@pytest.fixture(scope="module")
def area(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                             Path]:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO)
    out = tmp_path_factory.mktemp("area")
    p = run_simulate(["rigs/sim-area.yaml", "--duration", "20", "--out", str(out),
                      "--start", START], env)
    return p, Path(p.stdout.strip().splitlines()[-1])


def test_sim_area_holds_every_camera_frame_beside_the_mat_and_the_truth(area) -> None:
    p, path = area
    assert path.is_file() and path.parent.name.startswith("area")
    assert "wall-clock-to-virtual ratio" in p.stderr
    s = scan(path)
    assert s.finalized
    assert s.metadata[MD_TOUCHRIG]["time_base"] == TIME_BASE_VIRTUAL
    assert "log_time" in s.metadata[MD_TOUCHRIG]["timestamps"]
    # the virtual session starts at --start, exactly
    start_ns = int(dt.datetime.fromisoformat(START).timestamp()) * 10**9
    assert s.events[0]["kind"] == "session_start" and s.events[0]["time_ns"] == start_ns
    stop = next(e for e in s.events if e["kind"] == "session_stop")
    assert float(stop["elapsed_s"]) == pytest.approx(20.0, abs=0.11)
    msgs = messages(path)
    n = check_camera(msgs, stop["time_ns"])
    assert n >= 594  # of the 600 frames of 20 s at 30 fps
    topics = {x.topic: x for x in s.streams}
    assert topics["/kinect/color"].dropped == topics["/kinect/depth"].dropped == 0
    mat = msgs["/mat/pressure"]
    assert topics["/mat/pressure"].dropped == 0
    # the bridge sends a frame every 1/29.3 s of its clock (drift of tens of ppm)
    span_s = (mat[-1][0] - mat[0][0]) / 1e9
    assert (len(mat) - 1) / span_s == pytest.approx(29.3, rel=2e-3)
    assert len(mat) >= 29.3 * 19.8
    for t in ("/truth/hand", "/truth/contact", "/truth/scene", "/truth/clock/kinect",
              "/truth/clock/mat"):
        assert topics[t].count > 0 and topics[t].dropped == 0, t
    check_rate(msgs["/truth/hand"], 100.0)
    assert len(msgs["/truth/hand"]) >= 100 * 20


def test_info_says_the_file_was_recorded_on_virtual_time(area, env) -> None:
    _, path = area
    p = subprocess.run([*TOUCHRIG, "info", str(path)], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "time base virtual" in p.stdout


def test_same_rig_seed_and_start_give_the_same_messages_beside_a_cpu_burner(
        tmp_path: Path, env: dict[str, str]) -> None:
    args = ["rigs/sim-area.yaml", "--duration", "4", "--seed", "3", "--start", START]
    quiet = run_simulate([*args, "--out", str(tmp_path / "quiet")], env)
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = run_simulate([*args, "--out", str(tmp_path / "loaded")], env)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    a = messages(Path(quiet.stdout.strip().splitlines()[-1]))
    b = messages(Path(loaded.stdout.strip().splitlines()[-1]))
    assert len(a["/kinect/color"]) > 100 and len(a["/mat/pressure"]) > 100
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], topic  # every message, in the same order per topic


class Stuck(Device):
    """A device whose read blocks outside the virtual clock for 2 s of wall time after 0.5 s
    of virtual time (a real socket, a lock held elsewhere...)."""

    plugin: ClassVar[str] = "stuck"
    needs_transport: ClassVar[bool] = False
    default_url: ClassVar[str | None] = "sim://stuck"
    SCHEMA = json_schema("test.Tick", {"n": {"type": "integer"}})

    def _describe(self) -> list[StreamSpec]:
        return [StreamSpec("tick", self.SCHEMA, 10.0)]

    def _start(self) -> None:
        self._n = 0
        self._t0 = timebase.now_ns()
        self._stuck = False

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        import threading

        now = timebase.now_ns()
        if now - self._t0 > 500_000_000 and not self._stuck:
            self._stuck = True
            threading.Event().wait(2.0)  # blocked where the virtual clock cannot see
        due = self._t0 + (self._n + 1) * 100_000_000  # 10 Hz
        if now < due:
            timebase.sleep(min(timeout_s, (due - now) / 1e9))
            return ()
        self._n += 1
        return [Sample("tick", self._n, now, now, {"n": self._n})]


def test_a_stuck_participant_ends_the_simulation_with_an_error_naming_it(
        tmp_path: Path) -> None:
    rig = parse_rig("name: stuck\ndevices:\n  - {name: stuck, plugin: sim-signal, "
                    "url: 'sim://sim-signal'}\n")
    run = simulate(rig, out_dir=tmp_path, duration_s=30.0, watchdog_s=0.5,
                   devices=[Stuck("stuck")])
    assert run.error is not None
    assert "participant 'read-stuck'" in str(run.error)
    assert "at virtual time 0.600 s" in str(run.error)
    assert "_read_internal" in str(run.error)  # where it is stuck
    assert run.result.stopped_by.startswith("simulation stalled")
    s = scan(run.result.path)
    assert s.finalized
    assert [e["kind"] for e in s.events][-1] == "session_stop"
    assert run.virtual_s < 10.0  # it stopped, rather than run on to the 30 s


class Holder(Device):
    """A device that, like the laser's driver, holds its values and hands them all over
    when stopped (more than the recorder's queue on virtual time holds)."""

    plugin: ClassVar[str] = "holder"
    needs_transport: ClassVar[bool] = False
    default_url: ClassVar[str | None] = "sim://holder"
    SCHEMA = json_schema("test.Tick", {"n": {"type": "integer"}})
    HELD = 300

    def _describe(self) -> list[StreamSpec]:
        return [StreamSpec("tick", self.SCHEMA, 100.0)]

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        timebase.sleep(timeout_s)
        return ()

    def _stop(self) -> None:
        now = timebase.now_ns()
        self._pending.extend(Sample("tick", n, now, now, {"n": n}) for n in range(self.HELD))


def test_values_handed_over_on_stop_wait_for_a_writer_that_stalls(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A writer that stops for more than a second of wall time while a driver hands over
    what it held (a loaded machine) loses none of it: the hand-over waits for the writer."""
    import time

    from acquire.store import SessionWriter

    write = SessionWriter.write
    written = [0]

    def stalling(self: SessionWriter, channel_id: int, data: Any, **kw: Any) -> None:
        if channel_id == self.channel_id("/hold/tick"):
            written[0] += 1
            if written[0] == 100:
                time.sleep(1.5)  # wall time, outside the virtual clock
        write(self, channel_id, data, **kw)

    monkeypatch.setattr(SessionWriter, "write", stalling)
    rig = parse_rig("name: hold\ndevices:\n  - {name: sig, plugin: sim-signal, "
                    "url: 'sim://sim-signal'}\n")
    run = simulate(rig, out_dir=tmp_path, duration_s=0.5, devices=[Holder("hold")])
    assert run.error is None and run.result.ok, run.result.failures
    s = scan(run.result.path)
    (tick,) = [x for x in s.streams if x.topic == "/hold/tick"]
    assert written[0] == tick.count == Holder.HELD and tick.dropped == 0
    summary = json.loads(s.metadata["session_summary"]["devices"])
    assert next(d for d in summary if d["name"] == "hold")["queue_drops"] == 0


def _simulate(rig_name: str, duration_s: float, tmp_path: Path) -> dict[str, Any]:
    run = simulate(load_rig(REPO / "rigs" / rig_name), out_dir=tmp_path, duration_s=duration_s,
                   start_utc=dt.datetime.fromisoformat(START))
    assert run.error is None and run.result.ok, run.result.failures
    s = scan(run.result.path)
    assert s.finalized and s.metadata[MD_TOUCHRIG]["time_base"] == TIME_BASE_VIRTUAL
    stop = next(e for e in s.events if e["kind"] == "session_stop")
    return {"msgs": messages(run.result.path), "topics": {x.topic: x for x in s.streams},
            "stop_ns": stop["time_ns"]}


def test_sim_velocity_records_the_camera_and_the_em_tracker_in_full(tmp_path: Path) -> None:
    got = _simulate("sim-velocity.yaml", 3.0, tmp_path)
    assert check_camera(got["msgs"], got["stop_ns"]) >= 3.0 * CAMERA_FPS - 6
    pose = got["msgs"]["/em/pose"]
    assert got["topics"]["/em/pose"].dropped == 0
    span_s = (pose[-1][1] - pose[0][1]) / 1e9  # the tracker's own clock
    assert (len(pose) - 1) / span_s == pytest.approx(240.0, rel=1e-3)
    assert len(pose) >= 240 * 2.8
    check_rate(got["msgs"]["/truth/hand"], 100.0)


def test_sim_depth_records_the_camera_and_the_laser_in_full(tmp_path: Path) -> None:
    got = _simulate("sim-depth.yaml", 3.0, tmp_path)
    assert check_camera(got["msgs"], got["stop_ns"]) >= 3.0 * CAMERA_FPS - 6
    laser = got["msgs"]["/laser/distance"]
    assert got["topics"]["/laser/distance"].dropped == 0
    seqs = [m[2] for m in laser]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(laser) >= 1500 * 2.8  # 1.5 kHz, from the laser's boot to the end
    check_rate(got["msgs"]["/truth/contact"], 30.0)
