"""The README's list of system libraries is what the wheels' extensions link (by ldd)."""

from __future__ import annotations

import importlib.util
import re
import shutil
from types import ModuleType

import pytest

from tests.conftest import REPO


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("native_libs",
                                                  REPO / "benchmarks" / "native_libs.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _readme_packages() -> set[str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    start = text.index("`benchmarks/native_libs.py` lists them")
    end = text.index("The ATC3DG backend", start)
    return set(re.findall(r"`((?:lib|zlib)[a-z0-9.+-]*)`", text[start:end]))


@pytest.mark.skipif(shutil.which("ldd") is None or shutil.which("dpkg") is None,
                    reason="needs ldd and dpkg (a Debian-like Linux) to name the packages")
def test_the_readme_names_every_system_package_the_wheels_link() -> None:
    rep = _script().report()
    assert {"open3d", "cv2", "av"} <= set(rep)
    found: set[str] = set()
    for name, libs in rep.items():
        for lib, info in libs.items():
            if info["path"] == "not found":
                # only open3d's optional TensorFlow / PyTorch ops, which need those frameworks
                assert name == "open3d" and info["needed_by"].startswith(
                    ("open3d_tf_ops", "open3d_torch_ops")), (name, lib, info)
                continue
            assert info["debian_package"] != "?", (name, lib, info)
            found.add(info["debian_package"])
    assert found == _readme_packages()


def test_the_scripts_ldd_parsing_on_a_known_line() -> None:
    mod = _script()
    line = "\tlibGL.so.1 => /lib/x86_64-linux-gnu/libGL.so.1 (0x00007f1c)"
    assert mod._LDD_LINE.match(line).groups() == ("libGL.so.1", "/lib/x86_64-linux-gnu/libGL.so.1")
    assert mod._LDD_LINE.match("\tlibtorch.so => not found").groups() == ("libtorch.so",
                                                                          "not found")
    assert mod.GLIBC.match("libc.so.6") and not mod.GLIBC.match("libcudart.so.12")

