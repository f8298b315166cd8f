"""Sessions: nothing lost, rollback on start failure, failures mid-session, operator input."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from acquire.config import parse_rig
from acquire.session import Session, SessionError
from devices.simsignal.device import SimSignal
from processing.load import scan

RIG = """
name: t
session: {{flush_interval_s: 0.2}}
devices:
  - name: a
    plugin: sim-signal
    url: sim://sim-signal?seed=1&drop_prob=0.01
    settings: {{rate_hz: 1000, frame_rate_hz: 20, frame_width: 32, frame_height: 24}}
{extra}
"""


def rig(extra: str = "", protocol: str = "") -> Any:
    extra = textwrap.indent(textwrap.dedent(extra).strip("\n"), "  ")
    return parse_rig(RIG.format(extra=extra) + textwrap.dedent(protocol))


def topics(summary) -> dict[str, Any]:
    return {s.topic: s for s in summary.streams}


class Scripted:
    """An operator that answers from a list (None = end of input)."""

    def __init__(self, answers: list[Any]) -> None:
        self.answers = list(answers)
        self.said: list[str] = []
        self.asked: list[str] = []

    def say(self, text: str) -> None:
        self.said.append(text)

    def ask(self, text: str) -> str | None:
        self.asked.append(text)
        answer = self.answers.pop(0) if self.answers else None
        if isinstance(answer, BaseException):
            raise answer
        return answer


def test_auto_session_loses_nothing_and_counts_the_sources_drops(tmp_path: Path) -> None:
    r = rig(protocol="""
        protocol:
          blocks:
            - {gesture: tap, levels: [low, high], repeats: 1, duration_s: 0.6}
    """)
    s = Session(r, out_dir=tmp_path, auto=True)
    emulators = []

    def grab(sess: Session) -> None:
        dev = sess.readers[0].device
        if not emulators and dev.transport is not None:
            emulators.append(dev.transport.emulator)

    res = s.run(on_tick=grab)
    assert res.ok and res.stopped_by == "protocol complete"
    emu = emulators[0]
    summary = scan(res.path)
    assert summary.finalized
    t = topics(summary)
    sig, frame = t["/a/signal"], t["/a/frame"]
    # every sample the source sent was written (at most one burst in flight at stop)
    assert emu.sent[0] - 40 <= sig.count <= emu.sent[0]
    assert emu.sent[1] - 2 <= frame.count <= emu.sent[1]
    assert abs(sig.dropped - emu.dropped[0]) <= 2
    assert res.statuses[0].queue_drops == 0
    assert 900 < sig.rate_hz < 1100
    kinds = [e["kind"] for e in summary.events]
    assert kinds == ["session_start", "trial_start", "trial_stop", "trial_start", "trial_stop",
                     "session_stop"]
    stop = summary.events[2]
    assert stop["level"] == "low" and 0.55 < (stop["end_ns"] - stop["start_ns"]) / 1e9 < 0.8
    assert t["/clock/a"].count >= 2
    assert json.loads(summary.metadata["rig"]["resolved"])["devices"][0]["name"] == "a"
    assert summary.metadata["touchrig"]["version"]
    assert "rig.yaml" in summary.attachments
    devs = json.loads(summary.metadata["session_summary"]["devices"])
    assert devs[0]["streams"]["signal"]["count"] == sig.count


def test_clock_estimates_track_the_source_drift(tmp_path: Path) -> None:
    from processing.load import read_messages

    r = parse_rig(RIG.format(extra="").replace("drop_prob=0.01", "drift_ppm=300&burst_min_ms=2&burst_max_ms=2"))
    res = Session(r, out_dir=tmp_path, duration_s=3.0, auto=True).run()
    est = [m.message for m in read_messages(res.path, ["/clock/a"])
           if m.message["stream"] == "signal"]
    assert est, "clock estimates are recorded"
    assert -450 < est[-1]["skew_ppm"] < -150, est[-1]  # device 300 ppm fast -> skew ~ -300
    # payload timestamps are acquisition estimates: never after arrival (log_time)
    for m in read_messages(res.path, ["/a/signal"]):
        ts = m.message["timestamp"]
        assert ts["sec"] * 10**9 + ts["nsec"] <= m.log_time_ns + 1_000_000


class Tracked(SimSignal):
    """A sim-signal that records the order it is opened and closed in."""

    log: list[str] = []

    def open(self) -> None:
        Tracked.log.append(f"open {self.name}")
        super().open()

    def close(self) -> None:
        if self.state != "closed":
            Tracked.log.append(f"close {self.name}")
        super().close()


def test_start_failure_rolls_back_in_reverse_order(tmp_path: Path) -> None:
    Tracked.log = []
    devs = [Tracked("a", "sim://sim-signal"), Tracked("b", "sim://sim-signal"),
            Tracked("c", "/dev/touchrig-missing")]
    s = Session(rig(), out_dir=tmp_path, auto=True, duration_s=1, devices=devs)
    with pytest.raises(SessionError) as info:
        s.run()
    assert "'c'" in str(info.value) and "/dev/touchrig-missing" in str(info.value)
    assert Tracked.log == ["open a", "open b", "open c", "close b", "close a"]
    assert all(d.state == "closed" for d in devs)
    summary = scan(info.value.path)
    assert summary.finalized
    (ev,) = [e for e in summary.events if e["kind"] == "device_start_failed"]
    assert ev["device"] == "c" and "does not exist" in ev["error"]


def test_a_device_failing_mid_session_leaves_the_others_recording(tmp_path: Path) -> None:
    r = rig(extra="""
      - name: bad
        plugin: sim-signal
        url: sim://sim-signal?fault_after_s=0.5
        settings: {rate_hz: 200}
    """)
    res = Session(r, out_dir=tmp_path, auto=True, duration_s=2.0).run()
    assert not res.ok and res.exit_code == 1
    assert any("bad" in f and "overheated" in f for f in res.failures)
    summary = scan(res.path)
    t = topics(summary)
    assert t["/a/signal"].count > 1700, "the healthy device recorded the whole session"
    assert 50 < t["/bad/signal"].count < 200
    (ev,) = [e for e in summary.events if e["kind"] == "device_error"]
    assert ev["device"] == "bad" and "overheated" in ev["error"]


def test_unwritable_output_fails_before_any_device_starts(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    devs = [Tracked("a", "sim://sim-signal")]
    Tracked.log = []
    with pytest.raises(SessionError) as info:
        Session(rig(), out_dir=blocker / "sessions", auto=True, devices=devs).run()
    assert str(blocker / "sessions") in str(info.value) and "--out" in str(info.value)
    assert info.value.exit_code == 2
    assert Tracked.log == []


def test_disconnect_is_an_event_and_recording_resumes(tmp_path: Path) -> None:
    import threading
    import time

    r = parse_rig(RIG.format(extra="").replace("drop_prob=0.01", "link=pty"))
    s = Session(r, out_dir=tmp_path, auto=True, duration_s=3.5)

    def pull_cable() -> None:
        time.sleep(1.0)
        emu = s.readers[0].device.transport.emulator
        emu.unplug()
        time.sleep(0.8)
        emu.replug()

    threading.Thread(target=pull_cable, daemon=True).start()
    res = s.run()
    summary = scan(res.path)
    kinds = [e["kind"] for e in summary.events]
    assert "device_disconnected" in kinds and "device_reconnected" in kinds
    rec = next(e for e in summary.events if e["kind"] == "device_reconnected")
    assert 0.6 < float(rec["gap_s"]) < 2.5
    assert res.ok and res.statuses[0].reconnects == 1
    sig = topics(summary)["/a/signal"]
    assert sig.count > 2000 and sig.segments == 2  # the source restarted its counter


def test_operator_cues_notes_and_paced_trials(tmp_path: Path) -> None:
    r = rig(protocol="""
        protocol:
          blocks:
            - {gesture: stroke, direction: lateral, level: low, repeats: 2, duration_s: 0.3}
            - {gesture: hold, operator_paced: true}
    """)
    op = Scripted(["", "subject moved", "", "", ""])
    res = Session(r, out_dir=tmp_path, operator=op).run()
    assert res.stopped_by == "protocol complete"
    assert op.asked[0].startswith("[1/3] Stroke, lateral, low velocity: trial 1 of 2")
    assert op.asked[-1] == "Hold: recording — Enter to stop"
    events = scan(res.path).events
    notes = [e for e in events if e["kind"] == "note"]
    assert notes == [pytest.approx(notes[0])] and notes[0]["text"] == "subject moved"
    assert notes[0]["trial"] == "2"
    assert [e["kind"] for e in events].count("trial_stop") == 3


def test_ctrl_c_finalizes_the_file(tmp_path: Path) -> None:
    r = rig(protocol="""
        protocol:
          blocks: [{gesture: tap, repeats: 3, duration_s: 0.3}]
    """)
    op = Scripted(["", KeyboardInterrupt()])
    res = Session(r, out_dir=tmp_path, operator=op).run()
    assert res.stopped_by.startswith("interrupted")
    summary = scan(res.path)
    assert summary.finalized
    assert summary.events[-1]["kind"] == "session_stop"
    assert "interrupted" in summary.events[-1]["reason"]


def test_replay_device_republishes_a_recording(tmp_path: Path) -> None:
    first = Session(rig(), out_dir=tmp_path / "one", auto=True, duration_s=1.5).run()
    original = topics(scan(first.path))
    r = parse_rig(f"""
