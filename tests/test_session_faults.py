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
