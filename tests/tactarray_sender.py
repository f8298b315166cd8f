"""The TactArray reference sender (``python -m devices.tactarray.emulator``) in a process of its
own on a free loopback port, with the driver opened on it once it listens: shared by the test of
its command line and ``benchmarks/bench_emulator_cpu.py``."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from devices.tactarray.device import TactArray

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Sender:
    """The sender's process, the driver opened on it, and (after the ``with`` block, when
    asked for) what the sender wrote to standard error."""

    proc: subprocess.Popen[str]
    device: TactArray
    stderr: str = ""


@contextlib.contextmanager
def reference_sender(duration_s: float, *, seed: int = 2, capture_stderr: bool = False,
                     open_timeout_s: float = 15.0) -> Iterator[Sender]:
    """Start the sender for ``duration_s`` and open the driver on it (retried until it
    listens, at most ``open_timeout_s``); the sender is stopped on leaving."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "devices.tactarray.emulator", "--port",
                             str(port), "--duration", str(duration_s), "--seed", str(seed)],
                            cwd=REPO, text=True,
                            stderr=subprocess.PIPE if capture_stderr else subprocess.DEVNULL)
    sender = Sender(proc, TactArray("mat", f"tcp://127.0.0.1:{port}"))
    try:
        deadline = time.monotonic() + open_timeout_s
        while True:
            try:
                sender.device.open()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        yield sender
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        sender.stderr = err or ""