name: replay
devices:
  - name: a
    plugin: sim-signal
    url: replay://{first.path}?speed=0
""")
    res = Session(r, out_dir=tmp_path / "two", auto=True, duration_s=1.5).run()
    t = topics(scan(res.path))
    assert t["/a/signal"].count == original["/a/signal"].count
    assert t["/a/frame"].count == original["/a/frame"].count
    assert t["/a/signal"].schema == "touchrig.Signal"
    bad = parse_rig(f"""
name: replay
devices:
  - {{name: a, plugin: sim-signal, url: "replay://{first.path}?topic=/x/y"}}
""")
    with pytest.raises(SessionError, match="Topics in the file: .*/a/signal"):
        Session(bad, out_dir=tmp_path / "three", auto=True, duration_s=1).run()


def test_disk_full_stops_finalizes_what_it_can_and_exits_3(tmp_path: Path, env) -> None:
    """A real recording process whose file-size limit runs out (EFBIG, as a full disk)."""
    rig_path = tmp_path / "rig.yaml"
    rig_path.write_text(RIG.format(extra="")
                        .replace("frame_width: 32, frame_height: 24",
                                 "frame_width: 320, frame_height: 240")
                        .replace("flush_interval_s: 0.2", "flush_interval_s: 0.2, "
                                 "compression: none"))
    code = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (3_000_000, 3_000_000))
        from acquire.cli import main
        sys.exit(main(["record", {str(rig_path)!r}, "--auto", "--duration", "20",
                       "--out", {str(tmp_path / "out")!r}]))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env=env)
    assert proc.returncode == 3, proc.stderr
    assert "File too large" in proc.stderr and "touchrig recover" in proc.stderr
    path = Path(proc.stdout.strip().splitlines()[-1])
    summary = scan(path)
    assert topics(summary)["/a/signal"].count > 500, "what was flushed is readable"


def test_laser_cable_pulled_mid_session_while_the_em_tracker_keeps_recording(
        tmp_path: Path) -> None:
    """Issue 4's unplug case through a real session: the gap is an event, the EM tracker
    records on, and the laser resumes on the same port."""
    import threading
    import time

    r = parse_rig("""
