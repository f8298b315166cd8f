"""The touchrig command line, run as a user would: in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from tests.conftest import REPO, TOUCHRIG


def run(args: list[str], env, timeout: float = 120, **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*TOUCHRIG, *args], capture_output=True, text=True, env=env,
                          timeout=timeout, cwd=kw.pop("cwd", REPO), **kw)


def test_version(env) -> None:
    p = run(["--version"], env)
    assert p.returncode == 0 and p.stdout.startswith("touchrig ")


def test_check_prints_the_plan(env) -> None:
    p = run(["check", "rigs/sim-signal.yaml"], env)
    assert p.returncode == 0, p.stderr
    assert "rig 'sim-signal' is valid" in p.stdout
    assert "Trial plan: 4 trials" in p.stdout
    assert "Hold: trial 1 of 1 (operator-paced)" in p.stdout


def test_check_invalid_exits_2_with_locations(env, write_rig) -> None:
    rig = write_rig("""
        name: bad
        devices:
          - {name: a, plugin: nope}
        extra: 1
    """)
    p = run(["check", str(rig)], env)
    assert p.returncode == 2
    lines = p.stderr.splitlines()
    assert lines[0].startswith(f"{rig}:3:") and "devices[0].plugin" in lines[0]
    assert lines[1].startswith(f"{rig}:4:1: extra: unknown key")
    assert "nothing was started" in lines[-1]


def test_record_with_an_unknown_plugin_starts_nothing(env, write_rig, tmp_path) -> None:
    rig = write_rig("name: bad\ndevices:\n  - {name: a, plugin: ild1403}\n")
    p = run(["record", str(rig), "--auto", "--duration", "1", "--out", str(tmp_path / "o")],
            env)
    assert p.returncode == 2
    assert "installed plugins: " in p.stderr and "sim-signal" in p.stderr
    assert not (tmp_path / "o").exists()


def test_record_a_missing_port_names_it(env, write_rig, tmp_path) -> None:
    rig = write_rig("name: bad\ndevices:\n  - {name: laser, plugin: sim-signal, "
                    "url: /dev/ttyUSB93}\n")
    p = run(["record", str(rig), "--auto", "--duration", "1", "--out", str(tmp_path)], env)
    assert p.returncode == 1
    assert "device 'laser'" in p.stderr and "/dev/ttyUSB93" in p.stderr
    assert "touchrig devices" in p.stderr


def test_record_then_info_and_plain_readers(env, tmp_path: Path) -> None:
    p = run(["record", "rigs/sim-signal.yaml", "--auto", "--duration", "5", "--out",
             str(tmp_path)], env)
    assert p.returncode == 0, p.stderr
    path = Path(p.stdout.strip().splitlines()[-1])
    assert path.is_file() and path.parent == tmp_path
    assert "sig: recording" in p.stderr  # plain status lines on a pipe

    info = run(["info", str(path), "--json"], env)
    assert info.returncode == 0
    doc = json.loads(info.stdout)
    # the five keys the README documents for `info --json`
    assert {"duration_s", "streams", "events", "metadata", "finalized"} <= set(doc)
    assert doc["finalized"] is True
    assert {"touchrig", "rig", "session_summary"} <= set(doc["metadata"])
    assert 4.8 < doc["duration_s"] < 6.0
    streams = {s["topic"]: s for s in doc["streams"]}
    for s in streams.values():
        assert {"topic", "schema", "count", "rate_hz", "nominal_rate_hz", "dropped"} <= set(s)
    sig = streams["/sig/signal"]
    assert sig["nominal_rate_hz"] == 1500.0 and 1400 < sig["rate_hz"] < 1600
    assert 7000 < sig["count"] < 7600
    assert 0 <= sig["dropped"] < 60  # the source loses 0.1 % of its samples
    assert streams["/sig/frame"]["schema"] == "foxglove.RawImage"
    assert 140 <= streams["/sig/frame"]["count"] <= 152
    kinds = [e["kind"] for e in doc["events"]]
    assert kinds[0] == "session_start" and kinds[-1] == "session_stop"
    assert kinds.count("trial_start") == 4

    # the plain mcap reader with Foxglove's protobuf decoder reads every message
    factory = DecoderFactory()
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "protobuf":
                decoder = factory.decoder_for("protobuf", schema)
                assert decoder is not None
                msg = decoder(message.data)
                assert msg.DESCRIPTOR.full_name.startswith("foxglove.")
            else:
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                json.loads(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/sig/signal"] == sig["count"]

    text = run(["info", str(path)], env)
    assert text.returncode == 0 and "/sig/signal" in text.stdout and "(finalized" in text.stdout


def test_info_on_a_file_that_is_not_a_session(env, tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    for cmd in ("info", "sync"):
        p = run([cmd, str(bad)], env)
        assert p.returncode == 2 and "x.mcap is not a readable MCAP session file" in p.stderr, (
            cmd, p.stderr)
        assert "Traceback" not in p.stderr
        p = run([cmd, str(tmp_path / "missing.mcap")], env)
        assert p.returncode == 2 and "no such session file" in p.stderr, (cmd, p.stderr)


def test_devices_json(env) -> None:
    p = run(["devices", "--json"], env)
    assert p.returncode == 0
    doc = json.loads(p.stdout)
    names = {x["name"]: x for x in doc["plugins"]}
    assert names["sim-signal"]["available"] and names["sim-signal"]["emulator"]
    assert isinstance(doc["serial_ports"], list) and isinstance(doc["usb_devices"], list)


@pytest.mark.parametrize("args", [["record"], ["bogus"]])
def test_usage_errors_exit_2(env, args) -> None:
    assert run(args, env).returncode == 2


def test_live_table_on_a_terminal(env, tmp_path: Path) -> None:
    """On a TTY the status is a live table; standard output still ends with the path."""
    import os
    import pty

    master, slave = pty.openpty()
    try:
        p = subprocess.Popen([*TOUCHRIG, "record", "rigs/sim-signal.yaml", "--auto",
                              "--duration", "2.5", "--out", str(tmp_path)], cwd=REPO, env=env,
                             stdout=subprocess.PIPE, stderr=slave, text=True)
        os.close(slave)
        screen = b""
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            screen += chunk
        out, _ = p.communicate(timeout=60)
    finally:
        os.close(master)
    assert p.returncode == 0
    text = screen.decode("utf-8", "replace")
    assert "Hz / nominal" in text and "┃" in text
    assert "│ sig    │ recording │ signal" in text
    assert Path(out.strip().splitlines()[-1]).is_file()


def test_open3d_imports_after_loading_the_wheel_libusb(env) -> None:
    code = ("from devices.transport import load_libusb; print(load_libusb()); "
            "import open3d; print(open3d.__version__)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert "libusb" in p.stdout.splitlines()[0]


FIXTURE = REPO.parent / "shared" / "fixtures" / "azure-kinect" / "recording.mkv"


def test_import_a_kinect_recording(env, tmp_path: Path) -> None:
    if not FIXTURE.is_file():
        pytest.skip(f"the Azure Kinect fixture is absent ({FIXTURE})")
    p = run(["import", str(FIXTURE), "--out", str(tmp_path / "k.mcap")], env)
    assert p.returncode == 0, p.stderr
    out = Path(p.stdout.strip().splitlines()[-1])
    doc = json.loads(run(["info", str(out), "--json"], env).stdout)
    streams = {s["topic"]: s for s in doc["streams"]}
    assert streams["/kinect/color"]["schema"] == "foxglove.CompressedImage"
    assert streams["/kinect/depth"]["count"] == 1
    assert streams["/kinect/calibration"]["count"] == 2
    again = run(["import", str(FIXTURE), "--out", str(out)], env)
    assert again.returncode == 2 and "exists" in again.stderr


def test_import_refuses_a_file_that_is_not_a_recording(env, tmp_path: Path) -> None:
    bad = tmp_path / "x.mkv"
    bad.write_bytes(b"\x1a\x45\xdf\xa3 not really matroska")
    p = run(["import", str(bad), "--out", str(tmp_path / "x.mcap")], env)
    assert p.returncode == 2 and "x.mkv" in p.stderr
    assert not (tmp_path / "x.mcap").exists()
