"""The command line starts fast: only the chosen command's module (and its libraries) load."""

from __future__ import annotations

import subprocess
import sys

import pytest

from confaudit.cli import COMMANDS, build_parser, main

#: Fresh interpreters in subprocesses: part of the whole suite, not of the quick run.
pytestmark = pytest.mark.slow

HEAVY = ("numba", "scipy", "cvxpy", "mcap", "matplotlib", "rerun", "dask", "filterpy")


def _loaded_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nprint(' '.join(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_top_level_help_imports_nothing_heavy() -> None:
    assert _loaded_after("from confaudit.cli import build_parser; build_parser('')") == set()


@pytest.mark.parametrize("command", ["check", "audit"])
def test_parsing_a_command_imports_nothing_heavy(command: str) -> None:
    assert (
        _loaded_after(f"from confaudit.cli import build_parser; build_parser({command!r})") == set()
    )


def test_every_available_command_has_help(capsys) -> None:
    parser = build_parser()
    choices = parser._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert set(choices) <= set(COMMANDS)
    for name in choices:
        with pytest.raises(SystemExit) as info:
            main([name, "--help"])
        assert info.value.code == 0
        assert name in capsys.readouterr().out
