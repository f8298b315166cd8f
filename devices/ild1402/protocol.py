"""Wire format of the Micro-Epsilon optoNCDT ILD1402: pure encode/decode, no I/O.

Sources are the tags of ``shared/reference/devices.md`` section 1 ([ILD] the optoNCDT 1402
manual, [ILD-DRV] a public C++ driver).

Commands (ILD1402 protocol, [ILD] p43)
    32-bit big-endian words: ``0x2B2B2B0D`` (``+++\\r``), ``0x494C4431`` (``ILD1``), then
    ``(code << 16) | (n_data + 2)``, then ``n_data`` data words.
Replies
    ``ILD1``, ``((code | 0x8000) << 16) | (n_data + 2)``, the data words, ``0x20200D0A``
    (``"  \\r\\n"``). An error reply has ``code | 0xC000``, length 3 and one word, the error
    code (1 unknown command, 2 bad value, 3 invalid parameter, 4 timeout, 5 failed). The
    error reply is documented for the ILD1700/2200 protocol that the 1402 reuses, not in the
    1402 manual itself: the decoder accepts an error reply with or without its code word.
Protocol check and the ILD1401 protocol ([ILD] p35, p42)
    ``---R`` is answered ``---14CI1`` (ILD1401 protocol) or ``---14CI2`` (ILD1402). From the
    1401 protocol, ``+ + + 0x0D 'I' 'L' 0x11 0x01`` switches to 1402; the sensor answers
    ``'I' 'L' 0x91 0x00`` and resets. The 1401 protocol runs at 38400 Bd.
Measurement values ([ILD] PDF p38-41)
    Binary: two bytes per value, ``H = 1 D13..D7`` then ``L = 0 D6..D0``; bit 7 is the only
    framing there is (no checksum). ASCII: five characters, right-aligned, then CR
    (``" 2099\\r"``). Digital values 0-160 are the start-of-range reserve, 161-16207 the
    measuring range, 16208-16367 the end-of-range reserve, and 16370-16382 (even) error codes.

The :class:`StreamParser` splits what the sensor sends into measurement words, command
replies, protocol answers and boot messages; it resynchronises on the flag bit after any
garbage and never yields a value from a broken word (see its docstring for what can and
cannot be detected without a checksum).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np

from devices.framing import seek_marker

__all__ = [
    "ASCII_BYTES",
    "BAUDRATES",
    "BAUD_1401",
    "BINARY_BYTES",
    "COUNTS",
    "ERROR_VALUES",
    "PROTOCOL_QUERY",
    "SCANRATES_HZ",
    "SET_CIMODE_1402",
    "BadValueError",
    "Banner",
    "Command",
    "CommandFailedError",
    "CommandFrame",
    "CommandParser",
    "ErrorCode",
    "Event",
    "InvalidParameterError",
    "Legacy1401Command",
    "Legacy1401Reply",
    "ProtocolAnswer",
    "ProtocolQuery",
    "Reply",
    "SensorError",
    "SensorTimeoutError",
    "Status",
    "StreamParser",
    "UnknownCommandError",
    "Word",
    "decode_reply",
    "displacement_mm",
    "distance_mm",
    "encode_ascii_values",
    "encode_command",
    "encode_error_reply",
    "encode_reply",
    "encode_text_reply",
    "encode_values",
    "from_mm",
    "from_mm_array",
    "is_valid_value",
    "output_divisor",
    "parse_info",
    "scanrate_index",
    "serial_rate_hz",
    "skipped_cycles",
    "status_of",
    "transmitted",
]

# -- framing constants -----------------------------------------------------------------------

#: ``+++\r``: every 1402-protocol command starts with it.
COMMAND_START = b"+++\r"
#: ``ILD1``: the sensor's identifier, second word of a command, first word of a reply.
SENSOR_ID = b"ILD1"
#: ``"  \r\n"``: last word of every reply.
REPLY_END = b"  \r\n"
#: Protocol check, answered ``---14CI1`` or ``---14CI2``.
PROTOCOL_QUERY = b"---R"
_ANSWER_PREFIX = b"---14CI"
#: Switch from the ILD1401 to the ILD1402 protocol ([ILD] manualshive ild1402-10 p42).
SET_CIMODE_1402 = b"+++\rIL\x11\x01"
#: Success reply to :data:`SET_CIMODE_1402`: ``'I' 'L' 0x91 0x00``.
CIMODE_1402_OK = b"IL\x91\x00"
_LEGACY_ID = b"IL"

_REPLY_FLAG = 0x8000
_ERROR_FLAG = 0xC000
_CODE_MASK = 0x3FFF
#: Longest reply accepted, in words (GET_INFO is about 200); longer lengths are garbage.
MAX_REPLY_WORDS = 1024
#: Most data words a command takes (SET_AV and SET_TEACH_VALUE take two).
MAX_COMMAND_WORDS = 16
_WORD = struct.Struct(">I")

#: Line speeds, in the order of SET_BAUDRATE's parameter 0..4 ([ILD] p44).
BAUDRATES: tuple[int, ...] = (115200, 57600, 38400, 19200, 9600)
#: Measuring rates, in the order of SET_SCANRATE's parameter 0..4 ([ILD] p57).
SCANRATES_HZ: tuple[int, ...] = (1500, 1000, 750, 375, 50)
#: Line speed of the ILD1401 protocol ([ILD] PDF p41).
BAUD_1401 = 38400
#: Factory line speed of the ILD1402 protocol.
DEFAULT_BAUD = 115200

#: Bytes per value on the line, and the ``b`` of the serial rate limit ([ILD] p28-29).
BINARY_BYTES = 2
ASCII_BYTES = 6
#: Bit times per byte in the manual's rate-limit formula (it counts 11, not 8N1's 10).
_RATE_LIMIT_BITS = 11

#: Full scale of the digital value (the counts of one measuring range, plus 2 %).
COUNTS = 16368
#: Largest digital value that is a distance (end of the EMR reserve).
MAX_DISTANCE_VALUE = 16367
MAX_VALUE = 0x3FFF


class Command(IntEnum):
    """Command codes of the ILD1402 protocol ([ILD] p44-57; top two bits are 0)."""

    GET_INFO = 0x2049
    GET_SETTINGS = 0x204A
    SET_KEYLOCK = 0x2060
    DAT_OUT_OFF = 0x2076
    DAT_OUT_ON = 0x2077
    SET_AV = 0x207F
    SET_BAUDRATE = 0x2080
    SET_ANALOG_ERROR_HANDLER = 0x2081
    SET_SCANRATE = 0x2085
    LASER_OFF = 0x2086
    LASER_ON = 0x2087
    ASCII_OUTPUT = 0x2088
    SET_OUTPUT_CHANNEL = 0x2090
    RESET_BOOT = 0x20F0
    SET_DEFAULT = 0x20F1
    SET_CIMODE_1401 = 0x20F2
    SET_OUTPUTMODE = 0x20F4
    SET_OUTPUTTIME_MS = 0x20F5
    SET_SAVE_SETTINGS_MODE = 0x20F7
    SET_EXT_INPUT_MODE = 0x20F8
    SET_TEACH_VALUE = 0x20F9
    RESET_TEACH_VALUE = 0x20FA
    SET_PEAKSEARCHING = 0x20FB
    SET_THRESHOLD = 0x20FC


#: Data words of each command: the length field of the command word minus 2.
N_DATA: dict[int, int] = {
    Command.GET_INFO: 0, Command.GET_SETTINGS: 0, Command.SET_KEYLOCK: 1,
    Command.DAT_OUT_OFF: 0, Command.DAT_OUT_ON: 0, Command.SET_AV: 2,
    Command.SET_BAUDRATE: 1, Command.SET_ANALOG_ERROR_HANDLER: 1, Command.SET_SCANRATE: 1,
    Command.LASER_OFF: 0, Command.LASER_ON: 0, Command.ASCII_OUTPUT: 1,
    Command.SET_OUTPUT_CHANNEL: 1, Command.RESET_BOOT: 0, Command.SET_DEFAULT: 0,
    Command.SET_CIMODE_1401: 0, Command.SET_OUTPUTMODE: 1, Command.SET_OUTPUTTIME_MS: 1,
    Command.SET_SAVE_SETTINGS_MODE: 1, Command.SET_EXT_INPUT_MODE: 1,
    Command.SET_TEACH_VALUE: 2, Command.RESET_TEACH_VALUE: 0, Command.SET_PEAKSEARCHING: 1,
    Command.SET_THRESHOLD: 1,
}

#: SET_OUTPUT_CHANNEL parameter: the sensor sends no serial data until it is RS422.
OUTPUT_ANALOG, OUTPUT_RS422 = 0, 1
#: ASCII_OUTPUT parameter.
FORMAT_BINARY, FORMAT_ASCII = 0, 1


class ErrorCode(IntEnum):
    """Code word of an error reply (ILD1700/2200 protocol, reused by the 1402)."""

    UNKNOWN_COMMAND = 1
    BAD_VALUE = 2
    INVALID_PARAMETER = 3
    TIMEOUT = 4
    FAILED = 5


class Status(StrEnum):
    """What one measurement is: a distance (``ok``) or one of the sensor's error codes."""

    OK = "ok"
    NO_OBJECT = "no_object"
    TOO_CLOSE = "too_close"
    TOO_FAR = "too_far"
    NOT_EVALUABLE = "not_evaluable"
    MOVING_TOWARDS = "moving_towards"
    MOVING_AWAY = "moving_away"
    #: A value in the error range the ILD1402's table does not define (16368, 16378...):
    #: kept with its raw value, never dropped (the ILD1700 lists 16378 as "external laser
    #: off"; what the 1402 means by it is not documented).
    UNKNOWN_CODE = "unknown_code"


