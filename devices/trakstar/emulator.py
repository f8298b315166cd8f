"""Emulator of a 3D Guidance tracker (trakSTAR, driveBAY, medSAFE) speaking the Bird protocol.

The tracker's sensors sit on the virtual toucher's hand: sensor 0 on the back of the hand
near the middle MCP joint (:meth:`devices.sim.scene.Scene.em_sensor`, as in the paper), each
further sensor ``sensor_spacing_mm`` higher above the same spot (the paper used one). Poses
are expressed in the transmitter frame; the transmitter's pose in the arm frame comes from the
URL options (``tx_*``, default identity: the paper aligned the transmitter with the arm axes).

What the data sheet says is added: white noise of ``noise_mm`` (RMS of the 3-D error,
1.4 mm) and ``noise_deg`` (RMS rotation angle, 0.5 degrees), the 14-bit words of the
protocol, and the tracker's oscillator error (``drift_ppm``; by default the scene's seeded
clock of the device): measurement ``k`` of a STREAM is taken ``k / rate / (1 + drift)``
seconds after STREAM. The link adds USB-serial bursts (``burst_min_ms`` to ``burst_max_ms``)
and, on request, lost (``drop_byte_prob``) and corrupted (``corrupt_byte_prob``) bytes.

The protocol engine (:class:`BirdEngine`) answers every command the driver uses: STREAM,
STREAM STOP, POINT, RUN, SLEEP, POSITION/ANGLES, POSITION/QUATERNION, address prefixes
``0xF1 + index``, EXAMINE of the position scaling, measurement rate, error code, model
identification and serial numbers, CHANGE of the position scaling, measurement rate, group
mode and FBB auto-configuration. Anything else is refused the way the instrument does: no
answer, and error code 6 (invalid RS232 command) for EXAMINE 0x0A. FBB auto-configuration
keeps the unit busy for ``autoconfig_ms`` (500 ms; [ATC-USB] waits 600 ms after it); bytes
sent meanwhile are lost. A pseudo-terminal whose line speed is not the unit's ``baudrate``
yields only framing errors (error code 11) and no answer, as a UART at the wrong speed does.

Not confirmed by a 3D Guidance manual (the emulator's choices): the model identification text
(option ``model_id``), the serial numbers (1001 + port, transmitter 5001), the power-on rate
(80 Hz), group mode's address byte, and the error codes for commands to a sleeping unit (9),
to an empty port (13) and without a transmitter (29). The hemisphere ambiguity of a real
transmitter (positions mirrored outside the selected hemisphere) is not emulated.

:class:`UsbStandIn` serves the same engine at the USB transport's boundary: an object with
the pyusb device methods :class:`devices.transport.UsbTransport` calls (bulk OUT 0x02, IN
0x86), so the driver's USB path runs without hardware.
"""

from __future__ import annotations

import array
import errno
import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pydantic import Field
from scipy.spatial.transform import Rotation

from devices import timebase
from devices.emulator import Emulator, EmulatorOptions
from devices.trakstar import protocol as p

if TYPE_CHECKING:
    from devices.sim.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["BirdEngine", "TrakStarEmulator", "TrakStarOptions", "UsbStandIn"]

#: Measurement rate at power-on, Hz (not confirmed; the ATC3DG examples use 80 Hz).
POWER_ON_RATE_HZ = 80.0
#: Largest backlog of measurements generated at once, s (a stalled emulator skips ahead).
MAX_BACKLOG_S = 1.0


