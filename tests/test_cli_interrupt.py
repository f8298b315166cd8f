"""Ctrl-C (SIGINT) and SIGTERM to a real `touchrig record`: exit 130, a finalized file."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

from processing.load import scan
from tests.conftest import REPO, TOUCHRIG


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_recording_exits_130_with_a_finalized_file(
        env: dict[str, str], tmp_path: Path, signum: int) -> None:
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*TOUCHRIG, "record", "rigs/sim-signal.yaml", "--auto", "--duration", "60", "--out",
         str(out)], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not list(out.glob("*.mcap")):
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.1)
        time.sleep(1.5)  # past the start: devices streaming
        assert proc.poll() is None
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    path = Path(stdout.strip().splitlines()[-1])
    assert path.is_file() and path.parent == out
    s = scan(path)
    assert s.finalized
    kinds = [e["kind"] for e in s.events]
    assert kinds[0] == "session_start" and kinds[-1] == "session_stop"
    assert next(x for x in s.streams if x.topic == "/sig/signal").count > 1500
