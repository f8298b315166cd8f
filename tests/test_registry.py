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
