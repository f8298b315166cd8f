"""The contract every device plugin passes against its emulator.

Subclass :class:`DeviceContract` in a test module, set ``PLUGIN``, ``URL`` and ``SETTINGS``,
and pytest collects every check for that plugin. To run the same checks on hardware, set the
environment variable ``TOUCHRIG_HW_<PLUGIN>`` (upper case, ``-`` as ``_``) to the instrument's
URL; without it the hardware variant is skipped with a reason.
"""

from __future__ import annotations

import itertools
import os
import time
from collections import defaultdict
from typing import Any, ClassVar

import pytest
from mcap.records import Channel, Schema

from devices.base import Device, Sample
from devices.errors import DeviceError, TransportURLError
from devices.registry import get_plugin
from processing.load import decode_message


def read_for(dev: Device, seconds: float) -> list[Sample]:
    """Every sample a started device gives within ``seconds``."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s = dev.read(0.1)
        if s is not None:
            out.append(s)
    return out


def read_and_stop(dev: Device, seconds: float) -> list[Sample]:
    """Every sample a started device gives within ``seconds``, then what it hands over when
    stopped: drivers that number values from arrival times (:mod:`devices.derived_time`)
    hold them ~1.5 s. The device is stopped (still open) afterwards."""
    out = read_for(dev, seconds)
    dev.stop()
    while True:
        try:
            s = dev.read(0.0)
        except DeviceError:  # nothing held any more
            return out
        if s is None:
            return out
        out.append(s)


class DeviceContract:
    """Checks of the device contract; subclasses name the plugin and the URL."""

    PLUGIN: ClassVar[str] = ""
    URL: ClassVar[str] = ""
    SETTINGS: ClassVar[dict[str, Any]] = {}
    #: Seconds to read in the rate check.
    READ_S: ClassVar[float] = 1.5
    #: Allowed shortfall of the achieved rate against nominal.
    RATE_TOLERANCE: ClassVar[float] = 0.15
    #: A setting name the plugin must refuse.
    BAD_SETTING: ClassVar[str] = "no_such_setting"

    def url(self) -> str:
        hw = os.environ.get("TOUCHRIG_HW_" + self.PLUGIN.upper().replace("-", "_"))
        return hw or self.URL

    def make(self, **settings: Any) -> Device:
        cls = get_plugin(self.PLUGIN)
        return cls("dut", self.url(), {**self.SETTINGS, **settings})

    def read_for(self, dev: Device, seconds: float) -> list[Sample]:
        return read_for(dev, seconds)

    # -- description -----------------------------------------------------------------------

    def test_describes_streams_before_open(self) -> None:
        dev = self.make()
        specs = dev.describe()
        assert specs, "a device publishes at least one stream"
        names = [s.name for s in specs]
        assert len(names) == len(set(names))
        for s in specs:
            assert s.schema.encoding in {"protobuf", "jsonschema"}, "every stream has a schema"
            assert s.schema.data
            assert s.rate_hz is None or s.rate_hz > 0
        assert dev.state == "closed"

    def test_unknown_setting_is_refused_with_the_allowed_ones(self) -> None:
        cls = get_plugin(self.PLUGIN)
        with pytest.raises(DeviceError) as info:
            cls("dut", self.url(), {**self.SETTINGS, self.BAD_SETTING: 1})
        msg = str(info.value)
        assert "dut" in msg and self.BAD_SETTING in msg
        for field in cls.Settings.model_fields:
            assert field in msg

    # -- life cycle --------------------------------------------------------------------------

    def test_reads_declared_streams_in_order(self) -> None:
        with self.make() as dev:
            declared = {s.name: s for s in dev.describe()}
            dev.start()
            samples = self.read_for(dev, self.READ_S)
        assert dev.state == "closed"
        by_stream: dict[str, list[Sample]] = defaultdict(list)
        for s in samples:
            assert s.stream in declared, f"undeclared stream {s.stream}"
            by_stream[s.stream].append(s)
        for name, spec in declared.items():
            got = by_stream[name]
            if spec.rate_hz is None:
                continue
            expected = spec.rate_hz * self.READ_S
            assert len(got) >= expected * (1 - self.RATE_TOLERANCE) - 2, (
                f"{name}: {len(got)} samples in {self.READ_S} s at nominal {spec.rate_hz} Hz")
            seqs = [s.seq for s in got]
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
            dev_t = [s.device_time_ns for s in got]
            assert all(b > a for a, b in itertools.pairwise(dev_t))
            host_t = [s.host_time_ns for s in got]
            assert all(b >= a for a, b in itertools.pairwise(host_t))
            assert abs(host_t[-1] - time.monotonic_ns()) < 10e9, "host time is monotonic_ns"

    def test_payloads_encode_and_decode_with_their_schema(self) -> None:
        with self.make() as dev:
            specs = {s.name: s for s in dev.describe()}
            dev.start()
            samples = self.read_for(dev, 0.5)
        seen = set()
        for s in samples:
            if s.stream in seen:
                continue
            seen.add(s.stream)
            spec = specs[s.stream]
            data = spec.schema.encode(s.payload, s.host_time_ns, spec.frame_id)
            schema = Schema(id=1, name=spec.schema.name, encoding=spec.schema.encoding,
                            data=spec.schema.data)
            channel = Channel(id=1, topic=f"/dut/{s.stream}", schema_id=1,
                              message_encoding=spec.schema.message_encoding, metadata={})
            decoded = decode_message(schema, channel, data)
            assert decoded is not None and not isinstance(decoded, bytes)
        assert seen, "no sample was read"

    def test_stop_then_start_again(self) -> None:
        with self.make() as dev:
            dev.start()
            assert self.read_for(dev, 0.3)
            dev.stop()
            assert dev.state == "open"
            dev.start()
            assert self.read_for(dev, 0.5)

    def test_read_before_start_is_an_error_naming_the_device(self) -> None:
        with self.make() as dev, pytest.raises(DeviceError, match="dut"):
            dev.read(0.05)

    def test_close_is_idempotent(self) -> None:
        dev = self.make()
        dev.open()
        dev.start()
        dev.close()
        dev.close()
        assert dev.state == "closed"

    def test_close_after_failed_open_is_safe(self) -> None:
        cls = get_plugin(self.PLUGIN)
        dev = cls("dut", "/dev/touchrig-no-such-port", dict(self.SETTINGS))
        with pytest.raises(DeviceError) as info:
            dev.open()
        assert "/dev/touchrig-no-such-port" in str(info.value)
        assert "touchrig devices" in str(info.value)
        dev.close()
        dev.close()
        assert dev.state == "closed"

    def test_unknown_url_option_is_refused_with_the_accepted_ones(self) -> None:
        if not self.URL.startswith("sim://"):
            pytest.skip("only sim:// URLs have emulator options")
        sep = "&" if "?" in self.URL else "?"
        dev = get_plugin(self.PLUGIN)("dut", self.URL + sep + "bogus_option=1",
                                      dict(self.SETTINGS))
        with pytest.raises(TransportURLError, match="accepted options: .*seed"):
            dev.open()
        assert dev.state == "closed"
