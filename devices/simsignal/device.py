"""Driver of the ``sim-signal`` source (see :mod:`devices.simsignal.emulator`)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from pydantic import Field

from devices import timebase
from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import DeviceIOError, DeviceProtocolError, DeviceTimeoutError
from devices.schemas import json_schema, raw_image
from devices.simsignal import protocol as p

log = logging.getLogger(__name__)

__all__ = ["SimSignal", "SimSignalSettings"]


class SimSignalSettings(DeviceSettings):
    """Settings of ``sim-signal``."""

    #: Rate of the ``signal`` stream, in Hz.
    rate_hz: float = Field(1000.0, gt=0, le=20000)
    #: Number of channels of the ``signal`` stream.
    channels: int = Field(3, ge=1, le=64)
    #: Rate of the ``frame`` stream (a 16-bit image), in Hz; 0 turns it off.
    frame_rate_hz: float = Field(0.0, ge=0, le=120)
    #: Width and height of the ``frame`` image, in pixels.
    frame_width: int = Field(640, ge=1, le=2048)
    frame_height: int = Field(576, ge=1, le=2048)
    #: How long the source may take to answer a command, in s.
    reply_timeout_s: float = Field(2.0, gt=0, le=30)


class SimSignal(Device):
    """A synthetic multi-rate source with its own clock, driven over its binary protocol.

    Streams: ``signal`` (``channels`` sine waves of 1, 2, 3... Hz on the source's true time
    base, JSON) and, when ``frame_rate_hz`` > 0, ``frame`` (a ``foxglove.RawImage`` 16UC1 of
    ``frame_width`` x ``frame_height``). Device time is the source's own clock.
    """

    plugin: ClassVar[str] = "sim-signal"
    Settings: ClassVar[type[DeviceSettings]] = SimSignalSettings
    emulator: ClassVar[str | None] = "devices.simsignal.emulator:SimSignalEmulator"
    default_url: ClassVar[str | None] = "sim://sim-signal"
    settings: SimSignalSettings

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._parser = p.FrameParser()
        self._early: list[p.Frame] = []
        self._early_host_ns = 0
        self._signal_schema = json_schema(
            "touchrig.Signal",
            {"values": {"type": "array", "items": {"type": "number"},
                        "description": "one value per channel, arbitrary units"}},
            title="Synthetic multi-channel signal",
        )
        self._frame_schema = raw_image()

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        specs = [StreamSpec("signal", self._signal_schema, s.rate_hz, {"values": "a.u."},
                            description=f"{s.channels} sine waves")]
        if s.frame_rate_hz > 0:
            specs.append(StreamSpec("frame", self._frame_schema, s.frame_rate_hz,
                                    {"data": "counts"}, frame_id=self.name,
                                    description=f"{s.frame_width}x{s.frame_height} 16UC1"))
        return specs

    def clock_resolution_ns(self) -> int:
        """The source stamps samples in whole microseconds."""
        return 1000

    # -- commands -------------------------------------------------------------------------

    def _command(self, text: str) -> str:
        self.transport.write(p.encode(p.Kind.COMMAND, text.encode()))
        deadline = timebase.monotonic() + self.settings.reply_timeout_s
        while timebase.monotonic() < deadline:
            frames = self._parser.feed(self.transport.read(65536, 0.05))
            for i, frame in enumerate(frames):
                if frame.kind == p.Kind.ACK:
                    # data that came right after the answer (START) belongs to this run
                    self._early = [f for f in frames[i + 1:] if f.kind == p.Kind.DATA]
                    self._early_host_ns = timebase.now_ns()
                    return frame.payload.decode("ascii", "replace")
                if frame.kind == p.Kind.ERR:
                    raise DeviceProtocolError(
                        self.name, f"the source refused '{text}': "
                        f"{frame.payload.decode('ascii', 'replace')}", setting="settings")
                # data frames before the answer are left over from an earlier run
        raise DeviceTimeoutError(
            self.name, f"no answer to '{text.split(maxsplit=1)[0]}' from {self.url} within "
            f"{self.settings.reply_timeout_s} s", setting="url",
            fix="Is this the sim-signal source? Check the port or address")

    def _open(self) -> None:
        ident = self._command("HELLO")
        if not ident.startswith("SIMSIGNAL"):
            raise DeviceProtocolError(self.name, f"unexpected identity {ident!r}",
                                      setting="url")
        s = self.settings
        self._command(
            f"CONFIGURE rate_hz={s.rate_hz} channels={s.channels} "
            f"frame_rate_hz={s.frame_rate_hz} frame_width={s.frame_width} "
            f"frame_height={s.frame_height}"
        )
        self.ident = ident

    def _start(self) -> None:
        self._command("START")

    def _stop(self) -> None:
        self.transport.write(p.encode(p.Kind.COMMAND, b"STOP"))

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        if self._early:
            frames, host_ns = self._early, self._early_host_ns
            self._early = []
        else:
            data = self.transport.read(1 << 20, timeout_s)
            host_ns = timebase.now_ns()
            if not data:
                return ()
            frames = self._parser.feed(data)
        out: list[Sample] = []
        s = self.settings
        for f in frames:
            if f.kind == p.Kind.DATA:
                dev_ns = f.device_time_us * 1000
                if f.stream == 0:
                    values = np.frombuffer(f.payload, "<f4")
                    out.append(Sample("signal", f.seq, dev_ns, host_ns,
                                      {"values": values.tolist()}))
                elif f.stream == 1:
                    img = np.frombuffer(f.payload, "<u2").reshape(s.frame_height, s.frame_width)
                    out.append(Sample("frame", f.seq, dev_ns, host_ns, img))
            elif f.kind == p.Kind.ERR:
                raise DeviceIOError(
                    self.name, f"the source reported: {f.payload.decode('ascii', 'replace')}",
                    fix="Check the instrument; the other devices keep recording")
        return out

    @property
    def parser_stats(self) -> dict[str, int]:
        """Garbage bytes and CRC errors seen on the link."""
        return {"garbage_bytes": self._parser.garbage_bytes,
                "crc_errors": self._parser.crc_errors}
