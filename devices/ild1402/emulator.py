"""Emulator of the Micro-Epsilon optoNCDT ILD1402-100, measuring the virtual scene.

It speaks the sensor's wire protocol (:mod:`devices.ild1402.protocol`) over a real
pseudo-terminal (or a loopback socket), as the sensor does behind its RS422/USB converter:

- ``---R`` is answered ``---14CI2`` (or ``---14CI1`` in the ILD1401 protocol, which runs at
  38400 Bd, sends no measurements and understands only the switch to 1402 and VERSION);
- every command the driver uses is answered (GET_INFO, SET_OUTPUT_CHANNEL, SET_SCANRATE,
  ASCII_OUTPUT, SET_AV, DAT_OUT_ON/OFF, LASER_ON/OFF, and SET_CIMODE_1401 back); any other
  is refused with error code 1 (unknown command), a bad parameter with code 2, a wrong number
  of data words with code 3; malformed input is ignored (the manual does not say);
- no measurement is sent until the output channel is RS422 (the factory setting is analog);
- SET_SCANRATE is answered, then the sensor reboots for ``boot_ms`` (deaf meanwhile) and
  announces itself with ``CI1402`` CR LF and the GET_INFO reply; so does a power-up (the
  emulator's start, or :meth:`~devices.emulator.Emulator.replug`);
- settings are volatile ("no save" mode) except the measuring rate, which SET_SCANRATE
  stores; DAT_OUT_OFF is volatile: output is on again after a reboot;
- output is paced in real time at the measuring rate, every ``n``-th measurement when the
  line is too slow (``n = int(b*11*rate/baud) + 1``), each value leaving the sensor four
  measuring cycles after its exposure, and reaching the host in USB-serial bursts;
- when the host's line speed differs from the sensor's (read from the pseudo-terminal with
  ``termios.tcgetattr``), what it sends arrives as scrambled bytes and what it receives is
  not understood, as on a real line at the wrong baud rate.

What is measured: the distance along the beam, pointing straight down from ``standoff_mm``
above the forearm's crest at (``x_mm``, ``y_mm``), to the first surface of the scene (the
hand, the forearm, the cushion), from :meth:`devices.sim.scene.Scene.laser_distance`. A ray
cast costs about 1 ms, too much for every one of 1500 measurements a second: the scene is
evaluated exactly every ``scene_step_ms`` (4 ms) of measuring time and interpolated linearly
in between (nearest value across a ``no object``), and skipped while the hand does not move
(the arm is static, so an unchanged hand pose gives an unchanged distance). Gaussian noise of
``noise_um`` (10 um, the static resolution of the data sheet) is added to each measurement,
then the sensor's averaging (moving average or median over the last N measurements), then
the conversion to the 14-bit digital value with its error codes. Measured on a 2-core
machine at 1.5 kHz: about 5 % of a core while the hand rests, 25-35 % while it moves (the
ray casts dominate; ``scene_step_ms=8`` halves them).

Without a shared scene (a plain ``sim://ild1402`` outside a simulated session) the emulator
builds a private :class:`~devices.sim.scene.Scene` of ``seed``: the hand rests over the arm
until a trial is begun on :attr:`ILD1402Emulator.scene`.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from pydantic import Field, field_validator

from devices import timebase
from devices.emulator import Emulator, EmulatorOptions
from devices.ild1402 import protocol as p

log = logging.getLogger(__name__)

__all__ = ["ILD1402Emulator", "ILD1402Options"]

#: Measuring cycles between a value's exposure and its transmission ([ILD] p28-29).
LAG_CYCLES = 4
#: Bit times of one byte on an 8N1 line (the real pacing of the bytes).
_BITS_PER_BYTE = 10
_MODEL = "ILD 1402: Standard"


class ILD1402Options(EmulatorOptions):
    """``sim://ild1402`` options: where the sensor is and what the line does to its bytes."""

    #: Beam position in the arm frame, mm (lateral; 0 is over the forearm's axis).
    x_mm: float = Field(0.0, ge=-500, le=500)
    #: Beam position along the forearm, mm from the elbow; None: the middle of the forearm.
    y_mm: float | None = Field(None, ge=-500, le=1000)
    #: Sensor face above the forearm's crest at ``y_mm``, mm. The default puts the arm near
    #: the far end of the -100's range (50-150 mm) so that the hand resting 75 mm above the
    #: arm and the tapping hand are both inside it; at midrange (100) the resting hand is
    #: 17 mm from the face (``too_close``).
    standoff_mm: float = Field(140.0, ge=0, le=1000)
    #: Error of the sensor's oscillator, ppm (positive: it measures fast); None: seeded
    #: from the scene (``Scene.default_clock``).
    drift_ppm: float | None = Field(None, ge=-1000, le=1000)
    #: Standard deviation of the measurement noise, um (10: the static resolution).
    noise_um: float = Field(10.0, ge=0, le=10000)
    #: USB-serial delivery: bursts spaced uniformly in ``burst_min_ms`` .. ``burst_max_ms``
    #: (``burst_max_ms=0``: every ms).
    burst_min_ms: float = Field(1.0, ge=0, le=100)
    burst_max_ms: float = Field(16.0, ge=0, le=100)
    #: Probability that a byte of measurement data is replaced by a random byte.
    corrupt_byte_prob: float = Field(0.0, ge=0, le=0.5)
    #: Probability that a byte of measurement data is lost.
    drop_byte_prob: float = Field(0.0, ge=0, le=0.5)
    #: Probability that a measurement is ``not evaluable`` (16376).
    error_prob: float = Field(0.0, ge=0, le=1)
    #: Protocol at power-up: ``1402``, or ``1401`` (the older protocol, at 38400 Bd).
    protocol: Literal["1402", "1401"] = "1402"
    #: Line speed of the sensor in the 1402 protocol, Bd.
    baudrate: int = 115200
    #: Stored measuring rate at power-up, Hz.
    rate_hz: int = 1500
    #: Model: measuring range and start of range, mm (the ILD1402-100: 100 and 50).
    measuring_range_mm: float = Field(100.0, gt=0, le=1000)
    smr_mm: float = Field(50.0, ge=0, le=1000)
    #: Measuring time between exact evaluations of the scene, ms.
    scene_step_ms: float = Field(4.0, gt=0, le=100)
    #: Boot time after a power-up or SET_SCANRATE, ms (deaf meanwhile).
    boot_ms: float = Field(200.0, ge=0, le=10000)
    #: Report ``moving towards/away`` (16380/16382) when the target moves faster, mm/s (0:
    #: never; when the real sensor does so is not documented).
    moving_mm_s: float = Field(0.0, ge=0)

    @field_validator("baudrate")
    @classmethod
    def _baud(cls, v: int) -> int:
        if v not in p.BAUDRATES:
            raise ValueError("the ILD1402 talks at " + ", ".join(map(str, p.BAUDRATES)) + " Bd")
        return v

    @field_validator("rate_hz")
    @classmethod
    def _rate(cls, v: int) -> int:
        p.scanrate_index(v)
        return v


