"""Recording sessions: devices started in order, read on their own threads, one writer.

Flow of :meth:`Session.run`:

1. resolve and create the session file (an unwritable folder fails here, before any device
   starts), write metadata and the rig YAML as an attachment, register every stream;
2. open and start devices in rig order; if one fails, stop the started ones in reverse order,
   record the failure as an event, finalize the file and raise :class:`SessionError`;
3. read each device on its own thread into a bounded queue (a full queue drops the sample and
   counts it), while one writer thread stamps samples with their clock model and writes them;
4. cue the trials (or run them timed with ``auto``), writing trial starts, stops and operator
   notes to ``/session/events``;
5. stop on the end of the protocol, ``duration_s``, Ctrl-C or a store failure; stop devices in
   reverse order, drain the queues, write the summary and finalize the file.

A device that fails mid-session is an event in the file and the others keep recording; a
device that disconnects is retried with backoff and its gap is an event.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import os
import platform
import queue
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from acquire import __version__
from acquire.clock import ClockModel, SessionClock
from acquire.config import LoadedRig
from acquire.faults import FileGuard, clean_text
from acquire.store import SessionWriter, StoreError
from acquire.trials import Trial, cue_text, plan_trials
from devices.base import Calibrated, Device, HasEvents, Sample, StreamSpec
from devices.errors import DeviceDisconnectedError, DeviceError, TouchrigError
from devices.factory import make_device
from devices.schemas import Schema, event, json_schema
from devices.sessionfile import (
    CH_DEVICE,
    EV_SESSION_START,
    EV_SESSION_STOP,
    EV_TRIAL_START,
    EV_TRIAL_STOP,
    EVENTS_TOPIC,
    MD_DEVICE_PREFIX,
    MD_RIG,
    MD_SUMMARY,
    MD_TOUCHRIG,
    clock_topic,
    device_topic,
)

log = logging.getLogger(__name__)

__all__ = ["DeviceStatus", "Operator", "Session", "SessionError", "SessionResult",
           "StreamStatus", "resolve_output"]


class SessionError(TouchrigError, RuntimeError):
    """The session could not start or could not write its file.

    Attributes
    ----------
    path
        The session file, when one was created (it is finalized and readable).
    exit_code
        What the CLI exits with.
    """

    def __init__(self, message: str, *, path: Path | None = None, exit_code: int = 1) -> None:
        super().__init__(message)
        self.path = path
        self.exit_code = exit_code


class Operator(Protocol):
    """Who answers the cues: the terminal, or a test."""

    def say(self, text: str) -> None:
        """Show a line to the operator."""

    def ask(self, text: str) -> str | None:
        """Show a prompt and return the line typed (None when input has ended)."""


@dataclass
class StreamStatus:
    """Live figures of one stream."""

    topic: str
    nominal_rate_hz: float | None
    count: int = 0
    dropped: int = 0
    last_seq: int | None = None
    rate_hz: float = 0.0
    _window: deque[int] = field(default_factory=lambda: deque(maxlen=100_000), repr=False)

    def note(self, seq: int, host_ns: int) -> None:
        if self.last_seq is not None and seq > self.last_seq + 1:
            self.dropped += seq - self.last_seq - 1
        self.last_seq = seq
        self.count += 1
        self._window.append(host_ns)

    def update_rate(self, now_ns: int, window_s: float = 2.0) -> float:
        w = self._window
        cutoff = now_ns - int(window_s * 1e9)
        while w and w[0] < cutoff:
            w.popleft()
        self.rate_hz = len(w) / window_s if w else 0.0
        return self.rate_hz


@dataclass
class DeviceStatus:
    """Live figures of one device."""

    name: str
    plugin: str
    state: str = "created"
    queue_depth: int = 0
    queue_drops: int = 0
    reconnects: int = 0
    last_error: str = ""
    streams: dict[str, StreamStatus] = field(default_factory=dict)


@dataclass
class SessionResult:
    """What a session produced."""

    path: Path
    ok: bool
    stopped_by: str
    failures: list[str]
    statuses: list[DeviceStatus]

    @property
    def exit_code(self) -> int:
        """0 when every device recorded to the end, 1 when one failed (the file is whole)."""
        return 0 if self.ok else 1


@dataclass
class _Stream:
    spec: StreamSpec
    topic: str
    channel_id: int
    schema: Schema
    clock: ClockModel
    status: StreamStatus


@dataclass
class _Reader:
    device: Device
    status: DeviceStatus
    queue: queue.Queue[Sample]
    streams: dict[str, _Stream]
    thread: threading.Thread | None = None
    clock_channel: int = -1
    done: threading.Event = field(default_factory=threading.Event)


_CLOCK_SCHEMA = json_schema(
    "touchrig.ClockEstimate",
    {
        "stream": {"type": "string"},
        "offset_ns": {"type": "integer", "description": "host monotonic ns at device_ref_ns"},
        "skew_ppm": {"type": "number", "description": "device clock rate error, ppm"},
        "device_ref_ns": {"type": "integer"},
        "points": {"type": "integer"},
        "hull_points": {"type": "integer"},
        "segment": {"type": "integer"},
        "last_delay_ns": {"type": "integer"},
        "session_offset_ns": {"type": "integer",
                              "description": "add to host monotonic ns for session time"},
    },
    title="Online lower-envelope clock estimate of one stream",
)


def resolve_output(rig: LoadedRig, out_dir: str | Path | None = None,
                   now: dt.datetime | None = None) -> Path:
    """The path of the next session file, from the rig's template.

    Raises
    ------
    SessionError
        When the folder cannot be created or written; names the folder and what to do.
    """
    cfg = rig.config.session
    folder = Path(out_dir) if out_dir is not None else Path(cfg.output)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SessionError(
            f"cannot create the session folder {folder}: {err.strerror or err}. "
            "Choose another with --out or session.output in the rig", exit_code=2) from err
    if not os.access(folder, os.W_OK | os.X_OK):
        raise SessionError(f"the session folder {folder} is not writable. Choose another with "
                           "--out or session.output in the rig", exit_code=2)
    now = now or dt.datetime.now()
    safe_rig = "".join(c if c.isalnum() or c in "-_." else "-" for c in rig.config.name)
    for n in range(1, 100_000):
        name = cfg.filename.format(date=now.strftime("%Y-%m-%d"), time=now.strftime("%H%M%S"),
                                   rig=safe_rig, n=n)
        candidate = folder / name
        if not candidate.exists():
            return candidate
    raise SessionError(f"no free file name in {folder} for template {cfg.filename}")


class Session:
    """One recording of a rig.

    Parameters
    ----------
    rig
        A validated rig.
    out_dir
        Output folder (overrides ``session.output``).
    duration_s
        Stop after this many seconds, whatever the protocol.
    auto
        Run trials timed and unattended (operator-paced ones last ``auto_duration_s``).
    operator
        Answers cues when not ``auto``.
    sim
        Simulation context for ``sim://`` devices (built from ``scene`` when None).
    devices
        Pre-built devices (tests); built from the rig when None.
    """

    def __init__(
        self,
        rig: LoadedRig,
        *,
        out_dir: str | Path | None = None,
        duration_s: float | None = None,
        auto: bool = False,
        operator: Operator | None = None,
        sim: Any = None,
        devices: list[Device] | None = None,
        path: Path | None = None,
    ) -> None:
        self.rig = rig
        self.cfg = rig.config
        self.duration_s = duration_s
        self.auto = auto
        self.operator = operator
        self.sim = sim if sim is not None else _make_sim(rig)
        self.path = path or resolve_output(rig, out_dir)
        self._devices = devices
        self.clock = SessionClock()
        self.writer: SessionWriter | None = None
        self.readers: list[_Reader] = []
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._events: deque[dict[str, Any]] = deque()
        self._writer_thread: threading.Thread | None = None
        self._writer_done = threading.Event()
        self._writer_may_end = threading.Event()
        self._store_error: BaseException | None = None
        self._failures: list[str] = []
        self._guard: FileGuard | None = None
        self._file_lost = ""
        self.stopped_by = ""
        self.started_ns = 0
        #: wall seconds per scene second (a scene running faster than real time)
        self._time_scale = 1.0 / float(getattr(getattr(self.sim, "clock", None), "speed", 1.0))

    # -- public ----------------------------------------------------------------------------

    def status(self) -> list[DeviceStatus]:
        """Live status of every device (rates refreshed)."""
        now = time.monotonic_ns()
        for r in self.readers:
            r.status.queue_depth = r.queue.qsize()
            for s in r.streams.values():
                s.status.update_rate(now)
        return [r.status for r in self.readers]

    def elapsed_s(self) -> float:
        """Seconds since recording started."""
        return (time.monotonic_ns() - self.started_ns) / 1e9 if self.started_ns else 0.0

    def event(self, kind: str, *, start_ns: int | None = None, end_ns: int | None = None,
              **metadata: Any) -> None:
        """Queue an event for ``/session/events`` (thread-safe)."""
        now = self.clock.now()
        # clean_text: no value (an operator's note, a device's message) can stop the writer
        self._events.append({"start_ns": start_ns or now, "end_ns": end_ns or now,
                             "metadata": {"kind": kind, **{k: clean_text(str(v)) for k, v in
                                                           metadata.items()}}})
        self._wake.set()

    @property
    def stopping(self) -> bool:
        """Whether the session was asked to stop (it is finalizing or will)."""
        return self._stop.is_set()

    def request_stop(self, reason: str) -> None:
        """Ask the session to stop (thread-safe)."""
        if not self.stopped_by:
            self.stopped_by = reason
        self._stop.set()
        self._wake.set()

    def run(self, on_tick: Callable[[Session], None] | None = None) -> SessionResult:
        """Record the session; see the module docstring.

        Parameters
        ----------
        on_tick
            Called about every 0.5 s from the main thread while recording (live status).

        Raises
        ------
        SessionError
            When the devices could not start or the file could not be written.
        KeyboardInterrupt
            Never: Ctrl-C stops the session cleanly and is reported in ``stopped_by``.
        """
        self._open_file()
        self._guard = FileGuard(self.path)
        try:
            self._start_devices()
        except BaseException:
            self._finish()
            raise
        self.started_ns = time.monotonic_ns()
        self.event(EV_SESSION_START, rig=self.cfg.name, path=self.path.name)
        self._writer_thread = threading.Thread(target=self._writer_loop, name="writer",
                                               daemon=True)
        self._writer_thread.start()
        for r in self.readers:
            r.thread = threading.Thread(target=self._reader_loop, args=(r,),
                                        name=f"read-{r.device.name}", daemon=True)
            r.thread.start()
        try:
            self._run_protocol(on_tick)
        except KeyboardInterrupt as exc:  # acquire.faults.StopSignals names the signal
            name = str(exc.args[0]) if exc.args else "SIGINT"
            self.request_stop(f"interrupted ({'Ctrl-C' if name == 'SIGINT' else name})")
        finally:
            self._shutdown()
        if self._file_lost:  # issue 13 defect 5: never print a path that does not exist
            raise SessionError(f"{self._file_lost}: what was recorded is lost. Keep the "
                               "session folder until touchrig has exited", exit_code=3)
        if self._store_error is not None:
            raise SessionError(
                f"recording stopped: {self._store_error}. What was written up to the last "
                f"flush is in {self.path}; run `touchrig recover {self.path}` if it is not "
                "finalized", path=self.path, exit_code=3)
        return SessionResult(self.path, not self._failures, self.stopped_by or "end",
                             list(self._failures), self.status())

    # -- setup -----------------------------------------------------------------------------

    def _build_devices(self) -> list[Device]:
        if self._devices is not None:
            return self._devices
        out = []
        for d in self.cfg.devices:
            out.append(make_device(d.plugin, d.name, d.url, d.settings, sim=self.sim))
        return out

    def _open_file(self) -> None:
        cfg = self.cfg.session
        try:
            self.writer = SessionWriter(self.path, chunk_size_bytes=int(cfg.chunk_mb * 2**20),
                                        compression=cfg.compression,
                                        flush_interval_s=cfg.flush_interval_s,
                                        library=f"touchrig {__version__}")
        except OSError as err:
            raise SessionError(
                f"cannot create the session file {self.path}: {err.strerror or err}. Choose "
                "another folder with --out or session.output in the rig", exit_code=2
            ) from err
        w = self.writer
        now = self.clock.now()
        w.add_metadata(MD_TOUCHRIG, {
            "version": __version__,
            "host": socket.gethostname(),
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "started_utc": dt.datetime.fromtimestamp(now / 1e9, dt.UTC).isoformat(),
            "utc_anchor_ns": str(self.clock.utc_anchor_ns),
            "monotonic_anchor_ns": str(self.clock.monotonic_anchor_ns),
            "session_offset_ns": str(self.clock.offset_ns),
            "time_base": "log_time: host arrival, UTC-anchored monotonic ns; publish_time: "
                         "device clock ns; payload timestamp: estimated acquisition time",
        })
        w.add_metadata(MD_RIG, {
            "name": self.cfg.name,
            "file": str(self.rig.path or ""),
            "resolved": self.cfg.model_dump_json(),
            "trials": json.dumps([t.as_metadata() for t in plan_trials(self.cfg.protocol)]),
        })
        w.add_attachment(self.rig.path.name if self.rig.path else "rig.yaml",
                         self.rig.text.encode(), media_type="application/yaml",
                         log_time_ns=now)
        w.add_channel(EVENTS_TOPIC, event(), {"description": "session and trial events"})

    def _start_devices(self) -> None:
        assert self.writer is not None
        try:
            devices = self._build_devices()
        except (DeviceError, LookupError) as err:
            self._record_failure_event("device_create_failed", "", err)
            raise SessionError(f"cannot create the devices: {err}", path=self.path) from err
        for dev in devices:
            status = DeviceStatus(dev.name, dev.plugin)
            streams: dict[str, _Stream] = {}
            try:
                specs = dev.describe()
            except DeviceError as err:
                self._record_failure_event("device_describe_failed", dev.name, err)
                raise SessionError(str(err), path=self.path) from err
            for spec in specs:
                cid = self.writer.add_stream(dev.name, dev.plugin, spec)
                sst = StreamStatus(device_topic(dev.name, spec.name), spec.rate_hz)
                streams[spec.name] = _Stream(spec, sst.topic, cid, spec.schema, ClockModel(),
                                             sst)
                status.streams[spec.name] = sst
            reader = _Reader(dev, status, queue.Queue(self.cfg.session.queue_size), streams)
            reader.clock_channel = self.writer.add_channel(
                clock_topic(dev.name), _CLOCK_SCHEMA, {CH_DEVICE: dev.name})
            self.readers.append(reader)
        started: list[Device] = []
        for r in self.readers:
            dev = r.device
            r.status.state = "starting"
            try:
                dev.open()
                dev.start()
            except BaseException as err:
                r.status.state = "failed"
                r.status.last_error = str(err)
                self._record_failure_event("device_start_failed", dev.name, err)
                for other in reversed(started):
                    with contextlib.suppress(Exception):
                        other.close()
                    self._find(other).status.state = "stopped"
                with contextlib.suppress(Exception):
                    dev.close()
                if isinstance(err, KeyboardInterrupt):
                    raise SessionError("interrupted while starting devices", path=self.path,
                                       exit_code=130) from err
                raise SessionError(f"{err}" if isinstance(err, DeviceError)
                                   else f"device '{dev.name}' failed to start: {err}",
                                   path=self.path) from err
            started.append(dev)
            r.status.state = "recording"
            self.writer.add_metadata(f"{MD_DEVICE_PREFIX}{dev.name}", {
                "plugin": dev.plugin, "url": dev.url,
                "settings": json.dumps(dev.resolved_settings(), sort_keys=True),
                "streams": json.dumps([s.name for s in dev.describe()]),
            })
            if isinstance(dev, Calibrated):
                for name, data in dev.calibration_files().items():
                    self.writer.add_attachment(f"{dev.name}/{name}", data,
                                               media_type="application/octet-stream",
                                               log_time_ns=self.clock.now())

    def _find(self, dev: Device) -> _Reader:
        return next(r for r in self.readers if r.device is dev)

    def _record_failure_event(self, kind: str, device: str, err: BaseException) -> None:
        assert self.writer is not None
        self._failures.append(f"{device or 'session'}: {err}")
        now = self.clock.now()
        with contextlib.suppress(Exception):
            self.writer.write_topic(EVENTS_TOPIC, {"metadata": {
                "kind": kind, "device": device, "error": str(err)}}, log_time_ns=now)

    # -- threads ---------------------------------------------------------------------------

    def _reader_loop(self, r: _Reader) -> None:
        dev = r.device
        q = r.queue
        wake = self._wake
        has_events = isinstance(dev, HasEvents)
        try:
            while not self._stop.is_set():
                try:
                    sample = dev.read(0.1)
                except DeviceDisconnectedError as err:
                    self._device_events(r)
                    if not self._reconnect(r, err):
                        return
                    continue
                except Exception as err:
                    self._device_events(r)
                    r.status.state = "failed"
                    r.status.last_error = str(err)
                    self._failures.append(f"{dev.name}: {err}")
                    self.event("device_error", device=dev.name, error=str(err),
                               error_type=type(err).__name__)
                    log.error("%s", err)
                    return
                if has_events:
                    self._device_events(r)
                if sample is None:
                    continue
                try:
                    q.put_nowait(sample)
                except queue.Full:
                    r.status.queue_drops += 1
                wake.set()
            # the session is stopping: hand over what the device already holds
            for _ in range(100_000):
                try:
                    sample = dev.read(0.0)
                except Exception:
                    break
                if sample is None:
                    break
                try:
                    q.put_nowait(sample)
                except queue.Full:
                    r.status.queue_drops += 1
            self._device_events(r)
        finally:
            r.done.set()
            wake.set()

    def _device_events(self, r: _Reader) -> None:
        dev = r.device
        if isinstance(dev, HasEvents):
            for raw in dev.pop_events():
                ev = dict(raw)
                self.event(str(ev.pop("kind", "device_event")), device=dev.name, **ev)

    def _reconnect(self, r: _Reader, err: DeviceError) -> bool:
        dev = r.device
        r.status.state = "reconnecting"
        r.status.last_error = str(err)
        gap_start = self.clock.now()
        self.event("device_disconnected", device=dev.name, error=str(err))
        log.warning("%s; reconnecting", err)
        backoff = 0.2
        while not self._stop.wait(backoff):
            try:
                dev.reconnect()
            except DeviceError as again:
                r.status.last_error = str(again)
                backoff = min(backoff * 2, 5.0)
                continue
            r.status.reconnects += 1
            r.status.state = "recording"
            self.event("device_reconnected", start_ns=gap_start, device=dev.name,
                       gap_s=f"{(self.clock.now() - gap_start) / 1e9:.3f}")
            log.info("%s: reconnected", dev.name)
            return True
        # issue 13 defect 3: still gone when the session ended: a failure, exit 1
        r.status.state = "lost"
        lost_s = (self.clock.now() - gap_start) / 1e9
        self._failures.append(f"{dev.name}: lost {lost_s:.1f} s before the end and never "
                              f"came back ({r.status.last_error})")
        self.event("device_lost", start_ns=gap_start, device=dev.name,
                   gap_s=f"{lost_s:.3f}", error=r.status.last_error)
        return False

    def _writer_loop(self) -> None:
        w = self.writer
        assert w is not None
        next_clock = time.monotonic() + 1.0
        try:
            while True:
                wrote = self._drain(4096)
                if time.monotonic() >= next_clock:
                    self._write_clocks()
                    self._check_file()
                    next_clock = time.monotonic() + 1.0
                if not wrote:
                    if self._stop.is_set() and all(r.done.is_set() for r in self.readers) \
                            and self._writer_may_end.is_set():
                        break
                    w.maybe_flush()
                    self._wake.wait(0.05)
                    self._wake.clear()
            while self._drain(1 << 30):
                pass
            self._write_clocks()
        except StoreError as err:
            self._store_error = err
            log.error("%s", err)
            self.request_stop(f"store failure: {err}")
        except Exception as err:  # a bug: stop rather than record silently nothing
            self._store_error = err
            log.exception("writer failed")
            self.request_stop(f"writer failure: {err}")
        finally:
            self._writer_done.set()

    def _drain(self, budget: int) -> int:
        w = self.writer
        assert w is not None
        to_session = self.clock.to_session
        n = 0
        while self._events:
            ev = self._events.popleft()
            w.write_topic(EVENTS_TOPIC, ev, log_time_ns=ev["end_ns"])
            n += 1
        for r in self.readers:
            q = r.queue
            streams = r.streams
            for _ in range(budget):
                try:
                    s = q.get_nowait()
                except queue.Empty:
                    break
                st = streams.get(s.stream)
                if st is None:
                    log.error("%s produced unknown stream %r", r.device.name, s.stream)
                    continue
                st.clock.add(s.device_time_ns, s.host_time_ns)
                acq = to_session(st.clock.to_host(s.device_time_ns))
                data = st.schema.encode(s.payload, acq, st.spec.frame_id)
                w.write(st.channel_id, data, log_time_ns=to_session(s.host_time_ns),
                        publish_time_ns=s.device_time_ns, sequence=s.seq)
                st.status.note(s.seq, s.host_time_ns)
                n += 1
        return n

    def _check_file(self) -> None:
        """Issue 13 defect 5: the file (or its folder) deleted or replaced while recording."""
        problem = self._guard.problem() if self._guard is not None else None
        if problem and not self._file_lost:
            self._file_lost = problem
            self._failures.append(f"session: {problem}")
            log.error("%s; stopping", problem)
            self.request_stop(problem)

    def _write_clocks(self) -> None:
        w = self.writer
        assert w is not None
        now = self.clock.now()
        for r in self.readers:
            for st in r.streams.values():
                if not st.status.count:
                    continue
                e = st.clock.estimate()
                w.write_topic(clock_topic(r.device.name), {
                    "stream": st.spec.name, "offset_ns": e.offset_ns, "skew_ppm": e.skew_ppm,
                    "device_ref_ns": e.device_ref_ns, "points": e.points,
                    "hull_points": e.hull_points, "segment": e.segment,
                    "last_delay_ns": e.last_delay_ns,
                    "session_offset_ns": self.clock.offset_ns,
                }, log_time_ns=now)

    # -- protocol --------------------------------------------------------------------------

    def _wait(self, seconds: float, on_tick: Callable[[Session], None] | None) -> bool:
        """Wait, ticking the status; False when the session was asked to stop."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if self._deadline is not None:
                left = min(left, self._deadline - time.monotonic())
            if left <= 0:
                return not self._stop.is_set() and not self._past_deadline()
            if self._stop.wait(min(left, 0.5)):
                return False
            if on_tick:
                on_tick(self)

    _deadline: float | None = None

    def _past_deadline(self) -> bool:
        if self._deadline is not None and time.monotonic() >= self._deadline:
            self.request_stop(f"duration of {self.duration_s:g} s reached")
            return True
        return False

    def _ask(self, text: str) -> str | None:
        assert self.operator is not None
        return self.operator.ask(text)

    def _trial_duration(self, trial: Trial) -> float | None:
        if trial.duration_s is None and self.auto:
            assert self.cfg.protocol is not None
            return self.cfg.protocol.auto_duration_s
        return trial.duration_s

    def _run_protocol(self, on_tick: Callable[[Session], None] | None) -> None:
        self._deadline = (time.monotonic() + self.duration_s) if self.duration_s else None
        trials = plan_trials(self.cfg.protocol)
        if hasattr(self.sim, "prepare"):
            self.sim.prepare([_trial_spec(t, self._trial_duration(t) or 30.0)
                              for t in trials])
        if not trials:
            if self._deadline is not None or self.auto:
                if self._deadline is None:
                    self._deadline = time.monotonic() + 10.0
                    self.duration_s = 10.0
                self._wait(float("inf"), on_tick)
            else:
                self._interactive_free_run()
            self.request_stop(self.stopped_by or "end")
            return
        for trial in trials:
            if self._stop.is_set() or self._past_deadline():
                break
            if not self._run_trial(trial, len(trials), on_tick):
                break
        else:
            self.request_stop("protocol complete")

    def _interactive_free_run(self) -> None:
        if self.operator is None:
            raise SessionError("no protocol, no --duration and no operator: nothing says when "
                               "to stop. Give --duration or --auto", path=self.path)
        while not self._stop.is_set():
            line = self._ask("Recording. Type a note and Enter to add it; Enter alone stops.")
            if not line or not line.strip():
                self.request_stop("operator")
                return
            self.event("note", text=line.strip())

    def _run_trial(self, trial: Trial, total: int,
                   on_tick: Callable[[Session], None] | None) -> bool:
        cue = cue_text(trial, total)
        if self.auto or self.operator is None:
            if self.operator is not None:
                self.operator.say(cue.split(" — ")[0])
        else:
            while True:
                line = self._ask(cue + " (a note + Enter adds it; q + Enter stops)")
                if line is None or line.strip().lower() == "q":
                    self.request_stop("operator")
                    return False
                if not line.strip():
                    break
                self.event("note", text=line.strip(), trial=trial.index)
        duration = self._trial_duration(trial)
        if hasattr(self.sim, "begin_trial"):
            self.sim.begin_trial(_trial_spec(trial, duration or 30.0))
        start = self.clock.now()
        meta = trial.as_metadata()
        self.event(EV_TRIAL_START, start_ns=start, end_ns=start, **meta)
        completed = True
        try:
            if duration is not None:
                completed = self._wait(duration * self._time_scale, on_tick)
            else:
                line = self._ask(f"{trial.label}: recording — Enter to stop")
                completed = line is not None
        except KeyboardInterrupt:  # issue 13: an interrupted trial still gets its trial_stop
            self.event(EV_TRIAL_STOP, start_ns=start, end_ns=self.clock.now(),
                       completed="no", interrupted="yes", **meta)
            raise
        if hasattr(self.sim, "end_trial"):
            self.sim.end_trial()
        stop = self.clock.now()
        self.event(EV_TRIAL_STOP, start_ns=start, end_ns=stop,
                   completed="yes" if completed else "no", **meta)
        if not completed:
            return False
        if trial.rest_s:
            return self._wait(trial.rest_s * self._time_scale, on_tick)
        return True

    # -- shutdown --------------------------------------------------------------------------

    def _shutdown(self) -> None:
        self._stop.set()
        for r in self.readers:
            if r.thread is not None:
                r.thread.join(timeout=10)
        for r in reversed(self.readers):
            _hand_over_held(r)  # issue 13: what a driver held back comes out on stop
            try:
                r.device.close()
            except Exception as err:
                log.warning("%s: close failed: %s", r.device.name, err)
            if r.status.state not in {"failed"}:
                r.status.state = "stopped"
        self.event(EV_SESSION_STOP, reason=self.stopped_by or "end",
                   elapsed_s=f"{self.elapsed_s():.3f}")
        self._writer_may_end.set()
        self._wake.set()
        if self._writer_thread is not None:
            self._writer_thread.join(timeout=60)
        self._finish()

    def _finish(self) -> None:
        w = self.writer
        if w is None:
            return
        if self._store_error is None:
            try:
                while self._events:
                    ev = self._events.popleft()
                    w.write_topic(EVENTS_TOPIC, ev, log_time_ns=ev["end_ns"])
                w.add_metadata(MD_SUMMARY, {
                    "stopped_by": self.stopped_by or "start failed",
                    "elapsed_s": f"{self.elapsed_s():.3f}",
                    "failures": json.dumps(self._failures),
                    "devices": json.dumps(list(self._summary())),
                })
            except StoreError as err:
                self._store_error = err
        try:
            w.finish()
        except StoreError as err:
            self._store_error = self._store_error or err
            log.error("%s", err)

    def _summary(self) -> Iterator[dict[str, Any]]:
        for r in self.readers:
            yield {
                "name": r.device.name, "plugin": r.device.plugin, "state": r.status.state,
                "queue_drops": r.status.queue_drops, "reconnects": r.status.reconnects,
                "last_error": r.status.last_error,
                "streams": {k: {"count": s.status.count, "dropped": s.status.dropped}
                            for k, s in r.streams.items()},
            }


