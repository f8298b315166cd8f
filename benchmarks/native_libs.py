"""System shared libraries that the compiled wheels need and do not ship.

``PYTHONPATH=$PWD python benchmarks/native_libs.py [--json]``

Runs ``ldd`` on every compiled extension (``*.so``) of open3d, cv2, depthai and av (PyAV) in the
running interpreter's environment and lists each library that resolves outside the
environment (or not at all), with the Debian package that provides it here (``dpkg -S``,
when dpkg exists). glibc's own libraries (libc, libm, libmvec, libpthread, libdl, librt, the loader)
are left out: every Linux that runs Python has them.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import re
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

PACKAGES = ("open3d", "cv2", "depthai", "av")
#: glibc's libraries, present wherever Python runs.
GLIBC = re.compile(r"^(libc|libm|libmvec|libpthread|libdl|librt|libutil|libresolv|ld-linux[-\w]*)"
                   r"\.so")
_LDD_LINE = re.compile(r"^\s*(\S+)\s+=>\s+(not found|\S+)")


def extensions(name: str) -> list[Path]:
    """Compiled files of a package (``*.so`` and ``*.so.N``), with its bundled libraries
    (``<name>.libs`` beside it, as auditwheel places them)."""
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        return []
    origin = Path(spec.origin)
    site = origin.parent.parent if origin.name == "__init__.py" else origin.parent
    if origin.name == "__init__.py":
        out = [f for f in origin.parent.rglob("*.so*") if f.is_file()]
    else:  # a single-file extension module (depthai)
        out = [origin]
    for libs in site.glob(f"{name}*.libs"):
        out += [f for f in libs.rglob("*.so*") if f.is_file()]
    return sorted(set(out))


def system_libs(files: list[Path], env_root: Path) -> dict[str, tuple[str, Path]]:
    """Library -> (resolved path or ``not found``, first file needing it), for the libraries
    outside ``env_root``."""
    found: dict[str, tuple[str, Path]] = {}
    for f in files:
        res = subprocess.run(["ldd", str(f)], capture_output=True, text=True, check=False)
        for line in res.stdout.splitlines():
            m = _LDD_LINE.match(line)
            if not m:
                continue
            lib, where = m.groups()
            if GLIBC.match(lib):
                continue
            if where == "not found" or not Path(where).resolve().is_relative_to(env_root):
                found.setdefault(lib, (where, f))
    return found


@functools.cache
def debian_package(path: str) -> str:
    """The Debian package owning ``path`` (``?`` without dpkg or owner)."""
    if path == "not found" or shutil.which("dpkg") is None:
        return "?"
    for candidate in (path, str(Path(path).resolve())):
        res = subprocess.run(["dpkg", "-S", candidate], capture_output=True, text=True,
                             check=False)
        if res.returncode == 0:
            return res.stdout.split(":", 1)[0].strip()
    return "?"


def report() -> dict[str, dict[str, dict[str, str]]]:
    """Per package: library -> {path, debian_package, needed_by}."""
    env_root = Path(sys.prefix).resolve()
    out: dict[str, dict[str, dict[str, str]]] = {}
    for name in PACKAGES:
        files = extensions(name)
        if not files:
            continue
        libs = system_libs(files, env_root)
        out[name] = {lib: {"path": where, "debian_package": debian_package(where),
                           "needed_by": f.name}
                     for lib, (where, f) in sorted(libs.items())}
    return out


def main() -> None:
    """Print the table (or JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if shutil.which("ldd") is None:
        sys.exit("ldd is not on PATH: this script needs it (Linux only)")
    rep = report()
    if args.json:
        print(json.dumps(rep, indent=2))
        return
    packages: dict[str, set[str]] = defaultdict(set)
    missing: dict[str, set[str]] = defaultdict(set)
    print("| wheel | system library | resolved to | Debian package | first needed by |")
    print("|---|---|---|---|---|")
    for name, libs in rep.items():
        for lib, info in libs.items():
            print(f"| {name} | {lib} | {info['path']} | {info['debian_package']} "
                  f"| {info['needed_by']} |")
            if info["path"] == "not found":
                missing[info["needed_by"]].add(lib)
            else:
                packages[info["debian_package"]].add(lib)
    print()
    print("Debian packages:", " ".join(sorted(p for p in packages if p != "?")))
    for needer, libs in sorted(missing.items()):
        print(f"not found, needed only by {needer}: {', '.join(sorted(libs))}")

if __name__ == "__main__":
    main()