class TrakStarOptions(EmulatorOptions):
    """``sim://trakstar`` options: the physics of the unit and its link, not its settings."""

    #: Sensors plugged into the unit: ports 0 .. n-1.
    attached_sensors: int = Field(4, ge=0, le=p.MAX_SENSORS)
    #: Whether a transmitter is plugged in.
    transmitter: bool = True
    #: RMS of the 3-D position error, mm (data sheet: 1.4 mm RMS).
    noise_mm: float = Field(1.4, ge=0, le=100)
    #: RMS of the orientation error angle, degrees (data sheet: 0.5 degrees RMS).
    noise_deg: float = Field(0.5, ge=0, le=45)
    #: Oscillator error, ppm (positive: the unit measures fast); None: the scene's seeded
    #: clock of this device.
    drift_ppm: float | None = Field(None, ge=-1000, le=1000)
    #: Records leave the unit in bursts spaced uniformly in [min, max] ms (0, 0: at once).
    burst_min_ms: float = Field(1.0, ge=0, le=100)
    burst_max_ms: float = Field(8.0, ge=0, le=100)
    #: Probability that a byte of a record is lost on the link.
    drop_byte_prob: float = Field(0.0, ge=0, le=0.5)
    #: Probability that a byte of a record arrives as a random byte.
    corrupt_byte_prob: float = Field(0.0, ge=0, le=0.5)
    #: The unit's line speed; a pty opened at another speed gets framing errors only.
    baudrate: int = Field(115200, gt=0)
    #: How long FBB auto-configuration keeps the unit busy, ms (the driver waits 600 ms, as
    #: [ATC-USB] does).
    autoconfig_ms: float = Field(500.0, ge=0, le=10000)
    #: Answer to EXAMINE model identification (10 bytes, space padded).
    model_id: str = Field("TRAKSTAR", max_length=10)
    #: Height of sensor n above sensor 0, n x this, mm.
    sensor_spacing_mm: float = Field(10.0, ge=0, le=200)
    #: Transmitter position in the arm frame, mm.
    tx_x_mm: float = 0.0
    tx_y_mm: float = 0.0
    tx_z_mm: float = 0.0
    #: Transmitter orientation in the arm frame: Rz(azimuth) Ry(elevation) Rx(roll), degrees.
    tx_azimuth_deg: float = 0.0
    tx_elevation_deg: float = 0.0
    tx_roll_deg: float = 0.0


@dataclass
class _Stream:
    """An active STREAM."""

    sensors: tuple[int, ...]
    group: bool
    t0: float  # host monotonic s of measurement 0
    scene_t0: float  # scene time of measurement 0
    k: int = 0  # next measurement


@dataclass
class _Pending:
    release_s: float
    data: bytes


@dataclass
class EngineStats:
    """What the engine did, for tests and diagnostics."""

    records: int = 0  # records generated
    bytes_dropped: int = 0
    bytes_corrupted: int = 0
    framing_errors: int = 0  # bytes received at the wrong line speed
    refused: int = 0  # commands answered with error 6
    skipped: int = 0  # measurements skipped by a stalled emulator
    #: The last command bytes received, in order (0: an invalid command).
    commands: deque[int] = field(default_factory=lambda: deque(maxlen=10000))


