"""The ``can`` plugin on python-can's virtual bus, with a sender the test controls.

The sender is a second ``can.Bus(interface="virtual")`` on the same channel, sending frames
encoded with the same DBC (``tests/data/force_sensor.dbc``) through cantools. Each test uses
its own channel name, so tests do not hear each other.
"""

from __future__ import annotations

import ctypes.util
import importlib.util
import itertools
import json
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from acquire.config import RigError, parse_rig
from acquire.session import Session
from devices.base import Device, HasEvents, Sample
from devices.can.device import INTERFACES, CanBus
from devices.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceNotAvailableError,
    DeviceNotFoundError,
    SettingsError,
    TransportURLError,
)
from devices.registry import get_plugin
from processing.load import read_messages, scan
from tests.device_contract import DeviceContract

DBC = Path(__file__).parent / "data" / "force_sensor.dbc"
DB: Any = cantools.database.load_file(str(DBC))
FORCE = DB.get_message_by_name("ForceSensor")
ARM = DB.get_message_by_name("ArmJointState")
GRIPPER = DB.get_message_by_name("GripperCommand")
IMU = DB.get_message_by_name("ImuSample")

# socketcan error-frame classes (linux/can/error.h)
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_BUSOFF = 0x040
CAN_ERR_CRTL_RX_OVERFLOW = 0x01


def new_channel() -> str:
    return f"touchrig-test-{uuid.uuid4().hex[:10]}"


def force_values(counter: int) -> dict[str, Any]:
    """Physical values of a ForceSensor frame, a function of its rolling counter.

    Every value is a whole number of raw steps (scale 0.01 N; 0.02 N with -100 N offset).
    """
    c = counter % 256
    return {"force_x_n": (c - 128) * 0.25, "force_y_n": -3.5 + c * 0.01,
            "force_z_n": -100 + c * 4.02, "counter": c, "status": c % 4}


def arm_values(n: int) -> dict[str, Any]:
    return {"joint_angle_deg": -90 + (n % 180) * 0.999, "temperature_degc": 20 + (n % 40) * 0.5,
            "torque_nm": -12.3 + (n % 10), "load_fraction": (n % 100) * 0.004}


def encode(message: Any, values: dict[str, Any], **kwargs: Any) -> can.Message:
    """A python-can frame of a DBC message (python-can defaults to 29-bit ids: be explicit)."""
    return can.Message(arbitration_id=message.frame_id, is_extended_id=message.is_extended_frame,
                       data=message.encode(values), **kwargs)


def error_frame(error_class: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=error_class, is_extended_id=False, is_error_frame=True,
                       data=data)


@pytest.fixture
def channel() -> str:
    return new_channel()