name: unplug
scene: {seed: 2}
devices:
  - {name: laser, plugin: ild1402, url: "sim://ild1402?seed=2", settings: {rate_hz: 1500}}
  - {name: em, plugin: trakstar, url: "sim://trakstar?seed=2", settings: {rate_hz: 240}}
""")
    s = Session(r, out_dir=tmp_path, auto=True, duration_s=5.0)

    def pull_cable() -> None:
        time.sleep(1.5)
        emu = next(x for x in s.readers if x.device.name == "laser").device.transport.emulator
        emu.unplug()
        time.sleep(1.0)
        emu.replug()

    threading.Thread(target=pull_cable, daemon=True).start()
    res = s.run()
    summary = scan(res.path)
    kinds = [(e["kind"], e.get("device")) for e in summary.events]
    assert ("device_disconnected", "laser") in kinds and ("device_reconnected", "laser") in kinds
    t = topics(summary)
    em, laser = t["/em/pose"], t["/laser/distance"]
    assert em.dropped == 0 and em.count > 240 * 4, "the EM tracker recorded throughout"
    gap = next(e for e in summary.events if e["kind"] == "device_reconnected")
    assert 0.8 < float(gap["gap_s"]) < 3.5
    assert laser.count > 1500 * 2 and laser.segments == 2, "the laser resumed after the gap"
    status = {d.name: d for d in res.statuses}
    assert status["laser"].reconnects == 1 and res.ok
