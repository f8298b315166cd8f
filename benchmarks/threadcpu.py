"""CPU time per group of threads, for benchmarks that run emulators in the same process."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable

import psutil

__all__ = ["ThreadCpu", "by_role", "emulator_or_recorder"]


def emulator_or_recorder(name: str | None) -> str:
    """Emulator threads (and unnamed native ones, e.g. open3d's) against the recorder."""
    return "emulator" if name is None or name.startswith("emulator") else "recorder"


def by_role(name: str | None) -> str:
    """Each device's reader, each emulator, the writer, and the rest."""
    name = name or "other"
    return name if name.startswith(("read-", "emulator-", "writer")) else "other"


class ThreadCpu:
    """CPU seconds per thread group (``/proc`` thread times through psutil).

    ``start()`` then ``stop()`` gives percent of one core per group over the window, plus
    ``wall_s``.
    """

    def __init__(self, group: Callable[[str | None], str] = emulator_or_recorder) -> None:
        self.proc = psutil.Process()
        self.group = group
        self.t0 = 0.0
        self.c0: dict[str, float] = {}

    def sample(self) -> dict[str, float]:
        names = {t.native_id: t.name for t in threading.enumerate()}
        out: dict[str, float] = defaultdict(float)
        for g in ("emulator", "recorder") if self.group is emulator_or_recorder else ():
            out[g] = 0.0
        for t in self.proc.threads():
            out[self.group(names.get(t.id))] += t.user_time + t.system_time
        return out

    def start(self) -> None:
        self.t0 = time.monotonic()
        self.c0 = self.sample()

    def stop(self) -> dict[str, float]:
        c1 = self.sample()
        wall = time.monotonic() - self.t0
        return {k: 100 * (c1[k] - self.c0.get(k, 0.0)) / wall for k in c1} | {"wall_s": wall}
