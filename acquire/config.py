"""Rig files: YAML in, a validated :class:`RigConfig` out, or errors that name file:line:col.

A rig says what is wired (``devices``), how a session is named and stored (``session``),
which trials to cue (``protocol``), what processing compares (``validation``) and, for
simulated rigs, the virtual scene (``scene``). Unknown keys are refused everywhere. Every
error names ``file:line:column``, the key, what was found and what is allowed; nothing is
started when the rig is invalid.
"""

from __future__ import annotations

import logging
import os
import re
import string
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from devices.errors import TouchrigError

log = logging.getLogger(__name__)

#: Largest rig file read, bytes: a rig is a page of text (issue 13: a 50 MB file took minutes).
MAX_RIG_BYTES = 1 << 20
#: Most devices in one rig.
MAX_DEVICES = 256
#: Deepest nesting of mappings and lists (PyYAML's composer is recursive).
MAX_DEPTH = 64
#: Most values (keys, scalars, collections) the document may expand to, aliases included
#: (issue 13: an alias bomb under 1 KB expands to hundreds of millions).
MAX_NODES = 50_000
#: Fields of the file-name template.
TEMPLATE_FIELDS = ("date", "time", "rig", "n")
#: Format specs allowed for ``{n}``: a width, zero-padded or not (``{n:03d}``).
_N_SPEC = re.compile(r"^0?[1-9]?d?$")

