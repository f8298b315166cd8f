"""Emulator of a TactArray behind a bridge, and the reference sender of the bridge format.

The emulated mat lies on the virtual forearm (:mod:`devices.tactarray.geometry`). At each
frame (29.3 Hz on the mat's own clock, which has an offset and a drift in ppm) it asks the
scene how far the hand is below each element's centre (:meth:`Scene.indentation_at`) and
turns that into pressure with a linear skin stiffness. Then the sensor:

- creases (``creases=N``, the paper's pilot problem): N fold lines across the mat that carry
  load along themselves, so a press near a fold lights up the fold beyond the contact, with a
  small preload of their own;
- zero drift that grows with time since the mat started, a different rate per element;
- saturation at the range (3.05 psi): the element's reading stops there;
- per-element gain and baseline (``gain_spread``, ``baseline_counts``; the calibration file
  that undoes them is :meth:`MatModel.calibration_text`), unused elements (``unused=N``) and
  Gaussian element noise in counts.

It sends the bridge frame format (:mod:`devices.tactarray.protocol`) to a connected driver, in
raw counts or in a pressure unit (``units=``), and can inject the faults a real bridge shows:
skipped counters, duplicates, swapped (out-of-order) frames, frames of the wrong size or
shape, garbage bytes (``drop_prob``, ``duplicate_prob``, ``swap_prob``, ``size_error_prob``,
``shape_error_prob``, ``garbage_prob``: per-frame probabilities; what was injected
is counted in :attr:`TactArrayEmulator.injected`). :meth:`TactArrayEmulator.write_csv` writes
a Chameleon-style CSV export of the same mat on its own clock, for the import path.

Run it as a lab's reference sender, to test a bridge link or the driver without the mat::

    python -m devices.tactarray.emulator --port 5005            # TCP: tcp://HOST:5005
    python -m devices.tactarray.emulator --udp 192.0.2.7:5005   # UDP to touchrig's host
    python -m devices.tactarray.emulator --write-csv mat.csv --duration 60

Without a session's scene, the emulator makes its own and a virtual toucher presses and holds
the arm in a loop (``demo=1``), so the data move.
"""

from __future__ import annotations

import argparse
import logging
import socket
import threading
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from devices import timebase
from devices.emulator import Emulator, EmulatorLink, EmulatorOptions, LinkClosedError
from devices.sim.clocks import Delivery, DeviceClock, device_seed
from devices.tactarray import protocol as p
from devices.tactarray.calibration import KPA_PER_UNIT, PSI_KPA, format_calibration
from devices.tactarray.geometry import MatGeometry, MatPlacement, mat_geometry

log = logging.getLogger(__name__)

__all__ = ["CsvTruth", "MatModel", "TactArrayEmulator", "TactArrayOptions", "main"]

_PROB = Field(0.0, ge=0.0, le=0.5)


