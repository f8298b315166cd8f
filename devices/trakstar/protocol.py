"""The Bird byte protocol of the 3D Guidance trackers: pure encode/decode, no I/O.

The trakSTAR, driveBAY and medSAFE speak the Flock-of-Birds byte protocol over RS-232 and over
their USB bulk endpoints (sources in ``shared/reference/devices.md`` section 2: [BIRD] the
laserBIRD RS-232 chapter, [ATC-USB] ``ChristophJud/ATC3DGTracker``, [TOON] ``aforren1/toon``).

Commands are single bytes, some followed by arguments::

    STREAM '@' 0x40    STREAM STOP '?' 0x3F    POINT 'B' 0x42     RUN 'F'    SLEEP 'G'
    EXAMINE 'O' 0x4F + parameter               -> the parameter's value (EXAMINE_BYTES)
    CHANGE  'P' 0x50 + parameter + value       (CHANGE_BYTES; no answer)
    POSITION/ANGLES 'Y' 0x59 (12-byte records) POSITION/QUATERNION ']' 0x5D (14 bytes)

A command meant for one sensor is prefixed with its address byte ``0xF1 + index`` (sensor
index 0 is the first sensor port; [ATC-USB], the Flock's RS232-TO-FBB prefix ``0xF0 + bird
address``). Parameters: 0x03 position scaling (word: 0 = 36 in, 1 = 72 in full scale), 0x07
measurement rate (uint16 little-endian, Hz x 256), 0x0A error code (1 byte, cleared when
read), 0x0F model identification (10 bytes), 0x1A / 0x1B sensor / transmitter serial number
(2 bytes, 0 when nothing is attached), 0x23 group mode, 0x32 FBB auto-configuration.

Data records are 16-bit words, LS byte first; bit 7 is set on the first byte of a record only
(the phasing bit), and every other byte carries 7 bits of data. A word decodes as
``int16(((MS << 7) | (LS & 0x7F)) << 2)``; positions are ``w / 32768 * scale`` inches,
angles ``w / 32768 * 180`` degrees, quaternion parts ``w / 32768``. POSITION/ANGLES is X, Y,
Z, azimuth, elevation, roll; POSITION/QUATERNION is X, Y, Z, q0, q1, q2, q3 ([BIRD] pages 73
and 75). In group mode (parameter 0x23 = 1) one STREAM carries every sensor's record each
measurement cycle, each followed by its bird address (``index + 1``, bit 7 clear) -- the
Flock's convention, not confirmed for the 3D Guidance units.

The phasing bit is the protocol's only redundancy: there is no checksum. The parser
(:class:`RecordParser`) therefore catches every framing error (a lost, extra or flipped-bit-7
byte breaks the record, which is discarded whole, never decoded) and rejects implausible
records (an elevation beyond 90 degrees, a quaternion that is not a unit quaternion, a group
address that is not configured), but a flipped data bit (bits 0 to 6) inside a record changes
one word and cannot be detected by any parser.

Angle convention (not confirmed by a 3D Guidance manual; the Flock's): the sensor's
orientation in the transmitter frame is ``Rz(azimuth) @ Ry(elevation) @ Rx(roll)`` (intrinsic
Z, Y', X''), and the quaternion ``(q0, q1, q2, q3)`` with ``q0`` the scalar part is the same
rotation. :class:`devices.trakstar.device.TrakStarSettings` keeps the quaternion's direction a
setting.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum

__all__ = [
    "ADDRESS_BASE",
    "CHANGE",
    "CHANGE_BYTES",
    "ERROR_CODES",
    "EXAMINE",
    "EXAMINE_BYTES",
    "FATAL_ERRORS",
    "INCH_MM",
    "MAX_SENSORS",
    "POINT",
    "QUATERNION_NORM_TOLERANCE",
    "RECORD_BYTES",
    "RUN",
    "SLEEP",
    "STREAM",
    "STREAM_STOP",
    "Command",
    "CommandParser",
    "Format",
    "Param",
    "Record",
    "RecordParser",
    "address",
    "angles_to_quaternion_xyzw",
    "change",
    "decode_rate",
    "decode_record",
    "decode_scaling",
    "decode_word",
    "encode_pose",
    "encode_rate",
    "encode_record",
    "encode_scaling",
    "encode_word",
    "error_text",
    "examine",
    "plausible",
    "point",
    "quaternion_xyzw_to_angles",
    "record_words",
    "set_format",
    "stream",
    "stream_stop",
    "word_from_value",
]

# -- command bytes ([TOON]; [BIRD] pages 73/75/82) -----------------------------------------

STREAM = 0x40
STREAM_STOP = 0x3F
POINT = 0x42
RUN = 0x46
SLEEP = 0x47
EXAMINE = 0x4F
CHANGE = 0x50

#: Address prefix of sensor index 0 (``0xF1 + index``, [ATC-USB]).
ADDRESS_BASE = 0xF1
#: The Fast Bird Bus addresses 14 birds (``0xF1`` to ``0xFE``).
MAX_SENSORS = 14
#: Millimetres per inch.
INCH_MM = 25.4
#: Largest deviation from unit norm of a plausible quaternion record (the 14-bit words
#: themselves keep the norm within about 2e-4).
QUATERNION_NORM_TOLERANCE = 0.01


class Format(IntEnum):
    """Output-format commands; each selects the record a sensor sends."""

    POSITION = 0x56
    ANGLES = 0x57
    MATRIX = 0x58
    POSITION_ANGLES = 0x59
    POSITION_MATRIX = 0x5A
    QUATERNION = 0x5C
    POSITION_QUATERNION = 0x5D


#: Record size in bytes of each format (devices.md section 2).
RECORD_BYTES: dict[int, int] = {
    Format.POSITION: 6, Format.ANGLES: 6, Format.MATRIX: 18, Format.POSITION_ANGLES: 12,
    Format.POSITION_MATRIX: 24, Format.QUATERNION: 8, Format.POSITION_QUATERNION: 14,
}


class Param(IntEnum):
    """EXAMINE / CHANGE parameter numbers ([TOON]; [ATC-USB])."""

    BIRD_STATUS = 0x00
    POSITION_SCALING = 0x03
    MEASUREMENT_RATE = 0x07
    ERROR_CODE = 0x0A
    SUDDEN_OUTPUT_CHANGE_LOCK = 0x0E
    MODEL_ID = 0x0F
    BIRD_SERIAL = 0x19
    SENSOR_SERIAL = 0x1A
    TRANSMITTER_SERIAL = 0x1B
    REPORT_RATE = 0x1D
    GROUP_MODE = 0x23
    FBB_AUTO_CONFIG = 0x32


#: Bytes of the answer to EXAMINE of each parameter.
EXAMINE_BYTES: dict[int, int] = {
    Param.BIRD_STATUS: 2, Param.POSITION_SCALING: 2, Param.MEASUREMENT_RATE: 2,
    Param.ERROR_CODE: 1, Param.SUDDEN_OUTPUT_CHANGE_LOCK: 1, Param.MODEL_ID: 10,
    Param.BIRD_SERIAL: 2, Param.SENSOR_SERIAL: 2, Param.TRANSMITTER_SERIAL: 2,
    Param.REPORT_RATE: 1, Param.GROUP_MODE: 1,
}

#: Bytes of the value that follows CHANGE of each parameter.
CHANGE_BYTES: dict[int, int] = {
    Param.POSITION_SCALING: 2, Param.MEASUREMENT_RATE: 2, Param.SUDDEN_OUTPUT_CHANGE_LOCK: 1,
    Param.REPORT_RATE: 1, Param.GROUP_MODE: 1, Param.FBB_AUTO_CONFIG: 1,
}

#: Error codes read by EXAMINE 0x0A ([ATC-USB] ``check_bird_errors``).
ERROR_CODES: dict[int, str] = {
    1: "System RAM failure",
    2: "Non-volatile storage write failure",
    3: "PCB configuration data corrupt",
    4: "Transmitter calibration data corrupt or not connected",
    5: "Sensor calibration data corrupt or not connected",
    6: "Invalid RS232 command",
    7: "Not an FBB master",
    8: "No birds accessible in device list",
    9: "Bird is not initialized",
    10: "FBB serial port receive error (intra bird bus)",
    11: "RS232 serial port receive error",
    12: "FBB serial port receive error",
    13: "No FBB command response",
    14: "Invalid FBB host command",
    15: "FBB run time error",
    16: "Invalid CPU speed",
    17: "No FBB data",
    18: "Illegal baud rate",
    19: "Slave acknowledge error",
    **dict.fromkeys(range(20, 28), "Intel 80186 CPU error"),
    28: "CRT synchronization",
    29: "Transmitter not accessible",
    30: "Extended range transmitter not attached",
    32: "Sensor saturated",
    33: "Slave configuration",
    34: "Watch dog timer",
    35: "Over temperature",
}

#: Codes [ATC-USB] treats as fatal (the unit needs a reset).
FATAL_ERRORS = frozenset({1, 2, 15, 16, *range(20, 28)})


def error_text(code: int) -> str:
    """Human text of a Bird error code (``"no error"`` for 0)."""
    if code == 0:
        return "no error"
    kind = "FATAL" if code in FATAL_ERRORS else "WARNING"
    return f"{kind}({code}): {ERROR_CODES.get(code, 'unknown error code')}"


# -- commands -------------------------------------------------------------------------------


def address(sensor: int) -> bytes:
    """The address prefix of sensor ``index`` (0-based): ``0xF1 + index``."""
    if not 0 <= sensor < MAX_SENSORS:
        raise ValueError(f"sensor index {sensor} is outside 0..{MAX_SENSORS - 1}")
    return bytes([ADDRESS_BASE + sensor])


def _prefixed(body: bytes, sensor: int | None) -> bytes:
    return body if sensor is None else address(sensor) + body


def examine(param: int, sensor: int | None = None) -> bytes:
    """EXAMINE ``param`` (of one sensor when ``sensor`` is given)."""
    return _prefixed(bytes([EXAMINE, param]), sensor)


def change(param: int, value: bytes, sensor: int | None = None) -> bytes:
    """CHANGE ``param`` to ``value`` (raw bytes, ``CHANGE_BYTES[param]`` of them)."""
    want = CHANGE_BYTES.get(param)
    if want is not None and len(value) != want:
        raise ValueError(f"CHANGE 0x{param:02X} takes {want} byte(s), got {len(value)}")
    return _prefixed(bytes([CHANGE, param]) + bytes(value), sensor)


def set_format(fmt: int, sensor: int | None = None) -> bytes:
    """Select the output format of a sensor."""
    return _prefixed(bytes([Format(fmt)]), sensor)


def point(sensor: int | None = None) -> bytes:
    """POINT: one record (per sensor in group mode)."""
    return _prefixed(bytes([POINT]), sensor)


def stream(sensor: int | None = None) -> bytes:
    """STREAM: records every measurement cycle until STREAM STOP."""
    return _prefixed(bytes([STREAM]), sensor)


def stream_stop() -> bytes:
    """STREAM STOP."""
    return bytes([STREAM_STOP])


def encode_rate(rate_hz: float) -> bytes:
    """The measurement-rate value of CHANGE 0x07: uint16 little-endian, Hz x 256."""
    value = round(rate_hz * 256)
    if not 0 < value <= 0xFFFF:
        raise ValueError(f"measurement rate {rate_hz} Hz does not fit the 16-bit Hz x 256 word")
    return struct.pack("<H", value)


def decode_rate(data: bytes) -> float:
    """The measurement rate in Hz from the 2 bytes of EXAMINE 0x07."""
    (value,) = struct.unpack("<H", bytes(data[:2]))
    return float(value) / 256.0


def encode_scaling(scale_in: int) -> bytes:
    """The position-scaling word: 0 for 36 in full scale, 1 for 72 in."""
    if scale_in not in (36, 72):
        raise ValueError(f"position scaling is 36 or 72 inches, not {scale_in}")
    return struct.pack("<H", 1 if scale_in == 72 else 0)


def decode_scaling(data: bytes) -> int:
    """Full scale in inches from EXAMINE 0x03: 72 when the first byte is 1, else 36
    ([ATC-USB])."""
    return 72 if data and data[0] == 1 else 36


# -- data words -----------------------------------------------------------------------------


def decode_word(ls: int, ms: int) -> int:
    """``int16(((MS << 7) | (LS & 0x7F)) << 2)``."""
    v = ((((ms & 0xFF) << 7) | (ls & 0x7F)) << 2) & 0xFFFF
    return v - 0x10000 if v & 0x8000 else v


def encode_word(word: int, *, first: bool = False) -> bytes:
    """Two bytes (LS first) of a 16-bit signed ``word``; its low 2 bits are not sent.

    ``first`` sets the phasing bit (the first word of a record).
    """
    v = word & 0xFFFF
    ls = (v >> 2) & 0x7F
    ms = (v >> 9) & 0x7F
    return bytes([ls | (0x80 if first else 0), ms])


def word_from_value(value: float, full_scale: float) -> int:
    """The word that carries ``value`` on a ``full_scale`` range (clipped, 14-bit steps)."""
    steps = round(value / full_scale * 8192.0)
    return max(-8192, min(8191, steps)) * 4


def record_words(data: bytes | bytearray | memoryview) -> tuple[int, ...]:
    """The words of one record (even length; the phasing bit is ignored)."""
    return tuple(decode_word(data[i], data[i + 1]) for i in range(0, len(data) - 1, 2))


def encode_record(words: Sequence[int], bird_address: int | None = None) -> bytes:
    """A record from its words; ``bird_address`` appends the group-mode address byte."""
    out = bytearray()
    for i, w in enumerate(words):
        out += encode_word(w, first=i == 0)
    if bird_address is not None:
        if not 1 <= bird_address <= MAX_SENSORS:
            raise ValueError(f"bird address {bird_address} is outside 1..{MAX_SENSORS}")
        out.append(bird_address)
    return bytes(out)


# -- records --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Record:
    """One decoded record.

    Attributes
    ----------
    sensor
        Sensor index (0-based).
    cycle
        Measurement cycle, counted by the parser from the first record it saw (records that
        were lost on the link still advance it, so gaps are drops).
    position_mm
        X, Y, Z in the transmitter frame, mm.
    angles_deg
        Azimuth, elevation, roll in degrees (POSITION/ANGLES), else None.
    quaternion
        q0 (scalar), q1, q2, q3 (POSITION/QUATERNION), else None.
    words
        The raw words, for diagnostics.
    """

    sensor: int
    cycle: int
    position_mm: tuple[float, float, float]
    angles_deg: tuple[float, float, float] | None
    quaternion: tuple[float, float, float, float] | None
    words: tuple[int, ...]

    def orientation_xyzw(self, *, inverse: bool = False) -> tuple[float, float, float, float]:
        """The orientation as a unit quaternion (x, y, z, w); ``inverse`` conjugates it."""
        if self.quaternion is not None:
            w, x, y, z = self.quaternion
            n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
            q = (x / n, y / n, z / n, w / n)
        elif self.angles_deg is not None:
            q = angles_to_quaternion_xyzw(*self.angles_deg)
        else:  # pragma: no cover - only position/orientation formats are decoded
            q = (0.0, 0.0, 0.0, 1.0)
        return (-q[0], -q[1], -q[2], q[3]) if inverse else q


def decode_record(data: bytes | bytearray | memoryview, fmt: int, scale_in: int, *,
                  sensor: int = 0, cycle: int = 0) -> Record:
    """Decode the record bytes of ``fmt`` (POSITION/ANGLES or POSITION/QUATERNION).

    Parameters
    ----------
    data
        The record, without a group-mode address byte.
    fmt
        :class:`Format`.
    scale_in
        Position full scale, 36 or 72 inches.
    """
    words = record_words(data)
    k = scale_in * INCH_MM / 32768.0
    pos = (words[0] * k, words[1] * k, words[2] * k)
    if fmt == Format.POSITION_ANGLES:
        angles = (words[3] * 180.0 / 32768.0, words[4] * 180.0 / 32768.0,
                  words[5] * 180.0 / 32768.0)
        return Record(sensor, cycle, pos, angles, None, words)
    if fmt == Format.POSITION_QUATERNION:
        q = (words[3] / 32768.0, words[4] / 32768.0, words[5] / 32768.0, words[6] / 32768.0)
        return Record(sensor, cycle, pos, None, q, words)
    raise ValueError(f"format 0x{fmt:02X} is not decoded (use POSITION/ANGLES or "
                     "POSITION/QUATERNION)")


def plausible(words: Sequence[int], fmt: int) -> bool:
    """Whether a well-framed record can be a measurement.

    Elevation lies within +-90 degrees (word within +-16384); a quaternion is a unit
    quaternion within :data:`QUATERNION_NORM_TOLERANCE`.
    """
    if fmt == Format.POSITION_ANGLES:
        return abs(words[4]) <= 16384
    if fmt == Format.POSITION_QUATERNION:
        n2 = sum((w / 32768.0) ** 2 for w in words[3:7])
        return abs(math.sqrt(n2) - 1.0) <= QUATERNION_NORM_TOLERANCE
    return True


def encode_pose(fmt: int, position_mm: Sequence[float], orientation_xyzw: Sequence[float],
                scale_in: int, bird_address: int | None = None) -> bytes:
    """The record a tracker sends for a sensor at ``position_mm`` with orientation
    ``orientation_xyzw`` (sensor to transmitter), both in the transmitter frame.

    Positions beyond full scale are clipped, as the instrument saturates; quaternions are sent
    with a non-negative scalar part.
    """
    full_mm = scale_in * INCH_MM
    words = [word_from_value(float(v), full_mm) for v in position_mm]
    x, y, z, w = (float(v) for v in orientation_xyzw)
    if fmt == Format.POSITION_ANGLES:
        az, el, roll = quaternion_xyzw_to_angles((x, y, z, w))
        words += [_angle_word(az), word_from_value(el, 180.0), _angle_word(roll)]
    elif fmt == Format.POSITION_QUATERNION:
        if w < 0:
            x, y, z, w = -x, -y, -z, -w
        words += [word_from_value(v, 1.0) for v in (w, x, y, z)]
    else:
        raise ValueError(f"format 0x{fmt:02X} is not encoded")
    return encode_record(words, bird_address)


def _angle_word(deg: float) -> int:
    """An angle in [-180, 180) on the 180-degree scale (180 wraps to -180)."""
    wrapped = (deg + 180.0) % 360.0 - 180.0
    steps = round(wrapped / 180.0 * 8192.0)
    if steps >= 8192:
        steps = -8192
    return steps * 4


def angles_to_quaternion_xyzw(azimuth_deg: float, elevation_deg: float,
                              roll_deg: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of ``Rz(azimuth) @ Ry(elevation) @ Rx(roll)``."""
    a, e, r = (math.radians(v) / 2.0 for v in (azimuth_deg, elevation_deg, roll_deg))
    ca, sa, ce, se, cr, sr = math.cos(a), math.sin(a), math.cos(e), math.sin(e), \
        math.cos(r), math.sin(r)
    w = ca * ce * cr + sa * se * sr
    x = ca * ce * sr - sa * se * cr
    y = ca * se * cr + sa * ce * sr
    z = sa * ce * cr - ca * se * sr
    return (x, y, z, w)