def _hand_over_held(r: _Reader) -> None:
    """Queue what a device released on stop: drivers that number values from arrival times
    (:mod:`devices.derived_time`) hold the last ~1.5 s and hand it over when stopped."""
    try:
        r.device.stop()
    except Exception as err:  # a lost device: close() says what matters
        log.debug("%s: stop failed: %s", r.device.name, err)
        return
    for _ in range(1_000_000):
        try:
            sample = r.device.read(0.0)
        except Exception:  # nothing held (a closed device refuses to read)
            return
        if sample is None:
            return
        try:
            r.queue.put(sample, timeout=1.0)
        except queue.Full:
            r.status.queue_drops += 1


def _make_sim(rig: LoadedRig) -> Any:
    """The virtual scene of a rig with a ``scene`` section (None otherwise)."""
    if rig.config.scene is None:
        return None
    from devices.sim.scene import Scene

    simulated = [d.name for d in rig.config.devices
                 if (d.url or "").startswith("sim://") or d.plugin == "truth"]
    return Scene.from_config(rig.config.scene.model_dump(), devices=simulated)


def _trial_spec(trial: Trial, duration_s: float) -> Any:
    from devices.sim.scene import TrialSpec

    return TrialSpec(trial.index, trial.gesture, trial.level, trial.direction, duration_s,
                     dict(trial.params))
