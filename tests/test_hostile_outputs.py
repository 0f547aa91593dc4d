"""Hostile output paths and option values (docs/commands.md, "Limits" and "Outputs and
inputs"): outputs go to regular files or new paths only, a failed write leaves nothing,
two outputs of one command are never one file, and an empty or junk tap list or worker
count is one line and exit 2.
"""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from confaudit import _atomic
from confaudit.errors import OutputError
from hostile_fixtures import KS, device_node, run_cli

# --- outputs only to regular files or new paths --------------------------------------------


def _node(tmp_path: Path, kind: str) -> Path:
    if kind == "char device":
        return device_node(tmp_path / "null.json", 3)
    if kind == "full device":
        return device_node(tmp_path / "full.json", 7)
    if kind == "fifo":
        p = tmp_path / "fifo.json"
        os.mkfifo(p)
        return p
    if kind == "socket":
        p = tmp_path / "s.json"
        s = socket.socket(socket.AF_UNIX)
        s.bind(str(p))
        s.close()
        return p
    if kind == "link to a device":
        p = tmp_path / "null.json"
        p.symlink_to("/dev/null")
        return p
    p = tmp_path / "dir.json"
    p.mkdir()
    return p


KINDS = ["char device", "full device", "fifo", "socket", "link to a device", "directory"]


@pytest.mark.parametrize("kind", KINDS)
def test_an_output_that_is_not_a_regular_file_is_refused_even_with_force(
    tmp_path: Path, kind: str
) -> None:
    node = _node(tmp_path, kind)
    before = os.stat(node)
    ran = run_cli(["exposure", KS, "--json", node, "--force"])
    assert ran.status == 2, ran.err
    assert "regular file or a new path" in ran.line or "directory" in ran.line
    after = os.stat(node)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


@pytest.mark.parametrize("kind", ["char device", "fifo", "directory"])
def test_every_writer_refuses_a_node(tmp_path: Path, kind: str) -> None:
    node = _node(tmp_path, kind)
    with pytest.raises(OutputError, match="regular file or a new path|directory"):
        _atomic.write_text(node, "x", force=True)
    out = tmp_path / "log.mcap"
    for args in (
        ["record", KS, "-o", node, "--steps", "10", "--force"],
        ["defend", KS, "-o", node, "--gamma", "1", "--force"],
        ["audit", out, "--model", KS, "--json", node, "--force"],
    ):
        if args[0] == "audit":
            run_cli(["record", KS, "-o", out, "--steps", "50"], ok=(0,))
        ran = run_cli(args)
        assert ran.status == 2, (args, ran.err)
        assert "regular file or a new path" in ran.line or "directory" in ran.line, ran.line


_FSIZE = """
import resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
from confaudit.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("command", ["exposure", "record"])
def test_a_write_beyond_a_file_size_limit_is_one_line_and_leaves_nothing(
    tmp_path: Path, command: str
) -> None:
    """``RLIMIT_FSIZE``: the write fails midway (Python ignores SIGXFSZ, so the write
    raises ``EFBIG``): one line, exit 2, no output and no temporary file left."""
    out = tmp_path / ("e.json" if command == "exposure" else "log.mcap")
    args = (
        ["exposure", KS, "--json", str(out)]
        if command == "exposure"
        else ["record", KS, "-o", str(out), "--steps", "2000"]
    )
    proc = subprocess.run(
        [sys.executable, "-c", _FSIZE, *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "File too large" in lines[0], proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_failing_write_inside_a_writer_leaves_no_temporary_file(tmp_path: Path) -> None:
    target = tmp_path / "x.bin"
    with pytest.raises(OutputError, match="cannot write"), _atomic.atomic_path(target) as tmp:
        raise OSError(28, "No space left on device", str(tmp))
    assert list(tmp_path.iterdir()) == []


# --- two outputs of one command in one file ------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["exposure", KS, "--report", "e.md", "--json", "e.md"],
        ["exposure", KS, "--report", "e.md", "--json", "e-predictor.png"],
        ["exposure", KS, "--report", "e.html", "--json", "./e.html", "--force"],
        ["robustness", KS, "--report", "r.md", "--json", "r.md"],
        ["robustness", KS, "--report", "r.md", "--json", "r-0-levels.png", "--force"],
        ["defend", KS, "-o", "d.toml", "--gamma", "1", "--plot", "d.toml", "--sweep", "0.5,1"],
        ["audit", "LOG", "--model", KS, "--report", "a.md", "--json", "a-trace.png"],
    ],
)
def test_two_outputs_in_one_file_are_refused_before_the_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    inputs = ["log.mcap"] if "LOG" in args else []
    if inputs:
        run_cli(["record", KS, "-o", "log.mcap", "--steps", "50"], ok=(0,))
        args = [a if a != "LOG" else "log.mcap" for a in args]
    ran = run_cli(args)
    assert ran.status == 2, ran.err
    assert "asked for twice" in ran.line or "writes its figures there" in ran.line
    assert sorted(p.name for p in tmp_path.iterdir()) == inputs


def test_a_hard_link_is_the_same_file(tmp_path: Path) -> None:
    from confaudit._files import check_distinct

    a = tmp_path / "a.json"
    a.write_text("{}")
    os.link(a, tmp_path / "b.json")
    with pytest.raises(OutputError, match="asked for twice"):
        check_distinct([("json", a), ("report", tmp_path / "b.json")])
    check_distinct([("json", a), ("report", tmp_path / "a.md"), ("rrd", tmp_path / "a-x.rrd")])


# --- tap lists and worker counts ------------------------------------------------------------


@pytest.mark.parametrize("value", ["", " ", ",", "0,", ",1", "0,,1", "x", "none,0"])
@pytest.mark.parametrize("option", ["--sensors", "--actuators"])
def test_an_empty_or_junk_tap_list_is_exit_2(option: str, value: str) -> None:
    ran = run_cli(["check", KS, f"{option}={value}", "--fail-on-leak"])
    assert ran.status == 2, ran.out
    assert ran.line.startswith(f"confaudit check: {option}:")


def test_none_is_the_way_to_say_no_channel() -> None:
    ran = run_cli(["check", KS, "--sensors", "none", "--json"], ok=(0,))
    assert '"sensors": []' in ran.out


@pytest.mark.parametrize("command", ["audit", "batch"])
def test_the_log_commands_refuse_an_empty_tap_list(tmp_path: Path, command: str) -> None:
    log = tmp_path / "log.mcap"
    run_cli(["record", KS, "-o", log, "--steps", "50"], ok=(0,))
    args = [command, log, "--model", KS, "--sensors="]
    if command == "batch":
        args += ["--out", tmp_path / "out"]
    ran = run_cli(args)
    assert ran.status == 2 and "--sensors:" in ran.line, ran.out


@pytest.mark.parametrize("workers", ["0", "-1", "100000"])
def test_exposure_workers_out_of_bounds_is_exit_2(workers: str) -> None:
    ran = run_cli(["exposure", KS, "--workers", workers])
    assert ran.status == 2
    assert ran.line == f"confaudit exposure: --workers: must be between 1 and 256, got {workers}"
