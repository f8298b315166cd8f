"""DBC decoding for the ``can`` plugin: cantools messages into typed JSON streams.

A DBC file names the messages of a bus, their frame ids and the signals packed into each
(bit position, byte order, scale, offset, unit, value table, multiplexing). This module loads
one with cantools and turns every selected message into a :class:`MessageDecoder`, which
knows the stream it feeds (name, JSON Schema, units, nominal rate from ``GenMsgCycleTime``)
and decodes a frame's bytes into physical values: ``raw * scale + offset``, in the DBC's unit.

Payload of a decoded stream: ``{"frame_seq": int, <signal>: value, ...}``. ``frame_seq`` is
the sequence number of the same frame on the ``frames`` stream. A signal is an ``integer``
when it is not a float and its scale and offset are whole numbers, else a ``number``; a
multiplexed signal that the frame does not carry, and a float signal that is NaN or infinite,
is ``null``. A signal whose name clashes with a payload key of touchrig (``timestamp``,
``frame_seq``) is written with the suffix ``_signal``; a message named like one of the plugin's
own streams (``frames``, ``status``) gets the suffix ``_message``.

cantools is imported only when a DBC is given, so recording raw frames needs python-can
alone.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from devices.errors import TouchrigError
from devices.schemas import JsonSchema, json_schema

log = logging.getLogger(__name__)

__all__ = [
    "RESERVED_FIELDS",
    "RESERVED_STREAMS",
    "DbcError",
    "MessageDecoder",
    "SignalField",
    "build_decoders",
    "load_dbc",
]

#: Payload keys touchrig itself writes on a decoded stream.
RESERVED_FIELDS = frozenset({"timestamp", "frame_seq"})
#: Stream names of the plugin's own streams.
RESERVED_STREAMS = frozenset({"frames", "status"})

_FIX_PATH = ("Give settings.dbc the path of the bus's DBC file (relative paths are from the "
             "working directory the recorder runs in)")


class DbcError(TouchrigError, ValueError):
    """A DBC file, or a selection of its messages and signals, cannot be used.

    Raised from the settings validators (so ``touchrig check`` reports it at its line) and
    turned into a :class:`~devices.errors.SettingsError` naming the device by the plugin.

    Parameters
    ----------
    problem
        What is wrong, naming the file.
    setting
        The setting involved (``settings.dbc``, ``settings.messages``...).
    fix
        What to change.
    """

    def __init__(self, problem: str, *, setting: str, fix: str) -> None:
        self.problem = problem
        self.setting = setting
        self.fix = fix
        super().__init__(f"{problem}. {fix}")


_CACHE: dict[tuple[str, int, int], Any] = {}


def load_dbc(path: str | os.PathLike[str]) -> Any:
    """Load a DBC file with cantools (cached while the file is unchanged).

    Parameters
    ----------
    path
        The ``.dbc`` file.

    Returns
    -------
    cantools.database.can.Database

    Raises
    ------
    DbcError
        When cantools is not installed, the file does not exist or cannot be read, or it is
        not a valid DBC; the message names the file and ``settings.dbc``.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise DbcError(f"DBC file '{p}' does not exist (resolved to '{p.absolute()}')",
                       setting="settings.dbc", fix=_FIX_PATH) from None
    except OSError as err:
        raise DbcError(f"cannot read DBC file '{p}': {err.strerror or err}",
                       setting="settings.dbc", fix=_FIX_PATH) from None
    if not p.is_file():
        raise DbcError(f"DBC path '{p}' is not a file", setting="settings.dbc", fix=_FIX_PATH)
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    if key in _CACHE:
        return _CACHE[key]
    try:
        import cantools
    except ImportError:
        raise DbcError(f"decoding DBC file '{p}' needs cantools, which is not installed",
                       setting="settings.dbc",
                       fix="Install it (`pip install cantools`), or leave settings.dbc out to "
                       "record raw frames only") from None
    try:
        db: Any = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    except OSError as err:
        raise DbcError(f"cannot read DBC file '{p}': {err.strerror or err}",
                       setting="settings.dbc", fix=_FIX_PATH) from None
    except (cantools.database.errors.Error, UnicodeDecodeError, ValueError) as err:
        raise DbcError(f"'{p}' is not a valid DBC file: {err}", setting="settings.dbc",
                       fix="Check that settings.dbc names the DBC file of this bus (export it "
                       "again from the vendor's tool if it is damaged)") from None
    if not db.messages:
        raise DbcError(f"DBC file '{p}' defines no messages (no BO_ lines)",
                       setting="settings.dbc", fix=_FIX_PATH)
    _CACHE[key] = db
    return db