def quaternion_xyzw_to_angles(q: Sequence[float]) -> tuple[float, float, float]:
    """Azimuth, elevation, roll (degrees) of the quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    az = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    el = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return (math.degrees(az), math.degrees(el), math.degrees(roll))


class RecordParser:
    """Incremental record decoder: feed it bytes as they arrive, get whole records back.

    A record starts at a byte with bit 7 set and has ``RECORD_BYTES[fmt]`` bytes (plus the
    address byte in group mode); every later byte has bit 7 clear. A phasing byte before the
    record is complete breaks it: the partial record is discarded, never decoded, and a new
    one starts there. Bytes with bit 7 clear outside a record are skipped. Well-framed records
    that are not plausible (:func:`plausible`, an unknown group address) are dropped too.

    The bytes discarded between two good records advance the cycle counter by the records
    they stood for (:meth:`_estimate`), so a lost record shows as a gap in
    :attr:`Record.cycle`. In group mode the address byte puts each record in its sensor's
    place within the cycle; a record out of turn with nothing lost before it (its address
    byte was damaged into another sensor's) is dropped as implausible.

    Parameters
    ----------
    fmt
        :class:`Format` of every sensor on the stream.
    scale_in
        Position full scale, inches.
    sensors
        Sensor indices on the stream. One sensor: plain records. Several: group mode, each
        record followed by its bird address (``index + 1``), in ascending address order.

    Attributes
    ----------
    garbage_bytes
        Bytes skipped outside any record.
    broken_records
        Records discarded because a phasing byte interrupted them.
    implausible_records
        Well-framed records dropped as implausible.
    """

    def __init__(self, fmt: int, scale_in: int, sensors: Iterable[int] = (0,)) -> None:
        if fmt not in (Format.POSITION_ANGLES, Format.POSITION_QUATERNION):
            raise ValueError(f"format 0x{fmt:02X} is not decoded")
        self.fmt = int(fmt)
        self.scale_in = int(scale_in)
        self.sensors = tuple(sorted(set(sensors)))
        if not self.sensors:
            raise ValueError("a record stream has at least one sensor")
        self.group = len(self.sensors) > 1
        self._order = {s + 1: i for i, s in enumerate(self.sensors)}
        self.record_bytes = RECORD_BYTES[self.fmt]
        self.frame_bytes = self.record_bytes + (1 if self.group else 0)
        self._cand = bytearray()
        self._orphans = 0
        self._slot = 0
        self._lost_bytes = 0  # bytes discarded since the last good record
        self._lost_events = 0  # broken or implausible records among them
        self.garbage_bytes = 0
        self.broken_records = 0
        self.implausible_records = 0

    def reset(self) -> None:
        """Forget a partial record and restart the cycle count (a new STREAM)."""
        self._cand.clear()
        self._orphans = 0
        self._slot = 0
        self._lost_bytes = 0
        self._lost_events = 0

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a record."""
        return len(self._cand)

    def _lost(self, n_bytes: int, *, broken: bool) -> None:
        if broken:
            self.broken_records += 1
            self._lost_events += 1
        else:
            self.garbage_bytes += n_bytes
        self._lost_bytes += n_bytes

    def feed(self, data: bytes | bytearray | memoryview) -> list[Record]:
        """Add ``data`` and return every record completed by it, in order."""
        out: list[Record] = []
        cand = self._cand
        frame = self.frame_bytes
        for b in bytes(data):
            if b & 0x80:
                if cand:
                    self._lost(len(cand), broken=True)
                    cand.clear()
                if self._orphans:
                    self._lost(self._orphans, broken=False)
                    self._orphans = 0
                cand.append(b)
            elif cand:
                cand.append(b)
                if len(cand) == frame:
                    rec = self._complete(cand)
                    cand.clear()
                    if rec is not None:
                        out.append(rec)
            else:
                self._orphans += 1
        return out

    def _estimate(self) -> int:
        """Records that the bytes discarded since the last good record stood for: the stream
        is back to back, so about one per record's worth of bytes, and at least one when a
        record broke (a byte whose bit 7 flipped splits one record in two)."""
        if not self._lost_bytes:
            return 0
        slots = round(self._lost_bytes / self.frame_bytes)
        return max(1, slots) if self._lost_events else slots

    def _implausible(self) -> None:
        self.implausible_records += 1
        self._lost_bytes += self.frame_bytes
        self._lost_events += 1

    def _complete(self, frame: bytearray) -> Record | None:
        body = frame[: self.record_bytes]
        words = record_words(body)
        if not plausible(words, self.fmt):
            self._implausible()
            return None
        base = self._slot
        est = self._estimate()
        n = len(self.sensors)
        pos = self._order.get(frame[-1]) if self.group else 0
        if pos is None or (est == 0 and pos != base % n):
            # an unknown address, or out of turn with nothing lost before it: damaged
            self._implausible()
            return None
        first = base + (pos - base) % n
        # the slot nearest the estimate, and past at least one lost slot when a record broke
        at_least = base + (1 if self._lost_events else 0)
        m_min = max(0, -((first - at_least) // n))
        slot = first + n * max(m_min, round((base + est - first) / n))
        self._slot = slot + 1
        self._lost_bytes = 0
        self._lost_events = 0
        return decode_record(body, self.fmt, self.scale_in, sensor=self.sensors[pos],
                             cycle=slot // n)


# -- the instrument's side: commands as they arrive ------------------------------------------


@dataclass(frozen=True, slots=True)
class Command:
    """One command as the instrument reads it.

    Attributes
    ----------
    op
        The command byte; 0 for a byte that is no command (``args`` holds it).
    sensor
        The addressed sensor index, None when the command had no address prefix.
    args
        Argument bytes (EXAMINE: the parameter; CHANGE: parameter and value).
    """

    op: int
    sensor: int | None = None
    args: bytes = b""

    @property
    def valid(self) -> bool:
        """False for a byte that is no known command (error 6 on the instrument)."""
        return self.op != 0


#: Commands without arguments that the parser recognises.
_SIMPLE = frozenset({STREAM, STREAM_STOP, POINT, RUN, SLEEP, *RECORD_BYTES})


class CommandParser:
    """Splits the host's bytes into :class:`Command` s, as the instrument would.

    A byte that starts no known command, or an EXAMINE / CHANGE of a parameter without a
    known size, yields an invalid command (``op == 0``) and parsing continues with the next
    byte.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes | bytearray) -> list[Command]:
        """Add ``data`` and return the commands completed by it."""
        buf = self._buf
        buf += data
        out: list[Command] = []
        i = 0
        n = len(buf)
        while i < n:
            sensor: int | None = None
            j = i
            if ADDRESS_BASE <= buf[j] < ADDRESS_BASE + MAX_SENSORS:
                sensor = buf[j] - ADDRESS_BASE
                j += 1
                if j >= n:
                    break
            op = buf[j]
            if op in _SIMPLE:
                out.append(Command(op, sensor))
                i = j + 1
                continue
            if op in (EXAMINE, CHANGE):
                if j + 1 >= n:
                    break
                param = buf[j + 1]
                size = 0 if op == EXAMINE else CHANGE_BYTES.get(param, -1)
                if op == EXAMINE and param not in EXAMINE_BYTES:
                    size = -1
                if size < 0:
                    out.append(Command(0, sensor, bytes(buf[j:j + 2])))
                    i = j + 2
                    continue
                if j + 2 + size > n:
                    break
                out.append(Command(op, sensor, bytes(buf[j + 1:j + 2 + size])))
                i = j + 2 + size
                continue
            out.append(Command(0, sensor, bytes([op])))
            i = j + 1
        del buf[:i]
        return out