class TactArrayOptions(EmulatorOptions):
    """``sim://tactarray`` options: the physics of the emulated mat and of its bridge."""

    link: Literal["pty", "tcp"] = "tcp"
    #: Frame rate on the mat's clock, Hz.
    rate_hz: float = Field(29.3, gt=0, le=1000)
    #: Element grid.
    rows: int = Field(12, ge=1, le=256)
    cols: int = Field(27, ge=1, le=256)
    #: What the bridge sends: raw ``counts`` or pressure in a unit.
    units: p.ValueUnits = "counts"
    #: Skin stiffness: pressure per mm of indentation, kPa/mm.
    stiffness_kpa_per_mm: float = Field(3.0, gt=0)
    #: Element noise, standard deviation in counts.
    noise_counts: float = Field(1.0, ge=0)
    #: Nominal sensitivity, kPa per count (0.002 psi, the paper's resolution).
    kpa_per_count: float = Field(0.002 * PSI_KPA, gt=0)
    #: Mean raw count at zero pressure, and the spread of the element gains (relative s.d.).
    baseline_counts: float = Field(0.0, ge=0, le=60000)
    gain_spread: float = Field(0.0, ge=0, le=0.3)
    #: Number of unused elements (they send 0 counts).
    unused: int = Field(0, ge=0)
    #: Range, psi: readings stop there.
    range_psi: float = Field(3.05, gt=0)
    #: Zero drift, kPa per minute since the mat started (each element 0.5 to 1.5 times it).
    zero_drift_kpa_per_min: float = Field(0.01, ge=0)
    #: Crease lines across the mat, the load they carry along themselves (fraction of the
    #: pressure beside them) and their own preload, kPa.
    creases: int = Field(0, ge=0, le=20)
    crease_gain: float = Field(0.5, ge=0, le=2)
    crease_preload_kpa: float = Field(0.2, ge=0)
    #: Where the mat lies (as ``settings.geometry`` of the driver), mm.
    centre_y_mm: float = 125.0
    centre_lateral_mm: float = 0.0
    #: The mat computer's clock: reading at scene time 0, s, and rate error, ppm (None: a
    #: seeded clock from the scene).
    offset_s: float | None = None
    drift_ppm: float | None = Field(None, ge=-10000, le=10000)
    #: First frame counter.
    counter_start: int = Field(0, ge=0, le=2**32 - 1)
    #: Faults of the bridge, probability per frame.
    #: a frame the bridge never sends (its counter skips)
    drop_prob: float = _PROB
    duplicate_prob: float = _PROB
    #: two frames sent out of order
    swap_prob: float = _PROB
    #: a frame whose size disagrees with its header, and one of the wrong rows x cols
    size_error_prob: float = _PROB
    shape_error_prob: float = _PROB
    #: garbage bytes before a frame
    garbage_prob: float = _PROB
    #: Without a session's scene: a virtual toucher presses and holds the arm in a loop.
    demo: bool = True


class MatModel:
    """The emulated mat's sensor: scene indentation in, raw counts out.

    Parameters
    ----------
    options
        The emulator's options.
    seed
        Seed of the element gains, baselines, drift rates, unused elements and creases.
    """

    def __init__(self, options: TactArrayOptions, seed: int) -> None:
        o = options
        self.options = o
        rng = np.random.default_rng(seed)
        shape = (o.rows, o.cols)
        self.geometry: MatGeometry = mat_geometry(
            o.rows, o.cols, MatPlacement(centre_y_mm=o.centre_y_mm,
                                         centre_lateral_mm=o.centre_lateral_mm))
        self.points_mm = self.geometry.positions_mm.reshape(-1, 3)
        #: counts per kPa of each element
        self.gain = (1.0 / o.kpa_per_count) * np.clip(
            1.0 + o.gain_spread * rng.standard_normal(shape), 0.5, 1.5)
        self.baseline = np.clip(o.baseline_counts * (1.0 + 0.1 * rng.standard_normal(shape)),
                                0.0, 60000.0).round()
        self.unused = np.zeros(shape, bool)
        if o.unused:
            self.unused.reshape(-1)[rng.choice(o.rows * o.cols, min(o.unused, o.rows * o.cols),
                                               replace=False)] = True
        self.drift_kpa_per_s = o.zero_drift_kpa_per_min / 60.0 * rng.uniform(0.5, 1.5, shape)
        self.range_kpa = o.range_psi * PSI_KPA
        #: (axis, index): axis 0 = a fold along a grid row, 1 = along a grid column
        self.creases = [(int(rng.integers(2)), 0) for _ in range(o.creases)]
        self.creases = [(a, int(rng.integers(o.rows if a == 0 else o.cols)))
                        for a, _ in self.creases]

    def true_pressure(self, scene: Any, t_s: float) -> np.ndarray:
        """(rows, cols) pressure (kPa) of the skin under each element at scene time ``t_s``."""
        o = self.options
        depth = scene.indentation_at(t_s, self.points_mm).reshape(o.rows, o.cols)
        return np.asarray(o.stiffness_kpa_per_mm * depth)

    def _crease(self, p_kpa: np.ndarray) -> np.ndarray:
        out = p_kpa.copy()
        o = self.options
        for axis, idx in self.creases:
            grid = p_kpa if axis == 0 else p_kpa.T
            lo, hi = max(0, idx - 2), idx + 3
            near = grid[lo:hi].max(0)  # load beside the fold, along it
            d = np.arange(len(near))
            spread = (near[None, :] * np.exp(-np.abs(d[:, None] - d[None, :]) / 3.0)).max(1)
            line = np.maximum(grid[idx], o.crease_gain * spread) + o.crease_preload_kpa
            if axis == 0:
                out[idx] = line
            else:
                out[:, idx] = line
        return out

    def sense(self, p_true_kpa: np.ndarray, elapsed_s: float, rng: np.random.Generator) \
            -> np.ndarray:
        """Raw counts (uint16) the mat reads for true pressure ``p_true_kpa``.

        Parameters
        ----------
        p_true_kpa
            (rows, cols) pressure on the skin, kPa.
        elapsed_s
            Time since the mat started (for the zero drift), s.
        rng
            Source of the element noise.
        """
        o = self.options
        p_kpa = self._crease(p_true_kpa) if self.creases else p_true_kpa
        p_kpa = np.minimum(p_kpa + self.drift_kpa_per_s * elapsed_s, self.range_kpa)
        counts = self.baseline + self.gain * p_kpa
        if o.noise_counts:
            counts = counts + o.noise_counts * rng.standard_normal(counts.shape)
        counts = np.minimum(counts, self.baseline + self.gain * self.range_kpa)
        counts = np.clip(np.round(counts), 0, 65534)
        counts[self.unused] = 0
        out: np.ndarray = counts.astype(np.uint16)
        return out

    def to_units(self, counts: np.ndarray, units: str) -> np.ndarray:
        """What a bridge sending pressure would send: counts calibrated to ``units``."""
        kpa = (np.asarray(counts, np.float64) - self.baseline) / self.gain
        out = (kpa / KPA_PER_UNIT[units]).astype(np.float32)
        out[self.unused] = np.nan
        return out

    def calibration_text(self, units: str = "psi") -> str:
        """The Chameleon-style calibration file of this mat (values in ``units``)."""
        levels_kpa = np.linspace(0.0, self.range_kpa, 5)
        pts = []
        for g, b in zip(self.gain.reshape(-1), self.baseline.reshape(-1), strict=True):
            pts.append([(float(lv / KPA_PER_UNIT[units]), float(b + g * lv))
                        for lv in levels_kpa])
        return format_calibration(self.baseline, pts,
                                  status=np.where(self.unused, 2, 0))


