"""The TactArray plugin: the device contract on its emulator, pressure from the scene,
calibration and geometry, every bridge defect counted exactly, UDP, the reference sender, and
the sim-area rig recording the mat."""

from __future__ import annotations

import re
import socket
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devices.errors import DeviceProtocolError, SettingsError
from devices.sim.clocks import device_seed
from devices.sim.geometry import Arm
from devices.sim.scene import Scene, TrialSpec
from devices.tactarray.calibration import (
    PSI_KPA,
    Calibration,
    CalibrationFileError,
    load_calibration,
    parse_calibration,
)
from devices.tactarray.device import TactArray
from devices.tactarray.emulator import MatModel, TactArrayEmulator, TactArrayOptions
from devices.tactarray.geometry import MatPlacement, mat_geometry, summarise
from tests.conftest import REPO
from tests.device_contract import DeviceContract, read_for
from tests.tactarray_sender import reference_sender

DATA = Path(__file__).parent / "data" / "tactarray"

#: The device entry for rigs/sim-area.yaml (given to the maintainers as the snippet).
SIM_AREA_SNIPPET = """\
  - name: mat
    plugin: tactarray
    url: sim://tactarray?seed=8&link=tcp
    settings: {rate_hz: 29.3, contact_threshold_kpa: 0.5}
"""


class TestTactArrayTcp(DeviceContract):
    PLUGIN = "tactarray"
    URL = "sim://tactarray?seed=3&link=tcp"
    SETTINGS: dict[str, Any] = {}
    RATE_TOLERANCE = 0.2



Trials = list[tuple[str, str | None, dict[str, Any], float]]


def _scene(speed: float) -> Scene:
    return Scene(seed=2, speed=speed, spacing_mm=2.0, devices=["mat"])


def _perform(scene: Scene, trials: Trials, lead_s: float = 0.3) -> None:
    """Script ``trials`` from now (call it once the device reads, so that none is missed)."""
    t = scene.now() + lead_s
    for i, (g, level, params, dur) in enumerate(trials):
        scene.begin_trial(TrialSpec(i, g, level, duration_s=dur, params=params), at=t)
        scene.end_trial(at=t + dur)
        t += dur + 0.5


# -- pressure from the scene -------------------------------------------------------------------

