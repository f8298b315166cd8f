"""The ILD1402 driver against its emulator: the device contract, distances against the
scene's truth, status codes, the rate limit, wrong line speed and protocol, a silent port,
a pulled cable, damaged bytes, and the emulator's own protocol behaviour."""

from __future__ import annotations

import itertools
import json
import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from devices.base import Device, Sample
from devices.errors import (
    DeviceDisconnectedError,
    DeviceNotFoundError,
    DeviceProtocolError,
    DeviceTimeoutError,
    SettingsError,
)
from devices.ild1402 import protocol as p
from devices.ild1402.device import ILD1402
from devices.ild1402.emulator import ILD1402Emulator
from devices.registry import get_plugin
from devices.sim.scene import TrialSpec
from tests.device_contract import DeviceContract, read_for


class TestILD1402Contract(DeviceContract):
    PLUGIN = "ild1402"
    URL = "sim://ild1402?seed=1"
    SETTINGS = {}
    RATE_TOLERANCE = 0.3  # the machine is shared: be generous


def _make(url: str, name: str = "laser", **settings: Any) -> ILD1402:
    dev = get_plugin("ild1402")(name, url, settings)
    assert isinstance(dev, ILD1402)
    return dev



def _emulator(dev: Device) -> ILD1402Emulator:
    em = dev.transport.emulator
    assert isinstance(em, ILD1402Emulator)
    return em


def _statuses(samples: list[Sample]) -> set[str]:
    return {s.payload["status"] for s in samples}


@pytest.fixture
def pty_path() -> Iterator[str]:
    """A pseudo-terminal nobody answers on (a port with no sensor behind it)."""
    master, slave = os.openpty()
    try:
        yield os.ttyname(slave)
    finally:
        os.close(slave)
        os.close(master)


# -- stream, schema and time base ------------------------------------------------------------


def test_stream_is_laser_distance_at_the_measuring_rate_with_nulls_for_errors() -> None:
    dev = _make("sim://ild1402?seed=1")
    (spec,) = dev.describe()
    assert f"/{dev.name}/{spec.name}" == "/laser/distance"
    assert spec.rate_hz == 1500 and spec.units["distance_mm"] == "mm"
    doc = json.loads(spec.schema.data)
    assert doc["properties"]["distance_mm"]["type"] == ["number", "null"]
    assert set(doc["properties"]["status"]["enum"]) == {
        "ok", "no_object", "too_close", "too_far", "not_evaluable", "moving_towards",
        "moving_away"}
    encoded = spec.schema.encode({"distance_mm": None, "status": "too_far", "raw": 16374}, 5)
    assert json.loads(encoded)["distance_mm"] is None


