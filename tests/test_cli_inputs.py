"""Bad command-line input gets a message naming what is wrong and exit 2, never a traceback,
and a failed command leaves no output file behind (issue 13, defects 10 and 11)."""

from __future__ import annotations

from pathlib import Path

import pytest

from acquire.cli import main
from acquire.store import SessionWriter
from devices.schemas import event


def cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's usage errors
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return code, err


@pytest.fixture
def mat_inputs(tmp_path: Path) -> tuple[Path, Path]:
    """A session and a hand-written export of the default layout (12 x 27 psi, 29.3 Hz)."""
    session = tmp_path / "s.mcap"
    with SessionWriter(session) as w:
        w.add_channel("/session/events", event())
        w.write_topic("/session/events", {"metadata": {"kind": "session_start"}},
                      log_time_ns=1_700_000_000_000_000_000)
    rows = ["frame,time," + ",".join(f"e{i}" for i in range(324))]
    for k in range(60):
        rows.append(f"{k},{k / 29.3:.4f}," + ",".join("0.5" if (i + k) % 7 == 0 else "0"
                                                     for i in range(324)))
    export = tmp_path / "x.csv"
    export.write_text("\n".join(rows) + "\n")
    return session, export


@pytest.mark.parametrize("value", ["0", "-3", "nan", "inf", "-inf", "abc"])
def test_record_refuses_a_duration_that_is_no_positive_finite_time(
        value: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = cli(["record", "rigs/sim-signal.yaml", f"--duration={value}"], capsys)
    assert code == 2 and "--duration" in err and "positive" in err


@pytest.mark.parametrize("offset", ["nan", "1e300", "inf"])
def test_import_mat_refuses_an_offset_that_is_no_finite_time(
        offset: str, mat_inputs: tuple[Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    session, export = mat_inputs
    out = tmp_path / "o.mcap"
    code, err = cli(["import-mat", str(export), "--session", str(session), "--out", str(out),
                     f"--offset={offset}"], capsys)
    assert code == 2 and "--offset" in err
    assert not out.exists(), "no unfinalized output is left"


@pytest.mark.parametrize(("layout", "says"), [("rows=abc", "rows"), ("foo=1", "foo"),
                                              ("rows", "KEY=VALUE"), ("rows=1e", "rows")])
def test_import_mat_names_a_bad_layout_field(layout: str, says: str,
                                             mat_inputs: tuple[Path, Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    session, export = mat_inputs
    out = tmp_path / "o.mcap"
    code, err = cli(["import-mat", str(export), "--session", str(session), "--out", str(out),
                     "--offset", "2", "--layout", layout], capsys)
    assert code == 2 and "--layout" in err and says in err, err
    assert not out.exists()


def test_import_mat_says_the_session_is_not_mcap(mat_inputs: tuple[Path, Path],
                                                 tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    _, export = mat_inputs
    random = tmp_path / "random.mcap"
    random.write_bytes(bytes(range(256)) * 12)
    out = tmp_path / "o.mcap"
    code, err = cli(["import-mat", str(export), "--session", str(random), "--out", str(out),
                     "--offset", "2"], capsys)
    assert code == 2 and "random.mcap" in err and "MCAP" in err
    assert not out.exists()


@pytest.mark.parametrize("where", ["under_a_file", "missing_folder"])
def test_import_mat_blames_an_unwritable_output_not_the_source(
        where: str, mat_inputs: tuple[Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    session, export = mat_inputs
    out = (export / "o.mcap") if where == "under_a_file" else tmp_path / "no" / "o.mcap"
    code, err = cli(["import-mat", str(export), "--session", str(session), "--out", str(out),
                     "--offset", "2"], capsys)
    assert code == 2 and "cannot write" in err and str(out) in err, err


@pytest.mark.parametrize("where", ["under_a_file", "missing_folder"])
def test_import_blames_an_unwritable_output(where: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "r.mkv"
    rec.write_bytes(b"\x1a\x45\xdf\xa3 any recording")
    out = (rec / "o.mcap") if where == "under_a_file" else tmp_path / "no" / "o.mcap"
    code, err = cli(["import", str(rec), "--out", str(out)], capsys)
    assert code == 2 and "cannot write" in err and str(out) in err, err


def test_a_failed_recover_leaves_no_empty_output(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "junk.mcap"
    src.write_bytes(b"not an mcap file at all" * 10)
    out = tmp_path / "fixed.mcap"
    code, err = cli(["recover", str(src), "--out", str(out)], capsys)
    assert code == 2 and "junk.mcap" in err
    assert not out.exists(), "no 0-byte output"


def test_recover_blames_an_unwritable_output(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "s.mcap"
    with SessionWriter(src) as w:
        w.add_channel("/session/events", event())
    out = src / "fixed.mcap"  # under a file
    code, err = cli(["recover", str(src), "--out", str(out)], capsys)
    assert code == 2 and "cannot write" in err and str(out) in err, err
