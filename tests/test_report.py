"""Validation reports on synthetic sessions whose metrics follow from formulas."""

from __future__ import annotations

import csv
import html.parser
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from processing.report import build_report
from tests.conftest import REPO, TOUCHRIG
from tests.report_synth import SynthTrial, write_session

TRIALS = [
    SynthTrial(1, "press", "low", 0.5, 4.5, (1.0, 3.0, 300.0)),
    SynthTrial(2, "hold", "high", 5.0, 9.0, (1.0, 3.0, 900.0)),
    SynthTrial(3, "tap", "medium", 9.5, 13.5, None),  # the toucher never touched
]
OFFSET_MM2 = 20.0


class _Cells(html.parser.HTMLParser):
    """Collects ids and the data-key/data-value pairs of numeric cells."""

    def __init__(self) -> None:
        super().__init__()
        self.ids: list[str] = []
        self.values: dict[str, str] = {}
        self.text: list[str] = []
        self.imgs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if a.get("id"):
            self.ids.append(str(a["id"]))
        if a.get("data-key"):
            self.values[str(a["data-key"])] = str(a["data-value"])
        if tag == "img":
            self.imgs.append(str(a.get("src", "")))
        for k in ("src", "href"):
            v = a.get(k) or ""
            assert not v.startswith(("http:", "https:", "//")), f"network reference {v}"

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(path: Path) -> _Cells:
    p = _Cells()
    p.feed(path.read_text())
    return p


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("synth")
    s = write_session(d / "s.mcap", TRIALS, validation=[
        {"name": "mat-area", "reference": "truth", "measured": "mat", "quantity": "area",
         "tolerance": 25.0},
        {"name": "tight", "reference": "truth", "measured": "mat", "quantity": "area",
         "tolerance": 10.0},
        {"name": "em-velocity", "reference": "em", "measured": "mat", "quantity": "velocity"},
    ], mat_area=lambda a: a + OFFSET_MM2)
    res = build_report(s, d / "out")
    return res, _parse(res.html), json.loads(res.metrics_json.read_text())


def _cmp(metrics: dict, cid: str) -> dict:
    (c,) = [c for c in metrics["comparisons"] if c["id"] == cid]
    return c


def test_sections_are_present_by_id(synth) -> None:
    _, page, _ = synth
    for sid in ("provenance", "summary", "trials", "sync", "summary-table", "trial-table",
                "cmp-mat-area-area-mm2", "cmp-mat-area-area-mm2-table",
                "cmp-mat-area-area-mm2-timeseries", "cmp-mat-area-area-mm2-means",
                "cmp-mat-area-area-mm2-errors", "cmp-em-velocity-velocity-abs-mm-s"):
        assert sid in page.ids, sid


def test_a_constant_offset_gives_known_metrics(synth) -> None:
    _, _, m = synth
    c = _cmp(m, "mat-area-area-mm2")
    o = c["overall"]
    frames = [round(2.0 * 30) + 1, round(2.0 * 30) + 1]  # 2 s of contact at 30 Hz per trial
    assert abs(o["n"] - sum(frames)) <= 2
    assert o["mae"] == pytest.approx(OFFSET_MM2)
    assert o["rmse"] == pytest.approx(OFFSET_MM2)
    assert o["bias"] == pytest.approx(OFFSET_MM2)
    assert o["loa_low"] == pytest.approx(OFFSET_MM2, abs=1e-6)
    assert o["loa_high"] == pytest.approx(OFFSET_MM2, abs=1e-6)
    assert o["pearson_r"] == pytest.approx(1.0)
    groups = {(g["gesture"], g["level"]): g for g in c["per_group"]}
    assert groups["press", "low"]["mean_reference"] == pytest.approx(300.0)
    assert groups["hold", "high"]["mean_measured"] == pytest.approx(900.0 + OFFSET_MM2)
    assert c["units"] == "mm^2" and c["tolerance"] == 25.0 and c["within_tolerance"] is True
    assert _cmp(m, "tight-area-mm2")["within_tolerance"] is False
    # every pressing sample (320) below every holding one (920): U = 0, p far below 1e-4
    (t_ph,) = c["tests"]  # the contactless tap trial has no sample to test
    assert (t_ph["between"], t_ph["a"], t_ph["b"]) == ("gesture", "press", "hold")
    assert t_ph["u"] == 0.0 and t_ph["p"] < 1e-4 and t_ph["stars"] == "****"


def test_summary_says_in_words_whether_within_tolerance(synth) -> None:
    _, page, _ = synth
    text = " ".join(page.text)
    assert "Within tolerance: mean absolute error 20 mm^2 is at most 25 mm^2." in text
    assert "NOT within tolerance: mean absolute error 20 mm^2 exceeds 10 mm^2." in text


def test_metrics_json_numbers_equal_the_html(synth) -> None:
    _, page, m = synth
    assert page.values, "no numeric cells"
    checked = 0
    for key, value in page.values.items():
        if key.startswith("sync."):
            continue
        cid, *path = key.split(".")
        node: object = _cmp(m, cid)
        for part in path:
            node = node[int(part)] if isinstance(node, list) else node[part]  # type: ignore[index]
        assert float(value) == node, key
        checked += 1
    assert checked > 20


def test_missing_reference_device_is_said_never_computed(synth) -> None:
    _, page, m = synth
    c = _cmp(m, "em-velocity-velocity-abs-mm-s")
    assert c["status"] == "missing_device"
    assert "no data of the reference device 'em'" in c["problem"]
    assert c["overall"] == {} and c["per_group"] == [] and c["within_tolerance"] is None
    assert c["csv"] is None
    assert any("Not computed: the session has no data of the reference device 'em'" in t
               for t in page.text)