#: Error codes of the ILD1402 ([ILD] PDF p39; the ILD1700's table differs).
ERROR_VALUES: dict[int, Status] = {
    16370: Status.NO_OBJECT,
    16372: Status.TOO_CLOSE,
    16374: Status.TOO_FAR,
    16376: Status.NOT_EVALUABLE,
    16380: Status.MOVING_TOWARDS,
    16382: Status.MOVING_AWAY,
}
#: The digital value the sensor sends for each error status.
STATUS_VALUES: dict[Status, int] = {s: v for v, s in ERROR_VALUES.items()}


# -- errors ----------------------------------------------------------------------------------


class SensorError(Exception):
    """The sensor answered a command with an error reply.

    Attributes
    ----------
    command
        The refused command's code.
    code
        The error code word (:class:`ErrorCode`), or None when the reply carried none.
    """

    meaning = "the sensor refused the command"

    def __init__(self, command: int, code: int | None) -> None:
        self.command = command
        self.code = code
        name = _command_name(command)
        detail = f"error code {code}" if code is not None else "no error code"
        super().__init__(f"{name}: {self.meaning} ({detail})")


class UnknownCommandError(SensorError):
    """Error code 1: the sensor does not know the command."""

    meaning = "unknown command"


class BadValueError(SensorError):
    """Error code 2: a parameter value is out of range."""

    meaning = "bad parameter value"


