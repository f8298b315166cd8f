"""Faults around a real ``touchrig record`` process (issue 13): what is lost, what is said,
and the exit code."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

from devices.sessionfile import EVENTS_TOPIC, MD_SUMMARY
from processing.load import read_messages, scan
from tests.conftest import REPO, TOUCHRIG


def _events(path: Path) -> list[dict[str, str]]:
    return [{kv.key: kv.value for kv in m.message.metadata}
            for m in read_messages(path, [EVENTS_TOPIC])]


def _wait_for_file(out: Path, proc: subprocess.Popen[bytes], timeout_s: float = 30) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        files = sorted(out.glob("*.mcap"))
        if files:
            return files[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the recorder created no file")


def test_a_non_utf8_byte_in_an_operator_note_is_recorded_not_fatal(
        env: dict[str, str], tmp_path: Path) -> None:
    """Defect 1: ``printf '\\ncaf\\xe9 note\\n' | touchrig record rigs/sim-signal.yaml``
    stopped every device after 1 s with exit 3 and a writer traceback."""
    out = tmp_path / "out"
    p = subprocess.run([*TOUCHRIG, "record", "rigs/sim-signal.yaml", "--out", str(out)],
                       input=b"\ncaf\xe9 note\n", capture_output=True, env=env, cwd=REPO,
                       timeout=120)
    err = p.stderr.decode("utf-8", "replace")
    assert p.returncode == 0, err
    assert "Traceback" not in err
    path = Path(p.stdout.decode().strip().splitlines()[-1])
    notes = [e for e in _events(path) if e.get("kind") == "note"]
    assert [n["text"] for n in notes] == ["caf\ufffd note"]
    assert scan(path).finalized


def _record(env: dict[str, str], out: Path, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([*TOUCHRIG, "record", "rigs/sim-signal.yaml", "--auto", "--out",
                             str(out), *args], cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _signal_after_start(env: dict[str, str], tmp_path: Path, *signals: signal.Signals,
                        gap_s: float = 0.05, after_s: float = 2.0) \
        -> tuple[int, str, str, Path]:
    out = tmp_path / "out"
    proc = _record(env, out, "--duration", "30")
    try:
        path = _wait_for_file(out, proc)
        time.sleep(after_s)
        for i, sig in enumerate(signals):
            if i:
                time.sleep(gap_s)
            os.kill(proc.pid, sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, stdout.decode(), stderr.decode(), path


def _finalized_with_stop(path: Path) -> list[dict[str, str]]:
    s = scan(path)
    assert s.finalized, "the file is finalized"
    assert MD_SUMMARY in s.metadata
    events = _events(path)
    assert [e["kind"] for e in events].count("session_stop") == 1
    return events


def test_a_second_ctrl_c_does_not_cost_the_file(env: dict[str, str], tmp_path: Path) -> None:
    """Defect 2: two Ctrl-C 50 ms apart left the file unfinalized, with no session_stop,
    no summary and no path printed."""
    code, stdout, stderr, path = _signal_after_start(env, tmp_path, signal.SIGINT,
                                                     signal.SIGINT)
    assert code == 130, stderr
    assert stdout.strip().splitlines()[-1] == str(path)
    # (the second one is acknowledged with "already stopping" when it falls in the
    # finalizing; this rig finalizes in tens of ms, so it may fall after)
    events = _finalized_with_stop(path)
    assert "interrupted (Ctrl-C)" in json.dumps(events)


def test_an_interrupted_trial_gets_its_trial_stop(env: dict[str, str],
                                                  tmp_path: Path) -> None:
    """The sim-signal rig's trials: 3 of 1 s then an operator-paced one (3 s with --auto);
    SIGTERM 2.5 s in falls in a trial."""
    code, _, stderr, path = _signal_after_start(env, tmp_path, signal.SIGTERM, after_s=2.5)
    assert code == 130, stderr
    events = _finalized_with_stop(path)
    starts = [e["trial"] for e in events if e["kind"] == "trial_start"]
    stops = [e["trial"] for e in events if e["kind"] == "trial_stop"]
    assert starts and starts == stops
    assert any(e["kind"] == "trial_stop" and e.get("completed") == "no" for e in events)


def test_sighup_stops_like_sigterm(env: dict[str, str], tmp_path: Path) -> None:
    """SIGHUP (the terminal went away) killed the process like SIGKILL."""
    code, stdout, stderr, path = _signal_after_start(env, tmp_path, signal.SIGHUP)
    assert code == 130, stderr
    assert stdout.strip().splitlines()[-1] == str(path)
    events = _finalized_with_stop(path)
    assert "interrupted (SIGHUP)" in json.dumps(events)


def test_a_deleted_output_folder_is_said_and_exits_3(env: dict[str, str],
                                                     tmp_path: Path) -> None:
    """Defect 5: exit 0, no warning, and a printed path that did not exist."""
    out = tmp_path / "out"
    proc = _record(env, out, "--duration", "20")
    try:
        path = _wait_for_file(out, proc)
        time.sleep(1.0)
        shutil.rmtree(out)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = stderr.decode()
    assert proc.returncode == 3, err
    assert "deleted" in err and str(path.parent) in err
    assert str(path) not in stdout.decode().splitlines()