def test_every_measurement_is_published_on_a_derived_time_base() -> None:
    with _make("sim://ild1402?seed=1&boot_ms=0") as dev:
        dev.start()
        samples = read_for(dev, 1.0)
    assert len(samples) > 1500 * 0.6
    assert all(s.device_time_derived for s in samples)
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "no value skipped at 115200 Bd"
    assert all(s.device_time_ns == s.seq * 1_000_000_000 // 1500 for s in samples)
    # host arrival is per read: USB-serial bursts show as runs of equal host times
    runs = [len(list(g)) for _, g in itertools.groupby(s.host_time_ns for s in samples)]
    assert max(runs) > 3


# -- what is measured ------------------------------------------------------------------------


def test_distances_match_the_scene_truth_while_the_hand_taps() -> None:
    with _make("sim://ild1402?seed=2&boot_ms=0&burst_max_ms=4") as dev:
        em = _emulator(dev)
        dev.start()
        em.scene.begin_trial(TrialSpec(0, "tap", "high", duration_s=2.5))
        samples = read_for(dev, 2.2)
    ok = [s for s in samples if s.payload["status"] == "ok"]
    assert len(ok) > 0.5 * len(samples)
    measured = np.array([s.payload["distance_mm"] for s in ok])
    assert np.ptp(measured) > 15, "the taps move the back of the hand along the beam"
    checked = 0
    errors = []
    for s in ok[:: max(1, len(ok) // 250)]:
        t = em.sample_scene_time(s.seq)
        truth = em.truth_mm(t)
        before, after = em.truth_mm(t - 0.004), em.truth_mm(t + 0.004)
        if max(abs(before - truth), abs(after - truth)) > 3.0:
            continue  # the beam jumps between surfaces here: interpolation smears it
        errors.append(s.payload["distance_mm"] - truth)
        checked += 1
    errors_mm = np.abs(errors)
    assert checked > 150
    assert np.max(errors_mm) < 0.1, "within noise (10 um), counts (6 um), interpolation"
    assert np.median(errors_mm) < 0.02


@pytest.mark.parametrize(("options", "status"), [
    ("x_mm=80&y_mm=10&standoff_mm=100", "too_far"),     # off the arm: the cushion, 164 mm
    ("x_mm=0&y_mm=10&standoff_mm=30", "too_close"),     # the arm 30 mm from the face
    ("x_mm=80&y_mm=10&standoff_mm=60", "ok"),           # off the arm: the cushion, 124 mm
])
def test_out_of_range_targets_give_the_sensors_status(options: str, status: str) -> None:
    with _make(f"sim://ild1402?seed=3&boot_ms=0&{options}") as dev:
        em = _emulator(dev)
        dev.start()
        samples = read_for(dev, 0.3)
        truth = em.truth_mm(em.sample_scene_time(samples[-1].seq))
    assert samples and _statuses(samples) == {status}
    raws = {s.payload["raw"] for s in samples}
    if status == "ok":
        cushion = em.beam_origin_mm[2] - em.scene.arm.bottom_z_mm
        assert truth == pytest.approx(cushion)
        assert np.mean([s.payload["distance_mm"] for s in samples]) == pytest.approx(
            truth, abs=0.01)
    else:
        assert raws == {p.STATUS_VALUES[p.Status(status)]}
        assert all(s.payload["distance_mm"] is None for s in samples)


def test_laser_off_measures_no_object() -> None:
    with _make("sim://ild1402?seed=3&boot_ms=0", laser=False) as dev:
        dev.start()
        samples = read_for(dev, 0.3)
        assert "LASER_OFF" in _emulator(dev).commands
    assert samples and _statuses(samples) == {"no_object"}


def test_averaging_reduces_the_noise() -> None:
    """The hand rests: the spread is the sensor's noise, 10 um alone, ~10/sqrt(32) averaged."""
    spread = {}
    for n in (1, 32):
        with _make("sim://ild1402?seed=4&boot_ms=0&noise_um=30", averaging=n) as dev:
            dev.start()
            samples = read_for(dev, 0.5)
        spread[n] = np.std([s.payload["distance_mm"] for s in samples[40:]])
    assert 0.020 < spread[1] < 0.040
    assert spread[32] < spread[1] / 3


# -- configuration -----------------------------------------------------------------------------


def test_another_rate_is_set_and_the_sensor_reboots_and_announces_itself() -> None:
    with _make("sim://ild1402?seed=5&boot_ms=100", rate_hz=1000) as dev:
        em = _emulator(dev)
        assert "SET_SCANRATE" in em.commands and em.reboots == 1
        assert dev.info["Scanrate"] == "1000Hz" and dev.info["Out Channel"] == "digital"
        assert dev.describe()[0].rate_hz == 1000
        dev.start()
        samples = read_for(dev, 1.0)
    assert 1000 * 0.6 < len(samples) < 1000 * 1.3
    assert samples[1].device_time_ns - samples[0].device_time_ns == 1_000_000


def test_a_slow_line_sends_every_nth_measurement() -> None:
    """1500 Hz over 9600 Bd: n = int(2*11*1500/9600) + 1 = 4, so 375 values a second."""
    with _make("sim://ild1402?seed=6&boot_ms=0&baudrate=9600", baudrate=9600) as dev:
        em = _emulator(dev)
        assert dev.describe()[0].rate_hz == 375
        dev.start()
        samples = read_for(dev, 1.0)
        skipped, sent = em.skipped_cycles, em.sent_values
    assert 375 * 0.6 < len(samples) / 1.0 < 375 * 1.3
    assert samples[1].device_time_ns - samples[0].device_time_ns == 4 * 1_000_000_000 // 1500
    assert skipped == pytest.approx(3 * sent, abs=6)
    assert dev.resolved_settings()["applied"]["divisor"] == 4


def test_ascii_output() -> None:
    with _make("sim://ild1402?seed=7&boot_ms=0", output_format="ascii") as dev:
        assert _emulator(dev).output_format == "ascii"
        dev.start()
        samples = read_for(dev, 0.5)
    assert len(samples) > 1500 * 0.5 * 0.6
    assert _statuses(samples) == {"ok"}


def test_the_1401_protocol_is_switched_to_1402() -> None:
    with _make("sim://ild1402?seed=8&boot_ms=50&protocol=1401") as dev:
        em = _emulator(dev)
        assert dev.switched_from_1401 and em.protocol == "1402"
        assert em.commands[0] == "SET_CIMODE_1402"
        dev.start()
        assert len(read_for(dev, 0.3)) > 200


def test_a_1401_sensor_is_refused_when_switching_is_off() -> None:
    dev = _make("sim://ild1402?seed=8&boot_ms=0&protocol=1401", switch_from_1401=False)
    with pytest.raises(DeviceProtocolError) as info:
        dev.open()
    assert "ILD1401" in str(info.value) and "switch_from_1401" in str(info.value)
    assert dev.state == "closed"


def test_wrong_baud_rate_is_a_clear_error_naming_the_setting() -> None:
    dev = _make("sim://ild1402?seed=9&boot_ms=0&baudrate=57600", name="laser")
    t0 = time.monotonic()
    with pytest.raises(DeviceProtocolError) as info:
        dev.open()
    assert time.monotonic() - t0 < 5
    msg = str(info.value)
    assert "laser" in msg and "settings.baudrate" in msg and "57600" in msg
    assert dev.state == "closed"


def test_a_sensor_that_never_answers_fails_in_bounded_time(pty_path: str) -> None:
    dev = _make(pty_path, name="mute", reply_timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeoutError) as info:
        dev.open()
    assert time.monotonic() - t0 < 4
    msg = str(info.value)
    assert "mute" in msg and "(setting: url)" in msg and "---R" in msg
    assert dev.state == "closed"


def test_a_baudrate_in_the_url_must_agree_with_the_setting(pty_path: str) -> None:
    with pytest.raises(SettingsError, match=r"baudrate=9600.*settings\.baudrate"):
        _make(f"serial://{pty_path}?baudrate=9600", baudrate=115200)
    assert _make(f"serial://{pty_path}?baudrate=9600", baudrate=9600).state == "closed"


def test_bad_settings_are_refused_naming_them() -> None:
    cls = get_plugin("ild1402")
    for bad, key in (({"rate_hz": 2000}, "rate_hz"), ({"baudrate": 12345}, "baudrate"),
                     ({"averaging_mode": "median", "averaging": 4}, "median")):
        with pytest.raises(SettingsError, match=key):
            cls("laser", "sim://ild1402", bad)


# -- faults ------------------------------------------------------------------------------------


def test_unplug_and_replug_reconnects_and_samples_resume() -> None:
    with _make("sim://ild1402?seed=10&boot_ms=50", rate_hz=750) as dev:
        em = _emulator(dev)
        dev.start()
        assert dev.read(1.0) is not None
        em.unplug()
        with pytest.raises(DeviceDisconnectedError):
            for _ in range(50):
                dev.read(0.1)
        with pytest.raises(DeviceNotFoundError, match="does not exist"):
            dev.reconnect()
        em.replug()  # the sensor restarts: analog output, stored rate kept
        dev.reconnect()
        assert em.output_channel == p.OUTPUT_RS422
        samples = read_for(dev, 0.5)
    assert len(samples) > 750 * 0.5 * 0.5
    assert samples[0].seq < 50, "a restarted sensor starts a new time base"


def test_a_silent_sensor_counts_as_gone_and_is_configured_again() -> None:
    with _make("sim://ild1402?seed=11&boot_ms=0", data_timeout_s=0.5) as dev:
        em = _emulator(dev)
        dev.start()
        assert read_for(dev, 0.2)
        em.output_channel = p.OUTPUT_ANALOG  # someone switched the output back to analog
        em.run = None
        t0 = time.monotonic()
        with pytest.raises(DeviceDisconnectedError, match="data_timeout_s"):
            for _ in range(40):
                dev.read(0.1)
        assert time.monotonic() - t0 < 2
        dev.reconnect()
        assert len(read_for(dev, 0.3)) > 200


def test_dropped_bytes_cost_one_value_each_and_show_as_gaps() -> None:
    with _make("sim://ild1402?seed=12&boot_ms=0&drop_byte_prob=0.003") as dev:
        em = _emulator(dev)
        dev.start()
        samples = read_for(dev, 1.5)
        em.run = None  # the sensor stops; what is in flight is still read
        samples += read_for(dev, 0.3)
        sent, dropped = em.sent_values, em.dropped_bytes
    seqs = [s.seq for s in samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    gaps = sum(b - a - 1 for a, b in itertools.pairwise(seqs))
    assert dropped > 5
    assert dropped - 3 <= gaps <= dropped
    assert abs(len(samples) + gaps - sent) <= 3
    assert all(p.is_valid_value(s.payload["raw"]) for s in samples)


def test_corrupted_bytes_never_crash_the_driver() -> None:
    with _make("sim://ild1402?seed=13&boot_ms=0&corrupt_byte_prob=0.02&drop_byte_prob=0.01") \
            as dev:
        dev.start()
        samples = read_for(dev, 1.0)
        stats = dev.parser_stats
    assert len(samples) > 1500 * 0.5
    assert stats["lost_values"] > 10 and stats["garbage_bytes"] > 10
    assert all(p.is_valid_value(s.payload["raw"]) for s in samples)
    assert all((s.payload["distance_mm"] is None) == (s.payload["status"] != "ok")
               for s in samples)


# -- the emulator's protocol -------------------------------------------------------------------


class _Raw:
    """A host talking to the emulator byte by byte."""

    def __init__(self, **options: Any) -> None:
        from devices.transport import open_transport

        self.em = ILD1402Emulator({"seed": 20, "boot_ms": 0, **options}, device="raw")
        url = self.em.start()
        self.t = open_transport(url, device="raw", serial_defaults={"baudrate": 115200})
        self.parser = p.StreamParser()
        self.events: list[p.Event] = []

    def send(self, data: bytes, wait_s: float = 0.2) -> list[p.Event]:
        self.t.write(data)
        end = time.monotonic() + wait_s
        got: list[p.Event] = []
        while time.monotonic() < end:
            got += self.parser.feed(self.t.read(65536, 0.05))
        return got

    def close(self) -> None:
        self.t.close()
        self.em.stop()


def _replies(events: list[p.Event]) -> list[p.Reply]:
    return [e for e in events if isinstance(e, p.Reply)]


def test_emulator_answers_the_driver_refuses_others_and_is_silent_until_rs422() -> None:
    raw = _Raw()
    try:
        time.sleep(0.05)
        raw.send(b"", 0.1)  # the power-up message
        (answer,) = [e for e in raw.send(p.PROTOCOL_QUERY) if isinstance(e, p.ProtocolAnswer)]
        assert answer.mode == 1402
        (r,) = _replies(raw.send(p.encode_command(p.Command.GET_SETTINGS)))
        assert r.error and r.error_code == p.ErrorCode.UNKNOWN_COMMAND
        (r,) = _replies(raw.send(p.encode_command(p.Command.SET_SCANRATE, 9)))
        assert r.error_code == p.ErrorCode.BAD_VALUE
        (r,) = _replies(raw.send(p.encode_command(p.Command.SET_OUTPUT_CHANNEL, 1, 1)))
        assert r.error_code == p.ErrorCode.INVALID_PARAMETER
        got = raw.send(p.encode_command(p.Command.DAT_OUT_ON))
        assert _replies(got) == [p.Reply(p.Command.DAT_OUT_ON)]
        assert not [e for e in got if isinstance(e, p.Word)], "analog output: silent"
        got = raw.send(p.encode_command(p.Command.SET_OUTPUT_CHANNEL, p.OUTPUT_RS422))
        assert _replies(got) == [p.Reply(p.Command.SET_OUTPUT_CHANNEL)]
        assert len([e for e in got if isinstance(e, p.Word)]) > 100
        # SET_SCANRATE: the reply, a reboot, the boot message with GET_INFO
        got = raw.send(p.encode_command(p.Command.SET_SCANRATE, p.scanrate_index(375)), 0.5)
        assert _replies(got)[0] == p.Reply(p.Command.SET_SCANRATE)
        assert any(isinstance(e, p.Banner) and e.text.startswith("CI140") for e in got)
        info = p.parse_info(_replies(got)[-1].text)
        assert info["Scanrate"] == "375Hz"
        assert raw.em.reboots == 1 and raw.em.refused == [
            (p.Command.GET_SETTINGS, 1), (p.Command.SET_SCANRATE, 2),
            (p.Command.SET_OUTPUT_CHANNEL, 3)]
    finally:
        raw.close()


def test_emulator_scrambles_what_it_sends_at_the_wrong_baud() -> None:
    raw = _Raw(baudrate=38400)
    try:
        got = raw.send(p.PROTOCOL_QUERY, 0.3)  # the host is at 115200: not understood
        assert not any(isinstance(e, p.ProtocolAnswer) for e in got)
        assert raw.em.deaf_bytes >= len(p.PROTOCOL_QUERY)
        raw.t.set_baudrate(38400)
        got = raw.send(p.PROTOCOL_QUERY, 0.3)
        assert any(isinstance(e, p.ProtocolAnswer) and e.mode == 1402 for e in got)
        raw.send(p.encode_command(p.Command.SET_OUTPUT_CHANNEL, 1), 0.1)
        raw.t.set_baudrate(115200)
        before = raw.em.scrambled_bytes
        time.sleep(0.2)
        assert raw.em.scrambled_bytes > before + 100
    finally:
        raw.close()


def test_emulator_cpu_at_1500_hz_while_the_hand_taps() -> None:
    """The emulator evaluates the scene every 4 ms, not at every measurement."""
    psutil = pytest.importorskip("psutil")
    with _make("sim://ild1402?seed=14&boot_ms=0") as dev:
        em = _emulator(dev)
        dev.start()
        em.scene.begin_trial(TrialSpec(0, "tap", "medium", duration_s=3.0))
        assert em._thread is not None
        native = em._thread.native_id

        def cpu_s() -> float:
            (th,) = [t for t in psutil.Process().threads() if t.id == native]
            return float(th.user_time + th.system_time)

        c0, w0 = cpu_s(), time.monotonic()
        e0 = em.scene_evaluations
        read_for(dev, 1.5)
        wall = time.monotonic() - w0
        share, evals_per_s = (cpu_s() - c0) / wall, (em.scene_evaluations - e0) / wall
    assert evals_per_s < 1000 / 4 * 1.1, "at most one ray cast per 4 ms of measuring time"
    assert share < 0.7, f"emulator thread used {share:.0%} of a core"