def test_pressure_follows_the_scene_and_matches_the_emulators_truth() -> None:
    scene = _scene(speed=3.0)
    with TactArray("mat", "sim://tactarray?seed=1&zero_drift_kpa_per_min=0", sim=scene) as dev:
        dev.start()
        _perform(scene, [("press", "high", {"fingers": "single"}, 2.5)])
        samples = read_for(dev, 1.6)
        emu = dev.transport.emulator
        truth = dict(emu.truth)
    summaries = [s for s in samples if s.stream == "summary"]
    grids = {s.seq: s for s in samples if s.stream == "pressure"}
    assert len(summaries) > 60  # 29.3 Hz of scene time at 3x
    pressed = [s.payload for s in summaries if s.payload["contact_area_mm2"] > 0]
    assert len(pressed) > 20, "the press was seen"
    mid = pressed[len(pressed) // 2]
    # the index fingertip is placed over x = 0, y = 125 mm (the middle of the arm)
    x, y, z = mid["cop_mm"]
    assert abs(x) < 8 and abs(y - 125) < 12 and z > 20
    assert 30 <= mid["contact_area_mm2"] <= 400
    assert mid["peak_pressure_kpa"] > 10 and mid["total_force_n"] > 0.1
    # every published grid is the emulator's true pressure, within the element noise
    worst = 0.0
    for s in summaries:
        counter = s.payload["counter"]
        if counter not in truth:
            continue
        cells = grids[s.seq].payload["values"]
        worst = max(worst, float(np.abs(cells[..., 0] - truth[counter]).max()))
    kpa_per_count = 0.002 * PSI_KPA
    assert worst < 5 * kpa_per_count, f"worst element error {worst:.3f} kPa"


def test_calibration_file_is_applied_on_read_and_raw_counts_kept(tmp_path: Path) -> None:
    opts = {"seed": 4, "gain_spread": 0.15, "baseline_counts": 800, "unused": 6,
            "zero_drift_kpa_per_min": 0}
    model = MatModel(TactArrayOptions(**opts), device_seed(4, "mat"))  # the emulator's mat
    cal = tmp_path / "mat-cal.txt"
    cal.write_text(model.calibration_text())
    url = "sim://tactarray?" + "&".join(f"{k}={v}" for k, v in opts.items())
    scene = _scene(speed=3.0)
    errors: dict[str, float] = {}
    for name, settings in (("file", {"calibration": str(cal)}), ("nominal", {})):
        with TactArray("mat", url, settings, sim=scene) as dev:
            dev.start()
            if name == "file":
                _perform(scene, [("hold", "high", {}, 6.0)])
            samples = read_for(dev, 0.8)
            truth = dict(dev.transport.emulator.truth)
            files = dev.calibration_files()
        counter_of = {s.seq: s.payload["counter"] for s in samples if s.stream == "summary"}
        grids = [(counter_of[s.seq], s.payload["values"]) for s in samples
                 if s.stream == "pressure" and s.seq in counter_of]
        assert len(grids) > 40
        err = 0.0
        for counter, cells in grids:
            used = ~model.unused
            err = max(err, float(np.nanmax(np.abs(cells[..., 0] - truth[counter])[used])))
            if name == "file":
                assert np.isnan(cells[..., 0][model.unused]).all(), "unused elements: no value"
                assert not np.isnan(cells[..., 1]).any(), "raw counts are kept for all"
                assert cells[..., 1].min() >= 0 and cells[..., 1][used].mean() > 500
        errors[name] = err
        if name == "file":
            assert files["calibration.txt"] == cal.read_bytes()
            assert b"positions_mm" in files["geometry.json"]
    assert errors["file"] < 0.1, errors
    assert errors["nominal"] > 10 * errors["file"], errors  # the file made the difference


def test_a_calibration_file_for_another_mat_is_refused_naming_file_and_setting(
        tmp_path: Path) -> None:
    other = tmp_path / "other-cal.txt"
    other.write_text("Calibration\n" + "100\t0\t100\t1\t200\t\n" * 300)
    dev = TactArray("mat", "sim://tactarray?seed=1", {"calibration": str(other)})
    with pytest.raises(CalibrationFileError) as info:
        dev.open()
    msg = str(info.value)
    assert "mat" in msg and "other-cal.txt" in msg and "300 element lines" in msg
    assert "12 x 27 = 324" in msg and "settings.calibration" in msg
    assert dev.state == "closed"


def test_a_bridge_sending_another_shape_is_a_clear_error() -> None:
    dev = TactArray("mat", "sim://tactarray?seed=1", {"rows": 16, "cols": 20})
    with dev, pytest.raises(DeviceProtocolError) as info:
        dev.start()
        read_for(dev, 3.0)
    msg = str(info.value)
    assert "12 x 27" in msg and "16 x 20" in msg and "settings.rows" in msg
    assert dev.link_stats["shape_errors"] >= 10


def test_every_bridge_defect_is_counted_exactly_and_reported() -> None:
    scene = _scene(speed=4.0)
    with TactArray("mat", "sim://tactarray?seed=6", {"defect_report_interval_s": 0.2},
                   sim=scene) as dev:
        dev.start()
        emu = dev.transport.emulator
        read_for(dev, 0.2)
        faults = {"drop_prob": 0.04, "duplicate_prob": 0.05, "swap_prob": 0.05,
                  "size_error_prob": 0.03, "shape_error_prob": 0.03, "garbage_prob": 0.05}
        for k, v in faults.items():
            setattr(emu.options, k, v)
        samples = read_for(dev, 2.5)
        events = dev.pop_events()
        for k in faults:
            setattr(emu.options, k, 0.0)
        samples += read_for(dev, 0.4)
        events += dev.pop_events()
        stats = dev.link_stats
    injected = Counter(kind for _, kind in emu.fault_log if kind)
    assert min(injected[k] for k in ("skip", "duplicate", "swap", "size", "shape")) >= 2, \
        injected
    assert stats["duplicates"] == injected["duplicate"]
    assert stats["late_frames"] == injected["swap"]
    assert stats["size_errors"] == injected["size"]
    assert stats["shape_errors"] == injected["shape"]
    assert stats["missing_frames"] == (injected["skip"] + injected["size"] + injected["shape"]
                                       + injected["swap"])
    assert stats["garbage_bytes"] == emu.injected["garbage_bytes"]
    assert stats["crc_errors"] == 0 and stats["counter_resets"] == 0
    # what was published stays in order, and every good frame was published once
    seqs = [s.seq for s in samples if s.stream == "pressure"]
    assert seqs == sorted(set(seqs))
    published = [s.payload["counter"] for s in samples if s.stream == "summary"]
    good = [c for c, kind in emu.fault_log if kind in {"", "duplicate"}
            and published[0] <= c <= published[-1]]
    assert published == good
    reported = Counter()
    for ev in events:
        assert ev["kind"] == "mat_defect"
        reported[ev["defect"]] += ev["count"]
    for kind in ("duplicates", "late_frames", "size_errors", "shape_errors", "missing_frames",
                 "garbage_bytes"):
        assert reported[kind] == stats[kind], kind


def test_counter_wrap_late_frames_and_restart_are_told_apart() -> None:
    dev = TactArray("mat", "tcp://127.0.0.1:9")  # never opened: only the counter logic
    seqs = [dev._sequence(c) for c in (2**32 - 2, 2**32 - 1, 0, 1, 3)]
    assert seqs == [2**32 - 2, 2**32 - 1, 2**32, 2**32 + 1, 2**32 + 3]
    assert dev.link_stats["missing_frames"] == 1 and dev.link_stats["counter_resets"] == 0
    assert dev._sequence(2) is None and dev.link_stats["late_frames"] == 1
    assert dev._sequence(3) is None and dev.link_stats["duplicates"] == 1
    restart = dev._sequence((3 - 1000) % 2**32)  # far behind the newest: a restart
    assert restart == (3 - 1000) % 2**32 and dev.link_stats["counter_resets"] == 1
    assert dev._sequence((4 - 1000) % 2**32) == restart + 1


# -- UDP and the reference sender ---------------------------------------------------------------

def test_udp_bridge_frames_are_received_and_gaps_counted() -> None:
    emu = TactArrayEmulator({"seed": 5, "drop_prob": 0.05, "demo": False}, device="mat")
    with TactArray("mat", "udp://127.0.0.1:0") as dev:
        port = dev.transport.local_port
        sender = threading.Thread(target=emu.send_udp, args=("127.0.0.1", port), daemon=True)
        sender.start()
        try:
            dev.start()
            samples = read_for(dev, 1.5)
        finally:
            emu.stopping.set()
            sender.join(2)
        samples += read_for(dev, 0.3)  # what was in flight
    got = [s for s in samples if s.stream == "summary"]
    assert len(got) > 30
    first, last = got[0].payload["counter"], got[-1].payload["counter"]
    skipped = sum(1 for c, kind in emu.fault_log if kind == "skip" and first < c < last)
    assert skipped >= 1
    assert dev.link_stats["missing_frames"] == skipped


def test_udp_url_options_are_checked() -> None:
    from devices.errors import TransportURLError

    dev = TactArray("mat", "udp://127.0.0.1:0?bufsize=1")
    with pytest.raises(TransportURLError, match="accepted: rcvbuf_bytes"):
        dev.open()
    assert dev.state == "closed"


def test_reference_sender_command_line_feeds_the_driver(tmp_path: Path) -> None:
    """The sender's CPU is measured by ``benchmarks/bench_emulator_cpu.py``."""
    with reference_sender(20, capture_stderr=True) as sender, sender.device as dev:
        dev.start()
        samples = read_for(dev, 2.0)
    err = sender.stderr
    summaries = [s for s in samples if s.stream == "summary"]
    assert len(summaries) >= 45
    assert "bridge listening on tcp://127.0.0.1" in err
    counters = [s.payload["counter"] for s in summaries]
    assert counters == list(range(counters[0], counters[0] + len(counters)))


# -- the emulated sensor -----------------------------------------------------------------------

def _pressed(rows: int = 12, cols: int = 27) -> np.ndarray:
    p = np.zeros((rows, cols))
    p[5:7, 12:15] = 8.0
    return p


def test_sensor_saturates_at_the_range_and_the_driver_counts_it() -> None:
    o = TactArrayOptions(noise_counts=0.0, zero_drift_kpa_per_min=0.0)
    m = MatModel(o, 1)
    p = _pressed() * 10  # 80 kPa, far above 3.05 psi (21 kPa)
    counts = m.sense(p, 0.0, np.random.default_rng(0))
    cal = Calibration.linear(12, 27, o.kpa_per_count)
    kpa = cal.apply(counts)
    assert kpa.max() == pytest.approx(3.05 * PSI_KPA, abs=o.kpa_per_count)
    s = summarise(kpa, m.geometry, threshold_kpa=0.5, saturation_kpa=3.05 * PSI_KPA)
    assert s["saturated_elements"] == 6 and s["contact_elements"] == 6


def test_zero_drift_grows_with_time_and_noise_has_the_set_spread() -> None:
    o = TactArrayOptions(noise_counts=2.0, zero_drift_kpa_per_min=0.05, baseline_counts=500)
    m = MatModel(o, 2)
    rng = np.random.default_rng(0)
    zero = np.zeros((12, 27))
    start = np.stack([m.sense(zero, 0.0, rng) for _ in range(20)]).astype(float)
    later = np.stack([m.sense(zero, 600.0, rng) for _ in range(20)]).astype(float)
    drift_kpa = (later.mean(0) - start.mean(0)) / m.gain
    # set: 0.05 kPa/min for 10 min is 0.5 kPa on average over the mat, and 2 counts of
    # noise; the mean over 20 frames of 324 elements has a standard error of 2/sqrt(20)
    # counts per element, 0.025 counts over the mat: the checks are far looser than that
    assert drift_kpa.mean() == pytest.approx(0.5, rel=0.15)
    assert start.std(0, ddof=1).mean() == pytest.approx(2.0, rel=0.1)


def test_creases_spread_a_press_along_the_fold() -> None:
    plain = MatModel(TactArrayOptions(noise_counts=0, zero_drift_kpa_per_min=0), 3)
    creased = MatModel(TactArrayOptions(noise_counts=0, zero_drift_kpa_per_min=0, creases=2,
                                        crease_gain=0.5), 3)
    # a press on top of each fold
    p = np.zeros((12, 27))
    for axis, idx in creased.creases:
        if axis == 0:
            p[idx, 10:13] = 8.0
        else:
            p[5:8, idx] = 8.0
    cal = Calibration.linear(12, 27, plain.options.kpa_per_count)
    rng = np.random.default_rng(0)
    areas = [summarise(cal.apply(m.sense(p, 0.0, rng)), m.geometry, threshold_kpa=0.5,
                       saturation_kpa=21.0)["contact_area_mm2"] for m in (plain, creased)]
    assert areas[1] > 1.5 * areas[0], areas
    idle = summarise(cal.apply(creased.sense(np.zeros((12, 27)), 0.0, rng)),
                     creased.geometry, threshold_kpa=0.5, saturation_kpa=21.0)
    assert idle["contact_area_mm2"] == 0, "the folds' preload stays under the threshold"


# -- calibration file ---------------------------------------------------------------------------

def test_calibration_curves_uncalibrated_and_unused_elements() -> None:
    cal = load_calibration(DATA / "cal_2x3.txt", rows=2, cols=3, units="psi")
    assert cal.counts() == {"calibrated": 4, "uncalibrated": 1, "unused": 1}
    raw = np.array([[[1250, 400, 2357], [0, 50, 100]],
                    [[2500, 0, 0], [0, 200, 150]],
                    [[500, 200, 0], [0, 0, 50]]], dtype=float)
    psi = cal.apply(raw) / PSI_KPA
    np.testing.assert_allclose(psi[0], [[0.5, 1.0, np.nan], [np.nan, 0.5, 0.5]])
    np.testing.assert_allclose(psi[1], [[5.0, -1.0, np.nan], [np.nan, 2.0, 1.0]])  # beyond
    np.testing.assert_allclose(psi[2], [[-1.0, 0.0, np.nan], [np.nan, 0.0, 0.0]])
    col = load_calibration(DATA / "cal_2x3.txt", rows=2, cols=3, order="column-major")
    # line 3 (uncalibrated) is element (0, 1) when the lines go down the columns
    assert col.status.tolist() == [[0, 1, 0], [0, 2, 0]]


@pytest.mark.parametrize(("text", "match"), [
    ("Calib\n1\t\n", "line 1 should be 'Calibration'"),
    ("Calibration\n100\t0\t100\t1\t\n" + "1\t\n" * 5, r":2: 4 values"),
    ("Calibration\n100\t0\tx\t\n" + "1\t\n" * 5, r":2: not a number"),
    ("Calibration\n100\t0\t100\t1\t100\t\n" + "1\t\n" * 5, r":2: two calibration points"),
])
def test_bad_calibration_lines_are_errors_with_the_line(text: str, match: str) -> None:
    with pytest.raises(CalibrationFileError, match=match) as info:
        parse_calibration(text, rows=2, cols=3, source="x-cal.txt", device="mat")
    assert "x-cal.txt" in str(info.value) and "settings.calibration" in str(info.value)


# -- geometry ----------------------------------------------------------------------------------

def test_elements_lie_on_the_forearm_at_the_mats_pitch() -> None:
    g = mat_geometry(12, 27)
    pts = g.positions_mm.reshape(-1, 3)
    arm = Arm()
    np.testing.assert_allclose(arm.top_z(pts[:, 0], pts[:, 1]), pts[:, 2], atol=1e-6)
    assert g.pitch_mm == pytest.approx((70 / 12, 140 / 27))
    along = np.linalg.norm(np.diff(g.positions_mm, axis=1), axis=-1)
    np.testing.assert_allclose(along, 140 / 27, rtol=3e-3)  # the taper adds a little
    across = np.linalg.norm(np.diff(g.positions_mm, axis=0), axis=-1)
    assert np.all(across < 70 / 12 + 1e-6) and np.all(across > 0.98 * 70 / 12)  # chords
    assert np.all(np.diff(g.positions_mm[:, 0, 0]) > 0), "row index runs towards +x"
    assert g.areas_mm2.sum() == pytest.approx(70 * 140)
    assert np.all(g.normals[..., 2] > 0.3)
    flipped = mat_geometry(12, 27, MatPlacement(flip_cols=True))
    np.testing.assert_allclose(flipped.positions_mm[:, ::-1], g.positions_mm)
    turned = mat_geometry(27, 12, MatPlacement(column_axis="lateral"))
    np.testing.assert_allclose(turned.positions_mm, np.swapaxes(g.positions_mm, 0, 1))


def test_a_mat_beyond_the_arm_is_refused() -> None:
    with pytest.raises(SettingsError, match="past the side of the forearm"):
        mat_geometry(12, 27, MatPlacement(width_mm=200), device="mat")
    with pytest.raises(SettingsError, match=r"beyond the forearm.*centre_y_mm"):
        mat_geometry(12, 27, MatPlacement(centre_y_mm=20), device="mat")


def test_summary_area_force_and_centre_of_pressure() -> None:
    g = mat_geometry(12, 27)
    p = np.zeros((12, 27))
    p[3, 4], p[3, 5] = 10.0, 30.0
    p[0, 0] = 0.4  # under the threshold
    p[11, 26] = np.nan  # an unused element
    s = summarise(p, g, threshold_kpa=0.5, saturation_kpa=21.0)
    a = g.areas_mm2[0, 0]
    assert s["contact_area_mm2"] == pytest.approx(2 * a, rel=1e-4)
    assert s["total_force_n"] == pytest.approx(40 * a / 1000, rel=1e-4)
    np.testing.assert_allclose(s["cop_mm"], (g.positions_mm[3, 4] + 3 * g.positions_mm[3, 5])
                               / 4, atol=1e-3)
    assert s["peak_pressure_kpa"] == 30.0 and s["saturated_elements"] == 1
    none = summarise(np.zeros((12, 27)), g, threshold_kpa=0.5, saturation_kpa=21.0)
    assert none["cop_mm"] is None and none["contact_area_mm2"] == 0


# -- the rig ------------------------------------------------------------------------------------

def test_sim_area_rig_records_the_mat_from_the_scene(tmp_path: Path) -> None:
    """rigs/sim-area.yaml as shipped, on a short protocol at 3x."""
    from acquire.config import parse_rig
    from acquire.session import Session
    from processing.load import read_messages, scan

    text = (REPO / "rigs" / "sim-area.yaml").read_text()
    head, _, _ = text.partition("protocol:")
    head = head.replace("scene: {seed: 8}", "scene: {seed: 8, speed: 3}")
    assert SIM_AREA_SNIPPET in head, "the shipped rig has the mat"
    # the camera's emulator is not under test here (and costs a core at 3x speed)
    head = re.sub(r"  - name: kinect\n(    .*\n)+", "", head)
    assert "azure-kinect" not in head
    rig = parse_rig(head + (
        "protocol:\n  order: sequential\n  blocks:\n"
        "    - {gesture: press, params: {fingers: multi}, levels: [high], repeats: 1, "
        "duration_s: 4, rest_s: 1}\n"
        "    - {gesture: hold, levels: [medium], repeats: 1, duration_s: 4, rest_s: 1}\n"))
    res = Session(rig, out_dir=tmp_path, auto=True).run()
    assert res.ok, res.failures
    summary = scan(res.path)
    topics = {s.topic: s for s in summary.streams}
    assert topics["/mat/pressure"].count > 60 and topics["/mat/summary"].count > 60
    assert topics["/mat/pressure"].dropped == 0
    assert "mat/geometry.json" in summary.attachments
    assert not [e for e in summary.events if e["kind"] in {"device_error", "mat_defect"}]
    mat = [(m.log_time_ns, m.message["contact_area_mm2"]) for m in
           read_messages(res.path, ["/mat/summary"])]
    truth = [(m.log_time_ns, m.message["area_mm2"]) for m in
             read_messages(res.path, ["/truth/contact"])]
    tm, am = np.array(mat, dtype=float).T
    tt, at = np.array(truth, dtype=float).T
    assert am.max() > 1000, "the hold covers much of the mat"
    r = np.corrcoef(np.interp(tt, tm, am), at)[0, 1]
    assert r > 0.85, f"mat area and truth area correlate at {r:.2f}"
    grid = next(iter(read_messages(res.path, ["/mat/pressure"]))).message
    assert grid.column_count == 27 and [f.name for f in grid.fields] == ["pressure_kpa",
                                                                          "raw_counts"]
    assert len(grid.data) == 12 * 27 * 8


def test_the_sim_area_snippet_is_a_valid_rig_entry() -> None:
    from acquire.config import parse_rig

    rig = parse_rig((REPO / "rigs" / "sim-area.yaml").read_text())
    (mat,) = [d for d in rig.config.devices if d.plugin == "tactarray"]
    assert mat.name == "mat" and mat.url.startswith("sim://tactarray")
    TactArray.validate_settings(mat.settings, device=mat.name)


def test_a_bridge_that_goes_away_is_a_disconnect_and_reconnect_resumes() -> None:
    from devices.errors import DeviceDisconnectedError

    with TactArray("mat", "sim://tactarray?seed=9") as dev:
        dev.start()
        before = read_for(dev, 0.5)
        dev.transport.emulator.link.close()  # the bridge program quits
        with pytest.raises(DeviceDisconnectedError):
            read_for(dev, 2.0)
        dev.reconnect()
        after = read_for(dev, 0.5)
    b = [s.seq for s in before if s.stream == "summary"]
    a = [s.seq for s in after if s.stream == "summary"]
    assert len(b) > 8 and len(a) > 8
    assert a[0] > b[-1], "the mat kept counting while the bridge was away"
    assert dev.link_stats["counter_resets"] == 0


def test_a_udp_rig_validates_against_the_transport_table_as_it_is() -> None:
    """``touchrig check`` parses every URL: udp:// and its one option are in the table."""
    from acquire.config import RigError, parse_rig

    rig = ("name: udp-mat\ndevices:\n  - name: mat\n    plugin: tactarray\n"
           "    url: udp://0.0.0.0:5005?rcvbuf_bytes=262144\n")
    assert parse_rig(rig).config.devices[0].url.startswith("udp://")
    with pytest.raises(RigError, match="rcvbuf_bytes"):
        parse_rig(rig.replace("rcvbuf_bytes=", "bufsize="))


def test_a_silent_bridge_is_a_bounded_timeout_naming_the_url() -> None:
    from devices.errors import DeviceTimeoutError

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    try:
        dev = TactArray("mute", f"tcp://127.0.0.1:{port}", {"first_frame_timeout_s": 0.5})
        t0 = time.monotonic()
        with dev, pytest.raises(DeviceTimeoutError) as info:
            dev.start()
        assert time.monotonic() - t0 < 3
    finally:
        server.close()
    msg = str(info.value)
    assert "mute" in msg and f"tcp://127.0.0.1:{port}" in msg and "(setting: url)" in msg
    assert "devices.tactarray.emulator" in msg
    assert dev.state == "closed"