@pytest.fixture
def sender(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def make(channel: str, name: str = "dut", url_options: str = "", **settings: Any) -> CanBus:
    settings.setdefault("dbc", str(DBC))
    url = f"can://virtual/{channel}" + (f"?{url_options}" if url_options else "")
    return CanBus(name, url, settings)


def collect(dev: Device, until: Callable[[list[Sample]], bool], timeout_s: float = 3.0,
            stream: str | None = None) -> list[Sample]:
    """Read samples (of ``stream``, or all) until ``until(samples)`` or the timeout."""
    out: list[Sample] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not until(out):
        s = dev.read(0.05)
        if s is not None and (stream is None or s.stream == stream):
            out.append(s)
    return out


def of(samples: list[Sample], stream: str) -> list[Sample]:
    return [s for s in samples if s.stream == stream]


class CyclicSender:
    """Sends every DBC message that has a cycle time at that rate, from a thread.

    Frames are scheduled on absolute deadlines, so the rate holds on a busy machine.
    ``sent[name]`` is the data of every frame sent, in order.
    """

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.cyclic = [m for m in DB.messages if m.cycle_time]
        self.sent: dict[str, list[bytes]] = {m.name: [] for m in self.cyclic}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-sender", daemon=True)

    def values(self, message: Any, n: int) -> dict[str, Any]:
        return force_values(n) if message is FORCE else arm_values(n)

    def _run(self) -> None:
        t0 = time.monotonic()
        n = dict.fromkeys(self.sent, 0)
        due = {m.name: t0 for m in self.cyclic}
        while not self._stop.is_set():
            for m in self.cyclic:
                if time.monotonic() >= due[m.name]:
                    msg = encode(m, self.values(m, n[m.name]))
                    self.bus.send(msg)
                    self.sent[m.name].append(bytes(msg.data))
                    n[m.name] += 1
                    due[m.name] += m.cycle_time / 1000.0
            self._stop.wait(max(0.0, min(due.values()) - time.monotonic()))

    def start(self) -> CyclicSender:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


# -- description ---------------------------------------------------------------------------


def test_streams_come_from_the_dbc_with_units_types_and_cycle_rates(channel: str) -> None:
    dev = make(channel)
    specs = {s.name: s for s in dev.describe()}
    assert list(specs) == ["frames", "ForceSensor", "ArmJointState", "GripperCommand",
                           "ImuSample", "status"]
    assert specs["frames"].rate_hz is None
    assert specs["ForceSensor"].rate_hz == pytest.approx(100.0)  # GenMsgCycleTime 10 ms
    assert specs["ArmJointState"].rate_hz == pytest.approx(50.0)
    assert specs["GripperCommand"].rate_hz is None  # no cycle time in the DBC
    assert specs["status"].rate_hz == pytest.approx(1.0)
    assert dict(specs["ForceSensor"].units) == {
        "force_x_n": "N", "force_y_n": "N", "force_z_n": "N", "counter": "", "status": ""}
    assert specs["ArmJointState"].units["temperature_degc"] == "degC"
    props = json.loads(specs["ForceSensor"].schema.data)["properties"]
    assert props["force_z_n"]["type"] == "number"
    assert "Normal force" in props["force_z_n"]["description"]
    assert props["counter"]["type"] == "integer"
    assert "1=overload" in props["status"]["description"]
    gripper = json.loads(specs["GripperCommand"].schema.data)["properties"]
    assert gripper["position_mm"]["type"] == ["number", "null"]  # multiplexed: may be absent
    assert gripper["mode"]["type"] == "integer"
    imu = json.loads(specs["ImuSample"].schema.data)
    assert imu["properties"]["accel_z_mps2"]["type"] == ["number", "null"]  # IEEE float: NaN
    # a signal called "timestamp" would clash with the payload's own timestamp
    assert "timestamp_signal" in imu["properties"] and imu["properties"]["timestamp"]["type"] \
        == "object"
    frames = json.loads(specs["frames"].schema.data)
    assert {"arbitration_id", "is_extended_id", "dlc", "data_hex", "is_error_frame",
            "is_remote_frame", "channel"} <= set(frames["required"])
    assert dev.state == "closed"


def test_without_a_dbc_only_frames_and_status_are_recorded(channel: str,
                                                          sender: can.BusABC) -> None:
    with get_plugin("can")("raw", f"can://virtual/{channel}") as dev:
        assert [s.name for s in dev.describe()] == ["frames", "status"]
        dev.start()
        sender.send(encode(FORCE, force_values(1)))
        got = collect(dev, lambda s: len(s) >= 1, stream="frames")
    assert got[0].payload["data_hex"] == FORCE.encode(force_values(1)).hex()


def test_message_and_signal_selection(channel: str, sender: can.BusABC) -> None:
    with make(channel, messages=["ForceSensor"], signals={"ForceSensor": ["force_z_n"]}) as dev:
        assert [s.name for s in dev.describe()] == ["frames", "ForceSensor", "status"]
        dev.start()
        sender.send(encode(ARM, arm_values(0)))
        sender.send(encode(FORCE, force_values(7)))
        got = collect(dev, lambda s: len(of(s, "ForceSensor")) >= 1)
    force = of(got, "ForceSensor")[0].payload
    assert force == {"frame_seq": 1, "force_z_n": pytest.approx(-100 + 7 * 4.02)}
    assert len(of(got, "frames")) == 2  # the arm frame is still recorded raw


def test_unknown_message_or_signal_names_what_the_dbc_has(channel: str) -> None:
    with pytest.raises(SettingsError) as info:
        make(channel, messages=["ForceSenser"])
    msg = str(info.value)
    assert "dut" in msg and "settings.messages" in msg and "ForceSenser" in msg
    assert "ArmJointState, ForceSensor, GripperCommand, ImuSample" in msg
    with pytest.raises(SettingsError, match=r"settings\.signals\.ForceSensor.*force_x_n"):
        make(channel, signals={"ForceSensor": ["fx"]})
    with pytest.raises(SettingsError, match="not an unscaled unsigned integer"):
        make(channel, sequence_signals={"ForceSensor": "force_z_n"})
    with pytest.raises(SettingsError, match="no DBC file is given"):
        get_plugin("can")("dut", f"can://virtual/{channel}", {"messages": ["ForceSensor"]})


# -- recording -------------------------------------------------------------------------------


def test_every_frame_is_recorded_in_order_with_sequence_numbers(channel: str,
                                                                sender: can.BusABC) -> None:
    sent: list[can.Message] = []
    for i in range(300):
        kind = i % 5
        if kind == 0:
            m = encode(FORCE, force_values(i))
        elif kind == 1:
            m = encode(ARM, arm_values(i))
        elif kind == 2:  # an 11-bit id the DBC does not know
            m = can.Message(arbitration_id=0x7A0 + i % 16, is_extended_id=False,
                            data=bytes([i % 256, 1, 2]))
        elif kind == 3:  # a 29-bit id the DBC does not know
            m = can.Message(arbitration_id=0x1ABC0000 + i, is_extended_id=True, data=b"")
        else:  # a remote frame asking for the force sensor
            m = can.Message(arbitration_id=FORCE.frame_id, is_extended_id=False,
                            is_remote_frame=True, dlc=8)
        sent.append(m)
    with make(channel) as dev:
        dev.start()
        t_before = time.time_ns()
        for m in sent:
            sender.send(m)
        t_after = time.time_ns()
        got = collect(dev, lambda s: len(s) >= len(sent), stream="frames")
        counts = dev.counts
    assert len(got) == len(sent)
    assert [s.seq for s in got] == list(range(len(sent)))
    for s, m in zip(got, sent, strict=True):
        p = s.payload
        assert p["arbitration_id"] == m.arbitration_id
        assert p["is_extended_id"] == m.is_extended_id
        assert p["is_remote_frame"] == m.is_remote_frame
        assert p["dlc"] == m.dlc
        assert p["data_hex"] == bytes(m.data).hex()
        assert p["is_error_frame"] is False and p["is_rx"] is True
        assert p["channel"] == channel
        # the virtual bus stamps time.time() at send(): host time, flagged as such
        assert t_before <= s.device_time_ns <= t_after + 1000
        assert s.device_time_derived
    assert all(b.device_time_ns >= a.device_time_ns for a, b in itertools.pairwise(got))
    assert all(b.host_time_ns >= a.host_time_ns for a, b in itertools.pairwise(got))
    assert counts["frames"] == 300 and counts["unknown_id_frames"] == 120
    assert counts["error_frames"] == 0 and counts["decode_errors"] == 0


def test_decoded_values_equal_the_physical_values_sent(channel: str, sender: can.BusABC) -> None:
    with make(channel) as dev:
        dev.start()
        sender.send(encode(FORCE, force_values(3)))
        sender.send(encode(ARM, arm_values(5)))
        sender.send(encode(GRIPPER, {"mode": 0, "position_mm": 12.34}))
        sender.send(encode(GRIPPER, {"mode": 1, "grip_force_n": 3.25}))
        sender.send(encode(IMU, {"accel_z_mps2": -9.80665, "timestamp": 123456}))
        sender.send(encode(IMU, {"accel_z_mps2": float("nan"), "timestamp": 7}))
        # the same id as ForceSensor, but 29-bit: another frame, not decoded as ForceSensor
        sender.send(can.Message(arbitration_id=FORCE.frame_id, is_extended_id=True,
                                data=FORCE.encode(force_values(9))))
        got = collect(dev, lambda s: len(of(s, "frames")) >= 7)
    decoded = [s for s in got if s.stream not in {"frames", "status"}]
    assert [s.stream for s in decoded] == ["ForceSensor", "ArmJointState", "GripperCommand",
                                           "GripperCommand", "ImuSample", "ImuSample"]
    force, arm, pos, grip, imu, imu_nan = (s.payload for s in decoded)
    assert force == {"frame_seq": 0, **{k: pytest.approx(v, abs=1e-9)
                                        for k, v in force_values(3).items()}}
    assert isinstance(force["counter"], int) and isinstance(force["status"], int)
    assert arm == {"frame_seq": 1, **{k: pytest.approx(v, abs=1e-9)
                                      for k, v in arm_values(5).items()}}
    assert pos == {"frame_seq": 2, "mode": 0, "position_mm": pytest.approx(12.34),
                   "grip_force_n": None}
    assert grip == {"frame_seq": 3, "mode": 1, "position_mm": None,
                    "grip_force_n": pytest.approx(3.25)}
    assert imu["accel_z_mps2"] == pytest.approx(-9.80665, rel=1e-6)  # float32 on the wire
    assert imu["timestamp_signal"] == 123456
    assert imu_nan["accel_z_mps2"] is None  # NaN is not JSON
    assert [s.seq for s in decoded if s.stream == "GripperCommand"] == [0, 1]
    extended = of(got, "frames")[-1].payload
    assert extended["is_extended_id"] is True and extended["arbitration_id"] == 0x100
    assert dev.counts["unknown_id_frames"] == 1


def test_a_rolling_counter_signal_makes_bus_losses_sequence_gaps(channel: str,
                                                                sender: can.BusABC) -> None:
    counters = [253, 254, 255, 0, 1, 3, 4]  # 2 was lost on the bus; 255 -> 0 wraps
    with make(channel, sequence_signals={"ForceSensor": "counter"}) as dev:
        dev.start()
        for c in counters:
            sender.send(encode(FORCE, force_values(c)))
        got = collect(dev, lambda s: len(s) >= len(counters), stream="ForceSensor")
    assert [s.seq for s in got] == [253, 254, 255, 256, 257, 259, 260]


def test_receive_filters_are_applied(channel: str, sender: can.BusABC) -> None:
    with make(channel, filters=[{"can_id": "0x100", "can_mask": 0x7FF, "extended": False}]) \
            as dev:
        dev.start()
        sender.send(encode(ARM, arm_values(0)))
        sender.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
        sender.send(encode(FORCE, force_values(1)))
        got = collect(dev, lambda s: False, timeout_s=0.3, stream="frames")
    assert [s.payload["arbitration_id"] for s in got] == [0x100]
    assert of(got, "frames")[0].payload["is_extended_id"] is False


def test_frames_too_short_for_their_message_are_decode_errors(channel: str,
                                                              sender: can.BusABC) -> None:
    with make(channel, status_interval_s=0.1) as dev:
        dev.start()
        sender.send(can.Message(arbitration_id=FORCE.frame_id, is_extended_id=False,
                                data=b"\x01\x02\x03"))
        got = collect(dev, lambda s: len(s) >= 1, stream="frames")
        events = dev.pop_events()
    assert got[0].payload["data_hex"] == "010203"
    err = next(e for e in events if e["kind"] == "can_decode_error")
    assert err["message"] == "ForceSensor" and err["data_hex"] == "010203"


def test_host_and_hardware_time_are_flagged(channel: str, sender: can.BusABC) -> None:
    assert INTERFACES["virtual"].hardware_time is False
    assert INTERFACES["socketcan"].hardware_time is False  # kernel software timestamp
    assert all(INTERFACES[i].hardware_time for i in ("pcan", "kvaser", "vector", "ixxat"))
    with make(channel, timestamps="hardware") as dev:
        assert dev.timestamp_source == "hardware"
        dev.start()
        sender.send(encode(FORCE, force_values(0)))
        got = collect(dev, lambda s: len(s) >= 1, stream="frames")
        settings = dev.resolved_settings()
    assert got[0].device_time_derived is False
    assert settings["applied"]["timestamp_source"] == "hardware"
    assert len(settings["applied"]["dbc_sha256"]) == 64


# -- bus health ----------------------------------------------------------------------------


def test_error_frames_are_counted_and_reported_as_events(channel: str,
                                                         sender: can.BusABC) -> None:
    with make(channel, status_interval_s=0.2) as dev:
        assert isinstance(dev, HasEvents)
        dev.start()
        for _ in range(20):
            sender.send(error_frame(CAN_ERR_PROT, bytes([0, 0, 0x08, 0, 0, 0, 0, 0])))
        sender.send(error_frame(CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_OVERFLOW, 0, 0, 0, 0,
                                                     0, 0])))
        sender.send(encode(FORCE, force_values(0)))
        got = collect(dev, lambda s: len(of(s, "ForceSensor")) >= 1)
        status = collect(dev, lambda s: len(s) >= 1, stream="status")
        dev.stop()  # folds the remaining repeats into one last event
        events = dev.pop_events()
    frames = of(got, "frames")
    assert sum(s.payload["is_error_frame"] for s in frames) == 21  # recorded, not dropped
    assert status[0].payload["error_frames"] == 21
    assert status[0].payload["overruns"] == 1
    errors = [e for e in events if e["kind"] == "can_error_frame"]
    assert sum(e["count"] for e in errors) == 21
    assert len(errors) <= 3, "repeats are folded, the event stream is not flooded"
    assert errors[0]["classes"] == "protocol" and errors[-1]["total"] == 21
    overrun = next(e for e in events if e["kind"] == "can_overrun")
    assert overrun["source"] == "error frame"
    assert all("device" not in e and "kind" in e for e in events)  # the session adds device