@dataclass
class _Run:
    """One stretch of continuous output (from DAT_OUT_ON or a boot to the next stop)."""

    t0_s: float            # host monotonic time of measuring cycle 0, s
    scene_t0_s: float      # scene time of cycle 0, s
    rate_hz: int
    divisor: int           # every divisor-th cycle is sent
    grid: int              # cycles between exact scene evaluations
    k_next: int = 0        # next cycle to measure
    sent: int = 0          # values sent in this run


class ILD1402Emulator(Emulator):
    """Serves the ILD1402 protocol and measures the virtual scene (see the module docstring).

    Attributes
    ----------
    scene
        The scene measured (the session's, or a private one).
    beam_origin_mm
        Arm-frame position of the sensor face; the beam points along -z.
    commands
        Names of the commands received, in order (``SET_SCANRATE``, ``SET_CIMODE_1402``...).
    refused
        (command code, error code) of every refused command.
    sent_values, skipped_cycles, reboots
        Values sent, measurements not sent because of the line speed, reboots.
    dropped_bytes, corrupted_bytes, scrambled_bytes
        Data bytes lost, replaced, or sent at a line speed the host does not share.
    scene_evaluations
        Ray casts into the scene.
    """

    plugin: ClassVar[str] = "ild1402"
    Options: ClassVar[type[EmulatorOptions]] = ILD1402Options
    options: ILD1402Options

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        o = self.options
        self.rng = np.random.default_rng(o.seed)
        self.scene = self.own_scene()
        arm = self.scene.arm
        y = arm.length_mm / 2 if o.y_mm is None else o.y_mm
        crest = float(arm.semi_axes(y)[1])
        self.beam_origin_mm = np.array([o.x_mm, y, crest + o.standoff_mm])
        self.beam_direction = np.array([0.0, 0.0, -1.0])
        drift_ppm = (o.drift_ppm if o.drift_ppm is not None
                     else float(self.scene.default_clock(self.device).drift_ppm))
        self.drift = drift_ppm * 1e-6
        self.serial_number = 1_000_000 + (o.seed * 7919) % 9_000_000
        # stored state (survives a power cycle)
        self.stored_rate_hz = o.rate_hz
        self.protocol: str = o.protocol
        # volatile state, set by _power_up
        self.rate_hz = o.rate_hz
        self.output_channel = p.OUTPUT_ANALOG
        self.output_format = "binary"
        self.av_mode = "moving"
        self.av_number = 1
        self.laser_on = True
        self.dat_out = True
        self.run: _Run | None = None
        self.last_run: _Run | None = None
        self._boot_until: float | None = None
        self._next_burst = 0.0
        self._grid_cache: dict[int, float] = {}
        self._last_pose: Any = None
        self._last_distance = math.inf
        self._history = np.empty(0)
        # what happened, for tests and figures
        self.commands: list[str] = []
        self.refused: list[tuple[int, int]] = []
        self.sent_values = 0
        self.skipped_cycles = 0
        self.reboots = 0
        self.dropped_bytes = 0
        self.corrupted_bytes = 0
        self.scrambled_bytes = 0
        self.deaf_bytes = 0
        self.scene_evaluations = 0

    # -- public helpers -------------------------------------------------------------------

    @property
    def line_baud(self) -> int:
        """The sensor's line speed now, Bd (38400 in the ILD1401 protocol)."""
        return p.BAUD_1401 if self.protocol == "1401" else self.options.baudrate

    @property
    def streaming(self) -> bool:
        """Whether measurement values are being sent."""
        return self.run is not None

    def sample_scene_time(self, seq: int) -> float:
        """Scene time (s) of the exposure of value ``seq`` of the latest output run."""
        run = self.last_run
        if run is None:
            raise RuntimeError("the emulated sensor has not sent anything yet")
        cycle = seq * run.divisor
        return run.scene_t0_s + self._speed() * (cycle / run.rate_hz) / (1 + self.drift)

    def truth_mm(self, t_scene_s: float) -> float:
        """The scene's distance along the beam at scene time ``t_scene_s``, mm."""
        return float(self.scene.laser_distance(t_scene_s, self.beam_origin_mm,
                                               self.beam_direction))

    # -- the protocol loop ----------------------------------------------------------------

    def serve(self) -> None:
        link = self.link
        assert link is not None
        parser = p.CommandParser()
        self._power_up()
        while not self.stopping.is_set():
            now = timebase.monotonic()
            if self._boot_until is not None and now >= self._boot_until:
                self._finish_boot()
            run = self.run
            if run is not None and now >= self._next_burst:
                self._emit(run, now)
                self._next_burst = now + self._burst_gap()
            wake = now + 0.05
            if self.run is not None:
                wake = min(wake, self._next_burst)
            if self._boot_until is not None:
                wake = min(wake, self._boot_until)
            data = link.read(4096, max(0.0, wake - timebase.monotonic()))
            if not data:
                continue
            if self._boot_until is not None or not self._line_ok():
                self.deaf_bytes += len(data)  # booting, or framing errors at the wrong baud
                continue
            for command in parser.feed(data):
                self._dispatch(command)

    def _power_up(self) -> None:
        """Power-up: volatile settings to factory values, then boot."""
        self.rate_hz = self.stored_rate_hz
        self.output_channel = p.OUTPUT_ANALOG
        self.output_format = "binary"
        self.av_mode, self.av_number = "moving", 1
        self.laser_on = True
        self.dat_out = True
        self.run = None
        self._boot_until = timebase.monotonic() + self.options.boot_ms / 1000.0

    def _reboot(self) -> None:
        self.reboots += 1
        self.run = None
        self._boot_until = timebase.monotonic() + self.options.boot_ms / 1000.0

    def _finish_boot(self) -> None:
        self._boot_until = None
        self.dat_out = True
        if self.protocol == "1402":
            self._send(b"CI1402\r\n" + p.encode_text_reply(p.Command.GET_INFO,
                                                           self._info_text()))
        else:
            self._send(b"CI1401\r\n")
        self._update_stream()

    # -- commands ---------------------------------------------------------------------------

    def _dispatch(self, command: p.CommandFrame | p.ProtocolQuery | p.Legacy1401Command) \
            -> None:
        if isinstance(command, p.ProtocolQuery):
            self._send(b"---14CI1" if self.protocol == "1401" else b"---14CI2")
        elif isinstance(command, p.Legacy1401Command):
            if self.protocol == "1401":
                self._handle_1401(command)
            else:
                log.debug("emulator ild1402: 1401 command 0x%02X ignored in the 1402 protocol",
                          command.code)
        elif self.protocol == "1402":
            self._handle_1402(command)
        else:
            log.debug("emulator ild1402: 1402 command ignored in the 1401 protocol")

    def _handle_1401(self, command: p.Legacy1401Command) -> None:
        if command.code == 0x11:  # SET_CIMODE_1402
            self.commands.append("SET_CIMODE_1402")
            self._send(p.CIMODE_1402_OK)
            self.protocol = "1402"
            self._reboot()
        elif command.code == 0x09:  # VERSION
            self.commands.append("VERSION")
            self._send(b"IL\x89\x05" + b"1.001")
        else:
            self.commands.append(f"1401:0x{command.code:02X}")
            self._send(b"IL" + bytes([command.code | 0xC0, 0x01, p.ErrorCode.UNKNOWN_COMMAND]))

    def _handle_1402(self, frame: p.CommandFrame) -> None:
        c = frame.command
        try:
            name = p.Command(c).name
        except ValueError:
            name = f"0x{c:04X}"
        self.commands.append(name)
        handler = self._handlers.get(c)
        if handler is None:
            self._refuse(c, p.ErrorCode.UNKNOWN_COMMAND)
            return
        if len(frame.data) != p.N_DATA[c]:
            self._refuse(c, p.ErrorCode.INVALID_PARAMETER)
            return
        handler(self, frame.data)

    def _refuse(self, command: int, code: int) -> None:
        self.refused.append((command, code))
        self._send(p.encode_error_reply(command, code))

    def _ok(self, command: int) -> None:
        self._send(p.encode_reply(command))

    def _get_info(self, data: tuple[int, ...]) -> None:
        self._send(p.encode_text_reply(p.Command.GET_INFO, self._info_text()))

    def _set_output_channel(self, data: tuple[int, ...]) -> None:
        if data[0] not in (p.OUTPUT_ANALOG, p.OUTPUT_RS422):
            self._refuse(p.Command.SET_OUTPUT_CHANNEL, p.ErrorCode.BAD_VALUE)
            return
        self.output_channel = data[0]
        self._ok(p.Command.SET_OUTPUT_CHANNEL)
        self._update_stream()

    def _set_scanrate(self, data: tuple[int, ...]) -> None:
        if not 0 <= data[0] < len(p.SCANRATES_HZ):
            self._refuse(p.Command.SET_SCANRATE, p.ErrorCode.BAD_VALUE)
            return
        self._ok(p.Command.SET_SCANRATE)
        self.rate_hz = self.stored_rate_hz = p.SCANRATES_HZ[data[0]]
        self._reboot()

    def _ascii_output(self, data: tuple[int, ...]) -> None:
        if data[0] not in (p.FORMAT_BINARY, p.FORMAT_ASCII):
            self._refuse(p.Command.ASCII_OUTPUT, p.ErrorCode.BAD_VALUE)
            return
        self.output_format = "ascii" if data[0] == p.FORMAT_ASCII else "binary"
        self._ok(p.Command.ASCII_OUTPUT)
        self.run = None  # a new divisor: output restarts
        self._update_stream()

    def _set_av(self, data: tuple[int, ...]) -> None:
        kind, number = data
        ok = (kind == 0 and 1 <= number <= 128) or (kind == 1 and number in (3, 5, 7, 9))
        if not ok:
            self._refuse(p.Command.SET_AV, p.ErrorCode.BAD_VALUE)
            return
        self.av_mode, self.av_number = ("moving" if kind == 0 else "median"), number
        self._history = np.full(number - 1, np.nan)
        self._ok(p.Command.SET_AV)

    def _dat_out(self, on: bool) -> None:
        self.dat_out = on
        self._ok(p.Command.DAT_OUT_ON if on else p.Command.DAT_OUT_OFF)
        if not on:
            self.run = None
        self._update_stream()

    def _laser(self, on: bool) -> None:
        self.laser_on = on
        self._ok(p.Command.LASER_ON if on else p.Command.LASER_OFF)

    def _set_cimode_1401(self, data: tuple[int, ...]) -> None:
        self._ok(p.Command.SET_CIMODE_1401)
        self.protocol = "1401"
        self._reboot()

    _handlers: ClassVar[dict[int, Any]] = {
        p.Command.GET_INFO: _get_info,
        p.Command.SET_OUTPUT_CHANNEL: _set_output_channel,
        p.Command.SET_SCANRATE: _set_scanrate,
        p.Command.ASCII_OUTPUT: _ascii_output,
        p.Command.SET_AV: _set_av,
        p.Command.DAT_OUT_ON: lambda self, data: self._dat_out(True),
        p.Command.DAT_OUT_OFF: lambda self, data: self._dat_out(False),
        p.Command.LASER_ON: lambda self, data: self._laser(True),
        p.Command.LASER_OFF: lambda self, data: self._laser(False),
        p.Command.SET_CIMODE_1401: _set_cimode_1401,
    }

    def _info_text(self) -> str:
        o = self.options
        lines = [
            _MODEL, "A/N: 4120154", "O/N: 000", f"S/N: {self.serial_number}",
            f"MR: {o.measuring_range_mm:g}", "SoftVer: 1.001.796", "BootVer: 1.001.16",
            "Date: 09/01/23",
            f"Out Channel: {'digital' if self.output_channel == p.OUTPUT_RS422 else 'analog'}",
            "Analog Error: error value",
            f"Filter Type: {'median' if self.av_mode == 'median' else 'moving average'}",
            f"Filter Number: {self.av_number}", f"Scanrate: {self.rate_hz}Hz",
            f"type of digital output: {self.output_format}",
            "mode of analog/digital output: continuous", "key status: unlock",
            "mode of save setting: no save", "mode of extern input: as teach in",
            "peak searching: global maximum", "Teach value 1: 0.0", "Teach value 2: 16368.0",
        ]
        return "\r\n".join(lines)

    # -- the line ---------------------------------------------------------------------------

    def _host_baud(self) -> int | None:
        """The host's line speed (the pseudo-terminal's), or None on a socket."""
        return None if self.link is None else self.link.host_baudrate()

    def _line_ok(self) -> bool:
        host = self._host_baud()
        return host is None or host == self.line_baud

    def _send(self, data: bytes) -> None:
        """Write a reply or message; it occupies the line for its transmission time."""
        self._write(data, timeout_s=0.2)
        self.stopping.wait(len(data) * _BITS_PER_BYTE / self.line_baud)

    def _write(self, data: bytes, timeout_s: float) -> None:
        assert self.link is not None
        if not self._line_ok():
            self.scrambled_bytes += len(data)
            data = self.rng.integers(0, 256, len(data), dtype=np.uint8).tobytes()
        self.link.write(data, timeout_s=timeout_s)

    def _burst_gap(self) -> float:
        hi = self.options.burst_max_ms
        if hi <= 0:
            return 0.001
        return float(self.rng.uniform(min(self.options.burst_min_ms, hi), hi)) / 1000.0

    # -- measuring --------------------------------------------------------------------------

    def _speed(self) -> float:
        return self.scene.speed

    def _update_stream(self) -> None:
        want = (self.protocol == "1402" and self.output_channel == p.OUTPUT_RS422
                and self.dat_out and self._boot_until is None)
        if not want:
            self.run = None
        elif self.run is None:
            self._start_run()

    def _start_run(self) -> None:
        o = self.options
        t0_ns = timebase.now_ns()
        clock = self.scene.clock
        speed = self._speed()
        scene_t0 = (t0_ns - clock.t0_monotonic_ns) / 1e9 * speed
        grid = max(1, round(o.scene_step_ms / 1000.0 * self.rate_hz))
        divisor = p.output_divisor(self.rate_hz, self.line_baud, self.output_format)
        self.run = self.last_run = _Run(t0_ns / 1e9, scene_t0, self.rate_hz, divisor, grid)
        self._grid_cache.clear()
        self._history = np.full(self.av_number - 1, np.nan)
        self._next_burst = timebase.monotonic() + self._burst_gap()
        from devices.sim.clocks import Delivery, DeviceClock

        # device time = cycle / rate = (1 + drift) / speed * (t_scene - scene_t0)
        scale = (1 + self.drift) / speed
        lag_ms = (LAG_CYCLES + 1) / self.rate_hz * 1000.0
        self.scene.register_clock(
            self.device, DeviceClock(-scale * scene_t0, (scale - 1) * 1e6),
            Delivery(latency_ms=lag_ms,
                     burst_ms=(min(o.burst_min_ms, o.burst_max_ms), o.burst_max_ms)
                     if o.burst_max_ms else (0.0, 0.0),
                     drop_prob=1 - (1 - o.drop_byte_prob) ** 2, seed=o.seed),
            time_base="sample index / measuring rate", measuring_rate_hz=self.rate_hz,
            divisor=divisor)
        log.debug("emulator ild1402: output at %d Hz / %d", self.rate_hz, divisor)

    def _emit(self, run: _Run, now: float) -> None:
        """Measure and send every cycle whose value has left the sensor by ``now``."""
        elapsed = (now - run.t0_s) * (1 + self.drift) * run.rate_hz  # cycles since cycle 0
        j_max = int(elapsed // run.grid)  # last grid point already in the past
        k_last = min(int(elapsed) - LAG_CYCLES, j_max * run.grid)
        if k_last < run.k_next:
            return
        ks = np.arange(run.k_next, k_last + 1)
        run.k_next = k_last + 1
        true_mm, slope_mm_s = self._truth(run, ks, j_max)
        o = self.options
        measured = true_mm + self.rng.normal(0.0, o.noise_um / 1000.0, ks.size)
        measured = self._average(measured)
        raw = p.from_mm_array(measured, o.measuring_range_mm, o.smr_mm)
        if o.moving_mm_s > 0:
            fast = np.abs(slope_mm_s) > o.moving_mm_s
            raw = np.where(fast, np.where(slope_mm_s < 0, 16380, 16382), raw)
        if o.error_prob > 0:
            raw = np.where(self.rng.random(ks.size) < o.error_prob, 16376, raw)
        if not self.laser_on:
            raw = np.full(ks.size, p.STATUS_VALUES[p.Status.NO_OBJECT])
        out = raw[ks % run.divisor == 0]
        self.skipped_cycles += ks.size - out.size
        if not out.size:
            return
        run.sent += out.size
        self.sent_values += out.size
        data = (p.encode_values(out) if self.output_format == "binary"
                else p.encode_ascii_values(out))
        self._write(self._damage(data), timeout_s=0.005)

    def _truth(self, run: _Run, ks: np.ndarray, j_max: int) -> tuple[np.ndarray, np.ndarray]:
        """True distance (mm) at cycles ``ks``, interpolated between exact scene values,
        and its rate of change (mm per scene second)."""
        m = run.grid
        j = ks // m
        j_lo, j_hi = int(j[0]), min(int(j[-1]) + 1, j_max)
        for old in [k for k in self._grid_cache if k < j_lo]:
            del self._grid_cache[old]
        exact = np.array([self._grid_value(run, jj) for jj in range(j_lo, j_hi + 1)])
        d0 = exact[j - j_lo]
        d1 = exact[np.minimum(j + 1, j_hi) - j_lo]
        f = (ks - j * m) / m
        both = np.isfinite(d0) & np.isfinite(d1)
        with np.errstate(invalid="ignore"):
            linear = d0 + (d1 - d0) * f
            step_s = self._speed() * (m / run.rate_hz) / (1 + self.drift)
            slope = np.where(both, (d1 - d0) / step_s, 0.0)
        return np.where(both, linear, np.where(f < 0.5, d0, d1)), slope

    def _grid_value(self, run: _Run, j: int) -> float:
        cached = self._grid_cache.get(j)
        if cached is not None:
            return cached
        t = run.scene_t0_s + self._speed() * (j * run.grid / run.rate_hz) / (1 + self.drift)
        pose = self.scene.pose(t)
        if pose is not None and _same_pose(pose, self._last_pose):
            d = self._last_distance
        else:
            d = self.truth_mm(t)
            self.scene_evaluations += 1
            self._last_pose, self._last_distance = pose, d
        self._grid_cache[j] = d
        return d

    def _average(self, measured: np.ndarray) -> np.ndarray:
        """The sensor's averaging over the last ``av_number`` measurements."""
        n = self.av_number
        if n <= 1:
            return measured
        x = np.concatenate([self._history, np.where(np.isfinite(measured), measured, np.nan)])
        self._history = x[-(n - 1):]
        window = sliding_window_view(x, n)
        if self.av_mode == "median":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                avg = np.nanmedian(window, axis=1)
        else:
            finite = np.isfinite(window)
            counts = finite.sum(axis=1)
            sums = np.where(finite, window, 0.0).sum(axis=1)
            avg = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        return np.where(np.isfinite(measured), avg, measured)

    def _damage(self, data: bytes) -> bytes:
        """Corrupt and drop bytes on request."""
        o = self.options
        if not (o.corrupt_byte_prob or o.drop_byte_prob):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if o.corrupt_byte_prob:
            hit = self.rng.random(arr.size) < o.corrupt_byte_prob
            arr[hit] = self.rng.integers(0, 256, int(hit.sum()), dtype=np.uint8)
            self.corrupted_bytes += int(hit.sum())
        if o.drop_byte_prob:
            keep = self.rng.random(arr.size) >= o.drop_byte_prob
            self.dropped_bytes += int(arr.size - keep.sum())
            arr = arr[keep]
        return arr.tobytes()


def _same_pose(a: Any, b: Any) -> bool:
    """Whether two hand poses are identical (then the ray cast would be too)."""
    if a is None or b is None:
        return False
    if a is b:
        return True
    return bool(np.array_equal(a.position_mm, b.position_mm)
                and np.array_equal(a.rotation, b.rotation)
                and np.array_equal(np.asarray(a.flexion), np.asarray(b.flexion)))
