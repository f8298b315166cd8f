"""open_session / Stream: arrays read from finalized, killed and corrupted files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from processing.session import SessionError, open_session
from tests import procdata as d


@pytest.fixture(scope="module")
def finalized(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return d.write_session(tmp_path_factory.mktemp("s") / "s.mcap")


def test_laser_arrays_hold_what_was_written(finalized: Path) -> None:
    s = open_session(finalized)
    assert s.finalized and not s.damaged
    assert s.topics == ["/cam/depth", "/em/pose", "/laser/distance", "/session/events"]
    st = s.stream("/laser/distance")
    k = np.arange(d.N_LASER)
    t = d.T0_NS + np.round(k * 1e9 / d.LASER_HZ).astype(np.int64)
    assert np.array_equal(st.t_ns, t)
    assert np.array_equal(st.log_time_ns, t + 3_000_000)
    assert np.array_equal(st.publish_time_ns, k * 666_667)
    assert np.array_equal(st.sequence, k)
    want = np.array([np.nan if d.laser_value(i) is None else d.laser_value(i) for i in k])
    assert np.array_equal(st["distance_mm"], want, equal_nan=True)
    assert st["raw"].dtype == np.int64 and np.array_equal(st["raw"], k)
    assert st["status"][5] == "no_target" and st["status"][6] == "ok"
    assert st.units == {"distance_mm": "mm", "raw": "counts"}
    assert st.nominal_rate_hz == 1500.0 and st.frame_id == "laser" and st.device == "laser"


def test_protobuf_fields_are_flattened_with_dots(finalized: Path) -> None:
    st = open_session(finalized).stream("/em/pose")
    k = np.arange(d.N_POSE)
    assert len(st) == d.N_POSE
    # written in mm, stored in metres by the pose schema
    assert np.allclose(st["pose.position.x"], k / 1000.0)
    assert np.allclose(st["pose.position.y"], 2 * k / 1000.0)
    assert np.allclose(st["pose.orientation.w"], 1.0)
    assert np.array_equal(st.t_ns, d.T0_NS + np.round(k * 1e9 / 240).astype(np.int64))


def test_time_filtered_read_is_the_slice_of_the_whole(finalized: Path) -> None:
    s = open_session(finalized)
    whole = s.stream("/laser/distance")
    a, b = d.T0_NS + 500_000_000, d.T0_NS + 700_000_000
    part = s.stream("/laser/distance", start_ns=a, end_ns=b)
    m = (whole.log_time_ns >= a) & (whole.log_time_ns < b)
    assert 0 < len(part) == m.sum()
    assert np.array_equal(part.sequence, whole.sequence[m])
    assert np.array_equal(part["distance_mm"], whole["distance_mm"][m], equal_nan=True)


def test_images_are_lazy_and_decode_one_or_a_range(finalized: Path) -> None:
    st = open_session(finalized).stream("/cam/depth")
    assert st.is_image and len(st) == d.N_IMG
    assert "data" not in st.fields and np.array_equal(st["width"], [12] * d.N_IMG)
    assert np.array_equal(st.frame(3), d.image(3))
    many = st.frames(1, 4)
    assert many.shape == (3, 8, 12) and np.array_equal(many[2], d.image(3))
    with pytest.raises(ValueError, match="not an image stream"):
        open_session(finalized).stream("/em/pose").frame(0)


def test_trials_and_events(finalized: Path) -> None:
    s = open_session(finalized)
    kinds = [e["kind"] for e in s.events]
    assert kinds == ["session_start", "trial_start", "trial_stop", "trial_start", "trial_stop"]
    t1, t2 = s.trials
    assert (t1.trial, t1.block, t1.gesture, t1.completed) == (1, 0, "stroke", True)
    assert t1.start_ns == d.T0_NS + 200_000_000 and t1.stop_ns == d.T0_NS + 900_000_000
    assert t2.completed is False and t2.label == "Trial 2"
    assert s.metadata["session_summary"]["stopped_by"] == "test"


def test_killed_file_gives_the_same_arrays_up_to_where_it_stops(finalized: Path,
                                                              tmp_path: Path) -> None:
    cut = tmp_path / "killed.mcap"
    data = finalized.read_bytes()
    chunks = d.chunk_offsets(finalized)
    off, length = chunks[len(chunks) // 2]
    cut.write_bytes(data[: off + length // 2])  # killed in the middle of writing a chunk
    whole = open_session(finalized).stream("/laser/distance")
    s = open_session(cut)
    assert not s.finalized and s.truncated_at == off
    part = s.stream("/laser/distance")
    n = len(part)
    assert 0 < n < len(whole)
    assert np.array_equal(part.sequence, whole.sequence[:n])
    assert np.array_equal(part.t_ns, whole.t_ns[:n])
    assert np.array_equal(part["distance_mm"], whole["distance_mm"][:n], equal_nan=True)


def test_corrupted_chunk_is_skipped_and_the_rest_read(finalized: Path, tmp_path: Path) -> None:
    chunks = d.chunk_offsets(finalized)
    off, length = chunks[10]
    bad = d.corrupt(finalized, tmp_path / "bad.mcap", off + length - 20)
    whole = open_session(finalized).stream("/laser/distance")
    s = open_session(bad)
    got = s.stream("/laser/distance")
    assert any("chunk" in x for x in s.damaged)
    assert 0 < len(got) < len(whole)
    idx = np.searchsorted(whole.sequence, got.sequence)
    assert np.array_equal(whole.sequence[idx], got.sequence)
    assert got.sequence[-1] == whole.sequence[-1]  # chunks after the damage are read
    assert np.array_equal(got["distance_mm"], whole["distance_mm"][idx], equal_nan=True)


def test_footerless_copy_reads_sequentially_to_the_same_arrays(finalized: Path,
                                                              tmp_path: Path) -> None:
    p = d.write_session(tmp_path / "open.mcap", finish=False)
    s = open_session(p)
    assert not s.finalized
    a = s.stream("/em/pose")
    b = open_session(finalized).stream("/em/pose")
    assert np.array_equal(a.sequence, b.sequence)
    assert np.array_equal(a["pose.position.z"], b["pose.position.z"])
    assert [t.trial for t in s.trials] == [1, 2]


def test_unknown_topic_and_non_mcap(finalized: Path, tmp_path: Path) -> None:
    with pytest.raises(SessionError, match="no topic '/x'"):
        open_session(finalized).stream("/x")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(SessionError, match="not an MCAP file"):
        open_session(junk)
    with pytest.raises(FileNotFoundError):
        open_session(tmp_path / "none.mcap")


def test_to_pandas(finalized: Path) -> None:
    pd = pytest.importorskip("pandas")
    df = open_session(finalized).stream("/em/pose").to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == d.N_POSE
    assert {"t_ns", "sequence", "pose.position.x"} <= set(df.columns)


def test_reads_are_thread_safe(finalized: Path, tmp_path: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    other = shutil.copy(finalized, tmp_path / "copy.mcap")
    ref = open_session(finalized).stream("/em/pose")["pose.position.y"]

    def read(p: Path) -> np.ndarray:
        return open_session(p).stream("/em/pose")["pose.position.y"]

    with ThreadPoolExecutor(4) as ex:
        outs = list(ex.map(read, [finalized, Path(other)] * 4))
    assert all(np.array_equal(o, ref) for o in outs)
