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
