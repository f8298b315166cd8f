"""The plugin registry: built-ins, entry points from a lab package, clear errors."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

from devices import registry
from devices.errors import DeviceNotAvailableError, PluginNotFoundError


def test_unknown_plugin_lists_the_installed_ones() -> None:
    with pytest.raises(PluginNotFoundError) as info:
        registry.get_plugin("ild1403")
    assert "ild1403" in str(info.value) and "sim-signal" in str(info.value)


@pytest.fixture
def lab_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A lab plugin installed the way pip would: a module plus dist-info with entry points."""
    (tmp_path / "mylab_force.py").write_text(textwrap.dedent('''
        from devices.simsignal.device import SimSignal

        class ForceSensor(SimSignal):
            plugin = "lab-force"

            @classmethod
            def available(cls):
                return True, "lab package"
    '''))
    (tmp_path / "mylab_broken.py").write_text("import vendor_sdk_that_is_not_here\n")
    dist = tmp_path / "mylab_touchrig-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mylab-touchrig\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(textwrap.dedent("""
        [touchrig.devices]
        lab-force = mylab_force:ForceSensor
        lab-broken = mylab_broken:Thing
        sim-signal = mylab_force:ForceSensor
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for mod in ("mylab_force", "mylab_broken"):
        sys.modules.pop(mod, None)


def test_entry_point_plugins_are_merged(lab_package: Path) -> None:
    names = registry.plugin_names()
    assert "lab-force" in names and "sim-signal" in names
    cls = registry.get_plugin("lab-force")
    assert cls.__name__ == "ForceSensor"
    # a lab package cannot shadow a built-in
    assert registry.get_plugin("sim-signal").__module__ == "devices.simsignal.device"


def test_plugin_whose_sdk_is_missing_fails_only_when_used(lab_package: Path) -> None:
    with pytest.raises(DeviceNotAvailableError) as info:
        registry.get_plugin("lab-broken")
    assert "vendor_sdk_that_is_not_here" in str(info.value)
    infos = {p.name: p for p in registry.iter_plugins()}
    assert infos["lab-broken"].available is False
    assert infos["lab-force"].available is True
    assert infos["sim-signal"].has_emulator


@pytest.fixture
def broken_plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Two broken built-in entries: a module that raises RuntimeError on import, and one
    that lacks the class its registration names."""
    (tmp_path / "mylab_raises.py").write_text(
        "raise RuntimeError('licence server unreachable')\n")
    (tmp_path / "mylab_noclass.py").write_text("class Other:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(registry.BUILTIN, "lab-raises", "mylab_raises:Sensor")
    monkeypatch.setitem(registry.BUILTIN, "lab-noclass", "mylab_noclass:Sensor")
    yield tmp_path
    for mod in ("mylab_raises", "mylab_noclass"):
        sys.modules.pop(mod, None)


def test_a_plugin_that_raises_on_import_is_reported_not_raised(broken_plugins: Path) -> None:
    from devices.errors import PluginLoadError

    with pytest.raises(PluginLoadError, match="lab-raises.*RuntimeError: licence server "
                       "unreachable"):
        registry.get_plugin("lab-raises")
    with pytest.raises(PluginLoadError, match="lab-noclass.*no class 'Sensor'"):
        registry.get_plugin("lab-noclass")
    infos = {p.name: p for p in registry.iter_plugins()}
    assert infos["lab-raises"].available is False
    assert "licence server unreachable" in infos["lab-raises"].reason


@pytest.mark.parametrize("plugin", ["lab-raises", "lab-noclass"])
def test_check_and_record_of_a_rig_with_a_broken_plugin_exit_2_without_traceback(
        broken_plugins: Path, tmp_path: Path, plugin: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    from acquire.cli import main

    rig = tmp_path / "rig.yaml"
    rig.write_text(f"name: broken\ndevices:\n  - name: force\n    plugin: {plugin}\n"
                   "    url: sim://x\n")
    assert main(["check", str(rig)]) == 2
    err = capsys.readouterr().err
    assert "rig.yaml:4" in err and "devices[0].plugin" in err and plugin in err
    assert "Traceback" not in err
    assert main(["record", str(rig), "--auto", "--duration", "1",
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert plugin in err and "nothing was started" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