class InvalidParameterError(SensorError):
    """Error code 3: wrong number or kind of parameters."""

    meaning = "invalid parameter"


class SensorTimeoutError(SensorError):
    """Error code 4: the command was not completed in time (the sensor's own timeout)."""

    meaning = "timeout inside the sensor"


class CommandFailedError(SensorError):
    """Error code 5, or any other code: the command failed."""

    meaning = "command failed"


_ERRORS: dict[int, type[SensorError]] = {
    ErrorCode.UNKNOWN_COMMAND: UnknownCommandError,
    ErrorCode.BAD_VALUE: BadValueError,
    ErrorCode.INVALID_PARAMETER: InvalidParameterError,
    ErrorCode.TIMEOUT: SensorTimeoutError,
    ErrorCode.FAILED: CommandFailedError,
}


def _command_name(code: int) -> str:
    try:
        return Command(code).name
    except ValueError:
        return f"command 0x{code:04X}"


# -- commands --------------------------------------------------------------------------------


def encode_command(command: int, *data: int) -> bytes:
    """Encode one ILD1402-protocol command.

    Parameters
    ----------
    command
        A :class:`Command` code (14 bits).
    data
        The command's data words (unsigned 32-bit).

    Examples
    --------
    >>> encode_command(Command.DAT_OUT_ON).hex().upper()
    '2B2B2B0D494C443120770002'
    """
    if not 0 <= command <= _CODE_MASK:
        raise ValueError(f"command code 0x{command:X} has more than 14 bits")
    if len(data) > MAX_COMMAND_WORDS:
        raise ValueError(f"{len(data)} data words; at most {MAX_COMMAND_WORDS}")
    words = [(command << 16) | (len(data) + 2), *(d & 0xFFFFFFFF for d in data)]
    return COMMAND_START + SENSOR_ID + b"".join(_WORD.pack(w) for w in words)


def scanrate_index(rate_hz: float) -> int:
    """SET_SCANRATE's parameter for ``rate_hz`` (one of :data:`SCANRATES_HZ`)."""
    for i, r in enumerate(SCANRATES_HZ):
        if float(rate_hz) == r:
            return i
    raise ValueError(f"measuring rate {rate_hz} Hz: the ILD1402 measures at "
                     + ", ".join(str(r) for r in SCANRATES_HZ) + " Hz")


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """A 1402-protocol command as the sensor receives it."""

    command: int
    data: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class ProtocolQuery:
    """``---R``: which protocol is the sensor speaking?"""


