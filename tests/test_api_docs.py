"""docs/api.md cannot rot: its ``python`` blocks run here, in order, in an empty directory,
and the README points to the page (its own short example runs too)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "api.md"
BLOCK = re.compile(r"^```python\n(.*?)^```$", re.DOTALL | re.MULTILINE)


def python_blocks(text: str) -> list[str]:
    """The code of every fenced ``python`` block, in the order of the page."""
    return [m.group(1) for m in BLOCK.finditer(text)]


def test_the_block_finder_finds_blocks() -> None:
    text = "intro\n```python\nx = 1\n```\n```console\n$ no\n```\n```python\ny = x + 1\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = x + 1\n"]


def test_the_api_page_runs(tmp_path, monkeypatch, capsys) -> None:
    if not os.environ.get("CI"):  # `make` installs the control extra: CI must have it
        pytest.importorskip("control")
    blocks = python_blocks(PAGE.read_text())
    assert len(blocks) >= 8
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "__api_doc__"}
    for i, code in enumerate(blocks, 1):
        exec(compile(code, f"{PAGE.name}, python block {i}", "exec"), namespace)
    assert (tmp_path / "ks.mcap").is_file() and (tmp_path / "audit.json").is_file()
    assert "leaks after 4 samples" in capsys.readouterr().out


def test_the_readme_points_to_the_page() -> None:
    readme = (REPO / "README.md").read_text()
    assert "## Python API" in readme and "docs/api.md" in readme


def test_the_readme_example_runs(tmp_path, monkeypatch, capsys) -> None:
    """The README's few lines of Python run, and print what their comments say."""
    monkeypatch.chdir(tmp_path)
    (code,) = python_blocks((REPO / "README.md").read_text())
    exec(compile(code, "README.md, python block", "exec"), {"__name__": "__readme__"})
    printed = capsys.readouterr().out.split()
    assert printed == re.findall(r"# (\w[\w-]*)$", code, re.M) == ["leaks", "leaks"]