@dataclass(frozen=True)
class SignalField:
    """One signal of a decoded stream.

    Attributes
    ----------
    signal
        Signal name in the DBC.
    field
        Payload key (the signal name, or ``<name>_signal`` when it clashes).
    unit
        Unit from the DBC (``""`` when it gives none).
    integer
        True when the physical value is a whole number (written as a JSON integer).
    nullable
        True when the value may be absent (multiplexed) or non-finite (float signals).
    description
        Comment, unit, range and value table, for the schema.
    """

    signal: str
    field: str
    unit: str
    integer: bool
    nullable: bool
    description: str


def _whole(x: Any) -> bool:
    return float(x).is_integer()


def _signal_field(sig: Any) -> SignalField:
    name = str(sig.name)
    fld = f"{name}_signal" if name in RESERVED_FIELDS else name
    integer = not sig.is_float and _whole(sig.scale) and _whole(sig.offset)
    nullable = bool(sig.is_float) or sig.multiplexer_ids is not None
    unit = str(sig.unit or "")
    parts = []
    if sig.comment:
        parts.append(str(sig.comment).rstrip("."))
    parts.append(f"unit: {unit or 'none'}")
    if sig.minimum is not None or sig.maximum is not None:
        parts.append(f"range [{sig.minimum}, {sig.maximum}]")
    parts.append(f"raw * {sig.scale} + {sig.offset}")
    if sig.choices:
        parts.append("values: " + ", ".join(f"{k}={v}" for k, v in sig.choices.items()))
    if sig.multiplexer_ids is not None:
        parts.append("present when the multiplexer is " + "/".join(map(str, sig.multiplexer_ids)))
    return SignalField(name, fld, unit, integer, nullable, "; ".join(parts))


@dataclass
class MessageDecoder:
    """Decodes one DBC message into the payloads of its stream.

    Attributes
    ----------
    message
        The cantools message.
    stream
        Stream name (the message name, or ``<name>_message`` when it clashes).
    fields
        The selected signals, in DBC order.
    rate_hz
        Nominal rate from the DBC cycle time (``GenMsgCycleTime``, ms), or None.
    schema
        JSON Schema of the payload.
    sequence_signal
        Name of a rolling-counter signal whose unwrapped value is the stream's sequence
        number (gaps are frames lost on the bus), or None for the plugin's own count.
    """

    message: Any
    stream: str
    fields: tuple[SignalField, ...]
    rate_hz: float | None
    schema: JsonSchema
    sequence_signal: str | None = None
    _modulo: int = 0
    _last_raw: int | None = field(default=None, repr=False)
    _last_seq: int = field(default=-1, repr=False)

    @property
    def frame_id(self) -> int:
        """Arbitration id of the message (without the extended flag)."""
        return int(self.message.frame_id)

    @property
    def is_extended(self) -> bool:
        """True for a 29-bit id."""
        return bool(self.message.is_extended_frame)

    @property
    def units(self) -> dict[str, str]:
        """Unit of each payload field."""
        return {f.field: f.unit for f in self.fields}

    def decode(self, data: bytes) -> dict[str, Any]:
        """Physical values of the selected signals of one frame.

        Raises
        ------
        ValueError
            When the frame does not decode (too short, say); cantools' reason is kept.
        """
        try:
            raw = self.message.decode(bytes(data), decode_choices=False, scaling=True,
                                      allow_truncated=False, allow_excess=True)
        except Exception as err:  # cantools raises DecodeError, ValueError, struct.error...
            raise ValueError(str(err) or type(err).__name__) from err
        out: dict[str, Any] = {}
        for f in self.fields:
            v = raw.get(f.signal)
            if v is None:
                out[f.field] = None
            elif f.integer:
                out[f.field] = round(float(v))
            else:
                fv = float(v)
                out[f.field] = fv if math.isfinite(fv) else None
        return out

    def next_seq(self, values: Mapping[str, Any]) -> int:
        """The sequence number of the sample with these decoded values.

        With a ``sequence_signal`` the counter is unwrapped modulo ``2**length``: a jump of
        k means k - 1 frames were lost; a repeated value is read as one full wrap (the only
        reading a rolling counter allows). Without one, the samples are counted.
        """
        raw = values.get(self._seq_field) if self.sequence_signal else None
        if raw is None:
            self._last_seq += 1
            return self._last_seq
        raw = int(raw)
        if self._last_raw is None:
            seq = raw if self._last_seq < 0 else self._last_seq + 1
        else:
            delta = (raw - self._last_raw) % self._modulo or self._modulo
            seq = self._last_seq + delta
        self._last_raw = raw
        self._last_seq = seq
        return seq

    @property
    def _seq_field(self) -> str:
        return next(f.field for f in self.fields if f.signal == self.sequence_signal)


