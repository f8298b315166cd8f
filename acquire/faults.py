"""Faults around a recording that must not cost the session file (issue 13).

- :class:`StopSignals`: SIGINT, SIGTERM and SIGHUP stop a session cleanly. The first raises
  :class:`KeyboardInterrupt` in the main thread (which breaks a blocking read of the
  operator's input); any later one, or one that arrives while the session is already
  stopping, is only acknowledged, so that a second Ctrl-C cannot interrupt the finalizing
  of the file.
- :class:`FileGuard`: notices that the session file or its folder was deleted or replaced
  while recording (its inode is gone or changed), so that the session says so and exits
  non-zero instead of printing a path that does not exist.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

__all__ = ["FileGuard", "StopSignals"]

#: The signals that stop a session (SIGHUP: the terminal went away, as SIGTERM).
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP"))
    if s is not None)


class StopSignals:
    """Context manager installing the stop handlers (main thread only).

    Parameters
    ----------
    is_stopping
        Whether the session is already stopping (then a signal raises nothing).
    """

    def __init__(self, is_stopping: Callable[[], bool] = lambda: False) -> None:
        self.is_stopping = is_stopping
        #: Names of the signals received, in order.
        self.received: list[str] = []
        self._old: dict[signal.Signals, Any] = {}

    def __enter__(self) -> StopSignals:
        for sig in STOP_SIGNALS:
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, old in self._old.items():
            # after a stop signal the process is on its way out (exit 130): a late second
            # Ctrl-C must not kill it while it prints the path or tears down (an ignored
            # signal stays ignored through the interpreter's exit; a handler does not)
            signal.signal(sig, signal.SIG_IGN if self.received else old)
        self._old.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        self.received.append(name)
        if len(self.received) == 1 and not self.is_stopping():
            raise KeyboardInterrupt(name)
        print(f"touchrig: {name}: already stopping; the session file is being finalized "
              "(a few seconds); SIGKILL would lose its last second", file=sys.stderr,
              flush=True)


class FileGuard:
    """Remembers a file's identity (device, inode) and tells when it is gone or replaced."""

    def __init__(self, path: Path) -> None:
        self.path = path
        st = os.stat(path)
        self._ident = (st.st_dev, st.st_ino)

    def problem(self) -> str | None:
        """Why the file is no longer the one being written (None while it is)."""
        if not self.path.parent.exists():
            return f"the session folder {self.path.parent} was deleted while recording"
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return f"the session file {self.path} was deleted (or moved) while recording"
        except OSError as err:
            return f"the session file {self.path} cannot be checked: {err.strerror or err}"
        if (st.st_dev, st.st_ino) != self._ident:
            return f"the session file {self.path} was replaced by another file while recording"
        return None


def clean_text(text: str) -> str:
    """``text`` as valid Unicode: bytes that were not UTF-8 (kept by Python as lone
    surrogates, ``surrogateescape``) become U+FFFD, so a note can always be written
    (issue 13: a Latin-1 byte in an operator note ended the recording)."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
