"""benchmarks/device_accuracy.py: seeding a rig and aggregating metrics.json over seeds."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

from tests.conftest import REPO


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("device_accuracy",
                                                  REPO / "benchmarks" / "device_accuracy.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_seeded_rig_sets_every_seed(tmp_path: Path) -> None:
    from acquire.config import load_rig

    mod = _script()
    path = mod.seeded_rig(mod.RIGS["area"], 4242, tmp_path)
    rig = load_rig(path)
    assert rig.config.scene is not None and rig.config.scene.seed == 4242
    urls = [d.url for d in rig.config.devices if d.url]
    assert len(urls) == 2
    # the mat's URL keeps its other option
    assert sorted(urls) == ["sim://azure-kinect?seed=4242", "sim://tactarray?seed=4242&link=tcp"]


def _metrics(mae: float, bias: float, n: int) -> dict[str, object]:
    group = {"gesture": "press", "level": "high", "n": n, "mae": mae, "bias": bias}
    return {"comparisons": [
        {"name": "mat-area", "attribute": "area_mm2", "status": "ok", "per_group": [group]},
        # a declared comparison between instruments is not a row against the truth
        {"name": "area", "attribute": "area_mm2", "status": "ok", "per_group": [group]},
        {"name": "laser-depth", "attribute": "depth_mm", "status": "no_overlap",
         "per_group": [group]},
    ]}


def test_table_is_mean_and_sd_over_seeds() -> None:
    mod = _script()
    results: list[tuple[str, int, dict[str, object], dict[str, float]]] = [
        ("area", 1, _metrics(10.0, -2.0, 50), {}),
        ("area", 2, _metrics(20.0, 4.0, 60), {})]
    data = mod.collect(results)
    assert list(data) == [("pressure mat", "area", "area", "press", "high")]
    text = mod.table(data, [1, 2])
    # mean 15, sd (ddof 1) of 10 and 20 = 7.07; bias mean +1, sd 4.24; n summed: 110
    assert "| area | press/high | 2 | 110 | 15 ± 7 | +1 ± 4 |" in text
    assert "laser" not in text


def test_failed_step_names_the_command(monkeypatch: pytest.MonkeyPatch) -> None:
    mod = _script()
    monkeypatch.setattr(mod, "TOUCHRIG", ["false"])
    with pytest.raises(RuntimeError, match="touchrig simulate x.yaml exited 1"):
        mod._run(["simulate", "x.yaml"])