def _counter_modulo(msg: Any, seq_sig: str, *, path: str) -> int:
    """The wrap-around of a message's rolling-counter signal (2 ** its length in bits).

    Raises
    ------
    DbcError
        When the message has no such signal, or it is not an unscaled unsigned integer.
    """
    name = str(msg.name)
    sig_names = [str(s.name) for s in msg.signals]
    if seq_sig not in sig_names:
        raise DbcError(f"message '{name}' of DBC file '{path}' has no signal named "
                       f"'{seq_sig}'", setting=f"settings.sequence_signals.{name}",
                       fix=f"Signals of {name}: {', '.join(sig_names)}")
    sig = msg.get_signal_by_name(seq_sig)
    if sig.is_float or sig.is_signed or sig.scale != 1 or sig.offset != 0:
        raise DbcError(f"signal '{seq_sig}' of '{name}' is not an unscaled unsigned "
                       "integer, so it cannot be a rolling counter",
                       setting=f"settings.sequence_signals.{name}",
                       fix="Name the message's counter signal, or leave it out to "
                       "count samples")
    return 1 << int(sig.length)


def build_decoders(
    db: Any,
    *,
    path: str,
    messages: Sequence[str] | None = None,
    signals: Mapping[str, Sequence[str]] | None = None,
    sequence_signals: Mapping[str, str] | None = None,
) -> list[MessageDecoder]:
    """One decoder per selected message of a DBC.

    Parameters
    ----------
    db
        A cantools database (:func:`load_dbc`).
    path
        The DBC file, for error messages and schema titles.
    messages
        Message names to decode; every message of the DBC when None.
    signals
        Message name -> the signals to keep; every signal of messages not listed.
    sequence_signals
        Message name -> an unsigned integer counter signal giving the sequence number.

    Raises
    ------
    DbcError
        For a message or signal name the DBC does not have (listing the ones it has), or a
        sequence signal that is not an unscaled unsigned integer.
    """
    by_name = {str(m.name): m for m in db.messages}
    available = ", ".join(sorted(by_name))
    signals = dict(signals or {})
    sequence_signals = dict(sequence_signals or {})
    wanted = list(by_name) if messages is None else list(messages)
    for key, names in (("messages", wanted), ("signals", list(signals)),
                       ("sequence_signals", list(sequence_signals))):
        unknown = [n for n in names if n not in by_name]
        if unknown:
            raise DbcError(f"DBC file '{path}' has no message named "
                           f"{', '.join(map(repr, unknown))}", setting=f"settings.{key}",
                           fix=f"Messages in the DBC: {available}")
    for key in (*signals, *sequence_signals):
        if messages is not None and key not in wanted:
            setting = "signals" if key in signals else "sequence_signals"
            raise DbcError(f"settings.{setting} names message '{key}', which settings.messages "
                           "does not decode", setting=f"settings.{setting}",
                           fix=f"Add '{key}' to settings.messages or remove it here")
    out: list[MessageDecoder] = []
    streams: set[str] = set()
    for name in dict.fromkeys(wanted):
        msg = by_name[name]
        sig_names = [str(s.name) for s in msg.signals]
        keep = list(signals.get(name, sig_names))
        unknown = [s for s in keep if s not in sig_names]
        if unknown:
            raise DbcError(f"message '{name}' of DBC file '{path}' has no signal named "
                           f"{', '.join(map(repr, unknown))}", setting=f"settings.signals.{name}",
                           fix=f"Signals of {name}: {', '.join(sig_names)}")
        seq_sig = sequence_signals.get(name)
        modulo = 0
        if seq_sig is not None:
            modulo = _counter_modulo(msg, seq_sig, path=path)
            if seq_sig not in keep:
                keep.append(seq_sig)
        fields = tuple(_signal_field(s) for s in msg.signals if s.name in keep)
        stream = f"{name}_message" if name in RESERVED_STREAMS else name
        if stream in streams:
            stream = f"{stream}_{msg.frame_id:x}"
        streams.add(stream)
        cycle_ms = msg.cycle_time
        rate = 1000.0 / float(cycle_ms) if cycle_ms and cycle_ms > 0 else None
        props: dict[str, Any] = {"frame_seq": {
            "type": "integer", "description": "sequence number of this frame on the frames "
            "stream"}}
        for f in fields:
            kind = "integer" if f.integer else "number"
            props[f.field] = {"type": [kind, "null"] if f.nullable else kind,
                              "description": f.description}
        ident = f"0x{msg.frame_id:08X} (29-bit)" if msg.is_extended_frame \
            else f"0x{msg.frame_id:03X}"
        title = f"{name}, CAN id {ident}, from {Path(path).name}"
        if msg.comment:
            title += f": {msg.comment}"
        schema = json_schema(f"touchrig.can.{stream}", props, title=title)
        out.append(MessageDecoder(msg, stream, fields, rate, schema, seq_sig, modulo))
    return out
