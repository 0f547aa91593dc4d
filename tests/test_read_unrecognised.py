"""Files that no log format reads: one line that names the file, says what it looks like
and lists the formats read, through the command line, the Python API and ``batch``."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from confaudit.cli import main
from confaudit.errors import ImportDataError, LogError
from confaudit.logs.read import TopicField, read_log
from confaudit.logs.sources import FORMATS, UnrecognisedLogError, open_arrays
from confaudit.workflows.audit_file import audit_file

LFS = (
    b"version https://git-lfs.github.com/spec/v1\n"
    b"oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\n"
    b"size 12345\n"
)
ULOG = b"ULog\x01\x12\x35\x01" + (1_700_000_000).to_bytes(8, "little") + bytes(64)
ULOG_SAMPLE = Path(__file__).parent.parent / "sample_logs" / "ulog" / "sample_log_small.ulg"

#: name, content, what the message must say the file looks like
CASES = [
    ("flight.mcap", LFS, "a git LFS pointer"),
    ("logs.zip", b"PK\x03\x04" + bytes(40), "a zip archive"),
    ("notes.txt", b"Tank levels, 2 h, Lab B\nsecond line\n", "a text file"),
    ("empty.log", b"", "empty file"),
]
KINDS = ["lfs", "zip", "text", "empty"]


def _write(tmp_path: Path, name: str, content: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(content)
    return path


def _formats_listed(text: str) -> None:
    assert "confaudit reads " in text
    for f in FORMATS:
        assert f.description in text


@pytest.mark.parametrize(("name", "content", "what"), CASES, ids=KINDS)
def test_the_command_line_refuses_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: bytes, what: str
) -> None:
    path = _write(tmp_path, name, content)
    status = main(["audit", str(path), "--model", "three-tank-KS.toml"])
    out, err = capsys.readouterr()
    assert status == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and what in lines[0]
    _formats_listed(lines[0])


@pytest.mark.parametrize(("name", "content", "what"), CASES, ids=KINDS)
def test_the_python_api_raises_the_typed_error(
    tmp_path: Path, name: str, content: bytes, what: str
) -> None:
    path = _write(tmp_path, name, content)
    for call in (read_log, audit_file):
        with pytest.raises(UnrecognisedLogError) as exc:
            call(path)
        assert isinstance(exc.value, LogError)
        text = str(exc.value)
        assert "\n" not in text and str(path) in text and what in text


def test_a_text_file_named_mcap_is_no_mcap_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "x.mcap", b"name = 'a model'\n")
    with pytest.raises(UnrecognisedLogError, match=r"not an MCAP file .*a text file beginning"):
        read_log(path)


@pytest.mark.parametrize(
    ("content", "what"),
    [
        (b"PK\x05\x06" + bytes(18), "an empty zip archive"),
        (b"\x1f\x8b\x08\x00" + bytes(20), "gzip-compressed data"),
        (b"MATLAB 7.3 MAT-file, Platform: GLNXA64" + bytes(600), "an HDF5 file"),
        (b"\x89HDF\r\n\x1a\n" + bytes(100), "an HDF5 file"),
        (bytes(range(256)), "unknown binary data (first bytes 00 01 02 03 04 05 06 07)"),
    ],
    ids=["empty-zip", "gzip", "mat73", "hdf5", "binary"],
)
def test_what_other_files_look_like(tmp_path: Path, content: bytes, what: str) -> None:
    path = _write(tmp_path, "data.bin", content)
    with pytest.raises(UnrecognisedLogError, match="it looks like") as exc:
        read_log(path)
    assert what in str(exc.value)


def test_an_sqlite_file_that_is_not_a_bag(tmp_path: Path) -> None:
    path = tmp_path / "cache.sqlite"
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE things (a INTEGER)")
    con.commit()
    con.close()
    with pytest.raises(UnrecognisedLogError, match="an SQLite database that is not a ROS 2 bag"):
        read_log(path)


def test_an_array_file_given_to_audit_points_at_import(tmp_path: Path) -> None:
    path = _write(tmp_path, "d.csv", b"a,b\n1,2\n")
    with pytest.raises(LogError, match=r"d.csv: an array file \(.csv\), not a log: .*import"):
        read_log(path)


def test_a_ulog_file_is_read_not_refused(tmp_path: Path) -> None:
    log = read_log(ULOG_SAMPLE, measurement=[TopicField("sensor_combined", "gyro_rad[0]")])
    assert log.samples > 1000
    # a ULog header and zero bytes: a damaged log with no topic, in one line
    with pytest.raises(LogError, match="no channel recovered") as exc:
        read_log(_write(tmp_path, "flight.ulg", ULOG), measurement=[TopicField("sensor_combined")])
    assert not isinstance(exc.value, UnrecognisedLogError)
    # a text file named .ulg: not a ULog file, in the one line of an unrecognised file
    with pytest.raises(UnrecognisedLogError, match=r"not a ULog file .*a text file"):
        read_log(_write(tmp_path, "notes.ulg", b"hello\n"))


def test_import_refuses_a_log_and_an_unrecognised_file(tmp_path: Path) -> None:
    with pytest.raises(ImportDataError, match=r"a log .PX4 ULog .*audit it directly"):
        open_arrays(ULOG_SAMPLE)
    text = _write(tmp_path, "flight.dat", b"\x00\x01\x02")
    with pytest.raises(ImportDataError, match=r"flight.dat: unknown file type .*binary"):
        open_arrays(text)
    mcap = Path(__file__).parent.parent / "sample_logs" / "three-tank-KS.mcap"
    with pytest.raises(ImportDataError, match="a log .MCAP .*audit it directly"):
        open_arrays(mcap)


def test_batch_lists_the_same_message_for_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = [_write(tmp_path, name, content) for name, content, _ in CASES[:3]]
    out = tmp_path / "out"
    args = ["batch", *map(str, paths), "--out", str(out), "--jobs", "1"]
    status = main([*args, "--model", "three-tank-KS.toml"])
    stdout, _ = capsys.readouterr()
    assert status == 0
    rows = {Path(r["log"]).name: r for r in json.loads((out / "summary.json").read_text())["rows"]}
    for path in paths:
        with pytest.raises(UnrecognisedLogError) as exc:
            read_log(path)
        assert rows[path.name]["error"] == str(exc.value)
        assert any(ln.startswith("  FAILED") and str(exc.value) in ln for ln in stdout.splitlines())
