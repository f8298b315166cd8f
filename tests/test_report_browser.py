"""The report opened in a real headless browser (Debian's chromium; skipped without it)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from processing.report import build_report
from tests.report_synth import SynthTrial, write_session

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(),
                                reason="needs Debian's chromium at /usr/bin/chromium "
                                "(apt-get install -y chromium; .ci/run installs it)")


def _chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--no-first-run", "--hide-scrollbars", f"--user-data-dir={tmp / 'profile'}",
         "--enable-logging=stderr", "--v=0", *args],
        capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("browser")
    trials = [SynthTrial(1, "press", "low", 0.5, 4.5, (1.0, 3.0, 300.0)),
              SynthTrial(2, "hold", "high", 5.0, 9.0, (1.0, 3.0, 900.0))]
    s = write_session(d / "s.mcap", trials, validation=[
        {"name": "area", "reference": "truth", "measured": "mat", "quantity": "area",
         "tolerance": 50.0}], mat_area=lambda a: a * 1.05)
    html = build_report(s, d / "out").html
    # the browser may not touch the network: a copy in a folder of its own
    iso = d / "iso"
    iso.mkdir()
    shutil.copy(html, iso / "report.html")
    return iso / "report.html"


def test_no_console_errors_and_every_section_in_the_dom(report: Path, tmp_path: Path) -> None:
    p = _chromium(tmp_path, "--dump-dom", report.as_uri())
    assert p.returncode == 0, p.stderr[-2000:]
    console = [ln for ln in p.stderr.splitlines() if "CONSOLE" in ln or "net::ERR" in ln
               or "Uncaught" in ln]
    assert console == [], console
    dom = p.stdout
    for sid in ("provenance", "summary", "trials", "sync", "cmp-area-area-mm2",
                "cmp-area-area-mm2-timeseries", "cmp-area-area-mm2-means",
                "cmp-area-area-mm2-errors"):
        assert f'id="{sid}"' in dom, sid
    assert "Within tolerance" in dom


def test_screenshot_shows_the_figures(report: Path, tmp_path: Path) -> None:
    from PIL import Image

    shot = tmp_path / "shot.png"
    p = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1400,7000",
                  report.as_uri())
    assert p.returncode == 0 and shot.is_file(), p.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[0] >= 7000 * 0.9 and img.std() > 10  # not a blank page

    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    # the page is grey and black but for its figures, which draw the reference in blue and
    # the measured device in red (pale table backgrounds are far less saturated)
    blue = int(((b - r > 60) & (b - g > 20)).sum())
    red = int(((r - b > 60) & (r - g > 60)).sum())
    assert blue > 2000 and red > 2000, (blue, red)