@dataclass(frozen=True)
class CsvTruth:
    """What :meth:`TactArrayEmulator.write_csv` wrote, to score an import against.

    Attributes
    ----------
    path
        The CSV file.
    start_s
        Scene time of the first frame, s.
    clock
        The mat computer's clock; its reading is the CSV's time column.
    frames
        Data lines written.
    missing_cells
        Cells left empty on purpose.
    """

    path: Path
    start_s: float
    clock: DeviceClock
    frames: int
    missing_cells: int

    def scene_time(self, csv_time_s: np.ndarray | float) -> np.ndarray:
        """Scene time (s) of CSV times (s)."""
        return np.asarray(self.clock.scene_time(csv_time_s))


#: The demo toucher's loop: (gesture, level, params).
_DEMO: tuple[tuple[str, str | None, dict[str, Any]], ...] = (
    ("press", "medium", {"fingers": "single"}), ("press", "high", {"fingers": "multi"}),
    ("hold", "medium", {}), ("press", "low", {"fingers": "multi"}), ("shake", None, {}))


class TactArrayEmulator(Emulator):
    """A TactArray behind a bridge, on the virtual scene (see the module docstring)."""

    plugin: ClassVar[str] = "tactarray"
    Options: ClassVar[type[EmulatorOptions]] = TactArrayOptions
    options: TactArrayOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        o = self.options
        #: no session scene: a private one (and a demo toucher, see ``demo``)
        self.private_scene = self.sim is None
        self.scene = self.own_scene(spacing_mm=2.0)
        seed = device_seed(o.seed, self.device)
        self.model = MatModel(o, seed)
        base = self.scene.default_clock(self.device)
        self.clock = DeviceClock(base.offset_s if o.offset_s is None else o.offset_s,
                                 base.drift_ppm if o.drift_ppm is None else o.drift_ppm)
        self.scene.register_clock(self.device, self.clock,
                                  Delivery(latency_ms=0.0, burst_ms=(0.0, 0.0),
                                           drop_prob=o.drop_prob))
        self.rng = np.random.default_rng(seed + 1)
        #: Faults injected so far, by kind (skip, duplicate, swap, size, shape, garbage_bytes).
        self.injected: Counter[str] = Counter()
        #: Frames sent (including duplicates and defective ones).
        self.sent = 0
        #: (counter, scene time s, sender time us) of every frame produced, newest last.
        self.history: deque[tuple[int, float, int]] = deque(maxlen=100_000)
        #: (counter, fault injected or "") of every frame produced, newest last.
        self.fault_log: deque[tuple[int, str]] = deque(maxlen=100_000)
        #: (counter, true pressure kPa) of the latest frames.
        self.truth: deque[tuple[int, np.ndarray]] = deque(maxlen=600)
        self._k: int | None = None
        self._device_t0_s = 0.0
        self._scene_t0_s = 0.0
        self._held: bytes | None = None
        self._demo_thread: threading.Thread | None = None

    # -- life cycle ----------------------------------------------------------------------

    def start(self) -> str:
        url = super().start()
        self.start_demo()
        return url

    def start_demo(self) -> None:
        """With its own scene and ``demo=1``: a virtual toucher presses the arm in a loop."""
        if self.private_scene and self.options.demo and self._demo_thread is None:
            self._demo_thread = threading.Thread(target=self._demo, name="tactarray-demo",
                                                 daemon=True)
            self._demo_thread.start()

    def schedule_demo(self, index: int, t_s: float) -> float:
        """Script demo trial ``index`` at scene time ``t_s``; return when the next may start."""
        from devices.sim.scene import TrialSpec

        gesture, level, params = _DEMO[index % len(_DEMO)]
        self.scene.begin_trial(TrialSpec(index, gesture, level, duration_s=4.0,
                                         params=params), at=t_s)
        self.scene.end_trial(at=t_s + 4.0)
        return t_s + 5.0

    def _demo(self) -> None:
        t = self.scene.now() + 0.2
        i = 0
        while not self.stopping.is_set():
            try:
                t = self.schedule_demo(i, t)
            except Exception:
                log.exception("tactarray emulator: demo trial %d failed", i)
                return
            i += 1
            while not self.stopping.is_set() and self.scene.now() < t - 2.0:
                self.stopping.wait(0.2)

    # -- frames --------------------------------------------------------------------------

    def frame_time(self, k: int) -> tuple[float, float]:
        """(scene time s, mat clock s) of frame ``k``."""
        d = self._device_t0_s + k / self.options.rate_hz
        return float(self.clock.scene_time(d)), d

    def make_frame(self, k: int) -> list[bytes]:
        """The bytes the bridge sends for frame ``k``, faults included (may be none)."""
        o = self.options
        t_scene, t_dev = self.frame_time(k)
        counter = (o.counter_start + k) & 0xFFFFFFFF
        t_us = round(t_dev * 1e6)
        p_true = self.model.true_pressure(self.scene, t_scene)
        counts = self.model.sense(p_true, t_scene - self._scene_t0_s, self.rng)
        self.history.append((counter, t_scene, t_us))
        self.truth.append((counter, p_true.astype(np.float32)))
        values: np.ndarray = counts if o.units == "counts" else self.model.to_units(counts,
                                                                                    o.units)
        rnd = self.rng.random(6)
        out: list[bytes] = []
        kind = ""
        if rnd[0] < o.garbage_prob:
            junk = self.rng.integers(0, 256, int(self.rng.integers(1, 64)), dtype=np.uint8)
            out.append(junk.tobytes())
            self.injected["garbage_bytes"] += len(junk)
        if rnd[1] < o.drop_prob:
            self.injected["skip"] += 1
            kind = "skip"
        elif rnd[2] < o.size_error_prob:
            self.injected["size"] += 1
            kind = "size"
            good = p.encode_frame(counter, t_us, values, o.units)
            payload = good[p.HEADER_SIZE:-4][:-2]  # one element short, length says so
            out.append(p.encode(counter, t_us, o.rows, o.cols, payload,
                                value_type=good[5], units=o.units))
        elif rnd[3] < o.shape_error_prob:
            self.injected["shape"] += 1
            kind = "shape"
            out.append(p.encode_frame(counter, t_us, np.ascontiguousarray(values.T), o.units))
        else:
            frame = p.encode_frame(counter, t_us, values, o.units)
            if self._held is None and rnd[4] < o.swap_prob:
                self.injected["swap"] += 1
                self._held = frame  # sent after the next good frame: out of order
                kind = "swap"
            else:
                out.append(frame)
                if rnd[5] < o.duplicate_prob:
                    self.injected["duplicate"] += 1
                    out.append(frame)
                    kind = "duplicate"
                if self._held is not None:
                    out.append(self._held)
                    self._held = None
        self.fault_log.append((counter, kind))
        return out

    def _stream(self, send: Callable[[bytes], None], poll: Callable[[], object]) -> None:
        """Produce frames in real (scene) time and hand them to ``send`` until stopping."""
        o = self.options
        if self._k is None:
            self._scene_t0_s = self.scene.now()
            self._device_t0_s = float(self.clock.device_time(self._scene_t0_s))
            self._k = 0
        else:  # a new connection: the mat kept running, frames nobody took are gone
            now_dev = float(self.clock.device_time(self.scene.now()))
            self._k = max(self._k, int(np.ceil((now_dev - self._device_t0_s) * o.rate_hz)))
        to_mono = self.scene.clock.to_monotonic_ns
        while not self.stopping.is_set():
            t_scene, _ = self.frame_time(self._k)
            if not self.sleep_until(to_mono(t_scene) / 1e9):
                return
            for chunk in self.make_frame(self._k):
                send(chunk)
                self.sent += 1
            self._k += 1
            poll()

    def serve(self) -> None:
        link = self.link
        assert link is not None

        def send(data: bytes) -> None:
            link.write(data, timeout_s=0.2)

        # the format is one-way: anything the driver sends is read and ignored
        self._stream(send, lambda: link.read(4096, 0.0))

    def send_udp(self, host: str, port: int) -> None:
        """Send frames as UDP datagrams to ``host:port`` until :attr:`stopping` is set."""
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_DGRAM) as sock:
            def send(data: bytes) -> None:
                try:
                    sock.sendto(data, (host, port))
                except OSError as err:  # nobody listening yet: the datagram is lost
                    log.debug("tactarray emulator: sendto %s:%d: %s", host, port, err)

            self._stream(send, lambda: None)

    # -- CSV export ----------------------------------------------------------------------

    def write_csv(self, path: str | Path, *, start_s: float, duration_s: float,
                  layout: p.CsvLayout | None = None, p_missing_cell: float = 0.0) -> CsvTruth:
        """Write a Chameleon-style CSV export of the mat, sampled offline from the scene.

        The time column is the mat computer's clock (:attr:`clock`: its offset and drift),
        as an export recorded there would carry.

        Parameters
        ----------
        path
            The file to write (refused if it exists).
        start_s, duration_s
            Scene time of the first frame and length of the export, s.
        layout
            Columns, header and units of the export.
        p_missing_cell
            Probability that an element cell is left empty (a damaged export).
        """
        lay = layout or p.CsvLayout(rows=self.options.rows, cols=self.options.cols)
        if (lay.rows, lay.cols) != (self.options.rows, self.options.cols):
            raise ValueError(f"layout is {lay.rows} x {lay.cols}, the emulated mat "
                             f"{self.options.rows} x {self.options.cols}")
        rate = self.options.rate_hz
        d0 = float(self.clock.device_time(start_s))
        n = int(duration_s * rate)
        rng = np.random.default_rng(self.rng.integers(2**32))
        width = lay.first_element_column + lay.elements
        missing = 0
        with open(path, "x", encoding="utf-8", newline="") as f:
            for line in lay.header_lines():
                f.write(line + "\n")
            for k in range(n):
                d = d0 + k / rate
                t = float(self.clock.scene_time(d))
                counts = self.model.sense(self.model.true_pressure(self.scene, t), t - start_s,
                                          rng)
                if lay.value_units == "counts":
                    cells = [str(int(v)) for v in lay.from_grid(counts)]
                else:
                    vals = np.nan_to_num(self.model.to_units(counts, lay.value_units))
                    cells = [f"{v:.5g}" for v in lay.from_grid(vals)]
                if p_missing_cell:
                    for i in np.flatnonzero(rng.random(len(cells)) < p_missing_cell):
                        cells[i] = ""
                        missing += 1
                row = [""] * width
                if lay.index_column is not None:
                    row[lay.index_column] = str(k)
                if lay.time_column is not None:
                    row[lay.time_column] = f"{d / lay.seconds_per_time_unit:.6f}"
                row[lay.first_element_column:] = cells
                f.write(lay.delimiter.join(row) + "\n")
        log.info("tactarray emulator: wrote %d frames to %s", n, path)
        return CsvTruth(Path(path), start_s, self.clock, n, missing)


