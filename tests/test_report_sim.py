"""The report of a session simulated from the emulators on the virtual scene (virtual time: the
same messages on any machine): every instrument against the truth within what its data sheet
and the scene's geometry explain."""

from __future__ import annotations

import json
import subprocess
import textwrap
from pathlib import Path

import pytest

from processing.report import build_report
from tests.conftest import REPO, TOUCHRIG

RIG = """
name: sim-report
scene: {seed: 5}
devices:
  - {name: truth, plugin: truth, settings: {hand_rate_hz: 100, contact_rate_hz: 30}}
  - {name: em, plugin: trakstar, url: "sim://trakstar?seed=5", settings: {rate_hz: 240}}
  - {name: laser, plugin: ild1402, url: "sim://ild1402?seed=5", settings: {rate_hz: 1500}}
  - {name: mat, plugin: tactarray, url: "sim://tactarray?seed=5&link=tcp",
     settings: {rate_hz: 29.3, contact_threshold_kpa: 0.5}}
protocol:
  blocks:
    - {gesture: stroke, direction: longitudinal, level: medium, duration_s: 4}
    - {gesture: tap, label: "Palm tapping", params: {posture: palm, taps: 4}, level: high,
       duration_s: 4}
    - {gesture: press, label: "Single-finger pressing", params: {fingers: single},
       level: high, duration_s: 4}
    - {gesture: hold, level: medium, duration_s: 4}
validation:
  - {name: em-velocity, reference: truth, measured: em, quantity: velocity, tolerance: 15}
  - {name: laser-depth, reference: truth, measured: laser, quantity: depth, tolerance: 1.0}
  - {name: mat-area, reference: truth, measured: mat, quantity: area}
"""


@pytest.fixture(scope="module")
def metrics(tmp_path_factory: pytest.TempPathFactory) -> dict:
    import os

    d = tmp_path_factory.mktemp("simreport")
    rig = d / "rig.yaml"
    rig.write_text(textwrap.dedent(RIG))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([*TOUCHRIG, "simulate", str(rig), "--out", str(d), "--start",
                        "2026-01-01T00:00:00Z"], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    session = Path(p.stdout.strip().splitlines()[-1])
    res = build_report(session, d / "report")
    return json.loads(res.metrics_json.read_text())


def _c(metrics: dict, cid: str) -> dict:
    (c,) = [c for c in metrics["comparisons"] if c["id"] == cid]
    assert c["status"] == "ok", c["problem"]
    return c


@pytest.mark.slow
def test_em_tracker_against_the_truth(metrics: dict) -> None:
    # 1.4 mm RMS position noise through a 0.1 s Savitzky-Golay derivative at 240 Hz: about
    # 5 mm/s per axis (0.81 mm * sqrt(12 / (25 * 624)) * 240 Hz), 3 sigma is 15 mm/s
    c = _c(metrics, "em-velocity-velocity-abs-mm-s")
    assert c["overall"]["mae"] < 15 and c["within_tolerance"] is True
    assert abs(c["overall"]["bias"]) < 8
    stroke = next(g for g in c["per_group"] if g["gesture"] == "stroke")
    assert stroke["mean_reference"] == pytest.approx(stroke["mean_measured"], rel=0.15)
    assert stroke["pearson_r"] is None or stroke["pearson_r"] > 0.5
    assert _c(metrics, "em-velocity-velocity-longitudinal-mm-s")["overall"]["mae"] < 15


@pytest.mark.slow
def test_laser_against_the_truth_on_taps(metrics: dict) -> None:
    # 10 um of noise; the rest is geometry: the beam follows the back of the palm, the truth
    # is the deepest indentation under it
    c = _c(metrics, "laser-depth-depth-mm")
    assert [g["gesture"] for g in c["per_group"]] == ["tap"]
    assert c["overall"]["mae"] < 1.0 and c["within_tolerance"] is True
    assert all(r.get("matched_by") == "dtw" for r in c["per_trial"] if r["status"] == "ok")
    assert c["overall"]["mean_reference"] > 1.0  # a high-force tap indents


@pytest.mark.slow
def test_mat_against_the_truth(metrics: dict) -> None:
    # 5.2 x 5.8 mm elements over a 7 x 14 cm mat: the edge of the contact is quantised and a
    # hand larger than the mat is cut; within a quarter of the true area on average
    c = _c(metrics, "mat-area-area-mm2")
    assert c["overall"]["mae"] < 0.25 * c["overall"]["mean_reference"]
    assert c["overall"]["pearson_r"] > 0.9
    assert c["tolerance"] is None and c["within_tolerance"] is None
