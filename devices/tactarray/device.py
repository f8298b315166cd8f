"""Driver of a PPS Conformable TactArray pressure mat, through a network bridge.

Pressure Profile Systems publish no protocol or SDK, so touchrig meets the mat where a lab
controls it: the vendor software on the mat's computer and a bridge that forwards each frame
in touchrig's frame format (:mod:`devices.tactarray.protocol`). URLs:

``tcp://HOST:PORT``
    The bridge listens; touchrig connects and reads the byte stream.
``udp://BIND_HOST:PORT?rcvbuf_bytes=1048576``
    touchrig listens on ``BIND_HOST:PORT`` (``0.0.0.0`` for every interface); the bridge
    sends one frame per datagram. This plugin opens the socket itself (:class:`UdpTransport`);
    a rig file can name ``udp://`` once ``devices.transport.SCHEMES`` lists the scheme.
``sim://tactarray?...``
    The emulator (:mod:`devices.tactarray.emulator`), sampling the virtual scene.

Streams:

- ``pressure``: ``foxglove.Grid`` of the mat, one cell per element, fields ``pressure_kpa``
  (NaN for uncalibrated or unused elements) and ``raw_counts`` (as received; NaN when the
  bridge sends pressure rather than counts), frame ``<device name>`` (the flat mat);
- ``summary``: contact area (mm^2), total force (N), centre of pressure (mm, arm frame), peak
  pressure (kPa), elements in contact and at saturation, the bridge's frame counter.

Every problem on the link is counted and reported as a ``mat_defect`` event, never dropped
silently: frames of the wrong size or shape, duplicates, late (out-of-order) frames, counter
gaps (missing frames), counter resets, timestamps going backwards, CRC errors and garbage
bytes (:attr:`TactArray.link_stats`). Duplicates and late frames are not published (the
stream stays in order); a late frame was already counted as missing when the frame after it
arrived first.

Assumptions about the real mat, each a setting: 12 x 27 elements at 29.3 Hz; raw counts to
pressure by the Chameleon calibration file (values in psi, lines row-major) or, without one,
0.002 psi per count; a range of 3.05 psi; the element area is the pitch of a 7 x 14 cm mat.
"""

from __future__ import annotations

import json
import logging
import select
import socket
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal
from urllib.parse import parse_qs, urlsplit

import numpy as np
from pydantic import Field

from devices import timebase
from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import (
    DeviceDisconnectedError,
    DeviceIOError,
    DeviceNotFoundError,
    DeviceProtocolError,
    DeviceTimeoutError,
    TransportURLError,
)
from devices.schemas import grid, json_schema
from devices.tactarray import protocol as p
from devices.tactarray.calibration import (
    KPA_PER_UNIT,
    PSI_KPA,
    Calibration,
    ElementOrder,
    PressureUnit,
    load_calibration,
)
from devices.tactarray.geometry import MatGeometry, MatPlacement, mat_geometry, summarise
from devices.transport import Transport

log = logging.getLogger(__name__)

__all__ = ["SUMMARY_SCHEMA", "TactArray", "TactArraySettings", "UdpTransport"]

_NUM = {"type": "number"}
SUMMARY_SCHEMA = json_schema("touchrig.tactarray.Summary", {
    "contact_area_mm2": {**_NUM, "description": "area of the elements at or above the "
                         "contact threshold, mm^2"},
    "total_force_n": {**_NUM, "description": "sum of pressure x area over those elements, N"},
    "cop_mm": {"type": ["array", "null"], "items": _NUM,
               "description": "centre of pressure (x, y, z), arm frame, mm; null without "
               "contact"},
    "peak_pressure_kpa": _NUM,
    "contact_elements": {"type": "integer"},
    "saturated_elements": {"type": "integer"},
    "counter": {"type": "integer", "description": "the bridge's frame counter"},
}, title="Pressure mat: contact area, force, centre of pressure")
SUMMARY_UNITS = {"contact_area_mm2": "mm^2", "total_force_n": "N", "cop_mm": "mm",
                 "peak_pressure_kpa": "kPa"}
