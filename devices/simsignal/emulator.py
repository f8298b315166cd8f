"""Emulator of the ``sim-signal`` source: a multi-rate stream on its own drifting clock.

The source's oscillator runs ``drift_ppm`` fast, so its sample ``k`` at nominal rate ``r`` is
taken at true time ``t0 + (k / r) / (1 + drift)`` and stamped ``offset_s + k / r`` on its own
clock. Samples are delivered in bursts ``burst_min_ms`` to ``burst_max_ms`` apart (like a
USB-serial adapter; equal bounds: a fixed interval), and a
few are dropped (``drop_prob``): their sequence numbers are skipped, as a real instrument's
would be. ``fault_after_s`` makes the source report a fault and go silent, to exercise a
device failing mid-session.
"""

from __future__ import annotations

import logging
import math
from typing import ClassVar

import numpy as np
from pydantic import Field

from devices import timebase
from devices.emulator import Emulator, EmulatorOptions
from devices.simsignal import protocol as p

log = logging.getLogger(__name__)

__all__ = ["SimSignalEmulator", "SimSignalOptions"]

IDENT = "SIMSIGNAL 1.0"


class SimSignalOptions(EmulatorOptions):
    """``sim://sim-signal`` options (physics of the source, not its configuration)."""

    link: str = "tcp"  # type: ignore[assignment]
    #: Oscillator error in parts per million (positive: the source's clock runs fast).
    drift_ppm: float = Field(50.0, ge=-1000, le=1000)
    #: Source clock reading when streaming starts, in s.
    offset_s: float = Field(1000.0, ge=0)
    #: Probability that a sample is lost inside the source.
    drop_prob: float = Field(0.001, ge=0, le=0.5)
    #: Delivery interval of bursts, uniform in ``burst_min_ms`` .. ``burst_max_ms`` ms
    #: (0: each sample as soon as it is due).
    burst_min_ms: float = Field(4.0, ge=0, le=100)
    burst_max_ms: float = Field(4.0, ge=0, le=100)
    #: Report a fault and go silent this many seconds after START (0: never).
    fault_after_s: float = Field(0.0, ge=0)


