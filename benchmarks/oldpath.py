"""The session reading path as it was before the multi-topic read and the chunk cache.

Benchmarks run it beside the current path in the same run (their baseline):

- no cache of decompressed chunks beyond the chunk read last (``cache_bytes=0``);
- ``Session.streams`` reads one topic per pass over the chunks, as ``stream`` did, so
  :func:`processing.validate.measurements` reads each topic in a pass of its own.

``times_of`` and ``messages_of`` stay one pass each: they already were (``sync_session``
read every stream's times in one pass, the truth clocks in a second).

Use :func:`open_old` directly, or :func:`old_path` around code that opens sessions itself
(``build_report``, ``sync_session``, ``touchrig report``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from processing.session import Session, Stream


class PerTopicSession(Session):
    """A Session reading as before: one pass per topic, no chunk cache."""

    def __init__(self, path: str | Path, **_: Any) -> None:
        super().__init__(path, cache_bytes=0)

    def streams(self, topics: Iterable[str], *, start_ns: int | None = None,
                end_ns: int | None = None) -> dict[str, Stream]:
        one = super().streams
        return {t: one([t], start_ns=start_ns, end_ns=end_ns)[t] for t in topics}


def open_old(path: str | Path) -> PerTopicSession:
    """Open a session on the old reading path."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such session file")
    return PerTopicSession(p)


@contextmanager
def old_path() -> Iterator[None]:
    """Within this, sessions opened by ``open_session`` (by the report, the sync) read on
    the old path."""
    import processing.session as ps
    import processing.sync as sy

    saved = ps.open_session
    ps.open_session = open_old  # type: ignore[assignment]
    setattr(sy, "open_session", open_old)  # noqa: B010 (sync imported the name)
    try:
        yield
    finally:
        ps.open_session = saved
        setattr(sy, "open_session", saved)  # noqa: B010
