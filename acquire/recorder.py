"""The recorder: a rig's devices started in order, read on their own threads, one writer.

Flow of a recording (:class:`Recorder`; :class:`acquire.session.Session` adds the trials):

1. resolve and create the session file (an unwritable folder fails here, before any device
   starts), write metadata and the rig YAML as an attachment, register every stream;
2. open and start devices in rig order; if one fails, stop the started ones in reverse order,
   record the failure as an event, finalize the file and raise :class:`SessionError`;
3. read each device on its own thread into a bounded queue (a full queue drops the sample and
   counts it; on a virtual time base the reader waits for the writer instead), while one
   writer thread stamps samples with their clock model and writes them;
4. stop on request (end of the protocol, duration, Ctrl-C, a store failure): stop devices in
   reverse order, drain the queues, write the summary and finalize the file.

A device that fails mid-session is an event in the file and the others keep recording; a
device that disconnects is retried with backoff and its gap is an event.

Time comes from :mod:`devices.timebase`: the readers take part in a virtual clock
(``touchrig simulate``); the writer does not (it only consumes), so that encoding and
compression run beside the simulation. Clock estimates on ``/clock/<device>`` are written
when a stream's samples cross each second of host time, so they depend on the data only.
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
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acquire import __version__
from acquire.clock import ClockModel, SessionClock
from acquire.config import LoadedRig
from acquire.faults import FileGuard, clean_text
from acquire.store import SessionWriter, StoreError
from acquire.trials import plan_trials
from devices import timebase
from devices.base import Calibrated, Device, HasEvents, Sample, StreamSpec
from devices.errors import DeviceDisconnectedError, DeviceError, TouchrigError
from devices.factory import make_device
from devices.schemas import Schema, event, json_schema
from devices.sessionfile import (
    CH_DEVICE,
    EV_SESSION_START,
    EV_SESSION_STOP,
    EVENTS_TOPIC,
    MD_DEVICE_PREFIX,
    MD_RIG,
    MD_SUMMARY,
    MD_TOUCHRIG,
    TIME_BASE_REAL,
    TIME_BASE_VIRTUAL,
    clock_topic,
    device_topic,
)

log = logging.getLogger(__name__)

__all__ = ["DeviceStatus", "Recorder", "SessionError", "SessionResult", "StreamStatus",
           "resolve_output"]

#: Host-time interval of the ``/clock/<device>`` estimates of each stream, ns.
CLOCK_INTERVAL_NS = 1_000_000_000
#: Queue length of each reader on a time base where readers wait for the writer.
LOSSLESS_QUEUE_SIZE = 64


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
    #: host time (ns) at which the next clock estimate is due; the last sample's host time
    next_clock_ns: int | None = None
    last_host_ns: int = 0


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
    # local time of the time base's UTC (a simulation's virtual start names its file)
    now = now or dt.datetime.fromtimestamp(timebase.utc_ns() / 1e9)
    safe_rig = "".join(c if c.isalnum() or c in "-_." else "-" for c in rig.config.name)
    for n in range(1, 100_000):
        name = cfg.filename.format(date=now.strftime("%Y-%m-%d"), time=now.strftime("%H%M%S"),
                                   rig=safe_rig, n=n)
        candidate = folder / name
        if not candidate.exists():
            return candidate
    raise SessionError(f"no free file name in {folder} for template {cfg.filename}")


class Recorder:
    """One recording of a rig's devices into one session file.

    Parameters
    ----------
    rig
        A validated rig.
    out_dir
        Output folder (overrides ``session.output``).
    sim
        Context handed to every device (the virtual scene of a simulated rig; None on a
        bench rig): the recorder passes it on and knows nothing of it.
    devices
        Pre-built devices (tests); built from the rig when None.
    path
        The session file (resolved from the rig's template when None).
    """

    def __init__(
        self,
        rig: LoadedRig,
        *,
        out_dir: str | Path | None = None,
        sim: Any = None,
        devices: list[Device] | None = None,
        path: Path | None = None,
    ) -> None:
        self.rig = rig
        self.cfg = rig.config
        self.sim = sim
        self.path = path or resolve_output(rig, out_dir)
        self._devices = devices
        self.clock = SessionClock()
        self.writer: SessionWriter | None = None
        self.readers: list[_Reader] = []
        #: set when the recording is asked to stop (waits on the time base)
        self.stopping = timebase.Flag("session stop")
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

    # -- public ----------------------------------------------------------------------------

    def status(self) -> list[DeviceStatus]:
        """Live status of every device (rates refreshed)."""
        now = timebase.now_ns()
        for r in self.readers:
            r.status.queue_depth = r.queue.qsize()
            for s in r.streams.values():
                s.status.update_rate(now)
        return [r.status for r in self.readers]

    def elapsed_s(self) -> float:
        """Seconds since recording started (of the time base)."""
        return (timebase.now_ns() - self.started_ns) / 1e9 if self.started_ns else 0.0

    def session_now_ns(self) -> int:
        """Session time now (UTC ns)."""
        return self.clock.now()

    def event(self, kind: str, *, start_ns: int | None = None, end_ns: int | None = None,
              **metadata: Any) -> None:
        """Queue an event for ``/session/events`` (thread-safe)."""
        now = self.clock.now()
        # clean_text: no value (an operator's note, a device's message) can stop the writer
        self._events.append({"start_ns": start_ns or now, "end_ns": end_ns or now,
                             "metadata": {"kind": kind, **{k: clean_text(str(v)) for k, v in
                                                           metadata.items()}}})
        self._wake.set()

    def request_stop(self, reason: str) -> None:
        """Ask the recording to stop (thread-safe)."""
        if not self.stopped_by:
            self.stopped_by = reason
        self.stopping.set()
        self._wake.set()

    def start(self) -> None:
        """Create the file, start the devices, the readers and the writer.

        Raises
        ------
        SessionError
            When the file cannot be created or a device does not start (the file is
            finalized with the failure as an event).
        """
        self._open_file()
        self._guard = FileGuard(self.path)
        try:
            self._start_devices()
        except BaseException:
            self._finish()
            raise
        self.started_ns = timebase.now_ns()
        self.event(EV_SESSION_START, rig=self.cfg.name, path=self.path.name)
        # the writer only consumes: it takes no part in a virtual clock
        self._writer_thread = threading.Thread(target=self._writer_loop, name="writer",
                                               daemon=True)
        self._writer_thread.start()
        for r in self.readers:
            r.thread = timebase.start_thread(self._reader_loop, f"read-{r.device.name}",
                                             (r,))

    def stop(self) -> SessionResult:
        """Stop the devices, drain the queues and finalize the file.

        Raises
        ------
        SessionError
            When the file could not be written (exit code 3).
        """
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
            "time_base": (TIME_BASE_VIRTUAL if timebase.current().kind == TIME_BASE_VIRTUAL
                          else TIME_BASE_REAL),
            "timestamps": "log_time: host arrival, UTC-anchored monotonic ns; publish_time: "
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
            reader = _Reader(dev, status, queue.Queue(self._queue_size()), streams)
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
        wake = self._wake
        has_events = isinstance(dev, HasEvents)
        try:
            while not self.stopping.is_set():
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
                self._put(r, sample)
                wake.set()
            # the session is stopping: hand over what the device already holds
            for _ in range(100_000):
                try:
                    sample = dev.read(0.0)
                except Exception:
                    break
                if sample is None:
                    break
                self._put(r, sample)
            self._device_events(r)
        finally:
            r.done.set()
            wake.set()

    def _queue_size(self) -> int:
        """Samples a reader may queue for the writer: the rig's ``queue_size``; on a virtual
        clock, where readers wait for the writer instead of dropping, a short queue keeps
        the memory bounded (camera frames are megabytes)."""
        size = self.cfg.session.queue_size
        return min(size, LOSSLESS_QUEUE_SIZE) if timebase.current().lossless else size

    def _put(self, r: _Reader, sample: Sample) -> None:
        """Queue a sample for the writer. On real time a full queue drops it (the device
        must be read on); on a virtual clock the reader waits for the writer (no time
        passes meanwhile), unless the writer has ended."""
        if not timebase.current().lossless:
            try:
                r.queue.put_nowait(sample)
            except queue.Full:
                r.status.queue_drops += 1
            return
        self._put_for_writer(r, sample)

    def _put_for_writer(self, r: _Reader, sample: Sample) -> None:
        """Queue a sample, waiting for the writer as long as it runs (woken when the queue
        is full); dropped only once the writer has ended."""
        while True:
            try:
                r.queue.put(sample, timeout=0.5)
                return
            except queue.Full:
                self._wake.set()
                if self._writer_done.is_set():
                    r.status.queue_drops += 1
                    return

    def _hand_over_held(self, r: _Reader) -> None:
        """Queue what a device released on stop: drivers that number values from arrival
        times (:mod:`devices.derived_time`) hold the last ~1.5 s and hand it over when
        stopped. The readers have stopped, so the writer is waited for on either time base:
        a queue full for a moment (a loaded machine) loses nothing."""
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
            self._put_for_writer(r, sample)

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
        while not self.stopping.wait(backoff):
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
        next_check = time.monotonic() + 1.0  # the writer keeps wall time (no participant)
        try:
            while True:
                wrote = self._drain(4096)
                if time.monotonic() >= next_check:
                    self._check_file()
                    next_check = time.monotonic() + 1.0
                if not wrote:
                    if self.stopping.is_set() and all(r.done.is_set() for r in self.readers) \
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
                st.last_host_ns = s.host_time_ns
                if st.next_clock_ns is None:
                    st.next_clock_ns = s.host_time_ns + CLOCK_INTERVAL_NS
                elif s.host_time_ns >= st.next_clock_ns:
                    self._write_clock(r, st)
                    st.next_clock_ns = s.host_time_ns + CLOCK_INTERVAL_NS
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

    def _write_clock(self, r: _Reader, st: _Stream) -> None:
        """The clock estimate of one stream, stamped with its latest sample's arrival."""
        w = self.writer
        assert w is not None
        e = st.clock.estimate()
        w.write_topic(clock_topic(r.device.name), {
            "stream": st.spec.name, "offset_ns": e.offset_ns, "skew_ppm": e.skew_ppm,
            "device_ref_ns": e.device_ref_ns, "points": e.points,
            "hull_points": e.hull_points, "segment": e.segment,
            "last_delay_ns": e.last_delay_ns,
            "session_offset_ns": self.clock.offset_ns,
        }, log_time_ns=self.clock.to_session(st.last_host_ns))

    def _write_clocks(self) -> None:
        for r in self.readers:
            for st in r.streams.values():
                if st.status.count:
                    self._write_clock(r, st)

    # -- shutdown --------------------------------------------------------------------------

    def _shutdown(self) -> None:
        self.stopping.set()
        for r in self.readers:
            if r.thread is not None:
                timebase.join(r.thread, 10)
        for r in reversed(self.readers):
            self._hand_over_held(r)  # issue 13: what a driver held back comes out on stop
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

