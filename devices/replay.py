"""``replay://FILE.mcap?topic=/laser/distance&speed=1&loop=0``: a recording as a device.

The recorded messages of the chosen topics are re-published as the device's samples, paced
by their original host arrival times (``speed`` times real time; ``speed=0`` as fast as
possible). The bytes are written again unchanged, under the schema they were recorded with,
so a replayed stream is the recorded stream. Without ``topic``, every topic of the recorded
device with the same rig name (``/<device>/...``) is replayed.

A replayed device is a :class:`ReplayDevice`, not the recorded plugin's driver: the factory
(:func:`devices.factory.make_device`) builds one for a ``replay://`` URL, with the recorded
plugin's settings validated (and recorded) as they would be for the instrument. This is the
only module besides the URL layer and the factory that knows the ``replay://`` scheme.

This module reads MCAP directly (it must not import ``processing``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from devices.base import Device, Sample, StreamSpec
from devices.errors import DeviceInitError, DeviceNotFoundError, TransportURLError
from devices.schemas import Encoded, RecordedSchema
from devices.sessionfile import (
    CH_DEVICE_TIME,
    CH_FRAME_ID,
    CH_NOMINAL_RATE_HZ,
    CH_UNITS,
    DEVICE_TIME_DERIVED,
)
from devices.urls import parse_url

log = logging.getLogger(__name__)

__all__ = ["REPLAY_SCHEME", "ReplayDevice", "ReplaySource", "is_replay_url"]

#: The URL scheme of a recording played back as a device.
REPLAY_SCHEME = "replay"


def is_replay_url(url: str | None) -> bool:
    """Whether ``url`` names a recording to play back (``replay://FILE.mcap...``)."""
    return bool(url) and str(url).lower().startswith(f"{REPLAY_SCHEME}://")


def _records(path: Path) -> Iterator[Any]:
    with open(path, "rb") as f:
        try:
            yield from StreamReader(f).records
        except Exception as err:  # an unfinalized file ends in a broken record
            log.info("%s: replay stops at a broken record (%s)", path, err)


class ReplaySource:
    """Serves recorded messages as samples; the reader behind :class:`ReplayDevice`."""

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
            rate = ch.metadata.get(CH_NOMINAL_RATE_HZ)
            specs.append(StreamSpec(
                name,
                RecordedSchema(sch.name if sch else "", sch.encoding if sch else "",
                               ch.message_encoding, sch.data if sch else b""),
                float(rate) if rate else None,
                json.loads(ch.metadata.get(CH_UNITS) or "{}"),
                ch.metadata.get(CH_FRAME_ID, ""),
                f"replayed from {self.path.name} {ch.topic}",
                device_time_derived=ch.metadata.get(CH_DEVICE_TIME) == DEVICE_TIME_DERIVED,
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


class ReplayDevice(Device):
    """A recording played back as the device of a rig (``replay://FILE.mcap?...``).

    Parameters
    ----------
    name
        The rig's name for the device; without ``topic`` options the streams recorded under
        ``/<name>/...`` are replayed.
    url
        ``replay://FILE.mcap?topic=/laser/distance&speed=1&loop=0``.
    settings
        The recorded plugin's settings, validated against ``recorded`` (a rig switched from
        the instrument to a recording keeps its settings) and written to the session
        metadata as given.
    recorded
        The plugin class of the instrument that was recorded.
    sim
        Unused (a replay needs no simulation); accepted like every device's.

    Raises
    ------
    SettingsError
        When ``settings`` are not valid settings of ``recorded``.
    DeviceNotFoundError
        When the file does not exist (raised by :meth:`describe` and :meth:`open`).
    """

    plugin: ClassVar[str] = "replay"
    needs_transport: ClassVar[bool] = False

    def __init__(self, name: str, url: str, settings: Mapping[str, Any] | None = None, *,
                 recorded: type[Device], sim: Any = None) -> None:
        self.recorded = recorded
        super().__init__(name, url, None, sim=sim)
        self.settings = recorded.validate_settings(settings or {}, device=name)
        self._source: ReplaySource | None = None

    def _replay_source(self) -> ReplaySource:
        if self._source is None:
            self._source = ReplaySource(self.url, device=self.name)
        return self._source

    def _describe(self) -> list[StreamSpec]:
        return list(self._replay_source().specs)

    def _open(self) -> None:
        self._replay_source().open()

    def _start(self) -> None:
        self._replay_source().start()

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        return self._replay_source().read(timeout_s)

    def _close(self) -> None:
        if self._source is not None:
            self._source.close()
