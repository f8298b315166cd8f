"""A recording killed with SIGKILL leaves a file that is read up to its last flush."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from acquire.config import load_rig
from processing.load import recover, scan
from tests.conftest import REPO, TOUCHRIG


def test_sigkill_loses_only_what_arrived_after_the_last_flush(env, tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*TOUCHRIG, "record", "rigs/sim-signal.yaml", "--auto", "--duration", "60", "--out",
         str(out)], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        files: list[Path] = []
        while time.monotonic() < deadline and not files:
            files = list(out.glob("*.mcap"))
            time.sleep(0.1)
        assert files, "the recorder created its file"
        time.sleep(4.0)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        os.kill(proc.pid, signal.SIGKILL)
        killed_utc_ns = time.time_ns()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    broken = files[0]
    s = scan(broken)
    assert not s.finalized
    sig = next(x for x in s.streams if x.topic == "/sig/signal")
    assert s.end_ns is not None
    lost_s = (killed_utc_ns - s.end_ns) / 1e9
    # Lost is what arrived after the last flush: the store flushes at the first write once
    # flush_interval_s has passed, and the writer lags arrival by its 50 ms poll of the
    # reader queues plus scheduling on a loaded two-core host (allowed: 0.3 s). The README
    # states the same bound.
    flush_s = load_rig(REPO / "rigs/sim-signal.yaml").config.session.flush_interval_s
    assert lost_s < flush_s + 0.3, f"the last {lost_s:.2f} s were lost"
    assert sig.count > 1500 * 3

    fixed = recover(broken, tmp_path / "fixed.mcap")
    f = scan(fixed.output)
    assert f.finalized
    assert next(x for x in f.streams if x.topic == "/sig/signal").count == sig.count
    assert "rig" in f.metadata and "recovered" in f.metadata