class BirdEngine:
    """The tracker's protocol state machine, shared by the pty and USB stand-ins.

    Call :meth:`receive` with the host's bytes and :meth:`pump` for what the unit sends by
    ``now`` (host monotonic seconds); :meth:`next_event_s` says when to pump next.

    Parameters
    ----------
    options
        The emulator options.
    scene
        The virtual scene (``em_sensor``, ``now``, ``register_clock``).
    device
        The rig's name of the device (clock registry).
    """

    def __init__(self, options: TrakStarOptions, scene: Scene, device: str) -> None:
        from devices.sim.clocks import device_seed

        self.o = options
        self.scene = scene
        self.device = device
        self.rng = np.random.default_rng(device_seed(options.seed, device))
        self.formats = [int(p.Format.POSITION_ANGLES)] * p.MAX_SENSORS
        self.scale_in = 36
        self.rate_hz = POWER_ON_RATE_HZ
        self.group = False
        self.error_code = 0
        self.asleep = False
        self.busy_until = 0.0
        self.stream: _Stream | None = None
        self.stats = EngineStats()
        self._commands = p.CommandParser()
        self._out = bytearray()  # answers: sent at once
        self._pending: list[_Pending] = []  # records waiting for their burst
        self._next_burst = 0.0
        if options.drift_ppm is not None:
            self.drift_ppm = float(options.drift_ppm)
        else:
            self.drift_ppm = float(scene.default_clock(device).drift_ppm)
        q_tx = p.angles_to_quaternion_xyzw(options.tx_azimuth_deg, options.tx_elevation_deg,
                                           options.tx_roll_deg)
        #: Transmitter orientation in the arm frame (x, y, z, w) and its origin, mm.
        self.tx_quaternion = q_tx
        self.tx_translation_mm = np.array([options.tx_x_mm, options.tx_y_mm, options.tx_z_mm])
        self._tx_inv_q = (-q_tx[0], -q_tx[1], -q_tx[2], q_tx[3])
        self._tx_inv_matrix = Rotation.from_quat(q_tx).inv().as_matrix()

    # -- truth ---------------------------------------------------------------------------

    def truth(self, sensor: int, t_scene: float) -> tuple[np.ndarray, tuple[float, ...]]:
        """Noise-free pose of ``sensor`` at scene time ``t_scene`` in the transmitter frame:
        position (mm) and orientation quaternion (x, y, z, w; sensor to transmitter)."""
        pos_arm, q_arm = self.scene.em_sensor(
            t_scene, offset_mm=8.0 + self.o.sensor_spacing_mm * sensor)
        pos = self._tx_inv_matrix @ (np.asarray(pos_arm, dtype=float) - self.tx_translation_mm)
        return pos, _qmul(self._tx_inv_q, tuple(float(v) for v in q_arm))

    def _measure(self, sensors: Sequence[int], times: Sequence[float]) -> list[bytes]:
        """Encoded records of ``sensors`` at each scene time, with the data sheet's noise."""
        rows = [(s, t) for t in times for s in sensors]
        if not rows:
            return []
        n = len(rows)
        o = self.o
        dpos = self.rng.normal(0.0, o.noise_mm / math.sqrt(3.0), (n, 3)) if o.noise_mm > 0 \
            else np.zeros((n, 3))
        drot = self.rng.normal(0.0, math.radians(o.noise_deg) / math.sqrt(3.0), (n, 3)) \
            if o.noise_deg > 0 else None
        group = self.group and len(sensors) > 1
        out = []
        for i, (s, t) in enumerate(rows):
            pos, q = self.truth(s, t)
            if drot is not None:
                q = _qmul(_rotvec_quaternion(drot[i]), q)
            out.append(p.encode_pose(self.formats[s], pos + dpos[i], q, self.scale_in,
                                     s + 1 if group else None))
        self.stats.records += n
        return out

    # -- the link ------------------------------------------------------------------------

    def framing_errors(self, n_bytes: int) -> None:
        """``n_bytes`` arrived at the wrong line speed: discarded, error 11."""
        self.stats.framing_errors += n_bytes
        self.error_code = 11

    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the host."""
        if now < self.busy_until:
            log.debug("trakstar emulator: %d byte(s) lost during auto-configuration", len(data))
            return
        for cmd in self._commands.feed(data):
            self._execute(cmd, now)

    def pump(self, now: float) -> bytes:
        """What the unit sends by ``now``: answers at once, records at their burst."""
        if self.stream is not None:
            self._run_stream(now)
        out = bytes(self._out)
        self._out.clear()
        if self._pending and self._pending[0].release_s <= now:
            ready = [q for q in self._pending if q.release_s <= now]
            self._pending = [q for q in self._pending if q.release_s > now]
            out += b"".join(q.data for q in ready)
        return out

    def next_event_s(self, now: float) -> float:
        """Host monotonic time at which :meth:`pump` next has something to send."""
        t = now + 0.05
        if self._out:
            return now
        if self._pending:
            t = min(t, self._pending[0].release_s)
        if self.stream is not None:
            t = min(t, self._due_s(self.stream, self.stream.k))
        return t

    # -- streaming -----------------------------------------------------------------------

    def _due_s(self, st: _Stream, k: int) -> float:
        return st.t0 + (k / self.rate_hz) / (1.0 + self.drift_ppm * 1e-6)

    def _scene_time(self, st: _Stream, k: int) -> float:
        speed = self.scene.speed
        return st.scene_t0 + speed * (k / self.rate_hz) / (1.0 + self.drift_ppm * 1e-6)

    def _run_stream(self, now: float) -> None:
        st = self.stream
        assert st is not None
        if now - self._due_s(st, st.k) > MAX_BACKLOG_S:
            behind = int((now - self._due_s(st, st.k)) * self.rate_hz) - 1
            st.k += behind
            self.stats.skipped += behind
        ks: list[int] = []
        while self._due_s(st, st.k) <= now:
            ks.append(st.k)
            st.k += 1
        if not ks:
            return
        records = self._measure(st.sensors, [self._scene_time(st, k) for k in ks])
        data = self._damage(b"".join(records))
        self._release(data, self._due_s(st, ks[-1]))

    def _release(self, data: bytes, ready_s: float) -> None:
        lo, hi = self.o.burst_min_ms / 1000.0, max(self.o.burst_max_ms, self.o.burst_min_ms) \
            / 1000.0
        if hi <= 0:
            self._pending.append(_Pending(ready_s, data))
            return
        if self._next_burst < ready_s:
            self._next_burst = max(self._next_burst, ready_s - hi)
            while self._next_burst < ready_s:
                self._next_burst += float(self.rng.uniform(lo, hi)) if hi > lo else hi
        self._pending.append(_Pending(self._next_burst, data))

    def _damage(self, data: bytes) -> bytes:
        o = self.o
        if not data or (o.drop_byte_prob <= 0 and o.corrupt_byte_prob <= 0):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if o.corrupt_byte_prob > 0:
            hit = self.rng.random(arr.size) < o.corrupt_byte_prob
            arr[hit] = self.rng.integers(0, 256, int(hit.sum()), dtype=np.uint8)
            self.stats.bytes_corrupted += int(hit.sum())
        if o.drop_byte_prob > 0:
            keep = self.rng.random(arr.size) >= o.drop_byte_prob
            self.stats.bytes_dropped += int((~keep).sum())
            arr = arr[keep]
        return arr.tobytes()

    def _start_stream(self, sensors: tuple[int, ...], now: float) -> None:
        from devices.sim.clocks import Delivery, DeviceClock

        scene_t0 = float(self.scene.now())
        self.stream = _Stream(sensors, self.group and len(sensors) > 1, now, scene_t0)
        # device time (measurement index / nominal rate) against scene time
        speed = self.scene.speed
        rate = (1.0 + self.drift_ppm * 1e-6) / speed
        self.scene.register_clock(
            self.device, DeviceClock(-rate * scene_t0, (rate - 1.0) * 1e6),
            Delivery(latency_ms=0.0, burst_ms=(self.o.burst_min_ms, self.o.burst_max_ms)),
            rate_hz=self.rate_hz, sensors=list(sensors),
            drop_byte_prob=self.o.drop_byte_prob,
            corrupt_byte_prob=self.o.corrupt_byte_prob)

    # -- commands ------------------------------------------------------------------------

    def _refuse(self, code: int = 6) -> None:
        self.error_code = code
        if code == 6:
            self.stats.refused += 1

    def _attached(self, sensor: int) -> bool:
        return sensor < self.o.attached_sensors

    def _execute(self, cmd: p.Command, now: float) -> None:
        self.stats.commands.append(cmd.op)
        if not cmd.valid:
            log.debug("trakstar emulator: invalid command bytes %s", cmd.args.hex())
            self._refuse()
            return
        handler = self._HANDLERS.get(cmd.op)
        if handler is None:  # the other output formats: not emulated
            self._refuse()
        else:
            handler(self, cmd, now)

    # -- one handler per command byte (the parser passes only the ops of _HANDLERS and the
    # other formats of p.RECORD_BYTES) ----------------------------------------------------

    def _cmd_examine(self, cmd: p.Command, now: float) -> None:
        self._examine(cmd.args[0], cmd.sensor)

    def _cmd_change(self, cmd: p.Command, now: float) -> None:
        self._change(cmd.args[0], cmd.args[1:], now)

    def _cmd_format(self, cmd: p.Command, now: float) -> None:
        target = 0 if cmd.sensor is None else cmd.sensor
        if not self._attached(target):
            self._refuse(13)
        else:
            self.formats[target] = cmd.op

    def _cmd_run(self, cmd: p.Command, now: float) -> None:
        self.asleep = False

    def _cmd_sleep(self, cmd: p.Command, now: float) -> None:
        self.asleep = True
        self.stream = None

    def _cmd_stream_stop(self, cmd: p.Command, now: float) -> None:
        self.stream = None

    def _cmd_stream(self, cmd: p.Command, now: float) -> None:
        sensors = self._data_sensors(cmd.sensor)
        if sensors is not None:
            self._start_stream(sensors, now)

    def _cmd_point(self, cmd: p.Command, now: float) -> None:
        sensors = self._data_sensors(cmd.sensor)
        if sensors is not None:
            self._out += b"".join(self._measure(sensors, [float(self.scene.now())]))

    _HANDLERS: ClassVar[dict[int, Callable[[BirdEngine, p.Command, float], None]]] = {
        p.EXAMINE: _cmd_examine,
        p.CHANGE: _cmd_change,
        p.Format.POSITION_ANGLES: _cmd_format,
        p.Format.POSITION_QUATERNION: _cmd_format,
        p.RUN: _cmd_run,
        p.SLEEP: _cmd_sleep,
        p.STREAM_STOP: _cmd_stream_stop,
        p.STREAM: _cmd_stream,
        p.POINT: _cmd_point,
    }

    def _data_sensors(self, sensor: int | None) -> tuple[int, ...] | None:
        """Sensors a POINT or STREAM answers for, or None (error code set)."""
        if self.asleep:
            self._refuse(9)
            return None
        if not self.o.transmitter:
            self._refuse(29)
            return None
        if sensor is not None:
            if not self._attached(sensor):
                self._refuse(13)
                return None
            return (sensor,)
        if self.group:
            sensors = tuple(range(self.o.attached_sensors))
            if not sensors:
                self._refuse(8)
                return None
            return sensors
        if not self._attached(0):
            self._refuse(13)
            return None
        return (0,)

    def _examine(self, param: int, sensor: int | None) -> None:
        target = 0 if sensor is None else sensor
        if param == p.Param.POSITION_SCALING:
            self._out += p.encode_scaling(self.scale_in)
        elif param == p.Param.MEASUREMENT_RATE:
            self._out += p.encode_rate(self.rate_hz)
        elif param == p.Param.ERROR_CODE:
            self._out.append(self.error_code)
            self.error_code = 0
        elif param == p.Param.MODEL_ID:
            self._out += self.o.model_id.ljust(10)[:10].encode("ascii", "replace")
        elif param == p.Param.SENSOR_SERIAL:
            serial = 1001 + target if self._attached(target) else 0
            self._out += serial.to_bytes(2, "little")
        elif param == p.Param.TRANSMITTER_SERIAL:
            self._out += (5001 if self.o.transmitter else 0).to_bytes(2, "little")
        else:
            self._refuse()

    def _change(self, param: int, value: bytes, now: float) -> None:
        if param == p.Param.POSITION_SCALING:
            word = int.from_bytes(value, "little")
            if word not in (0, 1):
                self._refuse()
                return
            self.scale_in = 72 if word == 1 else 36
        elif param == p.Param.MEASUREMENT_RATE:
            rate = p.decode_rate(value)
            if not 20.0 <= rate <= 255.0:
                self._refuse()
                return
            self.rate_hz = rate
        elif param == p.Param.GROUP_MODE:
            if value[0] not in (0, 1):
                self._refuse()
                return
            self.group = value[0] == 1
        elif param == p.Param.FBB_AUTO_CONFIG:
            self.stream = None
            self.busy_until = now + self.o.autoconfig_ms / 1000.0
        else:
            self._refuse()


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product of two quaternions (x, y, z, w): the rotation ``a`` after ``b``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _rotvec_quaternion(v: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of the rotation vector ``v`` (radians)."""
    x, y, z = (float(c) for c in v)
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    k = math.sin(angle / 2.0) / angle
    return (x * k, y * k, z * k, math.cos(angle / 2.0))