# -- command line ---------------------------------------------------------------------------

def _options(args: argparse.Namespace) -> dict[str, Any]:
    opts: dict[str, Any] = {"seed": args.seed, "units": args.units}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: use KEY=VALUE (an option of sim://tactarray)")
        opts[key] = value
    return opts


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m devices.tactarray.emulator``: a reference sender of the bridge format."""
    ap = argparse.ArgumentParser(
        prog="python -m devices.tactarray.emulator",
        description="Emulated TactArray: sends touchrig's bridge frames (TCP server or UDP "
        "sender), or writes a Chameleon-style CSV or calibration file.")
    ap.add_argument("--port", type=int, help="listen for the driver on this TCP port")
    ap.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (0.0.0.0: every interface)")
    ap.add_argument("--udp", metavar="HOST:PORT", help="send UDP datagrams to touchrig here")
    ap.add_argument("--duration", type=float, help="stop after this many seconds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--units", default="counts", choices=["counts", *KPA_PER_UNIT])
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="any option of sim://tactarray (repeatable), e.g. drop_prob=0.01")
    ap.add_argument("--write-csv", metavar="FILE", help="write a CSV export and exit")
    ap.add_argument("--write-calibration", metavar="FILE",
                    help="write the emulated mat's calibration file and exit")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    emu = TactArrayEmulator(_options(args))
    if args.write_calibration:
        Path(args.write_calibration).write_text(emu.model.calibration_text())
        log.info("wrote %s", args.write_calibration)
    if args.write_csv:
        duration = args.duration or 60.0
        if emu.options.demo:
            t, i = 0.5, 0
            while t < duration:
                t, i = emu.schedule_demo(i, t), i + 1
        emu.write_csv(args.write_csv, start_s=0.0, duration_s=duration)
    if args.write_csv or args.write_calibration:
        return 0
    if args.duration:
        threading.Timer(args.duration, emu.stopping.set).start()
    emu.start_demo()
    try:
        if args.udp:
            host, _, port = args.udp.rpartition(":")
            log.info("sending bridge frames to udp://%s:%s", host, port)
            emu.send_udp(host.strip("[]"), int(port))
        elif args.port is not None:
            _serve_tcp(emu, args.host, args.port)
        else:
            ap.error("give --port N, --udp HOST:PORT, --write-csv or --write-calibration")
    except KeyboardInterrupt:
        log.info("stopped")
    finally:
        emu.stopping.set()
    return 0


def _serve_tcp(emu: TactArrayEmulator, host: str, port: int) -> None:
    with socket.create_server((host, port)) as server:
        server.settimeout(0.2)
        log.info("bridge listening on tcp://%s:%d", host, server.getsockname()[1])
        while not emu.stopping.is_set():
            try:
                conn, peer = server.accept()
            except TimeoutError:
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            log.info("driver connected from %s:%d", *peer[:2])
            emu.link = EmulatorLink(conn.fileno(), sock=conn)
            try:
                emu.serve()
            except LinkClosedError:
                log.info("driver disconnected")
            finally:
                emu.link.close()
                emu.link = None
            timebase.sleep(0.05)


if __name__ == "__main__":
    raise SystemExit(main())
