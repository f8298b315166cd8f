"""processing.load on damaged files (issue 13, defects 6 and 7) and the decoder cache."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from acquire.cli import main
from processing.load import recover, scan
from tests import procdata as d


@pytest.fixture(scope="module")
def finalized(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return d.write_session(tmp_path_factory.mktemp("l") / "s.mcap")


def _count(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def test_recover_keeps_every_intact_chunk_after_a_damaged_one(finalized: Path,
                                                              tmp_path: Path) -> None:
    chunks = d.chunk_offsets(finalized)
    off, length = chunks[5]
    bad = d.corrupt(finalized, tmp_path / "bad.mcap", off + length - 30)  # its CRC fails
    total = _count(finalized)
    rep = recover(bad, tmp_path / "fixed.mcap")
    kept = _count(tmp_path / "fixed.mcap")
    # one chunk of 8 kB holds well under a tenth of the messages: the rest is kept
    assert total * 0.9 < kept < total
    s = scan(tmp_path / "fixed.mcap")
    assert "session_summary" in s.metadata  # written after every chunk
    assert [e["kind"] for e in s.events][-1] == "trial_stop"
    assert s.finalized and not s.damaged
    assert rep.damaged and str(off) in rep.damaged[0]


def test_info_reports_a_flipped_chunk_opcode_against_the_statistics(finalized: Path,
                                                                    tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture
                                                                    [str]) -> None:
    off, _ = d.chunk_offsets(finalized)[3]
    assert finalized.read_bytes()[off] == 0x06  # the chunk opcode
    bad = d.corrupt(finalized, tmp_path / "flip.mcap", off, 0x46)
    total = _count(finalized)
    assert main(["info", str(bad)]) == 0
    out = capsys.readouterr().out
    assert "DAMAGED" in out and "finalized;" not in out
    s = scan(bad)
    assert s.finalized and not s.intact
    assert s.expected_messages == total and s.messages < total
    assert any("unknown record opcode 0x46" in x for x in s.damaged)
    assert any(f"count {total} messages, {s.messages} were readable" in x for x in s.damaged)
    assert f"{s.messages} of {total} messages" in out


def test_intact_file_has_no_damage(finalized: Path) -> None:
    s = scan(finalized)
    assert s.intact and s.messages == s.expected_messages == _count(finalized)


def test_one_decoder_per_schema_is_reused() -> None:
    from mcap.records import Schema

    from devices.schemas import event
    from processing import load

    data = event().data
    first = load.decoder_for(Schema(id=1, name="foxglove.Event", encoding="protobuf",
                                    data=data))
    # another file's schema record with another id but the same definition
    again = load.decoder_for(Schema(id=7, name="foxglove.Event", encoding="protobuf",
                                    data=bytes(data)))
    assert first is again