def _scene_for(sim: Scene | None, seed: int) -> Scene:
    if sim is not None:
        return sim
    from devices.sim.scene import Scene

    return Scene(seed=seed)


class TrakStarEmulator(Emulator):
    """A 3D Guidance tracker on a pseudo-terminal (or loopback socket).

    Each time the cable is plugged in (start, :meth:`replug`) the unit powers on afresh:
    POSITION/ANGLES, 36 in, 80 Hz, not streaming.

    Attributes
    ----------
    engine
        The current :class:`BirdEngine` (None before the link first comes up).
    scene
        The virtual scene it samples (the session's, or a private one).
    """

    plugin: ClassVar[str] = "trakstar"
    Options: ClassVar[type[EmulatorOptions]] = TrakStarOptions
    options: TrakStarOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.scene = self.own_scene()
        self.engine: BirdEngine | None = None

    @classmethod
    def usb_stand_in(cls, options: Any = None, *, sim: Any = None,
                     device: str = "") -> UsbStandIn:
        """The same unit behind a pyusb look-alike (for ``sim://trakstar?link=usb``, once the
        transport offers it)."""
        return UsbStandIn(options, sim=sim, device=device or cls.plugin)

    def _line_ok(self, link: Any) -> bool:
        """Whether the host opened the line at the unit's line speed."""
        baud = link.host_baudrate()
        return baud is None or baud == self.options.baudrate

    def serve(self) -> None:
        link = self.link
        assert link is not None
        engine = BirdEngine(self.options, self.scene, self.device)
        self.engine = engine
        while not self.stopping.is_set():
            now = timebase.monotonic()
            wait = min(0.05, max(0.0, engine.next_event_s(now) - now))
            data = link.read(4096, wait)
            now = timebase.monotonic()
            if data:
                if self._line_ok(link):
                    engine.receive(data, now)
                else:
                    engine.framing_errors(len(data))
            out = engine.pump(now)
            if out:
                link.write(out, timeout_s=0.2)