def test_trial_without_contact_has_a_line_and_no_number(synth) -> None:
    _, page, m = synth
    c = _cmp(m, "mat-area-area-mm2")
    (row,) = [r for r in c["per_trial"] if r["trial"] == 3]
    assert row["status"] == "no_contact" and row["n"] == 0 and "mae" not in row
    (g,) = [g for g in c["per_group"] if g["gesture"] == "tap"]
    assert g["n"] == 0 and g["mae"] is None and g["mean_measured"] is None
    assert any("Trial 3 (tap medium): no contact in this trial" in t for t in page.text)


def test_csv_holds_the_matched_samples(synth) -> None:
    res, _, m = synth
    c = _cmp(m, "mat-area-area-mm2")
    with open(res.html.parent / c["csv"]) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == c["overall"]["n"]
    assert set(rows[0]) == {"time_s", "measured_time_s", "trial", "truth_area_mm2",
                            "mat_area_mm2"}
    for r in rows:
        assert float(r["mat_area_mm2"]) - float(r["truth_area_mm2"]) == pytest.approx(20)
        t = float(r["time_s"])
        (tr,) = [x for x in TRIALS if x.start_s <= t <= x.stop_s]
        assert int(r["trial"]) == tr.trial and tr.contact is not None
        assert tr.start_s + tr.contact[0] - 0.04 <= t <= tr.start_s + tr.contact[1] + 0.04


def test_devices_that_do_not_overlap(tmp_path: Path) -> None:
    s = write_session(tmp_path / "s.mcap", TRIALS, validation=[
        {"name": "area", "reference": "truth", "measured": "mat", "quantity": "area"}],
        truth_s=(0.0, 6.0), mat_s=(7.0, 14.0))
    res = build_report(s, tmp_path / "out")
    (c,) = res.metrics["comparisons"]
    assert c["status"] == "no_overlap" and "do not overlap" in c["problem"]
    assert c["overall"] == {} and c["within_tolerance"] is None
    assert "do not overlap" in res.html.read_text()
    assert not res.csv


def test_cli_prints_the_report_path_last(tmp_path: Path, env: dict[str, str]) -> None:
    s = write_session(tmp_path / "s.mcap", TRIALS, validation=[
        {"name": "area", "reference": "truth", "measured": "mat", "quantity": "area"}])
    p = subprocess.run([*TOUCHRIG, "report", str(s), "--json"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    last = Path(lines[-1])
    assert last == tmp_path / "s.report" / "report.html" and last.is_file()
    doc = json.loads("\n".join(lines[:-1]))
    assert doc["comparisons"][0]["status"] == "ok"
    bad = subprocess.run([*TOUCHRIG, "report", str(tmp_path / "nope.mcap")], cwd=REPO,
                         env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no such session file" in bad.stderr


def test_figures_are_embedded_pngs(synth) -> None:
    _, page, _ = synth
    assert page.imgs and all(s.startswith("data:image/png;base64,") for s in page.imgs)
    import base64

    for s in page.imgs:
        png = base64.b64decode(s.split(",", 1)[1])
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000


def test_text_is_escaped(tmp_path: Path) -> None:
    trials = [SynthTrial(1, "press", "<b>low</b>", 0.5, 4.5, (1.0, 3.0, 300.0))]
    s = write_session(tmp_path / "s.mcap", trials, validation=[
        {"name": "area", "reference": "truth", "measured": "mat", "quantity": "area"}])
    text = build_report(s, tmp_path / "out").html.read_text()
    assert "<b>low</b>" not in text and "&lt;b&gt;low&lt;/b&gt;" in text
    assert np.isfinite(1.0)


def test_camera_attributes_from_a_contact_file(tmp_path: Path) -> None:
    # the mat reads 20 mm^2 over the truth, the camera 50 over it and has no hand in
    # [1.5, 2.0) s of session time: the camera against the mat is +30 mm^2 exactly, over
    # the contact frames where the camera had a hand
    from tests.report_synth import write_contact

    s = write_session(tmp_path / "s.mcap", TRIALS, validation=[
        {"name": "area", "reference": "mat", "measured": "kinect", "quantity": "area",
         "tolerance": 40.0}], mat_area=lambda a: a + OFFSET_MM2, camera="kinect")

    def bad(t: np.ndarray) -> np.ndarray:
        return (t >= 1.5) & (t < 2.0)

    c_path = write_contact(tmp_path / "s.contact.mcap", TRIALS,
                           camera_area=lambda a: a + 50.0, bad=bad)
    res = build_report(s, tmp_path / "out")  # finds SESSION.contact.mcap beside it
    assert res.metrics["session"]["devices"]["kinect"] == "camera"
    comps = {c["id"]: c for c in res.metrics["comparisons"]}
    c = comps["area-area-mm2"]
    assert c["status"] == "ok", c["problem"]
    o = c["overall"]
    assert o["bias"] == pytest.approx(30.0) and o["mae"] == pytest.approx(30.0)
    assert c["within_tolerance"] is True
    assert "kinect (camera)" in o["contact_from"]
    t = np.arange(0.0, 14.0, 1 / 30)
    in_contact = np.zeros(len(t), bool)
    for tr in TRIALS:
        if tr.contact:
            in_contact |= (t >= tr.start_s + tr.contact[0]) & (t <= tr.start_s + tr.contact[1])
    assert o["n"] == int((in_contact & ~bad(t)).sum())
    # and the camera against the truth, in a simulated session, without being declared
    truth = comps["kinect-area-truth-area-mm2"]
    assert truth["declared"] is False and truth["overall"]["bias"] == pytest.approx(50.0)
    assert str(c_path) in res.html.read_text()
