"""``replay://FILE.mcap?topic=/laser/distance&speed=1&loop=0``: a recording as a device.

The recorded messages of the chosen topics are re-published as the device's samples, paced
by their original host arrival times (``speed`` times real time; ``speed=0`` as fast as
possible). The bytes are written again unchanged, under the schema they were recorded with,
so a replayed stream is the recorded stream. Without ``topic``, every topic of the recorded
device with the same rig name (``/<device>/...``) is replayed.

This module reads MCAP directly (it must not import ``processing``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from devices.base import Sample, StreamSpec
from devices.errors import DeviceInitError, DeviceNotFoundError, TransportURLError
from devices.schemas import Encoded, RecordedSchema
from devices.transport import parse_url

log = logging.getLogger(__name__)

__all__ = ["ReplaySource"]


def _records(path: Path) -> Iterator[Any]:
    with open(path, "rb") as f:
        try:
            yield from StreamReader(f).records
        except Exception as err:  # an unfinalized file ends in a broken record
            log.info("%s: replay stops at a broken record (%s)", path, err)


class ReplaySource:
    """Serves recorded messages as samples; used by :class:`devices.base.Device`."""

    def __init__(self, url: str, *, device: str) -> None:
        parsed = parse_url(url)
        self.device = device
        self.path = Path(parsed.target)
        if not self.path.is_file():
            raise DeviceNotFoundError(device, f"replay file {self.path} does not exist",
                                      setting="url", fix="Give the path of a session .mcap")
        try:
            self.speed = float(parsed.one("speed", "1") or "1")
        except ValueError:
            raise TransportURLError(f"speed in {url!r} must be a number") from None
        if not (math.isfinite(self.speed) and self.speed >= 0):  # issue 13 (rel helper)
            raise TransportURLError(f"speed={self.speed:g} in {url!r}: give a speed >= 0 "
                                    "(1: real time, 2: twice as fast, 0: as fast as possible)")
        self.loop = (parsed.one("loop", "0") or "0").lower() in {"1", "true", "yes"}
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for r in _records(self.path):
                if isinstance(r, Schema):
                    schemas.setdefault(r.id, r)
                elif isinstance(r, Channel):
                    channels.setdefault(r.id, r)
        except Exception as err:  # issue 13 (rel helper): say what the file is not
            raise DeviceInitError(device, f"{self.path} is not a readable MCAP session file "
                                  f"({type(err).__name__}: {err})", setting="url",
                                  fix="Give a session .mcap written by touchrig") from err
        if not channels:
            raise DeviceInitError(device, f"{self.path} is not an MCAP session file (it holds "
                                  "no channel)", setting="url",
                                  fix="Give a session .mcap written by touchrig")
        wanted = parsed.options.get("topic") or [
            c.topic for c in channels.values() if c.topic.startswith(f"/{device}/")]
        by_topic = {c.topic: c for c in channels.values()}
        missing = [t for t in wanted if t not in by_topic]
        if missing or not wanted:
            raise DeviceInitError(
                device, f"{self.path} has no topic {', '.join(missing) or f'/{device}/...'}",
                setting="url",
                fix="Topics in the file: " + ", ".join(sorted(by_topic)))
        self.channels = {by_topic[t].id: by_topic[t] for t in wanted}
        self.stream_of: dict[int, str] = {}
        specs = []
        for cid, ch in self.channels.items():
            sch = schemas.get(ch.schema_id)
            parts = ch.topic.strip("/").split("/", 1)
            name = parts[1] if len(parts) > 1 else parts[0]
            self.stream_of[cid] = name
            rate = ch.metadata.get("nominal_rate_hz")
            specs.append(StreamSpec(
                name,
                RecordedSchema(sch.name if sch else "", sch.encoding if sch else "",
                               ch.message_encoding, sch.data if sch else b""),
                float(rate) if rate else None,
                json.loads(ch.metadata.get("units") or "{}"),
                ch.metadata.get("frame_id", ""),
                f"replayed from {self.path.name} {ch.topic}",
            ))
        self.specs = specs
        self._it: Iterator[Any] | None = None
        self._held: Message | None = None
        self._t0_wall = 0.0
        self._t0_log = 0
        self._seq_base = 0
        self._last_seq = 0

    def open(self) -> None:
        self._it = _records(self.path)

    def start(self) -> None:
        self._t0_wall = time.monotonic()
        self._t0_log = -1

    def _next(self) -> Message | None:
        assert self._it is not None
        for r in self._it:
            if isinstance(r, Message) and r.channel_id in self.channels:
                return r
        if self.loop:
            self._seq_base = self._last_seq + 1
            self._it = _records(self.path)
            self._t0_log = -1
            for r in self._it:
                if isinstance(r, Message) and r.channel_id in self.channels:
                    return r
        return None

    def read(self, timeout_s: float) -> list[Sample]:
        msg = self._held or self._next()
        self._held = None
        if msg is None:
            time.sleep(timeout_s)
            return []
        if self._t0_log < 0:
            self._t0_log = msg.log_time
            self._t0_wall = time.monotonic()
        if self.speed > 0:
            due = self._t0_wall + (msg.log_time - self._t0_log) / 1e9 / self.speed
            wait = due - time.monotonic()
            if wait > timeout_s:
                self._held = msg
                time.sleep(timeout_s)
                return []
            if wait > 0:
                time.sleep(wait)
        seq = self._seq_base + msg.sequence
        self._last_seq = max(self._last_seq, seq)
        return [Sample(self.stream_of[msg.channel_id], seq, msg.publish_time,
                       time.monotonic_ns(), Encoded(msg.data))]

    def close(self) -> None:
        self._it = None