GRID_FIELDS = ("pressure_kpa", "raw_counts")


class TactArraySettings(DeviceSettings):
    """Settings of ``tactarray``; every assumption about the mat is one of them."""

    #: Rows and columns of the mat's element grid (the paper's mat: 12 x 27).
    rows: int = Field(12, ge=1, le=256)
    cols: int = Field(27, ge=1, le=256)
    #: Nominal frame rate, Hz (the paper: 29.3).
    rate_hz: float = Field(29.3, gt=0, le=1000)
    #: Chameleon TVR calibration file (``<profile>-cal.txt``), relative to the working
    #: directory; None: ``kpa_per_count`` for every element.
    calibration: str | None = None
    #: Unit of the calibrated values in the calibration file.
    calibration_units: PressureUnit = "psi"
    #: Order of the element lines in the calibration file.
    calibration_order: ElementOrder = "row-major"
    #: Without a calibration file: kPa per raw count (default 0.002 psi, the paper's
    #: resolution) and the raw count at zero pressure.
    kpa_per_count: float = Field(0.002 * PSI_KPA, gt=0)
    zero_counts: float = 0.0
    #: The mat's range, psi (the paper: 3.05); elements at or above it count as saturated.
    range_psi: float = Field(3.05, gt=0)
    #: Pressure at or above which an element is in contact, kPa.
    contact_threshold_kpa: float = Field(0.5, gt=0)
    #: How the mat lies on the forearm (:class:`~devices.tactarray.geometry.MatPlacement`).
    geometry: MatPlacement = MatPlacement()
    #: Device time: the bridge's timestamp (``sender``) or the frame counter over
    #: ``rate_hz`` (``counter``, for a bridge without a usable clock).
    device_time: Literal["sender", "counter"] = "sender"
    #: A counter at most this many frames behind the newest is a late frame; further back,
    #: the bridge restarted its counter.
    late_window_frames: int = Field(64, ge=0)
    #: How long ``start`` waits for the first frame, s.
    first_frame_timeout_s: float = Field(5.0, gt=0, le=120)
    #: Frames of the wrong rows x columns accepted after a start before it is an error.
    max_shape_errors: int = Field(10, ge=1)
    #: Shortest interval between two defect events of one kind, s.
    defect_report_interval_s: float = Field(1.0, gt=0)


class UdpTransport(Transport):
    """A UDP socket bound to ``udp://HOST:PORT``; each read returns the datagrams waiting.

    Receive only. (Kept in this plugin until ``devices.transport`` has a ``udp://`` scheme.)
    """

    OPTIONS: ClassVar[set[str]] = {"rcvbuf_bytes"}

    def __init__(self, url: str, device: str) -> None:
        super().__init__(url, device)
        parts = urlsplit(url)
        options = parse_qs(parts.query, keep_blank_values=True)
        unknown = sorted(set(options) - self.OPTIONS)
        if unknown:
            raise TransportURLError(
                f"udp:// does not accept option(s) {', '.join(unknown)} in {url!r}; "
                f"accepted: {', '.join(sorted(self.OPTIONS))}")
        try:
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None:
            raise TransportURLError(f"{url!r}: expected udp://BIND_HOST:PORT "
                                    "(0.0.0.0 to listen on every interface)")
        self.host, self.port = parts.hostname, port
        try:
            self.rcvbuf_bytes = int(options.get("rcvbuf_bytes", ["1048576"])[-1])
        except ValueError:
            raise TransportURLError(f"{url!r}: rcvbuf_bytes must be an integer") from None
        self._sock: socket.socket | None = None
        self._open()

    def _open(self) -> None:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf_bytes)
            sock.bind((self.host, self.port))
        except OSError as err:
            sock.close()
            raise DeviceNotFoundError(
                self.device, f"cannot listen on udp://{self.host}:{self.port} "
                f"({err.strerror or err})", setting="url",
                fix="Use a free port and an address of this computer (0.0.0.0 for all); "
                "`touchrig devices` lists this machine's ports") from err
        sock.setblocking(False)
        self._sock = sock

    @property
    def local_port(self) -> int:
        """The bound port (useful with port 0)."""
        assert self._sock is not None
        return int(self._sock.getsockname()[1])

    def read(self, max_bytes: int = 65536, timeout_s: float = 0.1) -> bytes:
        if self._sock is None:
            raise DeviceDisconnectedError(self.device, f"{self.url} is closed")
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        if not ready:
            return b""
        out = bytearray()
        while len(out) < max_bytes:
            try:
                data = self._sock.recv(65536)
            except BlockingIOError:
                break
            except OSError as err:
                raise DeviceIOError(self.device, f"{self.url}: {err}") from err
            out += data
        return bytes(out)

    def write(self, data: bytes) -> None:
        raise DeviceIOError(self.device, f"{self.url} is receive-only",
                            fix="The bridge format is one-way: nothing is sent to the bridge")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None

    def reopen(self) -> None:
        self.close()
        self._open()


