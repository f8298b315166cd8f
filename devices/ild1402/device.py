"""Driver of the Micro-Epsilon optoNCDT ILD1402 laser displacement sensor (RS422, 8N1).

The sensor hangs on an RS422/USB converter, so the driver talks to a serial port (or, through
``sim://ild1402``, to :mod:`devices.ild1402.emulator` on a real pseudo-terminal).

Opening the sensor:

1. set the line to ``baudrate`` and send the protocol check ``---R``. Without an answer, try
   the other line speeds to say which one the sensor uses; a sensor answering ``---14CI1``
   (the ILD1401 protocol, at 38400 Bd) is switched to the 1402 protocol
   (``switch_from_1401``) and waited for while it resets;
2. DAT_OUT_OFF (the sensor may be streaming), GET_INFO;
3. SET_SCANRATE when the sensor measures at another rate (it then reboots; the driver waits
   for its boot message and checks the protocol again). This comes before the other settings
   in case a reboot forgets them;
4. SET_OUTPUT_CHANNEL RS422 (nothing is sent on the serial line before), ASCII_OUTPUT,
   SET_AV, LASER_ON/OFF, and GET_INFO again to record what was applied.

``start`` sends DAT_OUT_ON, ``stop`` DAT_OUT_OFF. Every answer is awaited at most
``reply_timeout_s``; a wrong line speed, the wrong protocol or a silent port gives an error
naming the setting to change within a few seconds.

Timestamps: the ILD1402 has no clock. The device time of value ``seq`` is
``seq * n / rate_hz`` (``n``: the sensor sends every n-th measurement when the line is too slow
for the rate, 1 at 115200 Bd), counted from DAT_OUT_ON, with ``device_time_derived`` set;
values lost on the line (broken words) leave gaps in ``seq``. The host time is when the read
returned, so USB-serial bursts show as groups of equal host times.

Facts the manuals do not confirm for the 1402 are settings, not constants:
``averaging_mode_words`` (SET_AV's first data word, taken from the ILD1302 which shares the
command) and ``boot_banner`` (the start of the boot message, documented only as "CI140x").
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from devices import timebase
from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceIOError,
    DeviceProtocolError,
    DeviceTimeoutError,
    SettingsError,
    TransportURLError,
)
from devices.ild1402 import protocol as p
from devices.schemas import json_schema
from devices.transport import parse_url

log = logging.getLogger(__name__)

__all__ = ["DISTANCE_SCHEMA", "ILD1402", "ILD1402Settings"]

DISTANCE_SCHEMA = json_schema(
    "touchrig.ild1402.Distance",
    {
        "distance_mm": {"type": ["number", "null"],
                        "description": "distance from the sensor face along the beam, mm; "
                                       "null when status is not ok"},
        "status": {"type": "string", "enum": [s.value for s in p.Status],
                   "description": "ok, or the sensor's error code for this measurement"},
        "raw": {"type": "integer", "minimum": 0, "maximum": p.MAX_VALUE,
                "description": "the sensor's 14-bit digital value"},
    },
    title="Micro-Epsilon optoNCDT ILD1402 distance",
)

_STATUS_NAME: dict[int, str] = {v: s.value for v, s in p.ERROR_VALUES.items()}
#: Time to wait for the first answer of a sensor that just reset, s.
_FIRST_QUERY_DELAY_S = 0.1
_QUERY_REPEAT_S = 0.2


class ILD1402Settings(DeviceSettings):
    """Settings of ``ild1402``."""

    #: Measuring rate, Hz: 1500, 1000, 750, 375 or 50.
    rate_hz: int = 1500
    #: Measuring range of the model, mm (the ILD1402-100: 100).
    measuring_range_mm: float = Field(100.0, gt=0, le=1000)
    #: Start of the measuring range, mm from the sensor face (the ILD1402-100: 50).
    smr_mm: float = Field(50.0, ge=0, le=1000)
    #: Number of measurements averaged (moving: 1..128; median: 3, 5, 7 or 9).
    averaging: int = Field(1, ge=1, le=128)
    #: ``moving`` average or ``median``.
    averaging_mode: Literal["moving", "median"] = "moving"
    #: SET_AV's first data word for (moving, median). Unconfirmed for the ILD1402: taken from
    #: the ILD1302, which has the same SET_AV command (0x207F0004) with (0, 1).
    averaging_mode_words: tuple[int, int] = (0, 1)
    #: ``binary`` (2 bytes a value) or ``ascii`` (6 bytes) output.
    output_format: Literal["binary", "ascii"] = "binary"
    #: Line speed, Bd (the sensor's factory setting in the 1402 protocol is 115200).
    baudrate: int = 115200
    #: Laser on (off: every measurement is ``no_object``).
    laser: bool = True
    #: Switch a sensor found in the ILD1401 protocol to the 1402 protocol.
    switch_from_1401: bool = True
    #: How long the sensor may take to answer a command, s.
    reply_timeout_s: float = Field(1.0, gt=0, le=30)
    #: How long each other line speed is tried when the sensor does not answer, s.
    probe_timeout_s: float = Field(0.3, gt=0, le=10)
    #: How long a reboot (after SET_SCANRATE or a protocol switch) may take, s.
    boot_timeout_s: float = Field(3.0, gt=0, le=30)
    #: Silence while started after which the sensor counts as gone, s (0: never).
    data_timeout_s: float = Field(2.0, ge=0, le=600)
    #: Start of the boot message. Unconfirmed: the manual says only "CI140x" CR LF.
    boot_banner: str = Field("CI140", min_length=1, max_length=16)

    @field_validator("rate_hz")
    @classmethod
    def _rate(cls, v: int) -> int:
        if v not in p.SCANRATES_HZ:
            raise ValueError("the ILD1402 measures at "
                             + ", ".join(str(r) for r in p.SCANRATES_HZ) + " Hz")
        return v

    @field_validator("baudrate")
    @classmethod
    def _baud(cls, v: int) -> int:
        if v not in p.BAUDRATES:
            raise ValueError("the ILD1402 talks at "
                             + ", ".join(str(b) for b in p.BAUDRATES) + " Bd")
        return v

    @model_validator(mode="after")
    def _median(self) -> ILD1402Settings:
        if self.averaging_mode == "median" and self.averaging not in (3, 5, 7, 9):
            raise ValueError(f"a median over {self.averaging} values: the ILD1402's median "
                             "takes 3, 5, 7 or 9 (settings.averaging)")
        return self


class ILD1402(Device):
    """A Micro-Epsilon optoNCDT ILD1402 over its RS422 protocol (see the module docstring).

    Stream ``distance`` (topic ``/<name>/distance``): one JSON message per measurement with
    ``distance_mm`` (from the sensor face; null unless ``status`` is ``ok``), ``status`` and
    ``raw`` (the digital value), at the measuring rate (or the line's limit, see
    :func:`devices.ild1402.protocol.output_divisor`).
    """

    plugin: ClassVar[str] = "ild1402"
    Settings: ClassVar[type[DeviceSettings]] = ILD1402Settings
    emulator: ClassVar[str | None] = "devices.ild1402.emulator:ILD1402Emulator"
    default_url: ClassVar[str | None] = None
    settings: ILD1402Settings

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        self._banner = s.boot_banner.encode("ascii", "replace")
        self._parser = p.StreamParser("binary", self._banner)
        self._divisor = p.output_divisor(s.rate_hz, s.baudrate, s.output_format)
        self._backlog: list[p.Event] = []
        self._backlog_host_ns = 0
        self._seq = 0
        self._first = True
        self._last_data_s = 0.0
        self._fixed_line = False
        #: GET_INFO of the sensor as configured (``{"Scanrate": "1500Hz", ...}``).
        self.info: dict[str, str] = {}
        #: Whether the sensor had to be switched from the ILD1401 protocol.
        self.switched_from_1401 = False
        self._check_url_baudrate()

    # -- description ----------------------------------------------------------------------

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        rate = s.rate_hz / self._divisor
        sent = "every measurement" if self._divisor == 1 else f"every {self._divisor}th"
        return [StreamSpec(
            "distance", DISTANCE_SCHEMA, rate,
            {"distance_mm": "mm", "raw": "counts", "status": ""}, frame_id=self.name,
            description=f"laser distance at {s.rate_hz} Hz, {sent} over {s.baudrate} Bd")]

    def resolved_settings(self) -> dict[str, Any]:
        """Settings as applied, with the sensor's GET_INFO and the serial output rate."""
        out = super().resolved_settings()
        out["applied"] = {"serial_rate_hz": self.settings.rate_hz / self._divisor,
                          "divisor": self._divisor, "info": dict(self.info),
                          "switched_from_1401": self.switched_from_1401}
        return out

    def serial_defaults(self) -> dict[str, Any]:
        """pyserial settings for a bare port path: 8N1 at ``baudrate``.

        :meth:`Device.open` hands these to ``open_transport``; :meth:`_open` still sets the
        line speed itself when it probes other baud rates.
        """
        return {"baudrate": self.settings.baudrate, "bytesize": 8, "parity": "N",
                "stopbits": 1}

    @property
    def parser_stats(self) -> dict[str, int]:
        """Garbage bytes and values lost to broken words on the line."""
        return {"garbage_bytes": self._parser.garbage_bytes,
                "lost_values": self._parser.lost_values}

    # -- opening ----------------------------------------------------------------------------

    def _open(self) -> None:
        s = self.settings
        self._parser = p.StreamParser("binary", self._banner)
        self._backlog = []
        self._fixed_line = not self._set_line(s.baudrate)
        self._find_sensor(allow_switch=s.switch_from_1401)
        self._command(p.Command.DAT_OUT_OFF)
        info = self._get_info()
        if info.get("Scanrate", "").removesuffix("Hz").strip() != str(s.rate_hz):
            self._command(p.Command.SET_SCANRATE, p.scanrate_index(s.rate_hz),
                          setting="settings.rate_hz")
            self._await_reboot("SET_SCANRATE")
            self._command(p.Command.DAT_OUT_OFF)
        self._command(p.Command.SET_OUTPUT_CHANNEL, p.OUTPUT_RS422, setting="url")
        self._command(p.Command.ASCII_OUTPUT,
                      p.FORMAT_ASCII if s.output_format == "ascii" else p.FORMAT_BINARY,
                      setting="settings.output_format")
        word = s.averaging_mode_words[0 if s.averaging_mode == "moving" else 1]
        self._command(p.Command.SET_AV, word, s.averaging, setting="settings.averaging")
        self._command(p.Command.LASER_ON if s.laser else p.Command.LASER_OFF,
                      setting="settings.laser")
        self.info = self._get_info()
        got = self.info.get("Scanrate", "").removesuffix("Hz").strip()
        if got and got != str(s.rate_hz):
            raise DeviceProtocolError(
                self.name, f"the sensor measures at {got} Hz after SET_SCANRATE "
                f"{s.rate_hz} Hz", setting="settings.rate_hz",
                fix="Check the model's rates, or set rate_hz to one the sensor accepts")
        self._parser.reset(s.output_format)
        log.info("%s: ILD1402 (%s) S/N %s at %d Hz, %d Bd%s", self.name,
                 self.info.get("ILD 1402", "?"), self.info.get("S/N", "?"), s.rate_hz,
                 s.baudrate, f", every {self._divisor}th value sent"
                 if self._divisor > 1 else "")

    def _check_url_baudrate(self) -> None:
        """A serial URL's ``baudrate=`` must agree with ``settings.baudrate``."""
        try:
            parsed = parse_url(self.url)
        except TransportURLError:
            return  # reported by open, with the URL's problem
        url_baud = parsed.one("baudrate") if parsed.scheme == "serial" else None
        if url_baud is not None and url_baud.strip() != str(self.settings.baudrate):
            raise SettingsError(
                self.name, f"the URL sets baudrate={url_baud} but settings.baudrate is "
                f"{self.settings.baudrate}", setting="settings.baudrate",
                fix="Give the line speed once, in settings.baudrate, or make both agree")

    def _set_line(self, baudrate: int) -> bool:
        """Set the line speed; False on a transport without one (a TCP bridge)."""
        try:
            self.transport.set_baudrate(baudrate)
        except DeviceInitError:
            return False
        self._parser.reset()
        return True

    def _find_sensor(self, *, allow_switch: bool) -> None:
        """Check the protocol at ``baudrate``; find the sensor at another speed if needed."""
        s = self.settings
        answer, heard = self._query_protocol(s.reply_timeout_s)
        at = s.baudrate
        if answer is None and not self._fixed_line:
            others = [b for b in (p.BAUD_1401, *p.BAUDRATES) if b != s.baudrate]
            try:
                for baud in dict.fromkeys(others):
                    self._set_line(baud)
                    answer, heard_here = self._query_protocol(s.probe_timeout_s)
                    heard = heard or heard_here
                    if answer is not None:
                        at = baud
                        break
            finally:
                if answer is None or answer.mode != 1401 or not allow_switch:
                    self._set_line(s.baudrate)
        if answer is None:
            speeds = ", ".join(str(b) for b in (s.baudrate, *[b for b in p.BAUDRATES
                                                               if b != s.baudrate]))
            if heard:
                raise DeviceProtocolError(
                    self.name, f"bytes arrive from {self.url} but no answer to the protocol "
                    f"check ---R at any of {speeds} Bd", setting="settings.baudrate",
                    fix="Is this an ILD1402? Check that the converter's line is 8N1 RS422 and "
                    "that nothing else talks on it")
            raise DeviceTimeoutError(
                self.name, f"no answer to the protocol check ---R from {self.url} at "
                f"{s.baudrate} Bd within {s.reply_timeout_s} s"
                + ("" if self._fixed_line else f", nor at {speeds.split(', ', 1)[1]} Bd"),
                setting="url",
                fix="Check the sensor's power, that RS422 Tx and Rx are crossed to the "
                "converter, and that the URL names the converter's port")
        if answer.mode == 1401:
            if not allow_switch:
                raise DeviceProtocolError(
                    self.name, f"the sensor speaks the ILD1401 protocol (---14CI1 at {at} Bd)",
                    setting="settings.switch_from_1401",
                    fix="Set switch_from_1401: true, or switch the sensor to the 1402 protocol")
            self._switch_to_1402()
            return
        if answer.mode != 1402:
            raise DeviceProtocolError(
                self.name, f"unexpected answer {answer.raw!r} to the protocol check ---R",
                setting="url", fix="Is this an optoNCDT ILD1402?")
        if at != s.baudrate:
            raise DeviceProtocolError(
                self.name, f"the sensor answers at {at} Bd, not at the configured "
                f"{s.baudrate} Bd", setting="settings.baudrate", fix=f"Set baudrate: {at}")

    def _query_protocol(self, timeout_s: float) -> tuple[p.ProtocolAnswer | None, bool]:
        """Send ``---R`` (repeatedly) until answered; (answer, whether any byte arrived)."""
        self.transport.flush_input()
        self._parser.reset()
        heard = False
        deadline = timebase.monotonic() + timeout_s
        next_query = 0.0
        while (now := timebase.monotonic()) < deadline:
            if now >= next_query:
                self.transport.write(p.PROTOCOL_QUERY)
                next_query = now + _QUERY_REPEAT_S
            data = self.transport.read(4096, min(0.05, deadline - now))
            heard = heard or bool(data)
            for ev in self._parser.feed(data):
                if isinstance(ev, p.ProtocolAnswer):
                    return ev, True
        return None, heard

    def _switch_to_1402(self) -> None:
        s = self.settings
        log.info("%s: the sensor speaks the ILD1401 protocol; switching it to ILD1402",
                 self.name)
        self.transport.write(p.SET_CIMODE_1402)
        try:
            reply = self._legacy_reply(0x11)
        finally:  # the 1402 protocol talks at the configured speed
            self._set_line(s.baudrate)
        if reply is None:
            raise DeviceTimeoutError(
                self.name, f"no reply to the switch to the ILD1402 protocol within "
                f"{s.reply_timeout_s} s", setting="settings.switch_from_1401",
                fix="Switch the sensor to the 1402 protocol with its own software")
        if reply.error:
            raise DeviceProtocolError(
                self.name, f"the sensor refused the switch to the ILD1402 protocol (reply "
                f"{reply.code:#04x} {reply.data.hex()})", setting="settings.switch_from_1401",
                fix="Switch the sensor to the 1402 protocol with its own software")
        self.switched_from_1401 = True
        self._await_reboot("the switch to the ILD1402 protocol")

    def _legacy_reply(self, code: int) -> p.Legacy1401Reply | None:
        """The 1401-protocol reply to command ``code`` within ``reply_timeout_s``."""
        deadline = timebase.monotonic() + self.settings.reply_timeout_s
        legacy = p.StreamParser("binary", self._banner, legacy=True)
        while timebase.monotonic() < deadline:
            for ev in legacy.feed(self.transport.read(4096, 0.05)):
                if isinstance(ev, p.Legacy1401Reply) and ev.code & 0x3F == code:
                    return ev
        return None

    def _await_reboot(self, cause: str) -> None:
        """Wait for the sensor to come back after a reset, then check its protocol."""
        s = self.settings
        self._parser.reset()
        start = timebase.monotonic()
        deadline = start + s.boot_timeout_s
        next_query = start + _FIRST_QUERY_DELAY_S
        while (now := timebase.monotonic()) < deadline:
            if now >= next_query:
                self.transport.write(p.PROTOCOL_QUERY)
                next_query = now + _QUERY_REPEAT_S
            for ev in self._parser.feed(self.transport.read(4096, 0.05)):
                if isinstance(ev, p.ProtocolAnswer) and ev.mode == 1402:
                    log.debug("%s: back after %s in %.2f s", self.name, cause, now - start)
                    return
                if isinstance(ev, p.Banner | p.Reply):  # the boot message: ask at once
                    next_query = 0.0
        if self._fixed_line:
            raise DeviceTimeoutError(
                self.name, f"the sensor did not come back within {s.boot_timeout_s} s after "
                f"{cause}", setting="settings.boot_timeout_s",
                fix="Raise boot_timeout_s, or check the sensor's power")
        # maybe it came back at another line speed: say which
        self._find_sensor(allow_switch=False)

    # -- commands ---------------------------------------------------------------------------

    def _command(self, command: p.Command, *data: int, setting: str = "url") -> p.Reply:
        """Send a command and return its reply; events after the reply are kept for reads.

        Raises
        ------
        DeviceProtocolError
            The sensor refused the command (naming ``setting``).
        DeviceTimeoutError
            No reply within ``reply_timeout_s``.
        """
        s = self.settings
        self.transport.write(p.encode_command(command, *data))
        deadline = timebase.monotonic() + s.reply_timeout_s
        while (left := deadline - timebase.monotonic()) > 0:
            events = self._parser.feed(self.transport.read(65536, min(left, 0.05)))
            for i, ev in enumerate(events):
                if isinstance(ev, p.Reply) and ev.command == command:
                    self._backlog = events[i + 1:]
                    self._backlog_host_ns = timebase.now_ns()
                    try:
                        return ev.raise_for_error()
                    except p.SensorError as err:
                        args = " " + " ".join(str(d) for d in data) if data else ""
                        raise DeviceProtocolError(
                            self.name, f"the sensor refused {command.name}{args}: "
                            f"{err.meaning} (error code {err.code})", setting=setting,
                            fix=_REFUSAL_FIX.get(err.code or 0, "Check the setting against "
                                                 "the sensor's manual")) from err
        raise DeviceTimeoutError(
            self.name, f"no reply to {command.name} from {self.url} within "
            f"{s.reply_timeout_s} s", setting="settings.reply_timeout_s",
            fix="Check the cable; raise reply_timeout_s for a slow line")

    def _get_info(self) -> dict[str, str]:
        return p.parse_info(self._command(p.Command.GET_INFO).text)

    # -- acquisition ------------------------------------------------------------------------

    def _start(self) -> None:
        self.transport.flush_input()
        self._parser.reset(self.settings.output_format)
        self._seq = 0
        self._first = True
        self._command(p.Command.DAT_OUT_ON)
        self._last_data_s = timebase.monotonic()

    def _stop(self) -> None:
        try:
            self._command(p.Command.DAT_OUT_OFF)
        except (DeviceTimeoutError, DeviceIOError, DeviceProtocolError) as err:
            log.warning("%s: DAT_OUT_OFF on stop: %s", self.name, err)
        self._backlog = []

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        if self._backlog:
            events, host_ns = self._backlog, self._backlog_host_ns
            self._backlog = []
        else:
            data = self.transport.read(65536, timeout_s)
            host_ns = timebase.now_ns()
            if not data:
                self._check_silence()
                return ()
            events = self._parser.feed(data)
        out: list[Sample] = []
        s = self.settings
        mr, smr = s.measuring_range_mm, s.smr_mm
        step_ns = self._divisor * 1_000_000_000
        rate = s.rate_hz
        for ev in events:
            if type(ev) is p.Word:
                if not self._first:
                    self._seq += ev.lost_before
                self._first = False
                raw = ev.raw
                seq = self._seq
                self._seq += 1
                out.append(Sample(
                    "distance", seq, seq * step_ns // rate, host_ns,
                    {"distance_mm": p.distance_mm(raw, mr, smr),
                     "status": _STATUS_NAME.get(raw, "ok"), "raw": raw},
                    device_time_derived=True))
            elif isinstance(ev, p.Banner):
                raise DeviceDisconnectedError(
                    self.name, f"the sensor restarted (boot message {ev.text!r} mid-stream)",
                    fix="touchrig reconnects and configures it again; check its power supply")
            else:
                log.debug("%s: %r while streaming", self.name, ev)
        if out:
            self._last_data_s = timebase.monotonic()
        else:
            self._check_silence()
        return out

    def _check_silence(self) -> None:
        limit = self.settings.data_timeout_s
        if limit and timebase.monotonic() - self._last_data_s > limit:
            raise DeviceDisconnectedError(
                self.name, f"no measurement from {self.url} for {limit} s",
                setting="settings.data_timeout_s",
                fix="Check the sensor's power and cable; touchrig reconnects and configures "
                "it again")


_REFUSAL_FIX: dict[int, str] = {
    p.ErrorCode.UNKNOWN_COMMAND: "Is this an optoNCDT ILD1402 (its firmware may predate the "
                                 "command)? Compare GET_INFO with the manual",
    p.ErrorCode.BAD_VALUE: "Use a value the ILD1402 accepts (see the setting's description)",
    p.ErrorCode.INVALID_PARAMETER: "The sensor expected other parameters: check its firmware",
    p.ErrorCode.TIMEOUT: "The command reached the sensor incomplete: check the line",
    p.ErrorCode.FAILED: "The sensor could not apply it in its current state",
}
