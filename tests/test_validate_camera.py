"""The camera in the validation: its constant latency found from motion
(`processing.align.lag_at_times`, `processing.validate.correct_camera_latency`, on series whose
delay is known by construction), and the tolerances its comparisons with the truth take over."""

from __future__ import annotations

import numpy as np
import pytest

from processing.align import lag_at_times
from processing.validate import Measurement, correct_camera_latency


def _speed(t_s: np.ndarray) -> np.ndarray:
    """An irregular, non-periodic hand speed (mm/s): bursts of motion between rests."""
    return 80.0 * np.abs(np.sin(2.1 * t_s) * np.sin(0.37 * t_s + 1.0)) \
        + 40.0 * np.abs(np.sin(5.3 * t_s + 0.4))


@pytest.mark.parametrize("delay_s", [0.035, -0.012, 0.0, 0.1])
def test_lag_at_times_finds_a_known_delay_across_rates(delay_s: float) -> None:
    t_ref = np.arange(0, 20, 1 / 240)  # a 240 Hz tracker
    t_cam = np.arange(0.013, 20, 1 / 30)  # a 30 fps camera, its own phase
    cam = _speed(t_cam - delay_s)  # the camera shows each moment delay_s late
    cam[100:130] = np.nan  # the hand lost for a second
    rng = np.random.default_rng(3)
    cam += rng.normal(0, 2.0, cam.size)
    lag = lag_at_times(t_ref, _speed(t_ref), t_cam, cam, 0.25)
    assert lag.lag_s == pytest.approx(delay_s, abs=0.002)
    assert lag.correlation > 0.95
    assert lag.lag_samples == pytest.approx(delay_s * 30, abs=0.1)


def test_lag_at_times_refuses_too_little_overlap() -> None:
    t = np.arange(0, 1, 1 / 30)
    with pytest.raises(ValueError, match="finite samples"):
        lag_at_times(t, _speed(t), t[:10], _speed(t[:10]), 0.1)
    with pytest.raises(ValueError, match="no lag"):
        lag_at_times(t, np.ones(t.size), t, np.ones(t.size), 0.1)  # constant: no correlation


def _m(device: str, kind: str, t_s: np.ndarray, speed: np.ndarray) -> Measurement:
    t_ns = np.round(1_800_000_000e9 + t_s * 1e9).astype(np.int64)
    return Measurement(device, kind, t_ns, {"velocity_abs_mm_s": speed},
                       onsets_ns=t_ns[[10, 50]].copy())


def test_camera_latency_is_estimated_against_the_em_tracker_and_taken_out() -> None:
    t_em, t_cam = np.arange(0, 15, 1 / 240), np.arange(0, 15, 1 / 30)
    em = _m("em", "em", t_em, _speed(t_em))
    truth = _m("truth", "truth", t_em, _speed(t_em + 0.5))  # must not be the one used
    cam = _m("kinect", "camera", t_cam, _speed(t_cam - 0.035))
    before, onsets = cam.t_ns.copy(), cam.onsets_ns.copy()
    (row,) = correct_camera_latency({"truth": truth, "em": em, "kinect": cam})
    assert row["against"] == "em" and row["applied"] is True and row["problem"] == ""
    assert row["latency_ms"] == pytest.approx(35.0, abs=1.5)
    shift = before - cam.t_ns
    assert np.all(shift == shift[0]) and shift[0] == pytest.approx(35e6, abs=1.5e6)
    assert np.array_equal(onsets - cam.onsets_ns, shift[:2])
    assert any("late against em" in n for n in cam.notes)


def test_camera_latency_not_applied_when_the_motions_do_not_match() -> None:
    t_em, t_cam = np.arange(0, 15, 1 / 240), np.arange(0, 15, 1 / 30)
    rng = np.random.default_rng(0)
    em = _m("em", "em", t_em, _speed(t_em))
    cam = _m("kinect", "camera", t_cam, rng.uniform(0, 100, t_cam.size))  # unrelated
    before = cam.t_ns.copy()
    (row,) = correct_camera_latency({"em": em, "kinect": cam})
    assert row["applied"] is False and "correlate" in row["problem"]
    assert np.array_equal(cam.t_ns, before)


def test_camera_latency_without_a_motion_reference_says_so() -> None:
    t = np.arange(0, 5, 1 / 30)
    cam = _m("kinect", "camera", t, _speed(t))
    mat = Measurement("mat", "mat", cam.t_ns.copy(), {"area_mm2": np.ones(t.size)})
    (row,) = correct_camera_latency({"mat": mat, "kinect": cam})
    assert row["applied"] is False and row["latency_ms"] is None
    assert "no motion reference" in row["problem"]


def test_a_device_against_the_truth_takes_its_declared_tolerance() -> None:
    from processing.validate import specs_from_rig

    kinds = {"kinect": "camera", "em": "em", "mat": "mat", "truth": "truth"}
    specs = {s.name: s for s in specs_from_rig([
        {"name": "velocity", "reference": "em", "measured": "kinect", "quantity": "velocity",
         "tolerance": 20},
        {"name": "force-depth", "reference": "mat", "measured": "kinect", "quantity": "depth"},
        {"name": "area", "reference": "mat", "measured": "kinect", "quantity": "area"},
    ], kinds)}
    assert specs["kinect-velocity-truth"].tolerance == 20  # taken over
    assert specs["kinect-velocity-truth"].declared is False
    assert specs["kinect-area-truth"].tolerance is None  # the declared one has none
    assert specs["kinect-depth-truth"].tolerance is None
    assert specs["em-velocity-truth"].tolerance is None  # em is only ever a reference


def test_camera_latency_against_the_truth_when_the_rig_has_no_tracker() -> None:
    t_ref, t_cam = np.arange(0, 15, 1 / 100), np.arange(0, 15, 1 / 30)
    truth = _m("truth", "truth", t_ref, _speed(t_ref))
    cam = _m("kinect", "camera", t_cam, _speed(t_cam - 0.02))
    (row,) = correct_camera_latency({"truth": truth, "kinect": cam})
    assert row["against"] == "truth" and row["applied"] is True
    assert row["latency_ms"] == pytest.approx(20.0, abs=1.5)