class SimSignalEmulator(Emulator):
    """Serves the ``sim-signal`` protocol (see :mod:`devices.simsignal.protocol`)."""

    plugin: ClassVar[str] = "sim-signal"
    Options: ClassVar[type[EmulatorOptions]] = SimSignalOptions
    options: SimSignalOptions

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.rng = np.random.default_rng(self.options.seed)
        self.burst_rng = np.random.default_rng(self.options.seed + 1)
        self.config = {"rate_hz": 1000.0, "channels": 3, "frame_rate_hz": 0.0,
                       "frame_width": 64, "frame_height": 48}
        self.streaming = False
        self.sent = {0: 0, 1: 0}
        self.dropped = {0: 0, 1: 0}
        #: True clock of the last session: (true start monotonic s, drift, offset s).
        self.true_clock: tuple[float, float, float] | None = None

    def serve(self) -> None:
        parser = p.FrameParser()
        self.streaming = False
        link = self.link
        assert link is not None
        while not self.stopping.is_set():
            if not self.streaming:
                for frame in parser.feed(link.read(4096, 0.05)):
                    self._command(frame)
                continue
            self._stream(parser)

    # -- commands -------------------------------------------------------------------------

    def _reply(self, kind: int, text: str) -> None:
        assert self.link is not None
        self.link.write(p.encode(kind, text.encode()))

    def _command(self, frame: p.Frame) -> None:
        if frame.kind != p.Kind.COMMAND:
            self._reply(p.Kind.ERR, "expected a COMMAND frame")
            return
        words = frame.payload.decode("ascii", "replace").split()
        if not words:
            self._reply(p.Kind.ERR, "empty command")
            return
        verb, args = words[0].upper(), words[1:]
        if verb == "HELLO":
            self._reply(p.Kind.ACK, IDENT)
        elif verb == "CONFIGURE":
            self._configure(args)
        elif verb == "START":
            self.streaming = True
            self._reply(p.Kind.ACK, "START")
        elif verb == "STOP":
            self.streaming = False
            self._reply(p.Kind.ACK, "STOP")
        else:
            self._reply(p.Kind.ERR, f"unknown command {verb}")

    def _configure(self, args: list[str]) -> None:
        new = dict(self.config)
        for arg in args:
            key, _, value = arg.partition("=")
            if key not in new:
                self._reply(p.Kind.ERR, f"unknown parameter {key}")
                return
            try:
                new[key] = type(new[key])(float(value)) if isinstance(new[key], int) \
                    else float(value)
            except ValueError:
                self._reply(p.Kind.ERR, f"bad value {value} for {key}")
                return
        if not 0 < float(new["rate_hz"]) <= 20000 or not 1 <= int(new["channels"]) <= 64:
            self._reply(p.Kind.ERR, "rate_hz must be in (0, 20000] and channels in 1..64")
            return
        self.config = new
        self._reply(p.Kind.ACK, "CONFIGURE")

    # -- streaming ------------------------------------------------------------------------

    def _stream(self, parser: p.FrameParser) -> None:
        o = self.options
        link = self.link
        assert link is not None
        rate = float(self.config["rate_hz"])
        frame_rate = float(self.config["frame_rate_hz"])
        channels = int(self.config["channels"])
        w, h = int(self.config["frame_width"]), int(self.config["frame_height"])
        drift = o.drift_ppm * 1e-6
        base_image = (np.add.outer(np.arange(h), np.arange(w)) % 4096).astype("<u2")
        freqs = np.arange(1, channels + 1, dtype=np.float64)
        t0 = timebase.monotonic()
        self.true_clock = (t0, drift, o.offset_s)
        if self.sim is not None:
            from devices.sim.clocks import Delivery, DeviceClock

            # the source's clock reads offset_s when streaming starts, at scene time now
            t_scene = self.sim.now()
            self.sim.register_clock(
                self.device, DeviceClock(o.offset_s - t_scene * (1 + drift), o.drift_ppm),
                Delivery(latency_ms=0.0, burst_ms=(o.burst_min_ms, o.burst_max_ms),
                         drop_prob=o.drop_prob))
        k_sig = k_frame = 0
        lo_ms, hi_ms = min(o.burst_min_ms, o.burst_max_ms), o.burst_max_ms
        burst = hi_ms / 1000.0
        while self.streaming and not self.stopping.is_set():
            now = timebase.monotonic()
            if o.fault_after_s and now - t0 >= o.fault_after_s:
                self._reply(p.Kind.ERR, "FAULT sensor overheated")
                self.streaming = False
                while not self.stopping.is_set():  # silent until restarted by a new session
                    for frame in parser.feed(link.read(4096, 0.05)):
                        if frame.payload.startswith(b"START"):
                            self._reply(p.Kind.ERR, "FAULT sensor overheated")
                return
            out = bytearray()
            # every sample whose true acquisition time has passed
            while t0 + (k_sig / rate) / (1 + drift) <= now:
                t_true = (k_sig / rate) / (1 + drift)
                if self.rng.random() >= o.drop_prob:
                    values = np.sin(2 * math.pi * freqs * t_true).astype("<f4")
                    out += p.encode(p.Kind.DATA, values.tobytes(), stream=0, seq=k_sig,
                                    device_time_us=round((o.offset_s + k_sig / rate) * 1e6))
                    self.sent[0] += 1
                else:
                    self.dropped[0] += 1
                k_sig += 1
            while frame_rate > 0 and t0 + (k_frame / frame_rate) / (1 + drift) <= now:
                if self.rng.random() >= o.drop_prob:
                    img = base_image.copy()
                    img[0, :4] = np.frombuffer(np.uint64(k_frame).tobytes(), "<u2")
                    out += p.encode(p.Kind.DATA, img.tobytes(), stream=1, seq=k_frame,
                                    device_time_us=round((o.offset_s + k_frame / frame_rate)
                                                         * 1e6))
                    self.sent[1] += 1
                else:
                    self.dropped[1] += 1
                k_frame += 1
            if out:
                link.write(bytes(out), timeout_s=0.2)
            for frame in parser.feed(link.read(4096, 0.0)):
                self._command(frame)
            if hi_ms > lo_ms:
                burst = float(self.burst_rng.uniform(lo_ms, hi_ms)) / 1000.0
            next_sig = t0 + (k_sig / rate) / (1 + drift)
            wake = max(next_sig, now + burst)
            if frame_rate > 0:
                wake = min(wake, max(t0 + (k_frame / frame_rate) / (1 + drift), now + burst))
            self.sleep_until(wake)