def test_bus_off_raises_disconnected_after_the_frames_and_reconnect_resumes(
        channel: str, sender: can.BusABC) -> None:
    with make(channel, name="arm-bus") as dev:
        dev.start()
        sender.send(encode(FORCE, force_values(1)))
        sender.send(error_frame(CAN_ERR_BUSOFF))
        got = collect(dev, lambda s: len(s) >= 2, stream="frames")
        assert got[1].payload["is_error_frame"] is True
        with pytest.raises(DeviceDisconnectedError, match="arm-bus.*bus-off"):
            for _ in range(10):
                dev.read(0.05)
        events = dev.pop_events()
        assert any(e["kind"] == "can_bus_off" for e in events)
        dev.reconnect()
        sender.send(encode(FORCE, force_values(2)))
        again = collect(dev, lambda s: len(s) >= 1, stream="frames")
    assert again[0].seq == 2, "sequence numbers continue across the reconnect"


def test_bus_state_error_is_bus_off(channel: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from can.interfaces.virtual import VirtualBus

    with make(channel, status_interval_s=0.1) as dev:
        dev.start()
        assert collect(dev, lambda s: len(s) >= 1, stream="status")[0].payload["state"] \
            == "active"
        monkeypatch.setattr(VirtualBus, "state", property(lambda self: can.BusState.ERROR))
        with pytest.raises(DeviceDisconnectedError, match="bus-off"):
            for _ in range(20):
                dev.read(0.05)
        events = dev.pop_events()
    assert {"can_bus_state", "can_bus_off"} <= {e["kind"] for e in events}


def test_an_interface_that_goes_away_is_a_disconnect(channel: str, sender: can.BusABC) -> None:
    with make(channel, max_consecutive_errors=3) as dev:
        dev.start()
        sender.send(encode(FORCE, force_values(1)))
        assert collect(dev, lambda s: len(s) >= 1, stream="frames")
        assert dev._bus is not None
        dev._bus.shutdown()  # the adapter vanishes
        t0 = time.monotonic()
        with pytest.raises(DeviceDisconnectedError, match="dut.*3 receives in a row") as info:
            for _ in range(20):
                dev.read(0.05)
        assert time.monotonic() - t0 < 1.0
        assert "closed bus" in str(info.value)
        events = dev.pop_events()
        assert sum(e["count"] for e in events if e["kind"] == "can_bus_error") == 3
        dev.reconnect()
        sender.send(encode(FORCE, force_values(2)))
        assert collect(dev, lambda s: len(s) >= 1, stream="ForceSensor")


# -- bad input -------------------------------------------------------------------------------


def test_missing_dbc_names_the_file_and_the_setting(channel: str, tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "bus.dbc"
    with pytest.raises(SettingsError) as info:
        make(channel, dbc=str(missing))
    msg = str(info.value)
    assert "dut" in msg and str(missing) in msg and "settings.dbc" in msg
    assert "does not exist" in msg and "working directory" in msg


def test_invalid_dbc_names_the_file_and_the_setting(channel: str, tmp_path: Path) -> None:
    bad = tmp_path / "broken.dbc"
    bad.write_text(DBC.read_text().replace("BO_ 512 GripperCommand: 3 PC",
                                           "BO_ 512 GripperCommand 3 PC"))
    with pytest.raises(SettingsError) as info:
        make(channel, dbc=str(bad))
    msg = str(info.value)
    assert str(bad) in msg and "not a valid DBC" in msg and "settings.dbc" in msg
    assert "line" in msg  # cantools' position of the syntax error


def test_touchrig_check_reports_a_missing_dbc_at_its_line(channel: str) -> None:
    text = f"""\
name: t
devices:
  - name: bus
    plugin: can
    url: can://virtual/{channel}
    settings: {{dbc: /no/such/bus.dbc}}
"""
    with pytest.raises(RigError) as info:
        parse_rig(text, file="rig.yaml")
    msg = str(info.value)
    assert "rig.yaml:6" in msg and "devices[0].settings.dbc" in msg
    assert "/no/such/bus.dbc" in msg and "does not exist" in msg


def test_unknown_url_option_is_refused_with_the_accepted_ones(channel: str) -> None:
    with pytest.raises(TransportURLError) as info:
        make(channel, url_options="bitrate=500000&bitrat=250000")
    err = info.value
    assert isinstance(err, DeviceError), "the session reports it as a device error"
    msg = str(err)
    assert "dut" in msg and "bitrat" in msg and "url" in msg
    assert "accepted options: app_name, baudrate, bitrate, data_bitrate, fd, serial, " \
           "tty_baudrate" in msg
    with pytest.raises(TransportURLError, match="bitrate='fast' must be an integer"):
        make(channel, url_options="bitrate=fast")
    with pytest.raises(TransportURLError, match="no channel"):
        get_plugin("can")("dut", "can://virtual/", {})


def test_bitrate_given_twice_differently_is_refused(channel: str) -> None:
    with pytest.raises(SettingsError, match=r"500000 in the URL but 250000.*settings\.bitrate"):
        make(channel, url_options="bitrate=500000", bitrate=250000)
    dev = make(channel, url_options="bitrate=500000", bitrate=500000, fd=False)
    assert dev.resolved_settings()["applied"]["bus_options"] == {"bitrate": 500000, "fd": False}


def test_unknown_interface_is_refused_with_the_valid_ones() -> None:
    with pytest.raises(TransportURLError) as info:
        get_plugin("can")("dut", "can://peak/PCAN_USBBUS1", {})
    msg = str(info.value)
    assert "dut" in msg and "'peak'" in msg and "url (interface)" in msg
    assert "pcan" in msg and "socketcan" in msg and "virtual" in msg


@pytest.mark.skipif(ctypes.util.find_library("pcanbasic") is not None,
                    reason="the PCAN-Basic library is installed here")
def test_missing_pcan_library_names_the_interface_and_what_to_install() -> None:
    dev = get_plugin("can")("force", "can://pcan/PCAN_USBBUS1?bitrate=500000", {})
    with pytest.raises(DeviceNotAvailableError) as info:
        dev.open()
    msg = str(info.value)
    assert "force" in msg and "url (interface 'pcan')" in msg
    assert "PCAN-Basic" in msg and "touchrig devices" in msg
    assert dev.state == "closed"


@pytest.mark.skipif(importlib.util.find_spec("gs_usb") is not None,
                    reason="the gs_usb package is installed here")
def test_missing_driver_package_names_the_pip_install() -> None:
    dev = get_plugin("can")("force", "can://gs_usb/0", {})
    with pytest.raises(DeviceNotAvailableError, match=r"interface 'gs_usb'.*pip install gs_usb"):
        dev.open()


def test_no_url_names_can_urls() -> None:
    with pytest.raises(DeviceError, match=r"can://socketcan/can0"):
        CanBus("dut", None, {})


# -- the shared contract ---------------------------------------------------------------------

CONTRACT_CHANNEL = new_channel()


class TestCanContract(DeviceContract):
    """The device contract on a virtual bus with a sender at the DBC's cycle rates."""

    PLUGIN = "can"
    URL = f"can://virtual/{CONTRACT_CHANNEL}?bitrate=500000"
    SETTINGS = {"dbc": str(DBC), "status_interval_s": 0.5}

    @pytest.fixture(autouse=True, scope="class")
    @classmethod
    def _traffic(cls) -> Iterator[CyclicSender]:
        sender = CyclicSender(CONTRACT_CHANNEL).start()
        yield sender
        sender.stop()

    def test_close_after_failed_open_is_safe(self) -> None:
        """The contract opens a missing serial port as the URL; a CAN URL names interface and
        channel instead, so the CAN equivalent is python-can's ``serial`` interface on a port
        that does not exist: the same failure, through python-can."""
        dev = get_plugin(self.PLUGIN)("dut", "can://serial//dev/touchrig-no-such-port",
                                      dict(self.SETTINGS))
        with pytest.raises(DeviceNotFoundError) as info:
            dev.open()
        assert "/dev/touchrig-no-such-port" in str(info.value)
        assert "touchrig devices" in str(info.value)
        dev.close()
        dev.close()
        assert dev.state == "closed"

    def test_unknown_url_option_is_refused_with_the_accepted_ones(self) -> None:
        """The contract checks emulator options of ``sim://`` URLs only. ``can://`` options
        belong to this plugin, which refuses unknown ones when the device is created (like a
        bad setting), before any bus is opened."""
        with pytest.raises(TransportURLError, match="accepted options: .*bitrate") as info:
            get_plugin(self.PLUGIN)("dut", self.URL + "&bogus_option=1", dict(self.SETTINGS))
        assert "dut" in str(info.value) and "bogus_option" in str(info.value)

    def test_unknown_interface_is_refused(self) -> None:
        """The CAN counterpart of a port that does not exist: an interface python-can lacks."""
        with pytest.raises(TransportURLError, match="no interface 'nosuchcan'.*virtual"):
            get_plugin(self.PLUGIN)("dut", "can://nosuchcan/0", dict(self.SETTINGS))


# -- end to end ----------------------------------------------------------------------------


def test_session_records_frames_decoded_streams_and_bus_events(tmp_path: Path) -> None:
    chan = new_channel()
    rig = parse_rig(f"""
name: can-e2e
session: {{flush_interval_s: 0.2}}
devices:
  - name: bus
    plugin: can
    url: can://virtual/{chan}?bitrate=500000
    settings:
      dbc: {DBC}
      messages: [ForceSensor, ArmJointState]
      sequence_signals: {{ForceSensor: counter}}
      status_interval_s: 0.5
""")
    traffic = CyclicSender(chan).start()
    extra = can.Bus(interface="virtual", channel=chan)
    ticks: list[int] = []

    def tick(session: Session) -> None:
        if not ticks:  # once, while recording
            extra.send(can.Message(arbitration_id=0x7AB, is_extended_id=False, data=b"\xff"))
            extra.send(error_frame(CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_OVERFLOW]) +
                                   bytes(6)))
        ticks.append(1)

    try:
        res = Session(rig, out_dir=tmp_path, duration_s=1.5, auto=True).run(on_tick=tick)
    finally:
        traffic.stop()
        extra.shutdown()
    assert res.ok, res.failures
    summary = scan(res.path)
    assert summary.finalized
    streams = {s.topic: s for s in summary.streams}
    assert {"/bus/frames", "/bus/ForceSensor", "/bus/ArmJointState", "/bus/status"} <= \
        set(streams)
    assert "/bus/GripperCommand" not in streams
    force = streams["/bus/ForceSensor"]
    assert force.count >= 100 and force.dropped == 0 and force.nominal_rate_hz == 100.0
    assert 80 < force.rate_hz < 120
    assert streams["/bus/ArmJointState"].count >= 50

    frames = list(read_messages(res.path, ["/bus/frames"]))
    assert [m.sequence for m in frames] == list(range(len(frames)))
    assert any(m.message["arbitration_id"] == 0x7AB for m in frames)
    assert sum(m.message["is_error_frame"] for m in frames) == 1
    # the force frames on the file are a contiguous run of what the sender sent
    sent = [d.hex() for d in traffic.sent["ForceSensor"]]
    recorded = [m.message["data_hex"] for m in frames if m.message["arbitration_id"] == 0x100]
    first = sent.index(recorded[0])
    assert recorded == sent[first:first + len(recorded)]

    decoded = list(read_messages(res.path, ["/bus/ForceSensor"]))
    # each frame is two samples (frames, then ForceSensor); the session stops reading between
    # them at most once, at the very end
    assert len(recorded) - 1 <= len(decoded) <= len(recorded)
    by_seq = {m.sequence: m.message for m in frames}
    for m in decoded:
        p = m.message
        assert p["counter"] == m.sequence % 256  # the sensor's own counter is the sequence
        for key, value in force_values(p["counter"]).items():
            assert p[key] == pytest.approx(value, abs=1e-9)
        assert by_seq[p["frame_seq"]]["data_hex"] == FORCE.encode(force_values(p["counter"])) \
            .hex()
        assert {"sec", "nsec"} <= set(p["timestamp"])

    kinds = [e["kind"] for e in summary.events]
    assert "can_error_frame" in kinds and "can_overrun" in kinds
    error = next(e for e in summary.events if e["kind"] == "can_error_frame")
    assert error["device"] == "bus" and error["classes"] == "controller"
    status = [m.message for m in read_messages(res.path, ["/bus/status"])]
    assert status[-1]["error_frames"] == 1 and status[-1]["unknown_id_frames"] >= 1
    assert "bus/force_sensor.dbc" in summary.attachments
    applied = json.loads(summary.metadata["device/bus"]["settings"])["applied"]
    assert applied["interface"] == "virtual" and applied["timestamp_source"] == "host"
