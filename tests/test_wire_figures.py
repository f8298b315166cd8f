"""End-to-end device values checked against figures from outside the code.

The other device tests compare a driver's output with its emulator's truth, through the same
protocol module on both sides: a wrong constant shared by encoder and decoder passes them.
Here the bytes on the line are decoded by the test itself, with the manual's formula written
out below, or the bytes are made by hand:

- ILD1402: ``x = (DV * 1.02 / 16368 - 0.01) * MR`` from the start of the measuring range
  (optoNCDT 1402 manual, digital output; /work/shared/reference/), SMR 50 mm, MR 100 mm;
  a value is two bytes ``1 D13..D7``, ``0 D6..D0``.
- trakSTAR: a word is ``int16(((MS << 7) | (LS & 0x7F)) << 2)``, a position
  ``w / 32768 * 36 in`` at the default scale, 25.4 mm to the inch (Bird protocol, the 3D
  Guidance manual's POSITION/ANGLES record: X, Y, Z, azimuth, elevation, roll).
- TactArray: a frame in touchrig's bridge format (README, "PPS TactArray"), packed here with
  ``struct`` and ``zlib.crc32``; 0.002 psi a count, 6.894757 kPa to the psi.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.base import Sample
from devices.registry import get_plugin
from devices.sim.scene import TrialSpec
from tests.device_contract import read_and_stop, read_for

INCH_MM = 25.4
KPA_PER_PSI = 6.894757293168


def _tap(obj: Any, attr: str) -> bytearray:
    """Record every ``bytes`` passed to ``obj.attr(data, ...)`` from now on."""
    wire = bytearray()
    real = getattr(obj, attr)

    def tapped(data: bytes, *args: Any, **kwargs: Any) -> Any:
        wire.extend(data)
        return real(data, *args, **kwargs)

    setattr(obj, attr, tapped)
    return wire


def _align(wire: list[Any], read: list[Any], n: int) -> int:
    """Index in ``read`` where the first ``n`` items of ``wire`` start (exact match)."""
    head = wire[:n]
    for i in range(len(read) - n + 1):
        if read[i:i + n] == head:
            return i
    raise AssertionError("the values read are not the values sent on the line")


# -- ILD1402 ---------------------------------------------------------------------------------


def _ild_manual_mm(dv: int) -> float | None:
    if dv > 16367:  # error codes (16368 and up) are not distances
        return None
    return 50.0 + (dv * 1.02 / 16368 - 0.01) * 100.0


def test_ild1402_distances_are_the_manuals_formula_of_the_bytes_on_the_line() -> None:
    dev = get_plugin("ild1402")("laser", "sim://ild1402?seed=2&boot_ms=0&burst_max_ms=4", {})
    with dev:
        em = dev.transport.emulator
        dev.start()
        em.scene.begin_trial(TrialSpec(0, "tap", "high", duration_s=1.5))
        time.sleep(0.05)
        wire = _tap(em, "_write")  # after start: only measurement values cross the line now
        samples: list[Sample] = []
        guard = time.monotonic() + 60  # a count, not a time: a loaded host sends late
        while len(wire) < 3000 and time.monotonic() < guard:
            samples += read_for(dev, 0.1)
        samples += read_and_stop(dev, 0.3)  # in flight, and what the driver held
        wire = bytearray(wire)  # what was sent while streaming (not the replies at stop)
    assert len(wire) >= 3000
    # hand decoding: a high byte (bit 7 set) then a low byte (bit 7 clear)
    start = next(i for i in range(len(wire) - 1) if wire[i] & 0x80 and not wire[i + 1] & 0x80)
    values = []
    for i in range(start, len(wire) - 1, 2):
        hi, lo = wire[i], wire[i + 1]
        if not (hi & 0x80 and not lo & 0x80):
            break  # a reply to the driver's stop commands
        values.append(((hi & 0x7F) << 7) | lo)
    raws = [s.payload["raw"] for s in samples]
    i0 = _align(values, raws, 100)
    checked = samples[i0:i0 + len(values)]
    distances = [s.payload["distance_mm"] for s in checked]
    assert len(checked) > 600 and sum(d is not None for d in distances) > 300
    assert np.ptp([d for d in distances if d is not None]) > 5, "the tap moves the target"
    for s, dv in zip(checked, values, strict=False):
        expected = _ild_manual_mm(dv)
        if expected is None:
            assert s.payload["distance_mm"] is None
        else:
            assert s.payload["distance_mm"] == pytest.approx(expected, abs=1e-9)


# -- trakSTAR --------------------------------------------------------------------------------


def _bird_word(ls: int, ms: int) -> int:
    v = (((ms << 7) | (ls & 0x7F)) << 2) & 0xFFFF
    return v - 0x10000 if v & 0x8000 else v


def test_trakstar_positions_are_the_bird_words_on_the_line() -> None:
    url = "sim://trakstar?seed=2&autoconfig_ms=30"
    dev = get_plugin("trakstar")("em", url, {"autoconfig_wait_s": 0.05, "rate_hz": 100,
                                             "format": "position_angles"})
    with dev:
        em = dev.transport.emulator
        em.scene.begin_trial(TrialSpec(0, "stroke", level="medium", direction="longitudinal",
                                       duration_s=2.0))
        dev.start()
        time.sleep(0.05)
        wire = _tap(em.link, "write")
        got: list[Sample] = []
        guard = time.monotonic() + 60  # a count, not a time
        while len(wire) < 12 * 60 and time.monotonic() < guard:
            got += read_for(dev, 0.1)
        got += read_and_stop(dev, 0.3)  # in flight, and what the driver held
        samples = [s for s in got if s.stream == "pose"]
        wire = bytearray(wire)
    # POSITION/ANGLES: 12 bytes a record, the phasing bit on its first byte only
    starts = [i for i, b in enumerate(wire) if b & 0x80]
    records = [wire[i:i + 12] for i in starts if i + 12 <= len(wire)]
    assert len(records) > 30
    assert all(not any(b & 0x80 for b in r[1:]) for r in records)
    words = [[_bird_word(r[k], r[k + 1]) for k in range(0, 12, 2)] for r in records]
    scale_mm = 36 * INCH_MM / 32768
    sent = [tuple(w * scale_mm for w in ws[:3]) for ws in words]
    read = [tuple(s.payload["position_mm"]) for s in samples]
    n = min(30, len(sent))
    i0 = _align(sent, read, n)
    assert np.ptp(np.array(read[i0:i0 + n]), axis=0).max() > 1, "the hand moved"
    for s, ws in zip(samples[i0:i0 + n], words, strict=False):
        az, el, roll = (w * 180.0 / 32768 for w in ws[3:6])
        # the sensor-to-transmitter rotation Rz(azimuth) Ry(elevation) Rx(roll), by scipy
        expected = Rotation.from_euler("ZYX", [az, el, roll], degrees=True)
        got = Rotation.from_quat(s.payload["orientation_xyzw"])
        assert (got.inv() * expected).magnitude() < 1e-6


# -- TactArray -------------------------------------------------------------------------------


def _trpm_frame(counter: int, sender_us: int, counts: np.ndarray) -> bytes:
    """A frame of the bridge format, by hand: header, header CRC, uint16 values, CRC."""
    rows, cols = counts.shape
    payload = b"".join(struct.pack("<H", int(v)) for v in counts.ravel())
    header = (b"TRPM" + bytes([1, 1, 0, 0]) + struct.pack("<I", counter)
              + struct.pack("<q", sender_us) + struct.pack("<HHI", rows, cols, len(payload)))
    assert len(header) == 28
    head = header + struct.pack("<I", zlib.crc32(header))
    body = head + payload
    return body + struct.pack("<I", zlib.crc32(body))


BASE_COUNTS = np.array([[0, 100, 250], [1000, 1525, 40]])


def _counts(counter: int) -> np.ndarray:
    return BASE_COUNTS + (counter - 7) % 5


def _sender_us(counter: int) -> int:
    return 1_000_000 + 34_130 * (counter - 7)


@pytest.fixture
def bridge() -> Iterator[int]:
    """A bridge on a loopback port streaming hand-made 2 x 3 frames (counter 7, 8, ...)."""
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve() -> None:
        conn, _ = server.accept()
        with conn:
            counter = 7
            while not stop.wait(0.034):
                try:
                    conn.sendall(_trpm_frame(counter, _sender_us(counter), _counts(counter)))
                except OSError:
                    return  # the driver closed the connection
                counter += 1

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield server.getsockname()[1]
    finally:
        stop.set()
        thread.join(5.0)
        server.close()


def test_tactarray_reads_a_hand_made_frame_in_kpa(bridge: int) -> None:
    dev = get_plugin("tactarray")("mat", f"tcp://127.0.0.1:{bridge}",
                                  {"rows": 2, "cols": 3, "first_frame_timeout_s": 3.0})
    with dev:
        dev.start()
        got: list[Sample] = []
        guard = time.monotonic() + 60  # a count, not a time
        while sum(s.stream == "pressure" for s in got) < 8 and time.monotonic() < guard:
            got += read_for(dev, 0.1)
    pressure = [s for s in got if s.stream == "pressure"]
    summary = [s for s in got if s.stream == "summary"]
    # the read may end between a frame's two samples
    assert len(pressure) >= 5 and abs(len(summary) - len(pressure)) <= 1
    seqs = [s.seq for s in pressure]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and seqs[0] >= 7
    for s in pressure:
        counts = _counts(s.seq)
        assert s.device_time_ns == _sender_us(s.seq) * 1000
        values = s.payload["values"]
        fields = list(s.payload["fields"])
        kpa = values[..., fields.index("pressure_kpa")]
        raw = values[..., fields.index("raw_counts")]
        np.testing.assert_array_equal(raw, counts)
        np.testing.assert_allclose(kpa, counts * 0.002 * KPA_PER_PSI, rtol=1e-6)
    for s in summary:
        kpa = _counts(s.payload["counter"]) * 0.002 * KPA_PER_PSI
        # the summary is rounded to 0.1 Pa
        assert s.payload["peak_pressure_kpa"] == pytest.approx(kpa.max(), abs=5.1e-5)
        assert s.payload["contact_elements"] == int((kpa >= 0.5).sum())
        # 3.05 psi is 1525 counts: the element at 1525 (+k) is at the range
        assert s.payload["saturated_elements"] == 1
