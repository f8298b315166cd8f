"""No silent sample loss: a real recorder process is stalled while the sensor keeps sending.

The emulated ILD1402 runs in its own process (as a real sensor is outside the recorder) on a
pseudo-terminal whose receive buffer holds 2 KiB (a USB-serial port's order), sending each
measuring cycle's number as its value (``pattern=counter``), so every recorded value says
which one it truly is. The recorder (``touchrig record``) is stopped with SIGSTOP for 2 s: the
buffer overruns and about 0.6 s of values are lost whole, with nothing in the bytes to show
it. Expected, from the emulator's own count: recorded + dropped within 1 % of what was sent,
a ``samples_lost`` event, and every value after the stall numbered (so timed) within one
sample period of the truth.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from devices.ild1402.emulator import COUNTER_MODULO
from devices.sessionfile import EVENTS_TOPIC, MD_SUMMARY
from processing.load import read_messages, scan
from tests.conftest import REPO, TOUCHRIG

RATE = 1500


def _rig(path: Path, url: str, out: Path) -> Path:
    rig = path / "stall.yaml"
    rig.write_text(
        "name: stall\n"
        f"session: {{output: {out}, flush_interval_s: 0.5}}\n"
        "devices:\n"
        f"  - {{name: laser, plugin: ild1402, url: {url}, settings: {{rate_hz: {RATE}}}}}\n")
    return rig


def _wait_for_file(out: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        files = list(out.glob("*.mcap"))
        if files:
            return files[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the recorder created no file")


def test_a_stalled_recorder_declares_what_the_overrun_lost(env: dict[str, str],
                                                           tmp_path: Path) -> None:
    emu = subprocess.Popen(
        [sys.executable, "-m", "devices.ild1402.emulator",
         "seed=3&pattern=counter&rx_buffer_bytes=2048&boot_ms=0&burst_max_ms=4&drift_ppm=30"],
        cwd=REPO, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    rec = None
    try:
        assert emu.stdout is not None and emu.stdin is not None
        url = json.loads(emu.stdout.readline())["url"]
        out = tmp_path / "out"
        rec = subprocess.Popen(
            [*TOUCHRIG, "record", str(_rig(tmp_path, url, out)), "--duration", "9", "--out",
             str(out)], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        path = _wait_for_file(out, rec, 30)
        time.sleep(3.0)
        os.kill(rec.pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(rec.pid, signal.SIGCONT)
        _, stderr = rec.communicate(timeout=60)
        assert rec.returncode == 0, stderr.decode()
        emu.stdin.close()
        stats = json.loads(emu.stdout.readline())
        emu.wait(timeout=10)
    finally:
        for p in (rec, emu):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()

    sent = stats["run_sent"]
    assert stats["overrun_bytes"] > 2 * 500, "the stall overran the receive buffer"
    values = [(m.sequence, m.message["raw"]) for m in read_messages(path, ["/laser/distance"])]
    summary = scan(path).metadata[MD_SUMMARY]
    dropped = json.loads(summary["devices"])[0]["streams"]["distance"]["dropped"]
    lost_whole = stats["overrun_bytes"] // 2
    assert dropped >= lost_whole * 0.9, (dropped, lost_whole)
    assert abs(len(values) + dropped - sent) <= 0.01 * sent, (len(values), dropped, sent)

    events = [{kv.key: kv.value for kv in m.message.metadata}
              for m in read_messages(path, [EVENTS_TOPIC])]
    lost = [e for e in events if e.get("kind") == "samples_lost"]
    assert lost, [e.get("kind") for e in events]
    gap_at = int(lost[0]["at_seq"])

    # the truth of each value: its cycle number (sent modulo COUNTER_MODULO)
    def truth(seq: int, raw: int) -> int:
        return raw + COUNTER_MODULO * round((seq - raw) / COUNTER_MODULO)

    after = [(seq, truth(seq, raw)) for seq, raw in values if seq >= gap_at]
    assert len(after) > RATE * 2
    off = [seq - j for seq, j in after]
    runs: list[list[int]] = []  # [first seq, last seq, offset] of each stretch
    for (seq, _), o in zip(after, off, strict=True):
        if runs and runs[-1][2] == o:
            runs[-1][1] = seq
        else:
            runs.append([seq, seq, o])
    assert max(abs(o) for o in off) <= 1, (runs[:8], lost)