@dataclass(frozen=True, slots=True)
class Legacy1401Command:
    """A 1401-protocol command: ``+++\\r 'I' 'L' code quantity [data bytes]``."""

    code: int
    data: bytes


class CommandParser:
    """Incremental decoder of what a host sends (the emulator's side).

    Bytes that are not part of a command are skipped (``garbage_bytes``); a command whose
    length field is impossible is dropped (``malformed``). What a real sensor does with
    malformed input is not documented; this parser ignores it.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.malformed = 0

    def feed(self, data: bytes) -> list[CommandFrame | ProtocolQuery | Legacy1401Command]:
        """Add ``data``; return every command completed by it, in order."""
        buf = self._buf
        buf += data
        out: list[CommandFrame | ProtocolQuery | Legacy1401Command] = []
        pos = 0
        while True:
            start, skipped = seek_marker(buf, pos, COMMAND_START, PROTOCOL_QUERY)
            self.garbage_bytes += skipped
            pos += skipped
            if start is None:
                break
            if buf.startswith(PROTOCOL_QUERY, start):
                out.append(ProtocolQuery())
                pos += len(PROTOCOL_QUERY)
                continue
            frame, used = self._command_at(buf, pos)
            if used == 0:  # incomplete: wait for more bytes
                break
            if frame is not None:
                out.append(frame)
            pos += used
        if pos:
            del buf[:pos]
        return out

    def _command_at(self, buf: bytearray, pos: int) \
            -> tuple[CommandFrame | Legacy1401Command | None, int]:
        """(frame, bytes used) at a ``+++\\r``; (None, n) skips n bytes; (None, 0) waits."""
        n = len(buf) - pos
        body = pos + len(COMMAND_START)
        if n < 6:
            return None, 0
        if buf[body:body + 2] != _LEGACY_ID:
            self.malformed += 1
            return None, len(COMMAND_START)
        if n < 8:
            return None, 0
        if buf[body + 2] != SENSOR_ID[2]:  # 'I' 'L' code quantity: the 1401 protocol
            code, qty = buf[body + 2], buf[body + 3]
            # SET_CIMODE_1402 is documented as 0x11 0x01 with no data byte following
            n_data = 0 if code == 0x11 else qty
            if n < 8 + n_data:
                return None, 0
            return Legacy1401Command(code, bytes(buf[body + 4:body + 4 + n_data])), 8 + n_data
        if buf[body:body + 4] != SENSOR_ID:
            self.malformed += 1
            return None, len(COMMAND_START)
        if n < 12:
            return None, 0
        (word,) = _WORD.unpack_from(buf, body + 4)
        code, length = word >> 16, word & 0xFFFF
        n_data = length - 2
        if code & ~_CODE_MASK or not 0 <= n_data <= MAX_COMMAND_WORDS:
            self.malformed += 1
            return None, len(COMMAND_START)
        if n < 12 + 4 * n_data:
            return None, 0
        data = struct.unpack_from(f">{n_data}I", buf, body + 8)
        return CommandFrame(code, tuple(data)), 12 + 4 * n_data


# -- replies ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Reply:
    """A reply of the ILD1402 protocol.

    Attributes
    ----------
    command
        Code of the command answered (flags removed).
    words
        The data words.
    error
        True for an error reply (``code | 0xC000``).
    """

    command: int
    words: tuple[int, ...] = ()
    error: bool = False

    @property
    def error_code(self) -> int | None:
        """The error code word of an error reply (None when absent or not an error)."""
        return self.words[0] if self.error and self.words else None

    @property
    def text(self) -> str:
        """The data words as ASCII text (GET_INFO), padding removed."""
        raw = b"".join(_WORD.pack(w) for w in self.words)
        return raw.rstrip(b"\x00 ").decode("ascii", "replace")

    def raise_for_error(self) -> Reply:
        """Return self, or raise the :class:`SensorError` subclass of the error code."""
        if self.error:
            cls = _ERRORS.get(self.error_code or 0, CommandFailedError)
            raise cls(self.command, self.error_code)
        return self


def encode_reply(command: int, words: Iterable[int] = ()) -> bytes:
    """Encode a success reply: ``ILD1``, the reply word, the data words, ``"  \\r\\n"``."""
    data = [w & 0xFFFFFFFF for w in words]
    head = (((command & _CODE_MASK) | _REPLY_FLAG) << 16) | (len(data) + 2)
    return SENSOR_ID + b"".join(_WORD.pack(w) for w in (head, *data)) + REPLY_END


def encode_text_reply(command: int, text: str) -> bytes:
    """A success reply whose data words carry ASCII ``text`` (GET_INFO), NUL padded."""
    raw = text.encode("ascii", "replace")
    raw += b"\x00" * (-len(raw) % 4)
    return encode_reply(command, struct.unpack(f">{len(raw) // 4}I", raw))


def encode_error_reply(command: int, code: int) -> bytes:
    """An error reply: ``code | 0xC000``, length 3 and the error code word."""
    head = (((command & _CODE_MASK) | _ERROR_FLAG) << 16) | 3
    return SENSOR_ID + _WORD.pack(head) + _WORD.pack(code) + REPLY_END


def decode_reply(data: bytes) -> Reply:
    """Decode one whole reply frame.

    Raises
    ------
    ValueError
        When ``data`` is not exactly one well-formed reply.
    """
    frame, used = _reply_at(bytearray(data), 0)
    if not isinstance(frame, Reply) or used != len(data):
        raise ValueError(f"not one ILD1402 reply: {bytes(data[:32]).hex()}")
    return frame


def _reply_at(buf: bytearray, pos: int) -> tuple[Reply | None, int]:
    """At an ``ILD1``: (reply, used); (None, -1) when it is no reply; (None, 0) to wait."""
    n = len(buf) - pos
    if n < 8:
        return None, 0
    (head,) = _WORD.unpack_from(buf, pos + 4)
    flags, length = (head >> 16) & _ERROR_FLAG, head & 0xFFFF
    if flags not in (_REPLY_FLAG, _ERROR_FLAG) or not 2 <= length <= MAX_REPLY_WORDS:
        return None, -1
    total = 8 + 4 * (length - 2) + 4
    if n < total:
        return None, 0
    if buf[pos + total - 4:pos + total] != REPLY_END:
        return None, -1
    words = struct.unpack_from(f">{length - 2}I", buf, pos + 8)
    return Reply((head >> 16) & _CODE_MASK, tuple(words), flags == _ERROR_FLAG), total


def parse_info(text: str) -> dict[str, str]:
    """Split GET_INFO's text (``"Scanrate: 1500Hz"`` lines) into a mapping."""
    out: dict[str, str] = {}
    for line in text.replace("\r", "\n").split("\n"):
        key, sep, value = line.partition(":")
        if sep and key.strip():
            out[key.strip()] = value.strip()
    return out