class TactArray(Device):
    """A PPS Conformable TactArray through a frame bridge (see the module docstring)."""

    plugin: ClassVar[str] = "tactarray"
    Settings: ClassVar[type[DeviceSettings]] = TactArraySettings
    emulator: ClassVar[str | None] = "devices.tactarray.emulator:TactArrayEmulator"
    default_url: ClassVar[str | None] = None
    settings: TactArraySettings

    def __init__(self, name: str, url: str | None = None,
                 settings: Mapping[str, Any] | None = None, *, sim: Any = None) -> None:
        super().__init__(name, url, settings, sim=sim)
        self._udp = self.url.lower().startswith("udp://")
        if self._udp:
            # the base opens no transport for udp://; _open binds the socket
            self.needs_transport = False  # type: ignore[misc]
        s = self.settings
        self._grid_schema = grid()
        self.geometry: MatGeometry = mat_geometry(s.rows, s.cols, s.geometry, device=name)
        self.calibration: Calibration | None = None
        self._parser = p.FrameParser()
        self._saturation_kpa = s.range_psi * PSI_KPA
        self._stats: Counter[str] = Counter()
        self._unreported: Counter[str] = Counter()
        self._detail: dict[str, str] = {}
        self._last_report: dict[str, float] = {}
        self._events: list[dict[str, Any]] = []
        self._early: list[p.Frame] = []
        self._early_host_ns = 0
        self._reset_sequence()

    # -- description ----------------------------------------------------------------------

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        return [
            StreamSpec("pressure", self._grid_schema, s.rate_hz,
                       {"pressure_kpa": "kPa", "raw_counts": "counts"}, frame_id=self.name,
                       description=f"{s.rows} x {s.cols} pressure mat, pressure and raw "
                       "counts per element"),
            StreamSpec("summary", SUMMARY_SCHEMA, s.rate_hz, SUMMARY_UNITS, frame_id="arm",
                       description="contact area, total force, centre of pressure, peak "
                       "pressure"),
        ]

    def clock_resolution_ns(self) -> int:
        """The bridge stamps frames in whole microseconds."""
        return 1000

    def calibration_files(self) -> dict[str, bytes]:
        """The calibration file as given, and the element geometry (``geometry.json``)."""
        files = {"geometry.json": json.dumps(self.geometry.describe()).encode()}
        if self.calibration is not None and self.calibration.text:
            files["calibration.txt"] = self.calibration.text
        return files

    # -- life cycle -----------------------------------------------------------------------

    def _open(self) -> None:
        s = self.settings
        if self._udp and self.transport is None:
            self.transport = UdpTransport(self.url, self.name)
        if s.calibration:
            self.calibration = load_calibration(
                s.calibration, rows=s.rows, cols=s.cols, units=s.calibration_units,
                order=s.calibration_order, device=self.name)
        else:
            self.calibration = Calibration.linear(s.rows, s.cols, s.kpa_per_count,
                                                  s.zero_counts)

    def _reset_sequence(self) -> None:
        self._last_counter: int | None = None
        self._last_seq = 0
        self._last_time_ns: int | None = None
        self._published_since_start = 0
        self._shape_errors_since_start = 0

    def _start(self) -> None:
        self.transport.flush_input()
        self._parser.clear()
        self._parser.pop_defects()
        self._reset_sequence()
        garbage0 = self._parser.garbage_bytes
        deadline = timebase.monotonic() + self.settings.first_frame_timeout_s
        while timebase.monotonic() < deadline:
            frames = self._parser.feed(self.transport.read(1 << 20, 0.05))
            if frames:
                self._early, self._early_host_ns = frames, timebase.now_ns()
                # bytes skipped to find the first whole frame are a resynchronisation
                self._stats["resync_bytes"] += self._parser.garbage_bytes - garbage0
                self._parser.garbage_bytes = garbage0
                return
        raise DeviceTimeoutError(
            self.name, f"no bridge frame from {self.url} within "
            f"{self.settings.first_frame_timeout_s} s", setting="url",
            fix="Is the bridge running and sending to this address? Test the link with "
            "`python -m devices.tactarray.emulator --port N` and tcp://HOST:N")

    def _stop(self) -> None:
        self._early = []

    # -- reading --------------------------------------------------------------------------

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        if self._early:
            frames, host_ns = self._early, self._early_host_ns
            self._early = []
        else:
            data = self.transport.read(1 << 20, timeout_s)
            host_ns = timebase.now_ns()
            if not data:
                return ()
            g0, c0 = self._parser.garbage_bytes, self._parser.crc_errors
            frames = self._parser.feed(data)
            if self._parser.garbage_bytes > g0:
                self._defect("garbage_bytes", self._parser.garbage_bytes - g0,
                             "bytes that are not part of a valid frame were skipped")
            if self._parser.crc_errors > c0:
                self._defect("crc_errors", self._parser.crc_errors - c0,
                             "a frame failed its CRC check (corrupted on the link)")
        for d in self._parser.pop_defects():
            self._defect(f"{d.kind}_errors", 1, d.detail)
        out: list[Sample] = []
        for f in frames:
            out += self._accept(f, host_ns)
        return out

    def _accept(self, f: p.Frame, host_ns: int) -> list[Sample]:
        s = self.settings
        self._stats["frames_received"] += 1
        if (f.rows, f.cols) != (s.rows, s.cols):
            self._defect("shape_errors", 1, f"frame {f.counter} has {f.rows} x {f.cols} "
                         f"elements, the mat is set to {s.rows} x {s.cols}")
            self._shape_errors_since_start += 1
            if not self._published_since_start and \
                    self._shape_errors_since_start >= s.max_shape_errors:
                raise DeviceProtocolError(
                    self.name, f"the bridge at {self.url} sends {f.rows} x {f.cols} frames, "
                    f"the mat is set to {s.rows} x {s.cols}", setting="settings.rows",
                    fix="Set settings.rows and settings.cols to the mat's layout, or check "
                    "the bridge's sensor profile")
            return []
        seq = self._sequence(f.counter)
        if seq is None:
            return []
        if s.device_time == "sender":
            t_ns, derived = f.sender_time_us * 1000, False
        else:
            t_ns, derived = round(seq * 1e9 / s.rate_hz), True
        if self._last_time_ns is not None and t_ns <= self._last_time_ns:
            self._defect("time_backwards", 1, f"frame {f.counter}: the sender's timestamp "
                         f"{f.sender_time_us} us did not advance")
        self._last_time_ns = t_ns
        assert self.calibration is not None
        if f.units == "counts":
            raw = f.values.astype(np.float64)
            pressure = self.calibration.apply(raw)
        else:
            raw = np.full(f.values.shape, np.nan)
            pressure = f.values.astype(np.float64) * KPA_PER_UNIT[f.units]
            pressure[self.calibration.status == 2] = np.nan
            if s.calibration and not self._stats["calibration_not_applied"]:
                self._stats["calibration_not_applied"] = 1
                self._event("calibration_not_applied", f"the bridge sends {f.units}, so the "
                            f"calibration file {s.calibration} is not applied")
        summary = summarise(pressure, self.geometry, threshold_kpa=s.contact_threshold_kpa,
                            saturation_kpa=self._saturation_kpa)
        summary["counter"] = f.counter
        cells = np.stack([pressure, raw], -1).astype(np.float32)
        row_pitch, col_pitch = self.geometry.pitch_mm
        self._published_since_start += 1
        self._stats["frames_published"] += 1
        return [
            Sample("pressure", seq, t_ns, host_ns,
                   {"values": cells, "cell_size_mm": (col_pitch, row_pitch),
                    "fields": GRID_FIELDS}, derived),
            Sample("summary", seq, t_ns, host_ns, summary, derived),
        ]

    def _sequence(self, counter: int) -> int | None:
        """The sample sequence number of a frame counter, or None when it is not published."""
        if self._last_counter is None:
            self._last_counter, self._last_seq = counter, counter
            return counter
        delta = ((counter - self._last_counter + 2**31) % 2**32) - 2**31
        if delta == 0:
            self._defect("duplicates", 1, f"frame {counter} arrived twice")
            return None
        if delta < 0:
            if -delta <= self.settings.late_window_frames:
                self._defect("late_frames", 1, f"frame {counter} arrived after frame "
                             f"{self._last_counter} (out of order); not published")
                return None
            self._defect("counter_resets", 1, f"the frame counter went back from "
                         f"{self._last_counter} to {counter}: the bridge restarted")
            self._last_counter, self._last_seq = counter, counter
            self._last_time_ns = None
            return counter
        if delta > 1:
            self._defect("missing_frames", delta - 1, f"frames {self._last_counter + 1} to "
                         f"{counter - 1} never arrived")
        self._last_counter = counter
        self._last_seq += delta
        return self._last_seq

    # -- defects and events ---------------------------------------------------------------

    def _defect(self, kind: str, n: int, detail: str) -> None:
        if not self._stats[kind]:
            log.warning("%s: %s", self.name, detail)
        self._stats[kind] += n
        self._unreported[kind] += n
        self._detail[kind] = detail

    def _event(self, kind: str, detail: str) -> None:
        log.warning("%s: %s", self.name, detail)
        self._events.append({"kind": f"mat_{kind}", "detail": detail})

    def pop_events(self) -> list[dict[str, Any]]:
        """Defect reports due (``mat_defect`` events): the first of each kind at once, then
        at most one per ``defect_report_interval_s`` with the count since the last one."""
        now = timebase.monotonic()
        out, self._events = self._events, []
        for kind, n in list(self._unreported.items()):
            if not n:
                continue
            last = self._last_report.get(kind)
            if last is not None and now - last < self.settings.defect_report_interval_s:
                continue
            out.append({"kind": "mat_defect", "defect": kind, "count": n,
                        "total": self._stats[kind], "detail": self._detail[kind]})
            self._unreported[kind] = 0
            self._last_report[kind] = now
        return out

    @property
    def link_stats(self) -> dict[str, int]:
        """Counts of frames and of every defect since the device was created."""
        keys = ("frames_received", "frames_published", "missing_frames", "duplicates",
                "late_frames", "counter_resets", "size_errors", "shape_errors",
                "unsupported_errors", "crc_errors", "garbage_bytes", "time_backwards",
                "resync_bytes")
        return {k: int(self._stats[k]) for k in keys}

    def _close(self) -> None:
        self._early = []