class UsbStandIn:
    """A pyusb device look-alike serving the Bird protocol on bulk endpoints 0x02 / 0x86.

    Give :meth:`find` to ``usb.core.find`` (a test's monkeypatch) and
    ``usb://04b4:1005`` opens it through the real :class:`devices.transport.UsbTransport`.

    Parameters
    ----------
    options
        ``sim://trakstar`` options (mapping or :class:`TrakStarOptions`).
    sim
        The virtual scene; a private one when None.
    device
        The rig's name of the device.
    vid, pid
        USB ids it answers to (trakSTAR: 04b4:1005).
    """

    EP_OUT: ClassVar[int] = 0x02
    EP_IN: ClassVar[int] = 0x86

    def __init__(self, options: Any = None, *, sim: Any = None, device: str = "trakstar",
                 vid: int = 0x04B4, pid: int = 0x1005, serial_number: str = "TS0001") -> None:
        if isinstance(options, TrakStarOptions):
            self.options = options
        else:
            parsed = TrakStarEmulator.parse_options(dict(options or {}))
            assert isinstance(parsed, TrakStarOptions)
            self.options = parsed
        self.idVendor = vid
        self.idProduct = pid
        self.serial_number = serial_number
        self.device = device
        self.scene = _scene_for(sim, self.options.seed)
        self.engine = BirdEngine(self.options, self.scene, device)
        self.plugged = True
        self.configuration: int | None = None
        self._inbox = bytearray()
        self._lock = threading.Lock()

    # pyusb's lookup
    def find(self, *, idVendor: int | None = None,  # noqa: N803 - pyusb's names
             idProduct: int | None = None,  # noqa: N803
             serial_number: str | None = None, **_: Any) -> UsbStandIn | None:
        """``usb.core.find`` replacement: this device when the ids match and it is plugged."""
        if not self.plugged or idVendor != self.idVendor or idProduct != self.idProduct:
            return None
        if serial_number is not None and serial_number != self.serial_number:
            return None
        return self

    def finder(self) -> Callable[..., UsbStandIn | None]:
        """The :meth:`find` callable (for ``monkeypatch.setattr(usb.core, "find", ...)``)."""
        return self.find

    # the pyusb device methods UsbTransport uses
    def is_kernel_driver_active(self, interface: int) -> bool:
        return False

    def detach_kernel_driver(self, interface: int) -> None:
        return None

    def set_configuration(self, configuration: int | None = None) -> None:
        self._check()
        self.configuration = configuration

    def write(self, endpoint: int, data: Any, timeout: int | None = None) -> int:
        """Bulk OUT: the host's command bytes."""
        self._check()
        if endpoint != self.EP_OUT:
            raise _usb_error(f"endpoint 0x{endpoint:02x} is not bulk OUT 0x02", errno.EPIPE)
        payload = bytes(data)
        with self._lock:
            self.engine.receive(payload, timebase.monotonic())
        return len(payload)

    def read(self, endpoint: int, size_or_buffer: Any, timeout: int | None = None) -> Any:
        """Bulk IN: what the unit sent, up to ``size_or_buffer`` bytes, within ``timeout``
        ms; raises pyusb's timeout error when nothing came."""
        self._check()
        if endpoint != self.EP_IN:
            raise _usb_error(f"endpoint 0x{endpoint:02x} is not bulk IN 0x86", errno.EPIPE)
        size = size_or_buffer if isinstance(size_or_buffer, int) else len(size_or_buffer)
        deadline = timebase.monotonic() + (timeout if timeout is not None else 1000) / 1000.0
        while True:
            now = timebase.monotonic()
            with self._lock:
                self._inbox += self.engine.pump(now)
                if self._inbox:
                    chunk = bytes(self._inbox[:size])
                    del self._inbox[:size]
                    return array.array("B", chunk)
                wake = self.engine.next_event_s(now)
            if now >= deadline:
                import usb.core

                raise usb.core.USBTimeoutError("Operation timed out", errno=errno.ETIMEDOUT)
            timebase.sleep(max(0.0005, min(deadline, wake) - now))
            self._check()

    # the cable
    def unplug(self) -> None:
        """Pull the USB cable: every transfer fails with ENODEV."""
        self.plugged = False

    def replug(self) -> None:
        """Plug it back: the unit powers on afresh."""
        with self._lock:
            self.engine = BirdEngine(self.options, self.scene, self.device)
            self._inbox.clear()
        self.plugged = True

    def _check(self) -> None:
        if not self.plugged:
            raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)


def _usb_error(text: str, code: int) -> Exception:
    import usb.core

    err: Exception = usb.core.USBError(text, errno=code)
    return err