# -- measurement values ----------------------------------------------------------------------


def is_valid_value(raw: int) -> bool:
    """Whether ``raw`` is a value the sensor sends: a distance or a defined error code."""
    return 0 <= raw <= MAX_DISTANCE_VALUE or raw in ERROR_VALUES


def status_of(raw: int) -> Status:
    """The status of a digital value: ``ok``, a defined error code, or ``unknown_code``.

    Raises
    ------
    ValueError
        For a value outside the 14-bit range (0..16383).
    """
    if 0 <= raw <= MAX_DISTANCE_VALUE:
        return Status.OK
    if not 0 <= raw <= MAX_VALUE:
        raise ValueError(f"digital value {raw} is outside 0..{MAX_VALUE}")
    return ERROR_VALUES.get(raw, Status.UNKNOWN_CODE)


def displacement_mm(raw: int | np.ndarray, measuring_range_mm: float) -> float | np.ndarray:
    """Displacement from the start of the measuring range, mm: ``(DV*1.02/16368 - 0.01)*MR``.

    One count is ``1.02 * MR / 16368`` (6.23 um for the -100 model).
    """
    return (raw * 1.02 / COUNTS - 0.01) * measuring_range_mm


def distance_mm(raw: int, measuring_range_mm: float = 100.0, smr_mm: float = 50.0) \
        -> float | None:
    """Distance from the sensor face, mm (SMR + displacement); None for an error code.

    Parameters
    ----------
    raw
        Digital value, 0..16383.
    measuring_range_mm
        MR of the model (100 for the ILD1402-100).
    smr_mm
        Start of the measuring range, distance from the sensor face (50 for the -100).
    """
    if 0 <= raw <= MAX_DISTANCE_VALUE:
        return smr_mm + float(displacement_mm(raw, measuring_range_mm))
    return None