__all__ = [
    "MAX_DEVICES",
    "MAX_RIG_BYTES",
    "BlockConfig",
    "DeviceConfig",
    "LoadedRig",
    "ProtocolConfig",
    "RigConfig",
    "RigError",
    "RigIssue",
    "SceneConfig",
    "SessionConfig",
    "ValidationConfig",
    "load_rig",
    "parse_rig",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DeviceConfig(_Strict):
    """One instrument of the rig."""

    #: The rig's name for it; topics are ``/<name>/<stream>``.
    name: str = Field(pattern=r"^[a-z][a-z0-9_-]*$")
    #: Registry name of the plugin (``touchrig devices`` lists them).
    plugin: str
    #: Transport URL; the plugin's default when left out.
    url: str | None = None
    #: Plugin settings, validated by the plugin.
    settings: dict[str, Any] = Field(default_factory=dict)


class SessionConfig(_Strict):
    """Where and how sessions are written."""

    #: Output folder (relative to the working directory unless absolute).
    output: str = "sessions"
    #: File-name template: {date} {time} {rig} {n} (the next free number) are filled in.
    filename: str = "{date}_{time}_{rig}_{n:03d}.mcap"
    #: MCAP chunk size, in MiB.
    chunk_mb: float = Field(4.0, ge=0.0625, le=64)
    #: Chunk compression.
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    #: Longest time between flushes to disk, in s (what a killed process can lose).
    flush_interval_s: float = Field(1.0, gt=0, le=1.0)
    #: Samples each device may have waiting for the writer before new ones are dropped.
    queue_size: int = Field(20000, ge=16, le=10_000_000)
    #: Period of the live status lines on a pipe, in s.
    status_interval_s: float = Field(2.0, gt=0, le=600)

    @field_validator("filename")
    @classmethod
    def _template(cls, value: str) -> str:
        return check_filename_template(value)


def check_filename_template(value: str) -> str:
    """Check that a session file-name template makes a plain file name; return it.

    Issue 13: ``../../x/{n}.mcap`` wrote outside ``session.output``, an absolute template
    overrode ``--out``, and ``{n:>99999}`` gave an OSError traceback.

    Raises
    ------
    ValueError
        Naming what is wrong: a separator, an unknown field, a format spec other than a width
        of ``{n}``, or a name that is empty or hidden.
    """
    fields = ", ".join("{" + f + "}" for f in TEMPLATE_FIELDS)
    try:
        parts = list(string.Formatter().parse(value))
    except ValueError as err:
        raise ValueError(f"filename template {value!r} is invalid ({err}); use the fields "
                         f"{fields}") from None
    for literal, name, spec, conversion in parts:
        if any(sep in literal for sep in ("/", "\\", "\0", os.sep)) or os.path.isabs(value):
            raise ValueError(f"filename {value!r} is a file name, not a path: no separator "
                             "('/' or '\\') and no absolute path; choose the folder with "
                             "session.output or --out")
        if name is None:
            continue
        if name not in TEMPLATE_FIELDS:
            raise ValueError(f"filename template {value!r} is invalid (unknown field "
                             f"{{{name}}}); use the fields {fields}")
        if conversion or (spec and not (name == "n" and _N_SPEC.match(spec))):
            raise ValueError(f"filename template {value!r}: the format "
                             f"'{{{name}{'!' + conversion if conversion else ''}"
                             f"{':' + spec if spec else ''}}}' is not allowed; {{n}} takes a "
                             "width such as {n:03d}, the other fields none")
    if not value.endswith(".mcap"):
        raise ValueError(f"filename {value!r} must end in .mcap")
    example = value.format(date="2026-01-01", time="120000", rig="rig", n=1)
    if example == ".mcap":
        raise ValueError(f"filename {value!r} gives an empty name before .mcap")
    if example.startswith("."):
        raise ValueError(f"filename {value!r} gives a hidden file ({example}); start it "
                         "with a letter, a digit or a field")
    return value


class SceneConfig(_Strict):
    """The virtual touch scene of simulated rigs."""

    #: Seed of every random choice of the scene and its emulators.
    seed: int = 0
    #: Scene seconds per wall-clock second (1 = real time).
    speed: float = Field(1.0, gt=0, le=1000)
    #: Simulated toucher style (an index); leave out for the trained toucher.
    toucher: int | None = Field(None, ge=0)
    #: Spacing of the dense arm-surface samples of the contact truth, mm.
    spacing_mm: float = Field(1.25, ge=0.25, le=5)


class BlockConfig(_Strict):
    """A block of trials: one gesture at one or more levels, repeated."""

    #: Shown in the cue; made from gesture, direction and level when left out.
    label: str | None = None
    gesture: str = Field(pattern=r"^[a-z][a-z0-9_-]*$")
    direction: str | None = None
    #: Levels, one set of repeats each (``[low, medium, high]``).
    levels: list[str] | None = None
    level: str | None = None
    repeats: int = Field(1, ge=1, le=1000)
    #: Length of each trial, in s; leave out and set operator_paced for Enter-to-stop trials.
    duration_s: float | None = Field(None, gt=0, le=24 * 3600)
    operator_paced: bool = False
    #: Pause after each trial, in s.
    rest_s: float = Field(0.0, ge=0, le=3600)
    #: Gesture parameters handed to the scene of simulated rigs.
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _pacing(self) -> BlockConfig:
        if self.levels is not None and self.level is not None:
            raise ValueError("give either level or levels, not both")
        if self.duration_s is None and not self.operator_paced:
            raise ValueError("give duration_s (timed trials) or operator_paced: true")
        if self.levels == []:
            raise ValueError("levels is empty")
        return self


class ProtocolConfig(_Strict):
    """The trial plan."""

    #: ``sequential`` keeps the written order; ``shuffled`` randomises trials within blocks.
    order: Literal["sequential", "shuffled"] = "sequential"
    #: Seed of the shuffle, so a plan is reproducible.
    seed: int = 0
    #: Also shuffle the order of the blocks.
    shuffle_blocks: bool = False
    #: Length of operator-paced trials when recording with --auto, in s.
    auto_duration_s: float = Field(3.0, gt=0, le=3600)
    blocks: list[BlockConfig] = Field(min_length=1)


class ValidationConfig(_Strict):
    """One comparison processing will make: a measured device against a reference."""

    name: str
    #: Device (rig name) taken as the reference.
    reference: str
    #: Device (rig name) whose measurement is scored.
    measured: str
    #: The attribute compared (``velocity``, ``area``, ``depth``, ``force``); made from the
    #: devices' kinds by processing when left out.
    quantity: str | None = None
    #: Largest acceptable mean absolute error, in the quantity's unit (mm/s, mm^2, mm); the
    #: report says whether the measured device is within it. None: no tolerance declared.
    tolerance: float | None = Field(None, gt=0)
    #: Stage options for processing.
    options: dict[str, Any] = Field(default_factory=dict)


class RigConfig(_Strict):
    """A whole rig file."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    description: str = ""
    session: SessionConfig = Field(default_factory=SessionConfig)
    scene: SceneConfig | None = None
    devices: list[DeviceConfig] = Field(min_length=1, max_length=MAX_DEVICES)
    protocol: ProtocolConfig | None = None
    validation: list[ValidationConfig] = Field(default_factory=list)


@dataclass(frozen=True)
class RigIssue:
    """One problem in a rig file, with its place."""

    file: str
    line: int
    column: int
    key: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}: {self.key or '(top)'}: {self.message}"


class RigError(TouchrigError, ValueError):
    """The rig file is invalid; ``issues`` lists every problem found."""

    def __init__(self, issues: list[RigIssue]) -> None:
        self.issues = issues
        super().__init__("\n".join(str(i) for i in issues))


@dataclass(frozen=True)
class LoadedRig:
    """A validated rig with its source text."""

    config: RigConfig
    path: Path | None
    text: str
    marks: Mapping[tuple[Any, ...], tuple[int, int]] = field(default_factory=dict, repr=False)


# -- YAML with marks ---------------------------------------------------------------------

Path_ = tuple[Any, ...]


def _to_python(node: yaml.Node, path: Path_, marks: dict[Path_, tuple[int, int]],
               key_marks: dict[Path_, tuple[int, int]], issues: list[RigIssue],
               file: str) -> Any:
    marks[path] = (node.start_mark.line + 1, node.start_mark.column + 1)
    if isinstance(node, yaml.MappingNode):
        out: dict[Any, Any] = {}
        for knode, vnode in node.value:
            if not isinstance(knode, yaml.ScalarNode):
                issues.append(RigIssue(file, knode.start_mark.line + 1,
                                       knode.start_mark.column + 1, _dotted(path),
                                       "keys must be plain names"))
                continue
            key = str(knode.value)
            kpath = (*path, key)
            if key in out:
                issues.append(RigIssue(file, knode.start_mark.line + 1,
                                       knode.start_mark.column + 1, _dotted(kpath),
                                       f"duplicate key '{key}' (first at line "
                                       f"{key_marks[kpath][0]})"))
                continue
            key_marks[kpath] = (knode.start_mark.line + 1, knode.start_mark.column + 1)
            out[key] = _to_python(vnode, kpath, marks, key_marks, issues, file)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_to_python(v, (*path, i), marks, key_marks, issues, file)
                for i, v in enumerate(node.value)]
    loader = yaml.SafeLoader("")
    return loader.construct_object(node, deep=True)


def _dotted(path: Path_) -> str:
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out


def _lookup(marks: Mapping[Path_, tuple[int, int]], path: Path_) -> tuple[int, int]:
    p = tuple(path)
    while p and p not in marks:
        p = p[:-1]
    return marks.get(p, (1, 1))


def _model_at(path: Path_) -> type[BaseModel] | None:
    """The pydantic model that a (key) path points into, for listing allowed keys."""
    model: Any = RigConfig
    for part in path:
        if isinstance(part, int):
            continue
        if model is None or not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        info = model.model_fields.get(part)
        if info is None:
            return None
        model = _inner_model(info.annotation)
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _inner_model(annotation: Any) -> Any:
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _inner_model(arg)
        if found is not None:
            return found
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def _issues_from_validation(err: ValidationError, file: str, marks: Mapping[Path_, Any],
                            key_marks: Mapping[Path_, Any], prefix: Path_ = ()) -> list[RigIssue]:
    issues = []
    for e in err.errors():
        loc = tuple(p for p in e["loc"] if not (isinstance(p, str) and p.startswith("function")))
        loc = (*prefix, *loc)
        found = e.get("input")
        if e["type"] == "extra_forbidden":
            parent = _model_at(loc[:-1])
            allowed = ", ".join(parent.model_fields) if parent else "?"
            line, col = _lookup(key_marks, loc) if loc in key_marks else _lookup(marks, loc)
            msg = f"unknown key '{loc[-1]}'; allowed here: {allowed}"
        elif e["type"] == "missing":
            line, col = _lookup(marks, loc[:-1])
            msg = f"required key '{loc[-1]}' is missing"
        else:
            line, col = _lookup(marks, loc)
            text = e["msg"].removeprefix("Value error, ")
            msg = f"{text} (found {found!r})" if not isinstance(found, dict | list) else text
        issues.append(RigIssue(file, line, col, _dotted(loc), msg))
    return issues


def parse_rig(text: str, *, file: str = "<rig>", check_plugins: bool = True) -> LoadedRig:
    """Parse and validate a rig from YAML text.

    Parameters
    ----------
    text
        The YAML document.
    file
        Name used in error messages.
    check_plugins
        Also resolve each plugin and validate its settings (imports the plugin modules).

    Raises
    ------
    RigError
        With every problem found, each naming file:line:column.
    """
    if len(text) > MAX_RIG_BYTES:
        raise RigError([RigIssue(file, 1, 1, "", _too_big(len(text)))])
    bounded = _check_bounds(text, file)
    if bounded is not None:
        raise RigError([bounded])
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:  # _check_bounds keeps the nesting shallow; a safety net
        raise RigError([RigIssue(file, 1, 1, "", f"nested deeper than {MAX_DEPTH} levels")]) \
            from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark else (1, 1)
        raise RigError([RigIssue(file, line, col, "", f"invalid YAML: {err.problem}")]) from None
    if node is None:
        raise RigError([RigIssue(file, 1, 1, "", "the file is empty; a rig needs at least "
                                 "name and devices")])
    issues: list[RigIssue] = []
    marks: dict[Path_, tuple[int, int]] = {}
    key_marks: dict[Path_, tuple[int, int]] = {}
    try:
        data = _to_python(node, (), marks, key_marks, issues, file)
    except yaml.YAMLError as err:
        raise RigError([RigIssue(file, 1, 1, "", f"invalid YAML: {err}")]) from None
    if issues:
        raise RigError(issues)
    if not isinstance(data, dict):
        raise RigError([RigIssue(file, 1, 1, "", f"a rig is a mapping of keys, found "
                                 f"{type(data).__name__}")])
    devices = data.get("devices")
    if isinstance(devices, list) and len(devices) > MAX_DEVICES:  # before any plugin check
        line, col = _lookup(marks, ("devices",))
        raise RigError([RigIssue(file, line, col, "devices", f"{len(devices)} devices; a rig "
                                 f"has at most {MAX_DEVICES}")])
    try:
        config: RigConfig | None = RigConfig.model_validate(data)
    except ValidationError as err:
        config = None
        issues.extend(_issues_from_validation(err, file, marks, key_marks))
    issues.extend(_cross_check(data, file, marks, key_marks, check_plugins))
    if issues or config is None:
        raise RigError(sorted(issues, key=lambda i: (i.line, i.column)))
    return LoadedRig(config, None, text, marks)


def _too_big(n_bytes: int) -> str:
    return (f"the rig is {n_bytes / 2**20:.1f} MiB; a rig file is at most "
            f"{MAX_RIG_BYTES // 2**20} MiB of text (is this the right file?)")


def _check_bounds(text: str, file: str) -> RigIssue | None:
    """Nesting, self-reference, expanded size and the number of devices, from PyYAML's
    (non-recursive) event stream before anything is built: an alias bomb, ``x: &a [*a]``,
    5000 nested lists or 20 000 devices are refused in milliseconds instead of exhausting
    memory, the stack or minutes."""
    bounds = _Bounds()
    try:
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            msg = bounds.feed(ev)
            if msg:
                return RigIssue(file, ev.start_mark.line + 1, ev.start_mark.column + 1,
                                bounds.key, msg)
    except yaml.YAMLError:
        return None  # reported with its place by yaml.compose
    return None


class _Bounds:
    """State of :func:`_check_bounds`: one entry per open collection."""

    def __init__(self) -> None:
        #: per open collection: [values so far, anchor, children, is a mapping, last key]
        self.open: list[list[Any]] = []
        self.sizes: dict[str, int] = {}  # expanded size of each closed anchor
        self.opened: set[str] = set()
        self.key = ""

    def _child(self, n: int) -> str | None:
        """Count a finished child of ``n`` values in the enclosing collection."""
        if not self.open:
            return None
        top = self.open[-1]
        top[0] += n
        top[2] += 1
        if top[0] > MAX_NODES:
            return (f"the rig expands to more than {MAX_NODES} values (YAML aliases "
                    "repeating aliases?); a rig is a page of text: write it out plainly")
        if len(self.open) == 2 and self.open[0][4] == "devices" and top[2] > MAX_DEVICES \
                and not top[3]:
            self.key = "devices"
            return f"more than {MAX_DEVICES} devices; a rig has at most {MAX_DEVICES}"
        return None

    def feed(self, ev: yaml.Event) -> str | None:
        if isinstance(ev, yaml.CollectionStartEvent):
            if len(self.open) >= MAX_DEPTH:
                return f"nested deeper than {MAX_DEPTH} levels"
            self.open.append([0, ev.anchor, 0, isinstance(ev, yaml.MappingStartEvent), ""])
            if ev.anchor:
                self.opened.add(ev.anchor)
            return None
        if isinstance(ev, yaml.CollectionEndEvent):
            count, anchor, *_ = self.open.pop()
            if anchor:
                self.sizes[anchor] = count + 1
                self.opened.discard(anchor)
            return self._child(count + 1)
        if isinstance(ev, yaml.ScalarEvent):
            if ev.anchor:
                self.sizes[ev.anchor] = 1
            top = self.open[-1] if self.open else None
            if top is not None and top[3] and top[2] % 2 == 0:  # a mapping key
                top[4] = ev.value
            return self._child(1)
        if isinstance(ev, yaml.AliasEvent):
            if ev.anchor in self.opened:
                return (f"the alias *{ev.anchor} refers to itself (inside &{ev.anchor}): a "
                        "rig cannot be infinite")
            return self._child(self.sizes.get(ev.anchor or "", 1))
        return None


def _items(data: Mapping[str, Any], key: str) -> list[tuple[int, dict[str, Any]]]:
    value = data.get(key)
    if not isinstance(value, list):
        return []
    return [(i, v) for i, v in enumerate(value) if isinstance(v, dict)]


def _cross_check(data: Mapping[str, Any], file: str, marks: Mapping[Path_, Any],
                 key_marks: Mapping[Path_, Any], check_plugins: bool) -> Iterator[RigIssue]:
    """Checks across keys, on the raw data so that they run even when other keys failed."""
    names: dict[str, int] = {}
    for i, dev in _items(data, "devices"):
        name = dev.get("name")
        if not isinstance(name, str):
            continue
        line, col = _lookup(marks, ("devices", i, "name"))
        if name in names:
            yield RigIssue(file, line, col, f"devices[{i}].name",
                           f"device name '{name}' is used twice (also devices"
                           f"[{names[name]}]); names must be unique")
        names[name] = i
        if name in {"session", "clock"} or (name == "truth" and dev.get("plugin") != "truth"):
            yield RigIssue(file, line, col, f"devices[{i}].name",
                           f"'{name}' is reserved for touchrig's own topics; pick another")
    for i, v in _items(data, "validation"):
        for role in ("reference", "measured"):
            ref = v.get(role)
            if isinstance(ref, str) and ref not in names:
                line, col = _lookup(marks, ("validation", i, role))
                yield RigIssue(file, line, col, f"validation[{i}].{role}",
                               f"found '{ref}', but no device has that name; devices: "
                               f"{', '.join(names) or 'none'}")
    yield from _check_urls(data, file, marks)
    if check_plugins:
        yield from _check_plugins(data, file, marks, key_marks)


_PARITIES = {"N", "E", "O", "M", "S"}


def _url_problem(parsed: Any, settings: Mapping[str, Any]) -> str | None:
    """What ``record`` would refuse in a serial, tcp or udp URL (issue 13: ``check``
    accepted no port, port 99999, parity=Q, baudrate=abc and contradicting bauds)."""
    url = parsed.url
    if parsed.scheme == "serial":
        if not parsed.target:
            return f"{url!r} names no port: give serial:///dev/ttyUSB0 (or a bare path)"
        checks: list[tuple[str, Any]] = [
            ("baudrate", lambda v: v.isdigit() and 0 < int(v) <= 20_000_000),
            ("bytesize", lambda v: v in {"5", "6", "7", "8"}),
            ("parity", lambda v: v.upper() in _PARITIES),
            ("stopbits", lambda v: v in {"1", "1.5", "2"}),
        ]
        allowed = {"baudrate": "a whole number of baud such as 115200",
                   "bytesize": "5, 6, 7 or 8", "parity": "N, E, O, M or S",
                   "stopbits": "1, 1.5 or 2"}
        for key, ok in checks:
            v = parsed.one(key)
            if v is not None and not ok(v.strip()):
                return f"{key}={v!r} in {url!r}: use {allowed[key]}"
        baud, want = parsed.one("baudrate"), settings.get("baudrate")
        if baud is not None and want is not None and str(want) != baud.strip():
            return (f"the URL sets baudrate={baud} but settings.baudrate is {want}; give the "
                    "line speed once, or make both agree")
    elif parsed.scheme in {"tcp", "udp"}:
        host, colon, port = parsed.target.rpartition(":")
        if not colon or not port:
            return f"{url!r} has no port: expected {parsed.scheme}://HOST:PORT"
        if not port.isdigit() or not 1 <= int(port) <= 65535:
            return f"port {port} in {url!r} is outside 1..65535"
        if not host.strip("[]"):
            return f"{url!r} has no host: expected {parsed.scheme}://HOST:PORT"
    return None


def _port_key(parsed: Any) -> tuple[str, ...] | None:
    """What identifies the port a URL opens, so that two devices cannot share one."""
    if parsed.scheme == "serial" and parsed.target:
        target = parsed.target
        return ("serial", target.upper() if target.upper().startswith("COM")
                else os.path.realpath(target))
    if parsed.scheme in {"tcp", "udp"}:
        host, _, port = parsed.target.rpartition(":")
        return (parsed.scheme, host.strip("[]").lower(), port)
    return None


def _check_urls(data: Mapping[str, Any], file: str,
                marks: Mapping[Path_, Any]) -> Iterator[RigIssue]:
    """Transport URLs as ``record`` would open them; one port for two devices (defect 4)."""
    from devices.errors import TransportURLError
    from devices.urls import parse_url

    used: dict[tuple[str, ...], tuple[int, str]] = {}
    for i, dev in _items(data, "devices"):
        url = dev.get("url")
        if not isinstance(url, str):
            continue
        try:
            parsed = parse_url(url)
        except TransportURLError:
            continue  # reported by the plugin checks
        line, col = _lookup(marks, ("devices", i, "url"))
        settings = dev.get("settings")
        problem = _url_problem(parsed, settings if isinstance(settings, dict) else {})
        if problem:
            yield RigIssue(file, line, col, f"devices[{i}].url", problem)
            continue
        key = _port_key(parsed)
        if key is None:
            continue
        if key in used:
            j, other = used[key]
            yield RigIssue(file, line, col, f"devices[{i}].url",
                           f"port {parsed.target} is used twice: also by devices[{j}] "
                           f"('{other}'); two devices on one port corrupt each other's "
                           "stream: give each its own port")
        else:
            used[key] = (i, str(dev.get("name", "?")))


def _check_plugins(data: Mapping[str, Any], file: str, marks: Mapping[Path_, Any],
                   key_marks: Mapping[Path_, Any]) -> Iterator[RigIssue]:
    from devices.errors import (
        DeviceNotAvailableError,
        PluginLoadError,
        PluginNotFoundError,
        TransportURLError,
    )
    from devices.registry import get_plugin
    from devices.urls import parse_url

    for i, dev in _items(data, "devices"):
        plugin = dev.get("plugin")
        if not isinstance(plugin, str):
            continue
        try:
            cls = get_plugin(plugin)
        except (PluginNotFoundError, PluginLoadError) as err:
            line, col = _lookup(marks, ("devices", i, "plugin"))
            yield RigIssue(file, line, col, f"devices[{i}].plugin", f"found '{plugin}'; {err}")
            continue
        except DeviceNotAvailableError as err:
            # The rig is valid; this machine lacks the SDK. Reported when recording.
            log.info("%s", err)
            continue
        settings = dev.get("settings", {})
        if isinstance(settings, dict):
            try:
                cls.Settings.model_validate(settings)
            except ValidationError as err:
                for issue in _issues_from_validation(err, file, marks, key_marks,
                                                     ("devices", i, "settings")):
                    if "unknown key" in issue.message:
                        allowed = ", ".join(cls.Settings.model_fields) or "none"
                        yield RigIssue(issue.file, issue.line, issue.column, issue.key,
                                       issue.message.split(";")[0]
                                       + f"; settings of plugin '{plugin}': {allowed}")
                    else:
                        yield issue
        url = dev.get("url")
        # file:// names a recording (kinect-recording), not a transport
        if isinstance(url, str) and not url.startswith("file://"):
            try:
                parsed = parse_url(url)
                if parsed.scheme == "sim":
                    _emulator_of(cls, parsed.target).parse_options(
                        {k: v[-1] for k, v in parsed.options.items()})
            except (TransportURLError, DeviceNotAvailableError) as err:
                line, col = _lookup(marks, ("devices", i, "url"))
                yield RigIssue(file, line, col, f"devices[{i}].url", str(err))


def _emulator_of(cls: Any, target: str) -> Any:
    """The emulator class ``sim://<target>`` starts for a device of plugin class ``cls``.

    Raises
    ------
    TransportURLError
        When ``target`` is not the device's plugin, or the plugin has no emulator.
    """
    from devices.errors import TransportURLError

    if target != cls.plugin:
        raise TransportURLError(f"sim://{target} names the emulator of '{target}', but the "
                                f"device is plugin '{cls.plugin}'; give sim://{cls.plugin}")
    emulator = cls.emulator_class()
    if emulator is None:
        raise TransportURLError(f"plugin '{target}' has no emulator; sim://{target} is not "
                                "available")
    return emulator


def load_rig(path: str | Path, *, check_plugins: bool = True) -> LoadedRig:
    """Read and validate a rig file.

    Raises
    ------
    RigError
        When the file cannot be read or is invalid; every message names file:line:column.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_RIG_BYTES:
            raise RigError([RigIssue(str(p), 1, 1, "", _too_big(size))])
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise RigError([RigIssue(str(p), 0, 0, "", f"cannot read the rig file: "
                                 f"{err.strerror or err}")]) from None
    except UnicodeDecodeError as err:
        raise RigError([RigIssue(str(p), 1, 1, "", f"not UTF-8 text: {err}")]) from None
    loaded = parse_rig(text, file=str(p), check_plugins=check_plugins)
    return LoadedRig(loaded.config, p, text, loaded.marks)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "rig"
