"""Driver of the NDI/Ascension 3D Guidance trackers (trakSTAR, driveBAY, medSAFE).

Two backends:

``bird`` (default)
    The Bird byte protocol (:mod:`devices.trakstar.protocol`) over RS-232 (pyserial: 115200
    baud 8N1, no flow control, RTS low as the Flock-of-Birds code does -- [TOON]; the
    3D Guidance manual was not available, so the line settings stay URL options and
    ``rts_low`` a setting) or over the unit's USB bulk endpoints (``usb://04b4:1005``; the
    USB ids of each unit are in :attr:`TrakStar.usb_ids`, and any other pair can be given in
    the URL since the vendor id per unit is not confirmed).
``atc3dg``
    NDI's ATC3DG library through ctypes (:mod:`devices.trakstar.atc3dg`), when it is
    installed; the URL is not opened (the library finds the tracker itself).

Opening runs FBB auto-configuration (then waits ``autoconfig_wait_s``, 600 ms per
[ATC-USB]), checks the model identification, the transmitter and every configured sensor
(serial number non-zero), sets and reads back the position scaling and the measurement rate,
selects each sensor's record format and group mode, and reads the error code, which must be
0. ``mode: stream`` starts STREAM (one sensor: addressed; several: group mode, every sensor's
record each cycle); ``mode: point`` sends POINT to each sensor at ``rate_hz`` and reads the
error code after each record.

Streams: one ``foxglove.PoseInFrame`` per sensor (``pose`` for the first in ``sensors``,
``pose2``, ``pose3``... for the others; frame ``transmitter``; payload position in mm, written
in metres by the schema), ``status`` (JSON, one per measurement cycle: which sensors arrived,
their error code or quality where the source gives one, link counters) and ``transform``
(``foxglove.FrameTransform`` transmitter to arm, published at start). Bird records carry no
time: device time is the measurement index over the measurement rate read back from the unit
(``device_time_derived``), host time is when the bytes arrived. A record lost or broken on the
link leaves a gap in ``seq``.

Not confirmed by a 3D Guidance manual and therefore settings: ``rts_low``, the quaternion's
direction (``quaternion``), the use of the ATC3DG record time (``atc3dg_time``), and the
auto-configuration wait.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from devices import timebase
from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import (
    DeviceError,
    DeviceInitError,
    DeviceIOError,
    DeviceProtocolError,
    DeviceTimeoutError,
    SettingsError,
)
from devices.schemas import frame_transform, json_schema, pose_in_frame
from devices.trakstar import protocol as p

log = logging.getLogger(__name__)

__all__ = ["TrakStar", "TrakStarSettings", "TransmitterToArm"]

#: Record format of each ``format`` setting.
FORMATS: dict[str, int] = {
    "position_angles": int(p.Format.POSITION_ANGLES),
    "position_quaternion": int(p.Format.POSITION_QUATERNION),
}
#: Sensor ports examined for a serial number (the units have 4; [ATC-USB] loops 0..3).
PORTS_EXAMINED = 4
#: Once a record's first byte arrived, the rest must follow within this, s.
RECORD_GAP_S = 0.05
#: Line settings of the Bird protocol (URL options override them).
SERIAL_DEFAULTS: dict[str, Any] = {"baudrate": 115200}


class TransmitterToArm(BaseModel):
    """Pose of the transmitter in the arm frame (the ``transform`` stream).

    The default is identity: the paper aligned the transmitter with the arm axes.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Transmitter origin in the arm frame, mm.
    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Orientation as a quaternion (x, y, z, w), transmitter to arm.
    rotation_xyzw: tuple[float, float, float, float] | None = None
    #: Orientation as Rz(azimuth) Ry(elevation) Rx(roll), degrees (the Bird's convention).
    euler_deg: tuple[float, float, float] | None = None

    @model_validator(mode="after")
    def _one_rotation(self) -> TransmitterToArm:
        if self.rotation_xyzw is not None and self.euler_deg is not None:
            raise ValueError("give rotation_xyzw or euler_deg, not both")
        if self.rotation_xyzw is not None and math.hypot(*self.rotation_xyzw) < 1e-9:
            raise ValueError("rotation_xyzw must not be the zero quaternion")
        return self

    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        """The rotation as a unit quaternion (x, y, z, w)."""
        if self.rotation_xyzw is not None:
            n = math.hypot(*self.rotation_xyzw)
            x, y, z, w = (v / n for v in self.rotation_xyzw)
            return (x, y, z, w)
        if self.euler_deg is not None:
            return p.angles_to_quaternion_xyzw(*self.euler_deg)
        return (0.0, 0.0, 0.0, 1.0)