def from_mm(distance: float, measuring_range_mm: float = 100.0, smr_mm: float = 50.0) -> int:
    """The digital value the sensor sends for a target ``distance`` mm from its face.

    ``inf`` or NaN (nothing hit) is ``no object``; closer than the start-of-range reserve is
    ``too close``, farther than the end-of-range reserve ``too far``.
    """
    return int(from_mm_array(np.array([distance]), measuring_range_mm, smr_mm)[0])


def from_mm_array(distance: np.ndarray, measuring_range_mm: float = 100.0,
                  smr_mm: float = 50.0) -> np.ndarray:
    """Vectorised :func:`from_mm` (int64 digital values)."""
    d = np.asarray(distance, dtype=float)
    finite = np.isfinite(d)
    x = np.where(finite, d - smr_mm, 0.0)
    dv = np.rint((x / measuring_range_mm + 0.01) * COUNTS / 1.02).astype(np.int64)
    out = np.where(dv < 0, STATUS_VALUES[Status.TOO_CLOSE],
                   np.where(dv > MAX_DISTANCE_VALUE, STATUS_VALUES[Status.TOO_FAR], dv))
    return np.where(finite, out, STATUS_VALUES[Status.NO_OBJECT]).astype(np.int64)


def encode_values(raw: Iterable[int] | np.ndarray) -> bytes:
    """Binary output: two bytes per value, ``1 D13..D7`` then ``0 D6..D0``."""
    v = np.asarray(list(raw) if not isinstance(raw, np.ndarray) else raw, dtype=np.int64)
    if v.size and (v.min() < 0 or v.max() > MAX_VALUE):
        raise ValueError("digital values are 14 bits (0..16383)")
    out = np.empty(2 * v.size, dtype=np.uint8)
    out[0::2] = 0x80 | (v >> 7)
    out[1::2] = v & 0x7F
    return out.tobytes()


def encode_ascii_values(raw: Iterable[int] | np.ndarray) -> bytes:
    """ASCII output: five characters, right-aligned, then CR (``" 2099\\r"``)."""
    return b"".join(b"%5d\r" % int(v) for v in raw)


# -- the serial rate limit -------------------------------------------------------------------


