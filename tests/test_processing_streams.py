"""Session.streams / times_of: several topics in one pass, and the chunk cache.

A multi-topic read must give the arrays that one read per topic gives (on finalized,
footerless, killed and corrupted files), decompress each chunk once per Session while the
cache holds it, and stay within the cache's bound.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from processing import load
from processing.session import Stream, open_session
from tests import procdata as d

TOPICS = ["/laser/distance", "/em/pose", "/cam/depth", "/session/events"]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same recording finalized, without a footer, killed mid-chunk and corrupted."""
    tmp = tmp_path_factory.mktemp("multi")
    fin = d.write_session(tmp / "final.mcap")
    chunks = d.chunk_offsets(fin)
    off, length = chunks[len(chunks) // 2]
    killed = tmp / "killed.mcap"
    killed.write_bytes(fin.read_bytes()[: off + length // 2])
    off, length = chunks[10]
    return {"finalized": fin,
            "footerless": d.write_session(tmp / "open.mcap", finish=False),
            "killed": killed,
            "corrupted": d.corrupt(fin, tmp / "bad.mcap", off + length - 20)}


def _same(a: Stream, b: Stream) -> None:
    for name in ("t_ns", "log_time_ns", "publish_time_ns", "sequence"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.fields.keys() == b.fields.keys()
    for k, x in a.fields.items():
        y = b.fields[k]
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), k
    assert (a.schema, a.units, a.nominal_rate_hz, a.frame_id, a.device) == \
        (b.schema, b.units, b.nominal_rate_hz, b.frame_id, b.device)
    assert a.is_image == b.is_image
    if a.is_image:
        for i in range(len(a)):
            assert np.array_equal(a.frame(i), b.frame(i))


@pytest.mark.parametrize("kind", ["finalized", "footerless", "killed", "corrupted"])
def test_streams_equal_one_read_per_topic(files: dict[str, Path], kind: str) -> None:
    p = files[kind]
    # each topic from its own Session without a cache: the reading path of one topic
    single = {t: open_session(p, cache_bytes=0).stream(t) for t in TOPICS}
    multi = open_session(p).streams(TOPICS)
    assert list(multi) == TOPICS
    for t in TOPICS:
        _same(multi[t], single[t])
    # anchored on what was written, so both cannot be wrong the same way
    laser, pose = multi["/laser/distance"], multi["/em/pose"]
    n = len(laser)
    assert np.array_equal(laser.sequence, single["/laser/distance"].sequence)
    if kind in {"finalized", "footerless"}:
        assert n == d.N_LASER and len(pose) == d.N_POSE
        assert np.array_equal(laser.sequence, np.arange(d.N_LASER))
        assert np.array_equal(multi["/cam/depth"].frame(4), d.image(4))
    else:  # the damaged files lose part of each stream, the same part in both reads
        assert 0 < n < d.N_LASER and 0 < len(pose) < d.N_POSE
    k = laser.sequence
    want = np.array([np.nan if d.laser_value(int(i)) is None else d.laser_value(int(i))
                     for i in k])
    assert np.array_equal(laser["distance_mm"], want, equal_nan=True)
    assert np.allclose(pose["pose.position.y"], 2 * pose.sequence / 1000.0)


@pytest.mark.parametrize("kind", ["finalized", "killed", "corrupted"])
def test_times_of_equals_times_and_time_filter(files: dict[str, Path], kind: str) -> None:
    p = files[kind]
    a, b = d.T0_NS + 300_000_000, d.T0_NS + 1_100_000_000
    s = open_session(p)
    multi = s.times_of(TOPICS, start_ns=a, end_ns=b)
    for t in TOPICS:
        one = open_session(p, cache_bytes=0).times(t, start_ns=a, end_ns=b)
        assert all(np.array_equal(x, y) for x, y in zip(multi[t], one, strict=True)), t
        assert multi[t][0].size == 0 or (multi[t][0].min() >= a and multi[t][0].max() < b)
    part = s.streams(TOPICS[:2], start_ns=a, end_ns=b)
    whole = open_session(p, cache_bytes=0).stream("/laser/distance")
    m = (whole.log_time_ns >= a) & (whole.log_time_ns < b)
    assert 0 < len(part["/laser/distance"]) == int(m.sum())
    assert np.array_equal(part["/laser/distance"].sequence, whole.sequence[m])


def _count_decompressions(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = load.chunk_payload

    def counting(body: bytes, **kw: Any) -> tuple[int, int, bytes]:
        calls.append(1)
        return real(body, **kw)

    monkeypatch.setattr("processing.session.chunk_payload", counting)
    return calls


def test_each_chunk_is_decompressed_once_per_session(files: dict[str, Path],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    n_chunks = len(d.chunk_offsets(files["finalized"]))
    assert n_chunks > 20  # 8 KiB chunks: the test means something
    calls = _count_decompressions(monkeypatch)
    s = open_session(files["finalized"])
    s.streams(TOPICS)
    assert len(calls) == n_chunks  # every chunk holds some of these topics
    s.times_of(TOPICS)
    s.stream("/em/pose")
    s.times("/laser/distance")
    assert len(calls) == n_chunks  # all later reads from the cache
    # without the cache (the reading path before it) each read decompresses again
    calls.clear()
    s0 = open_session(files["finalized"], cache_bytes=0)
    s0.stream("/laser/distance")
    s0.stream("/em/pose")
    assert len(calls) >= 2 * n_chunks - 1  # the chunk read last is kept even so
    # a file without a footer is decompressed once while it is indexed, then never again
    calls.clear()
    s1 = open_session(files["footerless"])
    opened = len(calls)
    assert opened >= n_chunks - 1
    s1.streams(TOPICS)
    s1.times_of(TOPICS)
    assert len(calls) == opened


def test_the_cache_stays_within_its_bound(files: dict[str, Path],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    bound = 40_000  # bytes: a few of the test file's 8 KiB chunks
    s = open_session(files["finalized"], cache_bytes=bound)
    one = open_session(files["finalized"], cache_bytes=0).stream("/laser/distance")
    got = s.streams(TOPICS)
    assert 0 < s._cache.nbytes <= bound
    assert 2 <= len(s._cache._table) <= bound // 8192 + 1
    _same(got["/laser/distance"], one)
    # LRU: the chunks read last are kept, so reading the file's last second again hits
    calls = _count_decompressions(monkeypatch)
    last = int(one.log_time_ns[-1])
    s.times("/laser/distance", start_ns=last - 2_000_000, end_ns=last + 1)
    assert calls == []


def test_one_session_shared_by_threads(files: dict[str, Path]) -> None:
    ref = {t: open_session(files["finalized"], cache_bytes=0).stream(t) for t in TOPICS}
    s = open_session(files["finalized"], cache_bytes=50_000)  # evicting all the time

    def read(i: int) -> dict[str, Stream]:
        return s.streams(TOPICS) if i % 2 else {t: s.stream(t) for t in TOPICS[::-1]}

    with ThreadPoolExecutor(4) as ex:
        outs = list(ex.map(read, range(8)))
    for out in outs:
        for t in TOPICS:
            _same(out[t], ref[t])
    assert s._cache.nbytes <= 50_000


@pytest.mark.parametrize("kind", ["finalized", "corrupted"])
def test_a_pass_over_a_file_larger_than_the_cache_uses_what_it_holds(
        files: dict[str, Path], kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    p = files[kind]
    ref = {t: open_session(p, cache_bytes=0).stream(t) for t in TOPICS}
    s = open_session(p, cache_bytes=100_000)  # about a third of the chunks
    s.times_of(TOPICS)
    held = len(s._cache._table)
    readable = len(s._chunks) - sum("chunk skipped" in x for x in s.damaged)
    assert 3 <= held < readable
    calls = _count_decompressions(monkeypatch)
    again = s.streams(TOPICS)
    # in file order every chunk would be a miss (each evicted just before its turn); a
    # damaged chunk is tried again (it is never held)
    assert len(calls) == len(s._chunks) - held
    for t in TOPICS:  # the parts are put back in file order
        _same(again[t], ref[t])
