"""The contract every device plugin passes against its emulator (or its stand-in).

Subclass :class:`DeviceContract` in a test module, set ``PLUGIN``, ``URL`` and ``SETTINGS``,
and pytest collects every check for that plugin. A plugin that runs in-process (``truth``)
gives its context through :meth:`DeviceContract.device_kwargs`.

Setting the environment variable ``TOUCHRIG_HW_<PLUGIN>`` (upper case, ``-`` as ``_``) to an
instrument's URL runs the same checks against that URL instead of ``URL``; no hardware has
been run this way yet.

Every decoded payload is compared with what was encoded (:func:`check_decoded`, per schema,
with the schema's documented units), and every stream's samples are checked for order, with
or without a nominal rate.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections import defaultdict
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import pytest
from mcap.records import Channel, Schema

from devices.base import Device, Sample
from devices.errors import DeviceError, TransportURLError
from devices.registry import get_plugin
from devices.schemas import Encoded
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


def _plain(value: Any) -> Any:
    """A payload value as JSON would give it back: lists, dicts, Python scalars."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _same(got: Any, want: Any, where: str = "payload") -> None:
    """Assert two plain values are equal (floats exactly, NaN equal to NaN)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), f"{where}: keys differ"
        for k in want:
            _same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: lengths differ"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _same(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and math.isnan(want):
        assert isinstance(got, float) and math.isnan(got), f"{where}: {got!r} is not NaN"
    else:
        assert got == want, f"{where}: decoded {got!r}, encoded {want!r}"


def _ns(stamp: Any) -> int:
    return int(stamp.seconds) * 1_000_000_000 + int(stamp.nanos)


#: Raw image encodings by (dtype, channels), as foxglove.RawImage names them.
_RAW = {("uint16", 1): "16UC1", ("uint8", 1): "mono8", ("uint8", 3): {"rgb8", "bgr8"},
        ("float32", 1): "32FC1"}


def check_decoded(schema_name: str, decoded: Any, payload: Any, timestamp_ns: int,
                  frame_id: str) -> None:
    """Assert that ``decoded`` carries ``payload``, per the schema's documented mapping.

    JSON messages are the payload plus ``timestamp``; Foxglove messages carry positions and
    translations in metres (payloads in mm), images as their bytes, grids as float32 cells.
    An unknown schema fails: add its mapping here.
    """
    if isinstance(payload, Encoded):
        return  # bytes recorded elsewhere, written as they are (checked by their plugin)
    if isinstance(decoded, dict):  # JSON
        sec, nsec = divmod(timestamp_ns, 1_000_000_000)
        _same(decoded, {"timestamp": {"sec": sec, "nsec": nsec}, **_plain(payload)})
        return
    assert _ns(decoded.timestamp) == timestamp_ns
    if schema_name == "foxglove.PoseInFrame":
        assert decoded.frame_id == frame_id
        pos = decoded.pose.position
        assert [pos.x, pos.y, pos.z] == pytest.approx(
            [v / 1000.0 for v in payload["position_mm"]], abs=1e-12)
        o = decoded.pose.orientation
        assert [o.x, o.y, o.z, o.w] == pytest.approx(list(payload["orientation_xyzw"]))
    elif schema_name == "foxglove.FrameTransform":
        assert (decoded.parent_frame_id, decoded.child_frame_id) == (payload["parent"],
                                                                     payload["child"])
        tr, r = decoded.translation, decoded.rotation
        assert [tr.x, tr.y, tr.z] == pytest.approx(
            [v / 1000.0 for v in payload["translation_mm"]], abs=1e-12)
        assert [r.x, r.y, r.z, r.w] == pytest.approx(list(payload["rotation_xyzw"]))
    elif schema_name == "foxglove.RawImage":
        arr = np.ascontiguousarray(payload)
        channels = 1 if arr.ndim == 2 else arr.shape[2]
        assert (decoded.width, decoded.height) == (arr.shape[1], arr.shape[0])
        allowed = _RAW[(arr.dtype.name, channels)]
        assert decoded.encoding in ({allowed} if isinstance(allowed, str) else allowed)
        assert decoded.step == arr.shape[1] * channels * arr.dtype.itemsize
        assert decoded.data == arr.tobytes() and decoded.frame_id == frame_id
    elif schema_name == "foxglove.CompressedImage":
        data = getattr(payload, "data", payload)  # a recording hands out its ColorFrame
        assert decoded.data == bytes(data) and decoded.frame_id == frame_id
    elif schema_name == "foxglove.CameraCalibration":
        assert (decoded.width, decoded.height) == (payload["width"], payload["height"])
        assert list(decoded.K) == pytest.approx(list(payload["K"]))
        assert list(decoded.D) == pytest.approx(list(payload.get("D", [])))
    elif schema_name == "foxglove.Grid":
        values = np.asarray(payload["values"], dtype=np.float32)
        values = values[..., None] if values.ndim == 2 else values
        rows, cols, nf = values.shape
        assert decoded.column_count == cols and decoded.cell_stride == 4 * nf
        assert [f.name for f in decoded.fields] == list(payload.get("fields", [])) or nf == 1
        cells = np.frombuffer(decoded.data, dtype="<f4").reshape(rows, cols, nf)
        np.testing.assert_array_equal(cells, values)
    elif schema_name == "foxglove.Log":
        assert decoded.message == str(payload["message"])
    else:
        raise AssertionError(f"the contract cannot compare schema {schema_name}: add it to "
                             "tests/device_contract.py:check_decoded")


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

    #: Samples compared per stream in the payload check.
    PAYLOADS_PER_STREAM: ClassVar[int] = 5

    def device_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the device beyond name, URL and settings (``sim=``)."""
        return {}

    def url(self) -> str:
        hw = os.environ.get("TOUCHRIG_HW_" + self.PLUGIN.upper().replace("-", "_"))
        return hw or self.URL

    def make(self, **settings: Any) -> Device:
        cls = get_plugin(self.PLUGIN)
        return cls("dut", self.url(), {**self.SETTINGS, **settings}, **self.device_kwargs())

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
            # a count, not a time: a loaded host reads late, so top up (bounded) until every
            # rated stream has what READ_S of its nominal rate gives; the rate itself is
            # checked on device time by each plugin's own tests
            guard = time.monotonic() + 30
            while dev.state == "started" and time.monotonic() < guard and any(
                    sum(x.stream == n for x in samples) < sp.rate_hz * self.READ_S
                    * (1 - self.RATE_TOLERANCE) - 2
                    for n, sp in declared.items() if sp.rate_hz is not None):
                samples += self.read_for(dev, 0.2)
        assert dev.state == "closed"
        by_stream: dict[str, list[Sample]] = defaultdict(list)
        for s in samples:
            assert s.stream in declared, f"undeclared stream {s.stream}"
            # the session file records per stream whether device time is derived
            assert s.device_time_derived == declared[s.stream].device_time_derived, (
                f"{s.stream}: a sample with device_time_derived={s.device_time_derived} on a "
                f"stream declared device_time_derived={declared[s.stream].device_time_derived}")
            by_stream[s.stream].append(s)
        for name, spec in declared.items():
            got = by_stream[name]
            if spec.rate_hz is not None:
                expected = spec.rate_hz * self.READ_S
                assert len(got) >= expected * (1 - self.RATE_TOLERANCE) - 2, (
                    f"{name}: {len(got)} samples in {self.READ_S} s at nominal "
                    f"{spec.rate_hz} Hz")
            # order holds for every stream, with or without a nominal rate
            seqs = [s.seq for s in got]
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), name
            dev_t = [s.device_time_ns for s in got]
            if spec.rate_hz is not None:  # a measurement stream: one sample per instant
                assert all(b > a for a, b in itertools.pairwise(dev_t)), name
            else:  # several messages may share an instant (a calibration per camera)
                assert all(b >= a for a, b in itertools.pairwise(dev_t)), name
            host_t = [s.host_time_ns for s in got]
            assert all(b >= a for a, b in itertools.pairwise(host_t)), name
            if host_t:
                assert abs(host_t[-1] - time.monotonic_ns()) < 10e9, "host time is monotonic_ns"

    def test_payloads_decode_to_what_was_encoded(self) -> None:
        with self.make() as dev:
            specs = {s.name: s for s in dev.describe()}
            dev.start()
            samples = self.read_for(dev, 0.5)
        checked: dict[str, int] = defaultdict(int)
        for k, s in enumerate(samples):
            if checked[s.stream] >= self.PAYLOADS_PER_STREAM:
                continue
            checked[s.stream] += 1
            spec = specs[s.stream]
            timestamp_ns = 1_700_000_000_123_456_789 + k
            data = spec.schema.encode(s.payload, timestamp_ns, spec.frame_id)
            schema = Schema(id=1, name=spec.schema.name, encoding=spec.schema.encoding,
                            data=spec.schema.data)
            channel = Channel(id=1, topic=f"/dut/{s.stream}", schema_id=1,
                              message_encoding=spec.schema.message_encoding, metadata={})
            decoded = decode_message(schema, channel, data)
            assert decoded is not None and not isinstance(decoded, bytes)
            check_decoded(spec.schema.name, decoded, s.payload, timestamp_ns, spec.frame_id)
        assert checked, "no sample was read"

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
        if not get_plugin(self.PLUGIN).emulator:
            pytest.skip(f"{self.PLUGIN} runs in-process: its sim:// URL has no emulator options")
        sep = "&" if "?" in self.URL else "?"
        dev = get_plugin(self.PLUGIN)("dut", self.URL + sep + "bogus_option=1",
                                      dict(self.SETTINGS), **self.device_kwargs())
        with pytest.raises(TransportURLError, match="accepted options: .*seed"):
            dev.open()
        assert dev.state == "closed"
