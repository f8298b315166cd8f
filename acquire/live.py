"""Live status while recording: a table on a terminal, plain periodic lines on a pipe.

Per device: state, achieved rate against nominal for each stream, dropped samples (device
sequence gaps plus queue overflows), queue depth and the last error.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import IO, TYPE_CHECKING, Any

from acquire.faults import clean_text

if TYPE_CHECKING:
    from acquire.session import DeviceStatus, Session

log = logging.getLogger(__name__)

__all__ = ["StatusDisplay", "clean_text", "read_operator_line", "status_lines"]


def read_operator_line(stream: IO[str] | None = None) -> str | None:
    """One line the operator typed, decoded as UTF-8 with undecodable bytes replaced by
    U+FFFD (never an exception); None at the end of input."""
    stream = stream or sys.stdin
    raw = getattr(stream, "buffer", None)
    if raw is not None:
        data: bytes = raw.readline()
        if not data:
            return None
        return data.decode("utf-8", "replace").rstrip("\r\n")
    line = stream.readline()
    return None if line == "" else clean_text(line.rstrip("\r\n"))


def _rate(r: float, nominal: float | None) -> str:
    return f"{r:.1f}/{nominal:g} Hz" if nominal else f"{r:.1f} Hz"


def status_lines(elapsed_s: float, statuses: list[DeviceStatus]) -> list[str]:
    """One plain line per device."""
    out = []
    for d in statuses:
        parts = [f"[{elapsed_s:7.1f} s] {d.name}: {d.state}"]
        for s in d.streams.values():
            parts.append(f"{s.topic.rsplit('/', 1)[-1]} {_rate(s.rate_hz, s.nominal_rate_hz)}"
                         f" dropped {s.dropped}")
        parts.append(f"queue {d.queue_depth} (lost {d.queue_drops})")
        if d.last_error:
            parts.append(f"error: {d.last_error}")
        out.append(" | ".join(parts))
    return out


class StatusDisplay:
    """Shows the status of a running session.

    Parameters
    ----------
    stream
        Where to write (standard error by default, so standard output stays the file path).
    interval_s
        Period of plain lines when ``stream`` is not a terminal, in s.
    """

    def __init__(self, stream: IO[str] | None = None, interval_s: float = 2.0) -> None:
        self.stream = stream or sys.stderr
        self.interval_s = interval_s
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._live: Any = None
        self._next = time.monotonic() + interval_s

    def _table(self, session: Session) -> Any:
        from rich.table import Table

        t = Table(title=f"{session.cfg.name}: {session.elapsed_s():.1f} s -> "
                  f"{session.path.name}", expand=False)
        for col in ("device", "state", "stream", "Hz / nominal", "dropped", "queue (lost)",
                    "last error"):
            t.add_column(col, no_wrap=col != "last error")
        for d in session.status():
            first = True
            for name, s in d.streams.items():
                nominal = f"{s.nominal_rate_hz:g}" if s.nominal_rate_hz else "-"
                t.add_row(d.name if first else "", d.state if first else "", name,
                          f"{s.rate_hz:.1f} / {nominal}", str(s.dropped),
                          f"{d.queue_depth} ({d.queue_drops})" if first else "",
                          d.last_error[:80] if first else "")
                first = False
        return t

    def tick(self, session: Session) -> None:
        """Refresh (called about twice a second from the session's main thread)."""
        if self.tty:
            if self._live is None:
                from rich.console import Console
                from rich.live import Live

                self._live = Live(self._table(session), console=Console(file=self.stream),
                                  refresh_per_second=2, transient=False)
                self._live.start()
            else:
                self._live.update(self._table(session))
            return
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.interval_s
            for line in status_lines(session.elapsed_s(), session.status()):
                print(line, file=self.stream, flush=True)

    def pause(self) -> None:
        """Stop redrawing (before a prompt)."""
        if self._live is not None:
            self._live.stop()
            self._live = None

    def close(self) -> None:
        """Final redraw off."""
        self.pause()
