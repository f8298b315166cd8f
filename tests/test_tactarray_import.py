"""Importing a Chameleon-style CSV export of the mat into a session: a CSV written by the
emulator on a shifted (and drifting) clock comes back aligned to within one mat frame of the
truth; defects of the export are counted; bad exports and bad requests are clear errors; the
original session is never changed."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from acquire.import_tactarray import CsvImportError, dtw_residual, import_csv, read_csv
from acquire.store import SessionWriter
from devices.base import StreamSpec
from devices.schemas import event
from devices.sim.scene import Scene, TrialSpec
from devices.sim.truth import CONTACT
from devices.tactarray.calibration import PSI_KPA
from devices.tactarray.emulator import CsvTruth, MatModel, TactArrayEmulator, TactArrayOptions
from devices.tactarray.protocol import CsvLayout
from processing.load import read_messages, scan

FRAME_S = 1 / 29.3
START_NS = 1_700_000_000_000_000_000  # the session's start, UTC ns


@dataclass
class Recorded:
    scene: Scene
    session: Path
    duration_s: float


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """An offline scene with the paper's area gestures, and a session of its truth contact
    (scene time 0 = session start)."""
    scene = Scene(seed=3, spacing_mm=2.0, devices=["mat"])
    trials = [("press", "low", {"fingers": "single"}), ("press", "high", {"fingers": "single"}),
              ("press", "medium", {"fingers": "multi"}), ("hold", "low", {}),
              ("hold", "high", {}), ("shake", None, {}), ("press", "high", {"fingers": "multi"})]
    t = 1.0
    for i, (g, level, params) in enumerate(trials):
        d = 6.0 if g == "shake" else 4.0
        scene.begin_trial(TrialSpec(i, g, level, duration_s=d, params=params), at=t)
        scene.end_trial(at=t + d)
        t += d + 1.5
    duration = t + 1.0
    path = tmp_path_factory.mktemp("import") / "session.mcap"
    with SessionWriter(path) as w:
        w.add_channel("/session/events", event())
        w.write_topic("/session/events", {"metadata": {"kind": "session_start"}},
                      log_time_ns=START_NS)
        w.add_stream("truth", "truth", StreamSpec("contact", CONTACT, 30.0))
        for k in range(int(duration * 30)):
            tk = k / 30
            c = scene.contact(tk)
            w.write_topic("/truth/contact", {
                "contact": c.contact, "area_mm2": c.area_mm2, "depth_max_mm": c.depth_max_mm,
                "depth_mean_mm": c.depth_mean_mm, "velocity_abs_mm_s": 0.0,
                "velocity_vertical_mm_s": 0.0, "velocity_longitudinal_mm_s": 0.0,
                "velocity_lateral_mm_s": 0.0, "trial": 0}, log_time_ns=START_NS + round(tk * 1e9),
                sequence=k)
    return Recorded(scene, path, duration)


def _export(rec: Recorded, path: Path, *, offset_s: float = 37.25, drift_ppm: float = 80.0,
            seed: int = 1, layout: CsvLayout | None = None, p_missing_cell: float = 0.0,
            **options: object) -> CsvTruth:
    emu = TactArrayEmulator({"seed": seed, "offset_s": offset_s, "drift_ppm": drift_ppm,
                             **options}, sim=rec.scene, device="mat")
    return emu.write_csv(path, start_s=0.7, duration_s=rec.duration_s - 1.5, layout=layout,
                         p_missing_cell=p_missing_cell)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _frame_errors(truth: CsvTruth, out: Path, topic: str = "/mat/summary") -> np.ndarray:
    """Per imported frame: its session time minus the truth (the scene time it was taken),
    in mat frames."""
    msgs = list(read_messages(out, [topic]))
    csv_t = read_csv(truth.path).time_s  # publish_time is 0 for negative export times
    got = np.array([(m.log_time_ns - START_NS) / 1e9 for m in msgs])
    return np.asarray((got - truth.scene_time(csv_t)) / FRAME_S)


def test_a_csv_on_a_shifted_clock_imports_back_within_one_frame(recorded: Recorded,
                                                                 tmp_path: Path) -> None:
    truth = _export(recorded, tmp_path / "mat.csv")
    before = _sha(recorded.session)
    out = tmp_path / "with-mat.mcap"
    report = import_csv(tmp_path / "mat.csv", recorded.session, out)
    a = report.alignment
    assert a.method == "xcorr" and a.reference == "/truth/contact:area_mm2"
    assert a.offset_s == pytest.approx(-37.25, abs=FRAME_S)
    assert a.correlation is not None and a.correlation > 0.9
    err = _frame_errors(truth, out)
    assert len(err) == truth.frames == report.frames
    assert np.abs(err).max() < 1.0, f"worst frame off by {np.abs(err).max():.2f} frames"
    # the DTW check agrees: no residual beyond a frame where the signals move
    assert a.dtw["backend"] in {"dtaidistance", "numpy"}
    assert abs(a.dtw["residual_median_frames"]) <= 1.0 and a.dtw["samples"] > 100
    # nothing of the session was lost or changed; the import says what it did
    assert _sha(recorded.session) == before
    old, new = scan(recorded.session), scan(out)
    counts = {s.topic: s.count for s in new.streams}
    for s in old.streams:
        assert counts[s.topic] == s.count
    assert counts["/mat/pressure"] == counts["/mat/summary"] == truth.frames
    assert new.finalized and "mat/geometry.json" in new.attachments
    meta = json.loads(new.metadata["import/mat"]["report"])
    assert meta["alignment"]["offset_s"] == pytest.approx(a.offset_s)
    assert meta["defects"] == {} and meta["csv_sha256"] == _sha(tmp_path / "mat.csv")
    # the imported grids are the mat's pressure in kPa
    grid = next(iter(read_messages(out, ["/mat/pressure"]))).message
    assert grid.column_count == 27 and [f.name for f in grid.fields] == ["pressure_kpa",
                                                                          "raw_counts"]


def test_a_drifting_clock_is_fitted_and_would_be_off_by_frames_otherwise(
        recorded: Recorded, tmp_path: Path) -> None:
    truth = _export(recorded, tmp_path / "mat.csv", offset_s=-5.0, drift_ppm=3000.0)
    plain = import_csv(tmp_path / "mat.csv", recorded.session, tmp_path / "a.mcap",
                       fit_drift=False)
    fitted = import_csv(tmp_path / "mat.csv", recorded.session, tmp_path / "b.mcap",
                        drift_window_s=10.0)
    assert plain.alignment.skew_ppm == 0.0
    assert np.abs(_frame_errors(truth, tmp_path / "a.mcap")).max() > 1.0
    assert len(fitted.alignment.windows) >= 4  # the runner-up and three windows
    assert fitted.alignment.skew_ppm == pytest.approx(-3000 / 1.003, abs=500)
    assert np.abs(_frame_errors(truth, tmp_path / "b.mcap")).max() < 1.0


def test_a_given_offset_is_applied_as_said(recorded: Recorded, tmp_path: Path) -> None:
    _export(recorded, tmp_path / "mat.csv")
    out = tmp_path / "o.mcap"
    report = import_csv(tmp_path / "mat.csv", recorded.session, out, align=-37.0,
                        device="pad")
    assert report.alignment.method == "offset"
    frames = read_csv(tmp_path / "mat.csv")
    msgs = list(read_messages(out, ["/pad/summary"]))
    want = START_NS + np.round((frames.time_s - 37.0) * 1e9).astype(np.int64)
    assert [m.log_time_ns for m in msgs] == want.tolist()
    assert [m.sequence for m in msgs] == frames.index.tolist()


def test_missing_cells_are_counted_and_the_import_still_aligns(recorded: Recorded,
                                                               tmp_path: Path) -> None:
    truth = _export(recorded, tmp_path / "mat.csv", p_missing_cell=0.002)
    assert truth.missing_cells > 100
    report = import_csv(tmp_path / "mat.csv", recorded.session, tmp_path / "o.mcap")
    assert report.defects == {"missing_cells": truth.missing_cells}
    assert any("element cells missing" in e for e in report.examples)
    assert np.abs(_frame_errors(truth, tmp_path / "o.mcap")).max() < 1.0


def test_raw_counts_exports_are_calibrated_on_import(recorded: Recorded,
                                                     tmp_path: Path) -> None:
    opts = {"gain_spread": 0.2, "baseline_counts": 1000, "zero_drift_kpa_per_min": 0.0}
    counts_layout = CsvLayout(value_units="counts")
    _export(recorded, tmp_path / "counts.csv", layout=counts_layout, seed=7, **opts)
    _export(recorded, tmp_path / "psi.csv", seed=7, **opts)
    cal = tmp_path / "mat-cal.txt"
    from devices.sim.clocks import device_seed

    cal.write_text(MatModel(TactArrayOptions(seed=7, **opts), device_seed(7, "mat"))
                   .calibration_text())
    a = import_csv(tmp_path / "counts.csv", recorded.session, tmp_path / "a.mcap",
                   counts_layout, align=0.0, settings={"calibration": str(cal)})
    assert a.calibration == str(cal)
    import_csv(tmp_path / "psi.csv", recorded.session, tmp_path / "b.mcap", align=0.0)
    ga = [np.frombuffer(m.message.data, "<f4").reshape(12, 27, 2)
          for m in read_messages(tmp_path / "a.mcap", ["/mat/pressure"])]
    gb = [np.frombuffer(m.message.data, "<f4").reshape(12, 27, 2)
          for m in read_messages(tmp_path / "b.mcap", ["/mat/pressure"])]
    assert np.isnan(gb[0][..., 1]).all() and ga[0][..., 1].min() > 500  # raw counts kept
    diff = max(float(np.abs(x[..., 0] - y[..., 0]).max()) for x, y in zip(ga, gb, strict=True))
    assert diff < 0.02 * PSI_KPA, f"calibrated counts and exported psi differ by {diff} kPa"


def test_layouts_are_settings(recorded: Recorded, tmp_path: Path) -> None:
    base = _export(recorded, tmp_path / "a.csv", seed=2)
    odd = CsvLayout(header_rows=4, delimiter=";", index_column=None, time_column=0,
                    time_units="ms", first_element_column=1, element_order="column-major")
    _export(recorded, tmp_path / "b.csv", seed=2, layout=odd)
    a, b = read_csv(base.path), read_csv(tmp_path / "b.csv", odd)
    np.testing.assert_allclose(a.time_s, b.time_s, atol=1e-6)
    np.testing.assert_allclose(a.values, b.values)
    assert b.defects == {}


def test_defective_lines_are_counted_with_their_line_numbers(tmp_path: Path) -> None:
    lay = CsvLayout(rows=2, cols=3)
    lines = ["Frame,Time (s),R1C1,R1C2,R1C3,R2C1,R2C2,R2C3",
             "0,0.000,1,2,3,4,5,6",
             "1,0.034,1,,3,4,5,6",        # a missing cell
             "2,0.068,1,2,3,4",           # a short line
             "3,,1,2,3,4,5,6",            # no time
             "4,0.060,1,2,3,4,5,6",       # time going back
             "6,0.136,1,2,x,4,5,6,",      # a bad cell, trailing separator; index skips 5
             "7,0.170,1,2,3,4,5,6,7",     # an extra cell
             ""]
    path = tmp_path / "d.csv"
    path.write_text("\n".join(lines))
    f = read_csv(path, lay)
    assert f.defects == {"missing_cells": 3, "short_lines": 1, "bad_time_lines": 1,
                         "time_not_increasing": 1, "bad_cells": 1, "index_gaps": 1,
                         "long_lines": 1}
    assert f.index.tolist() == [0, 1, 2, 6, 7]
    assert np.isnan(f.values[1, 0, 1]) and np.isnan(f.values[2, 1, 1:]).all()
    assert f.values[4].tolist() == [[1, 2, 3], [4, 5, 6]]
    text = " ".join(f.examples)
    for where in ("d.csv:3", "d.csv:4", "d.csv:5", "d.csv:6", "d.csv:7", "d.csv:8"):
        assert where in text


def test_an_export_of_another_mat_is_a_clear_error(recorded: Recorded, tmp_path: Path) -> None:
    path = tmp_path / "small.csv"
    path.write_text("Frame,Time\n" + "".join(f"{k},{k / 29.3},{','.join(['0'] * 100)}\n"
                                             for k in range(50)))
    out = tmp_path / "o.mcap"
    with pytest.raises(CsvImportError) as info:
        import_csv(path, recorded.session, out)
    msg = str(info.value)
    assert "small.csv" in msg and "100 element columns" in msg and "12 x 27 = 324" in msg
    assert "layout.rows" in msg
    assert not out.exists()


def test_bad_requests_are_refused_before_anything_is_written(recorded: Recorded,
                                                             tmp_path: Path) -> None:
    _export(recorded, tmp_path / "mat.csv")
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep me")
    with pytest.raises(CsvImportError, match="overwrites nothing"):
        import_csv(tmp_path / "mat.csv", recorded.session, out)
    assert out.read_bytes() == b"keep me"
    with pytest.raises(CsvImportError, match=r"no numeric field 'area' on /truth/contact.*"
                       r"Candidates: /truth/contact:area_mm2"):
        import_csv(tmp_path / "mat.csv", recorded.session, tmp_path / "p.mcap",
                   reference="/truth/contact:area")
    first = tmp_path / "first.mcap"
    import_csv(tmp_path / "mat.csv", recorded.session, first, align=-37.0)
    with pytest.raises(CsvImportError, match="already has /mat/pressure"):
        import_csv(tmp_path / "mat.csv", first, tmp_path / "second.mcap", align=-37.0)
    # one hold of another session would fit any of this session's holds: ambiguous
    other = Scene(seed=11, spacing_mm=2.0)
    other.begin_trial(TrialSpec(0, "hold", "high", duration_s=3.0), at=20.0)
    other.end_trial(at=23.0)
    emu = TactArrayEmulator({"seed": 1, "offset_s": 0.0}, sim=other, device="mat")
    emu.write_csv(tmp_path / "other.csv", start_s=15.0, duration_s=15.0)
    with pytest.raises(CsvImportError, match="ambiguous alignment.*align=SECONDS"):
        import_csv(tmp_path / "other.csv", recorded.session, tmp_path / "q.mcap")
    assert not (tmp_path / "p.mcap").exists() and not (tmp_path / "q.mcap").exists()


@pytest.mark.parametrize("backend", ["dtaidistance"])
def test_dtw_residual_measures_a_left_over_shift(backend: str) -> None:
    if backend == "dtaidistance":
        pytest.importorskip("dtaidistance")
    rng = np.random.default_rng(0)
    t = np.arange(0, 40, FRAME_S)
    sig = np.zeros_like(t)
    for start in rng.uniform(0, 37, 8):
        sig += np.clip(np.minimum(t - start, start + 2.5 - t) * 4, 0, 1) * rng.uniform(1, 3)
    for shift in (0, 3, -2):
        got = dtw_residual(np.roll(sig, shift), sig, 29.3, backend=backend)  # type: ignore[arg-type]
        assert got["backend"] == backend
        assert got["residual_median_frames"] == pytest.approx(-shift, abs=0.5)