def output_divisor(rate_hz: float, baudrate: int, output_format: str = "binary") -> int:
    """Every how many measurements one is sent: ``n = int(b*11*rate/baud) + 1``.

    ``b`` is 2 bytes for binary, 6 for ASCII output ([ILD] manualshive p28-29). The values in
    between are measured (and averaged) but not sent.
    """
    b = ASCII_BYTES if output_format == "ascii" else BINARY_BYTES
    return int(b * _RATE_LIMIT_BITS * rate_hz // baudrate) + 1


def serial_rate_hz(rate_hz: float, baudrate: int, output_format: str = "binary") -> float:
    """Rate at which values arrive over the line, Hz: measuring rate / n."""
    return rate_hz / output_divisor(rate_hz, baudrate, output_format)


def transmitted(cycle: int, divisor: int) -> bool:
    """Whether measuring cycle ``cycle`` (0 = first after DAT_OUT_ON) is sent."""
    return cycle % divisor == 0


def skipped_cycles(rate_hz: float, baudrate: int, output_format: str,
                   cycles: Iterable[int]) -> list[int]:
    """The measuring cycles among ``cycles`` that the sensor measures but does not send."""
    n = output_divisor(rate_hz, baudrate, output_format)
    return [c for c in cycles if not transmitted(c, n)]


# -- what the sensor sends -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Word:
    """One measurement value.

    Attributes
    ----------
    raw
        Digital value (a distance 0..16367 or an error code).
    lost_before
        Values lost to broken words since the previous value (a sequence gap).
    """

    raw: int
    lost_before: int = 0


@dataclass(frozen=True, slots=True)
class ProtocolAnswer:
    """Answer to ``---R``: ``mode`` 1401 or 1402 (None for an unknown digit)."""

    mode: int | None
    raw: bytes


@dataclass(frozen=True, slots=True)
class Banner:
    """The boot message (``CI140x`` CR LF, [ILD] p57); its exact text is not documented."""

    text: str


@dataclass(frozen=True, slots=True)
class Legacy1401Reply:
    """A 1401-protocol reply: ``'I' 'L' code quantity [data]`` (code has bit 7 set)."""

    code: int
    data: bytes

    @property
    def error(self) -> bool:
        """Bit 6 marks a faulty command (``0xD1`` answers a refused ``0x11``)."""
        return bool(self.code & 0x40)


Event = Word | Reply | ProtocolAnswer | Banner | Legacy1401Reply

_ASCII_FIELD = frozenset(b" 0123456789")
_DIGITS = frozenset(b"0123456789")
#: Longest boot message line accepted, bytes.
_MAX_BANNER = 32


class StreamParser:
    """Incremental decoder of everything the sensor sends.

    Feed it bytes as they arrive; it returns :class:`Word` values, command replies
    (:class:`Reply`, :class:`Legacy1401Reply`), :class:`ProtocolAnswer` and :class:`Banner`
    events in order, whatever the split of the bytes.

    Text frames are recognised only where a measurement word cannot start: they begin with
    at least two bytes whose bit 7 is clear (``ILD1``, ``---14CI``, ``CI140``, ``IL``), which
    never happens between valid binary words, whose bytes alternate H (bit 7 set) and L. A
    frame never swallows a measurement word: a reply must end with its end word, and a
    protocol answer or boot message ends at the first byte with bit 7 set. A false ``ILD1``
    (from garbage) with a plausible length makes the parser wait for up to 4 KiB before it
    gives up on it and returns the values behind it.

    Binary values: an H byte followed by an L byte is a value; an H byte followed by another
    H byte, or an L byte on its own, is a broken word and is skipped. A run of ``k`` such
    orphan bytes is counted as ``ceil(k/2)`` lost values (one dropped byte, or one byte
    whose flag bit flipped, costs one value), reported as ``lost_before`` of the next value;
    in ASCII, ``ceil(k/6)``.
    A word that decodes to an undefined error code (16368, 16378...) is a value like any
    other (its status is ``unknown_code``): a sensor sending one continuously stays alive.

    What cannot be detected: the format has no checksum, so a flipped *data* bit (D0..D13)
    yields a value that differs from the one sent by that bit, and two adjacent bytes lost
    together (an L and the next H) join two halves of different words. Neither breaks the
    framing of the values that follow.

    Parameters
    ----------
    output_format
        ``binary`` or ``ascii`` (five characters and CR per value).
    banner
        Start of the boot message; the exact text is not documented, so it is a setting
        of the driver (``CI140``).
    legacy
        Also recognise replies of the ILD1401 protocol (only while switching from it: their
        two-byte start ``IL`` is weaker than the 1402 frames').
    """

    def __init__(self, output_format: str = "binary", banner: bytes = b"CI140", *,
                 legacy: bool = False) -> None:
        if output_format not in {"binary", "ascii"}:
            raise ValueError(f"output format {output_format!r}: binary or ascii")
        self.output_format = output_format
        self.banner = banner
        #: Recognise 1401-protocol replies (``'I' 'L' code quantity``), while switching.
        self.legacy = legacy
        self._buf = bytearray()
        self._orphans = 0
        #: Bytes skipped outside any value or frame.
        self.garbage_bytes = 0
        #: Values counted lost to broken words.
        self.lost_values = 0

    def reset(self, output_format: str | None = None) -> None:
        """Forget buffered bytes (and switch the value format)."""
        if output_format is not None:
            self.output_format = output_format
        self._buf.clear()
        self._orphans = 0

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a value or frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Event]:
        """Add ``data``; return every event completed by it, in order."""
        buf = self._buf
        buf += data
        n = len(buf)
        out: list[Event] = []
        pos = 0
        binary = self.output_format == "binary"
        while pos < n:
            b = buf[pos]
            if binary and b & 0x80:
                used = self._binary_word_at(buf, pos, n, out)
                if used == 0:
                    break
                pos += used
                continue
            if not binary and b in _ASCII_FIELD:
                if pos + 6 > n:
                    if self._may_be_field(buf, pos, n):
                        break
                else:
                    value = _ascii_value(buf, pos)
                    if value is not None:
                        out.append(Word(value, self._take_lost()))
                        pos += 6
                        continue
            event, used = self._frame_at(buf, pos, n)
            if used == 0:
                break
            if event is not None:
                out.append(event)
                pos += used
                continue
            self._orphan(1)
            pos += 1
        if pos:
            del buf[:pos]
        return out

    def _binary_word_at(self, buf: bytearray, pos: int, n: int, out: list[Event]) -> int:
        """Bytes used by the binary word whose H byte is at ``pos`` (0: wait for its L byte);
        a valid word is appended to ``out``, a broken one counted as orphan bytes."""
        if pos + 1 >= n:
            return 0
        b2 = buf[pos + 1]
        if b2 & 0x80:  # H then H: the first lost its L
            self._orphan(1)
            return 1
        # any framed value, even an undefined code (its status is unknown_code)
        out.append(Word(((buf[pos] & 0x7F) << 7) | b2, self._take_lost()))
        return 2

    def _orphan(self, k: int) -> None:
        self._orphans += k
        self.garbage_bytes += k

    def _take_lost(self) -> int:
        per_value = BINARY_BYTES if self.output_format == "binary" else ASCII_BYTES
        lost = -(-self._orphans // per_value)
        self._orphans = 0
        self.lost_values += lost
        return lost

    def _may_be_field(self, buf: bytearray, pos: int, n: int) -> bool:
        """An incomplete tail that may still become an ASCII value."""
        return all(c in _ASCII_FIELD for c in buf[pos:n]) or self._frame_at(buf, pos, n)[1] == 0

    def _frame_at(self, buf: bytearray, pos: int, n: int) -> tuple[Event | None, int]:
        """A text frame at ``pos``: (event, used), (None, -1) for none, (None, 0) to wait."""
        b = buf[pos]
        if b == SENSOR_ID[0]:  # 'I': ILD1 reply, or 'I' 'L' code quantity (1401 protocol)
            return self._reply_frame_at(buf, pos, n)
        if b == _ANSWER_PREFIX[0]:  # '-'
            return _answer_at(buf, pos, n)
        if self.banner and b == self.banner[0]:
            return self._banner_at(buf, pos, n)
        return None, -1

    def _reply_frame_at(self, buf: bytearray, pos: int, n: int) -> tuple[Event | None, int]:
        """An ``ILD1`` reply, or a 1401-protocol reply when ``legacy`` (see :meth:`_frame_at`)."""
        left = n - pos
        if left < 3:
            return (None, 0) if buf[pos:n] == SENSOR_ID[:left] else (None, -1)
        if buf[pos + 1] != SENSOR_ID[1]:
            return None, -1
        if buf[pos + 2] == SENSOR_ID[2]:
            if left < 4:
                return None, 0
            if buf[pos + 3] != SENSOR_ID[3]:
                return None, -1
            return _reply_at(buf, pos)
        code = buf[pos + 2]
        if not self.legacy or not code & 0x80:
            return None, -1
        if left < 4:
            return None, 0
        total = 4 + buf[pos + 3]
        if left < total:
            return None, 0
        return Legacy1401Reply(code, bytes(buf[pos + 4:pos + total])), total

    def _banner_at(self, buf: bytearray, pos: int, n: int) -> tuple[Event | None, int]:
        """The sensor's boot message (see :meth:`_frame_at`)."""
        m = len(self.banner)
        left = n - pos
        if left < m:
            return (None, 0) if buf[pos:n] == self.banner[:left] else (None, -1)
        if buf[pos:pos + m] != self.banner:
            return None, -1
        # the message is 7-bit text up to CR LF; a byte with bit 7 set ends it early
        i = pos + m
        limit = min(n, pos + _MAX_BANNER)
        while i < limit and not buf[i] & 0x80:
            if buf[i] == 0x0A and buf[i - 1] == 0x0D:
                return Banner(bytes(buf[pos:i - 1]).decode("ascii", "replace")), i + 1 - pos
            i += 1
        if i == n and i < pos + _MAX_BANNER:
            return None, 0
        return Banner(bytes(buf[pos:i]).decode("ascii", "replace").rstrip("\r")), i - pos


def _answer_at(buf: bytearray, pos: int, n: int) -> tuple[Event | None, int]:
    """The answer to a protocol query (``---R``) at ``pos`` (see ``StreamParser._frame_at``)."""
    m = len(_ANSWER_PREFIX)
    left = n - pos
    if left <= m:
        return (None, 0) if buf[pos:n] == _ANSWER_PREFIX[:left] else (None, -1)
    if buf[pos:pos + m] != _ANSWER_PREFIX:
        return None, -1
    digit = buf[pos + m]
    if digit & 0x80:  # a measurement word follows: no answer
        return None, -1
    mode = {ord("1"): 1401, ord("2"): 1402}.get(digit)
    return ProtocolAnswer(mode, bytes(buf[pos:pos + m + 1])), m + 1


def _ascii_value(buf: bytearray, pos: int) -> int | None:
    """The value of a six-byte ASCII field ``"  123\\r"`` at ``pos``, or None."""
    if buf[pos + 5] != 0x0D:
        return None
    field = buf[pos:pos + 5]
    digits = field.lstrip(b" ")
    if not digits or any(c not in _DIGITS for c in digits):
        return None
    raw = int(digits)
    return raw if raw <= MAX_VALUE else None
