"""Rig files: YAML in, a validated :class:`RigConfig` out, or errors that name file:line:col.

A rig says what is wired (``devices``), how a session is named and stored (``session``),
which trials to cue (``protocol``), what processing compares (``validation``) and, for
simulated rigs, the virtual scene (``scene``). Unknown keys are refused everywhere. Every
error names ``file:line:column``, the key, what was found and what is allowed; nothing is
started when the rig is invalid.
"""

from __future__ import annotations

import logging
import re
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

log = logging.getLogger(__name__)

__all__ = [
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
        try:
            value.format(date="d", time="t", rig="r", n=1)
        except (KeyError, IndexError, ValueError) as err:
            raise ValueError(
                f"filename template {value!r} is invalid (unknown field {err}); "
                "use the fields {date}, {time}, {rig} and {n}"
            ) from None
        if not value.endswith(".mcap"):
            raise ValueError(f"filename {value!r} must end in .mcap")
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
    devices: list[DeviceConfig] = Field(min_length=1)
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


class RigError(ValueError):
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
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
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
    try:
        config: RigConfig | None = RigConfig.model_validate(data)
    except ValidationError as err:
        config = None
        issues.extend(_issues_from_validation(err, file, marks, key_marks))
    issues.extend(_cross_check(data, file, marks, key_marks, check_plugins))
    if issues or config is None:
        raise RigError(sorted(issues, key=lambda i: (i.line, i.column)))
    return LoadedRig(config, None, text, marks)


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
    if check_plugins:
        yield from _check_plugins(data, file, marks, key_marks)


def _check_plugins(data: Mapping[str, Any], file: str, marks: Mapping[Path_, Any],
                   key_marks: Mapping[Path_, Any]) -> Iterator[RigIssue]:
    from devices.errors import DeviceNotAvailableError, PluginNotFoundError, TransportURLError
    from devices.registry import get_plugin
    from devices.transport import emulator_class, parse_url

    for i, dev in _items(data, "devices"):
        plugin = dev.get("plugin")
        if not isinstance(plugin, str):
            continue
        try:
            cls = get_plugin(plugin)
        except PluginNotFoundError as err:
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
                    emulator_class(parsed.target).parse_options(
                        {k: v[-1] for k, v in parsed.options.items()})
            except (TransportURLError, PluginNotFoundError) as err:
                line, col = _lookup(marks, ("devices", i, "url"))
                yield RigIssue(file, line, col, f"devices[{i}].url", str(err))


def load_rig(path: str | Path, *, check_plugins: bool = True) -> LoadedRig:
    """Read and validate a rig file.

    Raises
    ------
    RigError
        When the file cannot be read or is invalid; every message names file:line:column.
    """
    p = Path(path)
    try:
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