class TrakStarSettings(DeviceSettings):
    """Settings of ``trakstar``."""

    #: ``bird``: the Bird protocol over the URL's serial port or USB endpoints; ``atc3dg``:
    #: the vendor's ATC3DG library (the URL is not opened).
    backend: Literal["bird", "atc3dg"] = "bird"
    #: Measurement rate, Hz (the unit: 20 to 255; sent as Hz x 256).
    rate_hz: float = Field(240.0, ge=20, le=255)
    #: Record format.
    format: Literal["position_angles", "position_quaternion"] = "position_quaternion"
    #: Position full scale, inches.
    scale_in: Literal[36, 72] = 36
    #: Sensor indices (0 is the first sensor port); ``pose`` is the first listed.
    sensors: tuple[int, ...] = (0,)
    #: ``stream``: the unit sends every cycle; ``point``: the driver asks at ``rate_hz``.
    mode: Literal["stream", "point"] = "stream"
    #: Where the transmitter is in the arm frame (published on ``transform``).
    transmitter_to_arm: TransmitterToArm = TransmitterToArm()
    #: How long the unit may take to answer a command, s.
    reply_timeout_s: float = Field(1.0, gt=0, le=30)
    #: Wait after FBB auto-configuration, s (600 ms per [ATC-USB]).
    autoconfig_wait_s: float = Field(0.6, ge=0, le=10)
    #: Hold RTS low on a serial port, as Flock-of-Birds code does (unconfirmed for 3DG).
    rts_low: bool = True
    #: Direction of the unit's quaternion (unconfirmed): ``sensor_to_transmitter`` (the same
    #: rotation as the angles) or ``transmitter_to_sensor``. Poses are published sensor to
    #: transmitter either way.
    quaternion: Literal["sensor_to_transmitter", "transmitter_to_sensor"] = \
        "sensor_to_transmitter"
    #: ``atc3dg`` backend: path of libATC3DG.so / ATC3DG64.DLL (None: the usual places).
    library: str | None = None
    #: ``atc3dg`` backend: device time from the record's ``time`` (``record``; its epoch is
    #: unconfirmed) or from the measurement index (``index``).
    atc3dg_time: Literal["record", "index"] = "record"

    @field_validator("sensors")
    @classmethod
    def _sensors(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v:
            raise ValueError("list at least one sensor index (0 is the first port)")
        if len(set(v)) != len(v):
            raise ValueError(f"each sensor once: {list(v)} repeats one")
        bad = [s for s in v if not 0 <= s < p.MAX_SENSORS]
        if bad:
            raise ValueError(f"sensor indices run from 0 to {p.MAX_SENSORS - 1}, not {bad}")
        return v


_NUM = {"type": "number"}
_INT_OR_NULL = {"type": ["integer", "null"]}
STATUS = json_schema("touchrig.trakstar.Status", {
    "cycle": {"type": "integer", "description": "measurement cycle since start"},
    "sensors": {"type": "array", "items": {"type": "object", "properties": {
        "sensor": {"type": "integer", "description": "sensor index (0: first port)"},
        "stream": {"type": "string"},
        "received": {"type": "boolean", "description": "its record arrived intact"},
        "error_code": {**_INT_OR_NULL, "description": "Bird error code (POINT mode)"},
        "error": {"type": ["string", "null"]},
        "quality": {**_INT_OR_NULL, "description": "ATC3DG quality number"},
        "status": {"type": ["array", "null"], "items": {"type": "string"},
                   "description": "ATC3DG sensor status bits"}}}},
    "link": {"type": "object", "properties": {
        "garbage_bytes": {"type": "integer"}, "broken_records": {"type": "integer"},
        "implausible_records": {"type": "integer"}}},
}, title="3D Guidance: per-cycle sensor status")
_UNITS_POSE = {"position_mm": "mm (written in m by foxglove.PoseInFrame)",
               "orientation_xyzw": "unit quaternion, sensor to transmitter"}


class TrakStar(Device):
    """An NDI/Ascension 3D Guidance electromagnetic tracker (see the module docstring)."""

    plugin: ClassVar[str] = "trakstar"
    Settings: ClassVar[type[DeviceSettings]] = TrakStarSettings
    emulator: ClassVar[str | None] = "devices.trakstar.emulator:TrakStarEmulator"
    default_url: ClassVar[str | None] = "sim://trakstar"
    usb_ids: ClassVar[tuple[tuple[int, int, str], ...]] = (
        (0x04B4, 0x1005, "NDI/Ascension trakSTAR"),
        (0x04B4, 0x1003, "NDI/Ascension medSAFE"),
        (0x04B4, 0x1008, "NDI/Ascension driveBAY2"),
    )
    settings: TrakStarSettings

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        self._fmt = FORMATS[s.format]
        self._streams = {sensor: ("pose" if i == 0 else f"pose{i + 1}")
                         for i, sensor in enumerate(s.sensors)}
        self._pose_schema = pose_in_frame()
        self._transform_schema = frame_transform()
        self._rate_hz = float(s.rate_hz)
        self._parser: p.RecordParser | None = None
        self._queued: list[Sample] = []
        self._attached: tuple[int, ...] = ()
        self._transforms = 0
        self._open_cycle: int | None = None
        self._open_seen: set[int] = set()
        self._open_host_ns = 0
        self._next_poll = 0.0
        self._t_start = 0.0
        self._last_seq = -1
        self._t0_record: float | None = None
        self._cycles = 0
        self._warned: set[int] = set()
        #: What the unit reported when opened (model, serial numbers, rate as applied).
        self.instrument: dict[str, Any] = {}
        if s.backend == "atc3dg":
            # the vendor library finds the tracker; no transport is opened for it
            self.needs_transport = False  # type: ignore[misc]
            if not self.url.startswith("replay://"):
                self.url = f"atc3dg:{s.library or '(library searched)'}"

    @classmethod
    def available(cls) -> tuple[bool, str]:
        from devices.trakstar.atc3dg import library_status

        return True, f"Bird protocol in pure Python (serial, USB); {library_status()};"

    # -- description ---------------------------------------------------------------------

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        specs = [StreamSpec(name, self._pose_schema, s.rate_hz, _UNITS_POSE, "transmitter",
                            f"sensor {sensor} (port {sensor + 1}) in the transmitter frame")
                 for sensor, name in self._streams.items()]
        specs.append(StreamSpec("status", STATUS, s.rate_hz, {"cycle": "measurement cycles"},
                                description="per-cycle sensor status and link counters"))
        specs.append(StreamSpec("transform", self._transform_schema, None,
                                {"translation_mm": "mm (written in m)"}, "arm",
                                "transmitter to arm, published at start"))
        return specs

    def resolved_settings(self) -> dict[str, Any]:
        """Settings as applied, with what the unit reported (model, serials, rate)."""
        out = super().resolved_settings()
        if self.instrument:
            out["instrument"] = dict(self.instrument)
        return out

    # -- the Bird protocol: exchanges ----------------------------------------------------

    def _line_speed(self) -> str:
        inner = getattr(self.transport, "inner", self.transport)
        baud = getattr(inner, "settings", {}).get("baudrate") if inner is not None else None
        return f" at {baud} baud" if baud else ""

    def _no_answer(self, what: str) -> DeviceTimeoutError:
        inner = getattr(self.transport, "inner", self.transport)
        problem = (f"no answer to {what} from {self.url}{self._line_speed()} within "
                   f"{self.settings.reply_timeout_s:g} s")
        if hasattr(inner, "ep_in"):  # USB bulk endpoints
            return DeviceTimeoutError(
                self.name, problem, setting="url",
                fix="Check that the tracker is on and that the URL's ids and endpoints are "
                "its own (usb://04b4:1005?ep_out=0x02&ep_in=0x86 for a trakSTAR); "
                "settings.reply_timeout_s bounds the wait")
        return DeviceTimeoutError(
            self.name, problem, setting="url (baudrate)",
            fix="Check that the tracker is on and that this is its port; the Bird protocol "
            "runs at 115200 baud 8N1 without flow control (a URL such as "
            "serial:///dev/ttyUSB0?baudrate=115200 must match the unit's rate); "
            "settings.reply_timeout_s bounds the wait")

    def _read_exact(self, n: int, what: str, timeout_s: float | None = None) -> bytes:
        deadline = timebase.monotonic() + (timeout_s or self.settings.reply_timeout_s)
        buf = bytearray()
        while len(buf) < n:
            left = deadline - timebase.monotonic()
            if left <= 0:
                raise self._no_answer(what)
            buf += self.transport.read(n - len(buf), left)
        return bytes(buf)

    def _examine(self, param: p.Param, sensor: int | None = None) -> bytes:
        self.transport.write(p.examine(param, sensor))
        where = "" if sensor is None else f" of sensor {sensor}"
        return self._read_exact(p.EXAMINE_BYTES[param], f"EXAMINE {param.name}{where}")

    def _drain(self, quiet_s: float = 0.05, max_s: float = 1.0) -> int:
        """Read and discard until the line is quiet for ``quiet_s``."""
        end = timebase.monotonic() + max_s
        n = 0
        while timebase.monotonic() < end:
            data = self.transport.read(65536, quiet_s)
            if not data:
                break
            n += len(data)
        return n

    def _line_settings(self) -> None:
        """115200 baud unless the URL says otherwise; RTS low on real serial ports."""
        from devices.transport import SerialTransport

        inner = getattr(self.transport, "inner", self.transport)
        if not isinstance(inner, SerialTransport):
            return
        if "baudrate" not in inner.settings:
            inner.set_baudrate(int(SERIAL_DEFAULTS["baudrate"]))
        if not self.settings.rts_low:
            return
        set_rts = getattr(inner, "set_rts", None)  # proposed SerialTransport API
        if set_rts is not None:
            if not set_rts(False):
                log.debug("%s: %s has no RTS line", self.name, inner.path)
            return
        ser = getattr(inner, "_serial", None)
        if ser is not None:
            try:
                ser.rts = False
            except (OSError, ValueError) as err:  # a pseudo-terminal has no RTS line
                log.debug("%s: RTS not set on %s: %s", self.name, inner.path, err)

    # -- life cycle ----------------------------------------------------------------------

    def _open(self) -> None:
        if self.settings.backend == "atc3dg":
            self._open_atc3dg()
            return
        s = self.settings
        self._line_settings()
        self.transport.flush_input()
        self.transport.write(p.stream_stop())  # a unit left streaming by an earlier run
        self._drain()
        self.transport.write(bytes([p.RUN]))
        self.transport.write(p.change(p.Param.FBB_AUTO_CONFIG, b"\x01"))
        timebase.sleep(s.autoconfig_wait_s)
        self.transport.flush_input()
        try:
            model_raw = self._examine(p.Param.MODEL_ID)
        except DeviceTimeoutError:  # still busy configuring? ask once more
            log.info("%s: no identification yet; asking again", self.name)
            self.transport.flush_input()
            model_raw = self._examine(p.Param.MODEL_ID)
        if any(not (0x20 <= b < 0x7F or b == 0) for b in model_raw):
            raise DeviceProtocolError(
                self.name, f"the model identification from {self.url}{self._line_speed()} "
                f"is not text ({model_raw.hex(' ')}): is this a 3D Guidance unit, at its baud "
                "rate?", setting="url (baudrate)",
                fix="The Bird protocol runs at 115200 baud 8N1; give the unit's rate as the "
                "URL option baudrate=")
        model = model_raw.replace(b"\x00", b" ").decode("ascii").strip()
        stale = self._examine(p.Param.ERROR_CODE)[0]
        if stale:
            log.info("%s: error code left from before: %s", self.name, p.error_text(stale))
        tx = int.from_bytes(self._examine(p.Param.TRANSMITTER_SERIAL), "little")
        if tx == 0:
            raise DeviceInitError(self.name, f"{model or 'the unit'} reports no transmitter",
                                  fix="Plug the transmitter in and power-cycle the unit")
        serials: dict[int, int] = {}
        for sensor in sorted({*range(PORTS_EXAMINED), *s.sensors}):
            serials[sensor] = int.from_bytes(
                self._examine(p.Param.SENSOR_SERIAL, sensor), "little")
        self._attached = tuple(k for k, v in serials.items() if v)
        missing = [k for k in s.sensors if not serials.get(k)]
        if missing:
            raise SettingsError(
                self.name, f"no sensor in port(s) {', '.join(str(m) for m in missing)} "
                f"(index 0 is the first port); attached: {list(self._attached) or 'none'}",
                setting="settings.sensors",
                fix="Plug the sensor in or list only attached sensor indices")
        self.transport.write(p.change(p.Param.POSITION_SCALING, p.encode_scaling(s.scale_in)))
        scale = p.decode_scaling(self._examine(p.Param.POSITION_SCALING))
        if scale != s.scale_in:
            raise DeviceInitError(self.name, f"the unit kept {scale} in full scale",
                                  setting="settings.scale_in", fix="Use 36 or 72")
        self.transport.write(p.change(p.Param.MEASUREMENT_RATE, p.encode_rate(s.rate_hz)))
        rate = p.decode_rate(self._examine(p.Param.MEASUREMENT_RATE))
        if abs(rate - s.rate_hz) > 1.0 / 256:
            raise DeviceInitError(
                self.name, f"the unit runs at {rate:g} Hz after asking for {s.rate_hz:g} Hz",
                setting="settings.rate_hz", fix="Use a rate from 20 to 255 Hz")
        self._rate_hz = rate
        for sensor in self._attached if self._group else s.sensors:
            self.transport.write(p.set_format(self._fmt, sensor))
        self.transport.write(p.change(p.Param.GROUP_MODE, bytes([1 if self._group else 0])))
        err = self._examine(p.Param.ERROR_CODE)[0]
        if err:
            raise DeviceInitError(
                self.name, f"the unit reported {p.error_text(err)} while being configured",
                setting="settings", fix="Check the settings against the unit; power-cycle it "
                "if the error persists")
        self.instrument = {"model_id": model, "transmitter_serial": tx,
                           "sensor_serials": {str(k): v for k, v in serials.items() if v},
                           "rate_hz": rate, "scale_in": scale}
        log.info("%s: %s at %g Hz, %d in, sensors %s", self.name, model, rate, scale,
                 list(s.sensors))

    @property
    def _group(self) -> bool:
        return self.settings.mode == "stream" and len(self.settings.sensors) > 1

    def _start(self) -> None:
        s = self.settings
        self._open_cycle = None
        self._open_seen = set()
        self._last_seq = -1
        self._t0_record = None
        self._cycles = 0
        self._queue_transform()
        if s.backend == "atc3dg":
            self._t_start = self._next_poll = timebase.monotonic()
            return
        if s.mode == "stream":
            sensors = self._attached if self._group else s.sensors
            self._parser = p.RecordParser(self._fmt, s.scale_in, sensors)
            self.transport.write(p.stream() if self._group else p.stream(s.sensors[0]))
        else:
            self._t_start = self._next_poll = timebase.monotonic()

    def _stop(self) -> None:
        if self.settings.backend == "bird" and self.settings.mode == "stream":
            self.transport.write(p.stream_stop())
            self._drain()
        self._queued.clear()

    def _close(self) -> None:
        if self.settings.backend == "bird" and self.transport is not None:
            with contextlib.suppress(DeviceError, OSError):
                self.transport.write(bytes([p.SLEEP]))  # transmitter off, as [ATC-USB] does

    def _queue_transform(self) -> None:
        t = self.settings.transmitter_to_arm
        self._queued.append(Sample(
            "transform", self._transforms, 0, timebase.now_ns(),
            {"parent": "arm", "child": "transmitter", "translation_mm": t.translation_mm,
             "rotation_xyzw": t.quaternion_xyzw()}, device_time_derived=True))
        self._transforms += 1

    # -- reading -------------------------------------------------------------------------

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        if self._queued:
            out, self._queued = self._queued, []
            return out
        if self.settings.backend == "atc3dg":
            return self._read_atc3dg(timeout_s)
        if self.settings.mode == "stream":
            return self._read_stream(timeout_s)
        return self._read_point(timeout_s)

    def _pose(self, sensor: int, seq: int, dev_ns: int, host_ns: int,
              position_mm: Sequence[float], orientation_xyzw: Sequence[float], *,
              derived: bool = True) -> Sample:
        return Sample(self._streams[sensor], seq, dev_ns, host_ns,
                      {"position_mm": tuple(position_mm),
                       "orientation_xyzw": tuple(orientation_xyzw)},
                      device_time_derived=derived)

    def _cycle_ns(self, cycle: int) -> int:
        return round(cycle * 1e9 / self._rate_hz)

    def _link(self) -> dict[str, int]:
        q = self._parser
        if q is None:
            return {"garbage_bytes": 0, "broken_records": 0, "implausible_records": 0}
        return {"garbage_bytes": q.garbage_bytes, "broken_records": q.broken_records,
                "implausible_records": q.implausible_records}

    def _status(self, cycle: int, host_ns: int, entries: list[dict[str, Any]], *,
                derived: bool = True, dev_ns: int | None = None) -> Sample:
        return Sample("status", cycle, self._cycle_ns(cycle) if dev_ns is None else dev_ns,
                      host_ns, {"cycle": cycle, "sensors": entries, "link": self._link()},
                      device_time_derived=derived)

    def _entry(self, sensor: int, received: bool, *, error_code: int | None = None,
               quality: int | None = None, status: list[str] | None = None) -> dict[str, Any]:
        return {"sensor": sensor, "stream": self._streams[sensor], "received": received,
                "error_code": error_code,
                "error": p.error_text(error_code) if error_code else None,
                "quality": quality, "status": status}

    def _close_cycle(self) -> Sample:
        assert self._open_cycle is not None
        entries = [self._entry(s, s in self._open_seen) for s in self.settings.sensors]
        sample = self._status(self._open_cycle, self._open_host_ns, entries)
        self._open_cycle = None
        self._open_seen = set()
        return sample

    def _read_stream(self, timeout_s: float) -> list[Sample]:
        data = self.transport.read(65536, timeout_s)
        if not data:
            return []
        host_ns = timebase.now_ns()
        assert self._parser is not None
        inverse = self.settings.quaternion == "transmitter_to_sensor"
        wanted = set(self.settings.sensors)
        out: list[Sample] = []
        for rec in self._parser.feed(data):
            if rec.sensor not in wanted:
                continue
            if self._open_cycle is not None and rec.cycle > self._open_cycle:
                out.append(self._close_cycle())
            out.append(self._pose(rec.sensor, rec.cycle, self._cycle_ns(rec.cycle), host_ns,
                                  rec.position_mm, rec.orientation_xyzw(inverse=inverse)))
            if self._open_cycle is None:
                self._open_cycle = rec.cycle
                self._open_host_ns = host_ns
            self._open_seen.add(rec.sensor)
            if self._open_seen >= wanted:
                out.append(self._close_cycle())
        return out

    def _next_cycle(self, timeout_s: float) -> int | None:
        """Pace host-driven reads at the measurement rate: the cycle to read now, or None."""
        now = timebase.monotonic()
        if now < self._next_poll:
            timebase.sleep(min(timeout_s, self._next_poll - now))
            now = timebase.monotonic()
            if now < self._next_poll:
                return None
        period = 1.0 / self._rate_hz
        if now - self._next_poll > period:  # fell behind: the missed cycles are gaps
            self._next_poll = self._t_start + math.floor((now - self._t_start) / period) \
                * period
        cycle = round((self._next_poll - self._t_start) * self._rate_hz)
        self._next_poll += period
        return cycle

    def _read_point(self, timeout_s: float) -> list[Sample]:
        cycle = self._next_cycle(timeout_s)
        if cycle is None:
            return []
        s = self.settings
        inverse = s.quaternion == "transmitter_to_sensor"
        out: list[Sample] = []
        entries = []
        host_first = 0
        for sensor in s.sensors:
            parser = p.RecordParser(self._fmt, s.scale_in, (sensor,))
            self.transport.write(p.point(sensor))
            rec, host_ns = self._point_reply(parser, sensor)
            host_first = host_first or host_ns
            self.transport.write(p.examine(p.Param.ERROR_CODE))
            code = self._read_exact(1, "EXAMINE ERROR_CODE")[0]
            if code in p.FATAL_ERRORS:
                raise DeviceIOError(self.name, f"the unit reported {p.error_text(code)}",
                                    fix="Power-cycle the tracker; the other devices keep "
                                    "recording")
            if code and code not in self._warned:
                self._warned.add(code)
                log.warning("%s: sensor %d: %s", self.name, sensor, p.error_text(code))
            if rec is not None:
                out.append(self._pose(sensor, cycle, self._cycle_ns(cycle), host_ns,
                                      rec.position_mm, rec.orientation_xyzw(inverse=inverse)))
            entries.append(self._entry(sensor, rec is not None, error_code=code))
        out.append(self._status(cycle, host_first, entries))
        return out

    def _point_reply(self, parser: p.RecordParser, sensor: int) -> tuple[p.Record | None, int]:
        """The record answering POINT, or None when it arrived broken (the line is then
        drained so that nothing of it is mistaken for the next answer)."""
        first = self._read_exact(1, f"POINT of sensor {sensor}")
        host_ns = timebase.now_ns()
        got = parser.feed(first)
        deadline = timebase.monotonic() + RECORD_GAP_S
        while not got and parser.buffered and timebase.monotonic() < deadline:
            data = self.transport.read(parser.frame_bytes - parser.buffered,
                                       max(0.0, deadline - timebase.monotonic()))
            if data:
                host_ns = timebase.now_ns()
                got = parser.feed(data)
        if got:
            return got[0], host_ns
        self._drain(quiet_s=0.01, max_s=0.2)
        return None, host_ns

    # -- the ATC3DG backend --------------------------------------------------------------

    def _open_atc3dg(self) -> None:
        from devices.trakstar.atc3dg import Atc3dgTracker

        s = self.settings
        if self.transport is None:
            self.transport = Atc3dgTracker(self.name, s.library)
            self.url = self.transport.url
        tracker = self.transport
        tracker.initialize()
        tracker.configure(rate_hz=s.rate_hz, scale_in=s.scale_in, sensors=s.sensors)
        self._rate_hz = float(tracker.config.measurementRate) or float(s.rate_hz)
        self.instrument = {"library": tracker.api.path, "rate_hz": self._rate_hz,
                           "maximum_range_in": float(tracker.config.maximumRange),
                           "number_sensors": int(tracker.config.numberSensors)}

    def _read_atc3dg(self, timeout_s: float) -> list[Sample]:
        from devices.trakstar.atc3dg import status_names

        s = self.settings
        if s.mode == "point":
            if self._next_cycle(timeout_s) is None:
                return []
            records, warn = self.transport.read(synchronous=False)
        else:
            records, warn = self.transport.read(synchronous=True)
        host_ns = timebase.now_ns()
        if not records:
            return []
        t_rec = records[0].time_s
        if s.atc3dg_time == "record":
            if self._t0_record is None:
                self._t0_record = t_rec
            seq = round((t_rec - self._t0_record) * self._rate_hz)
            dev_ns, derived = round(t_rec * 1e9), False
        else:
            seq = self._cycles
            dev_ns, derived = self._cycle_ns(seq), True
        self._cycles += 1
        if seq <= self._last_seq:  # the same cycle read twice (POINT faster than the rate)
            return []
        self._last_seq = seq
        inverse = s.quaternion == "transmitter_to_sensor"
        out: list[Sample] = []
        entries = []
        for r in records:
            q = p.angles_to_quaternion_xyzw(*r.angles_deg)
            if inverse:
                q = (-q[0], -q[1], -q[2], q[3])
            out.append(self._pose(r.sensor, seq, dev_ns, host_ns, r.position_mm, q,
                                  derived=derived))
            code = warn.code if warn.address == r.sensor and not warn.ok else None
            entries.append(self._entry(r.sensor, True, error_code=None, quality=r.quality,
                                       status=status_names(r.status)))
            if code is not None:
                entries[-1]["error"] = f"ATC3DG code {code} ({warn.flags()})"
        out.append(self._status(seq, host_ns, entries, derived=derived, dev_ns=dev_ns))
        return out
