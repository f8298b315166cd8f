"""Shared fixtures."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"
TOUCHRIG = [sys.executable, "-m", "acquire.cli"]


@pytest.fixture
def write_rig(tmp_path: Path):
    """Write a rig YAML (dedented) into tmp_path and return its path."""

    def _write(text: str, name: str = "rig.yaml") -> Path:
        p = tmp_path / name
        p.write_text(textwrap.dedent(text).lstrip("\n"))
        return p

    return _write


@pytest.fixture
def env() -> dict[str, str]:
    """Environment for CLI subprocesses run from the repository."""
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
    return e
