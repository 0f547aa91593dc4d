"""The command line people expect: "did you mean", ``--version`` with the library versions,
shell completion (argcomplete) for bash, zsh and fish."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

import pytest

from confaudit._version import __version__
from confaudit.cli import VERSIONED, main

CONFAUDIT = Path(sys.executable).with_name("confaudit")


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1  # one line
    return err


@pytest.mark.parametrize(
    ("argv", "meant"),
    [
        (["audti", "x.mcap"], "did you mean audit?"),
        (["chekc", "three-tank-KS"], "did you mean check?"),
        (["audit", "x.mcap", "--jsno", "o.json"], "did you mean --json?"),
        (["audit", "x.mcap", "--time", "heder"], "did you mean header?"),
        (["batch", "d", "--out", "o", "--stirct"], "did you mean --strict?"),
        (["audit", "x.mcap", "--mcap-ot", "a.mcap"], "did you mean --mcap-out?"),
    ],
)
def test_did_you_mean(argv: list[str], meant: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert meant in _fails(argv, capsys)


def test_no_suggestion_for_nothing_close(capsys: pytest.CaptureFixture[str]) -> None:
    err = _fails(["zzzzzz"], capsys)
    assert "invalid choice" in err and "did you mean" not in err


def test_version_lists_the_libraries(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"confaudit {__version__}"
    got = dict(line.split(" ", 1) for line in lines[1:])
    for name in ("mcap", "numpy", "scipy", "rerun-sdk"):
        assert name in VERSIONED
        assert got[name] == importlib.metadata.version(name)


@pytest.mark.parametrize("shell", ["bash", "zsh", "fish"])
def test_completion_hooks(shell: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["completion", shell]) == 0
    hook = capsys.readouterr().out
    assert "confaudit" in hook and "_ARGCOMPLETE" in hook


def _complete(line: str, tmp_path: Path) -> list[str]:
    out = tmp_path / "completions"
    env = {
        **os.environ,
        "_ARGCOMPLETE": "1",
        "_ARGCOMPLETE_IFS": "\n",
        "COMP_LINE": line,
        "COMP_POINT": str(len(line)),
        "_ARGCOMPLETE_STDOUT_FILENAME": str(out),
    }
    subprocess.run([str(CONFAUDIT)], env=env, check=True, timeout=120)
    return [w.strip() for w in out.read_text().split("\n") if w.strip()]


@pytest.mark.slow
def test_completion_answers_from_the_parser(tmp_path: Path) -> None:
    assert _complete("confaudit au", tmp_path) == ["audit"]
    assert "--mcap-out" in _complete("confaudit audit x.mcap --mc", tmp_path)
    assert set(_complete("confaudit audit x.mcap --time ", tmp_path)) == {
        "log",
        "publish",
        "header",
    }


@pytest.mark.slow
def test_version_imports_none_of_them() -> None:
    code = (
        "import sys\nfrom confaudit.cli import main\n"
        "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('mcap', 'numpy', 'scipy', 'rerun') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
