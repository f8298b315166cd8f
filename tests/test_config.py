"""Rig files: every error names file:line:column, the key, what was found and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from acquire.config import RigError, load_rig, parse_rig

REPO = Path(__file__).resolve().parent.parent

GOOD = """
name: t
devices:
  - name: sig
    plugin: sim-signal
    url: sim://sim-signal?seed=1
    settings: {rate_hz: 100}
"""


def errors(text: str) -> list[str]:
    with pytest.raises(RigError) as info:
        parse_rig(text, file="rig.yaml")
    return [str(i) for i in info.value.issues]


def test_good_rig() -> None:
    rig = parse_rig(GOOD)
    assert rig.config.devices[0].settings == {"rate_hz": 100}
    assert rig.config.session.compression == "zstd"


@pytest.mark.parametrize("rig", sorted((REPO / "rigs").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_rigs_are_valid(rig: Path) -> None:
    load_rig(rig)


def test_invalid_yaml_names_line_and_column() -> None:
    (msg,) = errors("name: t\ndevices: [\n  - {name: a\n")
    assert msg.startswith("rig.yaml:") and "invalid YAML" in msg


def test_unknown_key_lists_allowed_keys() -> None:
    (msg,) = errors(GOOD + "sesion: {output: x}\n")
    assert msg.startswith("rig.yaml:8:1: sesion: unknown key 'sesion'")
    assert "session" in msg and "devices" in msg and "protocol" in msg


def test_nested_unknown_key() -> None:
    (msg,) = errors(GOOD + "session:\n  compresion: zstd\n")
    assert msg.startswith("rig.yaml:9:3: session.compresion: unknown key")
    assert "compression" in msg


def test_bad_value_says_found_and_allowed() -> None:
    (msg,) = errors(GOOD + "session:\n  compression: gzip\n")
    assert msg.startswith("rig.yaml:9:16: session.compression:")
    assert "'gzip'" in msg and "zstd" in msg and "lz4" in msg


def test_unknown_plugin_lists_installed() -> None:
    (msg,) = errors(GOOD.replace("plugin: sim-signal", "plugin: sim-signl"))
    assert msg.startswith("rig.yaml:5:13: devices[0].plugin: found 'sim-signl'")
    assert "sim-signal" in msg.split("installed plugins:")[1]


def test_bad_setting_is_located_inside_the_flow_mapping() -> None:
    (msg,) = errors(GOOD.replace("{rate_hz: 100}", "{rate_hz: 100, colour: red}"))
    assert msg.startswith("rig.yaml:7:30: devices[0].settings.colour: unknown key")
    assert "rate_hz" in msg and "frame_rate_hz" in msg


def test_bad_setting_value() -> None:
    (msg,) = errors(GOOD.replace("{rate_hz: 100}", "{rate_hz: -1}"))
    assert msg.startswith("rig.yaml:7:25: devices[0].settings.rate_hz:")
    assert "greater than 0" in msg and "-1" in msg


def test_bad_sim_option_and_scheme() -> None:
    (msg,) = errors(GOOD.replace("?seed=1", "?sed=1"))
    assert msg.startswith("rig.yaml:6:10: devices[0].url:") and "accepted options" in msg
    (msg,) = errors(GOOD.replace("sim://sim-signal?seed=1", "bt://x"))
    assert "unknown transport scheme" in msg and "serial://" in msg


def test_duplicate_keys_and_names() -> None:
    msgs = errors(GOOD + "name: again\n")
    assert any("duplicate key 'name' (first at line 2)" in m for m in msgs)
    msgs = errors(GOOD + "  - {name: sig, plugin: sim-signal}\n")
    assert any("devices[1].name" in m and "used twice" in m for m in msgs)


def test_missing_required_keys() -> None:
    msgs = errors("name: t\n")
    assert msgs == ["rig.yaml:1:1: devices: required key 'devices' is missing"]


def test_validation_must_name_existing_devices() -> None:
    (msg,) = errors(GOOD + "validation:\n  - {name: v, reference: em, measured: sig}\n")
    assert msg.startswith("rig.yaml:9:26: validation[0].reference: found 'em'")
    assert "devices: sig" in msg


def test_protocol_block_needs_a_pacing() -> None:
    (msg,) = errors(GOOD + "protocol:\n  blocks:\n    - {gesture: tap, repeats: 2}\n")
    assert msg.startswith("rig.yaml:10:7: protocol.blocks[0]:")
    assert "duration_s" in msg and "operator_paced" in msg


def test_several_problems_are_reported_together_in_file_order() -> None:
    msgs = errors(GOOD.replace("sim-signal\n", "nope\n") + "extra: 1\n")
    assert len(msgs) == 2
    assert msgs[0].startswith("rig.yaml:5:") and msgs[1].startswith("rig.yaml:8:")


def test_empty_file_and_not_a_mapping(tmp_path: Path) -> None:
    assert "empty" in errors("")[0]
    assert "mapping" in errors("- a\n- b\n")[0]
    with pytest.raises(RigError, match="cannot read"):
        load_rig(tmp_path / "missing.yaml")


def test_filename_template_is_checked() -> None:
    (msg,) = errors(GOOD + "session: {filename: '{subject}.mcap'}\n")
    assert "session.filename" in msg and "{date}" in msg


# -- issue 13: inputs that could crash, hang or exhaust the machine -------------------------

BOMB = "\n".join(
    ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"{c}: &{c} [{', '.join(['*' + p] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi",
                                                                 strict=True)]
    + ["name: t", "devices: [{name: x, plugin: sim-signal}]"])


def test_an_alias_bomb_is_refused_at_once() -> None:
    """9 levels of 9 aliases expand to 9**9 (387 million) strings from under 1 KB."""
    assert len(BOMB) < 1024
    (msg,) = errors(BOMB)
    assert msg.startswith("rig.yaml:") and "expands to more than" in msg and "alias" in msg


def test_a_self_referencing_alias_is_refused() -> None:
    (msg,) = errors("x: &a [*a]\n" + GOOD)
    assert msg.startswith("rig.yaml:1:") and "refers to itself" in msg


def test_deep_nesting_is_refused_without_a_recursion_error() -> None:
    (msg,) = errors("x: " + "[" * 5000 + "]" * 5000 + "\n" + GOOD)
    assert msg.startswith("rig.yaml:1:") and "nested deeper than" in msg


def test_a_50_mb_rig_is_refused_by_size(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    big.write_text(GOOD + "description: '" + "x" * (50 * 2**20) + "'\n")
    with pytest.raises(RigError, match="MiB"):
        load_rig(big)


def test_20000_devices_are_refused() -> None:
    devices = "".join(f"  - {{name: d{i}, plugin: sim-signal}}\n" for i in range(20_000))
    msgs = errors("name: t\ndevices:\n" + devices)
    assert any("devices" in m and "at most" in m for m in msgs), msgs[:3]


@pytest.mark.parametrize(("template", "says"), [
    ("../../x/{n}.mcap", "separator"),
    ("/tmp/{n}.mcap", "separator"),
    ("sub\\\\{n}.mcap", "separator"),
    ("{n:>99999}.mcap", "format"),
    ("{date!r}.mcap", "format"),
    ("{rig:10}.mcap", "format"),
    (".mcap", "empty"),
    (".{n}.mcap", "hidden"),
    ("{user}.mcap", "unknown field"),
])
def test_filename_templates_are_file_names(template: str, says: str) -> None:
    """Issue 13 defects 9 and 13: the template escaped the output folder, an absolute one
    overrode --out, and a huge width gave an OSError traceback."""
    msgs = errors(GOOD + f'session: {{filename: "{template}"}}\n')
    assert len(msgs) == 1 and "session.filename" in msgs[0] and says in msgs[0], msgs


@pytest.mark.parametrize("template", ["{date}_{time}_{rig}_{n:03d}.mcap", "{rig}-{n}.mcap",
                                      "run_{n:04d}.mcap"])
def test_documented_templates_are_accepted(template: str) -> None:
    assert parse_rig(GOOD + f'session: {{filename: "{template}"}}\n')


@pytest.mark.parametrize(("url", "says"), [
    ("serial://", "no target"),
    ("serial:///dev/ttyUSB0?parity=Q", "parity"),
    ("serial:///dev/ttyUSB0?baudrate=abc", "baudrate"),
    ("serial:///dev/ttyUSB0?baudrate=-5", "baudrate"),
    ("serial:///dev/ttyUSB0?bytesize=9", "bytesize"),
    ("serial:///dev/ttyUSB0?stopbits=3", "stopbits"),
    ("tcp://localhost", "port"),
    ("tcp://localhost:99999", "port"),
    ("tcp://:4000", "host"),
])
def test_urls_that_record_would_refuse_are_refused_by_check(url: str, says: str) -> None:
    msgs = errors(f"name: t\ndevices:\n  - {{name: laser, plugin: ild1402, url: '{url}'}}\n")
    assert any("devices[0].url" in m and says in m for m in msgs), msgs


def test_a_url_baud_contradicting_the_settings_is_refused() -> None:
    msgs = errors("name: t\ndevices:\n  - {name: laser, plugin: ild1402, url: "
                  "'serial:///dev/ttyUSB0?baudrate=9600', settings: {baudrate: 115200}}\n")
    assert any("baudrate" in m and "9600" in m and "115200" in m for m in msgs), msgs


def test_one_port_for_two_devices_is_refused(tmp_path: Path) -> None:
    """Issue 13 defect 4: both streams corrupt each other and both exit 0."""
    link = tmp_path / "ttyLASER"
    link.symlink_to("/dev/null")
    msgs = errors("name: t\ndevices:\n"
                  "  - {name: laser, plugin: ild1402, url: /dev/null}\n"
                  f"  - {{name: laser2, plugin: ild1402, url: 'serial://{link}'}}\n")
    assert any("devices[1].url" in m and "devices[0]" in m and "twice" in m for m in msgs), msgs


def test_validation_tolerance_is_a_positive_number_in_the_quantitys_unit() -> None:
    rig = parse_rig(GOOD + "validation:\n  - {name: v, reference: sig, measured: sig, "
                    "quantity: area, tolerance: 150}\n")
    (v,) = rig.config.validation
    assert (v.quantity, v.tolerance) == ("area", 150.0)
    assert parse_rig(GOOD + "validation:\n  - {name: v, reference: sig, measured: sig}\n"
                     ).config.validation[0].tolerance is None
    (msg,) = errors(GOOD + "validation:\n  - {name: v, reference: sig, measured: sig, "
                    "tolerance: -1}\n")
    assert msg.startswith("rig.yaml:9:") and "validation[0].tolerance" in msg
    assert "greater than 0" in msg
