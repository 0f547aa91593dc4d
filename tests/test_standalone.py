"""A clone of the repository stands alone: nothing points outside it, every link resolves.

A user's clone has no directory beside it, so no tracked file may refer to one (the
original design notes and the data lived in a ``shared`` directory next to the
checkout); every relative link of the Markdown files, and every repository path they
quote, must name a file the repository holds. The citation file must parse and cite the
paper.
"""

from __future__ import annotations

import re
import subprocess
from functools import cache
from pathlib import Path
from urllib.parse import unquote

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
#: Spelt in pieces so that this file does not name what it forbids.
FORBIDDEN = (
    ".." + "/shared",  # the directory beside the main checkout
    "/wo" + "rk/",  # absolute paths of the machine the project was made on
    "DESIGN" + ".md",  # the original design notes, now docs/
)
#: Quoted paths of files that commands make and the repository deliberately does not hold.
GENERATED = frozenset({"sample_logs/tclab/tclab.mcap"})
#: Where documentation quotes repository paths from the root.
ROOT_PREFIXES = ("src/", "docs/", "tests/", "bench/", "sample_logs/", ".ci/")


@cache
def _files() -> tuple[Path, ...]:
    """Tracked files, and new ones not ignored (so a check fails before the commit)."""
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    ).stdout
    names = sorted({n for n in out.decode().split("\0") if n})
    return tuple(REPO / n for n in names if (REPO / n).is_file())


def _text(path: Path) -> str | None:
    data = path.read_bytes()
    if b"\0" in data[:8192]:
        return None  # binary (.mat, .mcap, .png)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _markdown() -> list[Path]:
    return [p for p in _files() if p.suffix == ".md"]


def test_the_tracked_files_are_found() -> None:
    names = {p.relative_to(REPO).as_posix() for p in _files()}
    for must in (
        "README.md",
        "LICENSE",
        "CITATION.cff",
        "Makefile",
        ".ci/run",
        "pyproject.toml",
        "docs/README.md",
        "sample_logs/tclab/data/DataOfTCLabForDetectorTuning.mat",
        "sample_logs/tclab/data/LICENSE.txt",
        "sample_logs/tclab/data/README.md",
    ):
        assert must in names, must


def test_no_file_refers_outside_the_repository() -> None:
    found = []
    for path in _files():
        text = _text(path)
        if text is None:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            for bad in FORBIDDEN:
                if bad in line:
                    found.append(f"{path.relative_to(REPO)}:{n}: {bad}")
    assert not found, "\n".join(found)


def _links(text: str) -> list[str]:
    """Targets of inline Markdown links and images, outside code blocks and spans."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return re.findall(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip()).lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S)
    return {_slug(h) for h in re.findall(r"^#+ +(.+)$", text, re.M)}


def test_every_relative_link_resolves() -> None:
    broken = []
    pages = _markdown()
    assert REPO / "README.md" in pages and REPO / "docs" / "README.md" in pages
    for page in pages:
        for target in _links(page.read_text()):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
                continue
            file, _, anchor = target.partition("#")
            dest = (page.parent / unquote(file)).resolve() if file else page
            where = f"{page.relative_to(REPO)}: {target}"
            if not dest.exists() or not dest.is_relative_to(REPO):
                broken.append(f"{where} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{where} (no such heading)")
    assert not broken, "\n".join(broken)


def test_every_quoted_repository_path_exists() -> None:
    missing = []
    for page in _markdown():
        for quoted in re.findall(r"`([^`\s]+)`", page.read_text()):
            quotes_the_repository = quoted.startswith(ROOT_PREFIXES) and quoted not in GENERATED
            if quotes_the_repository and not (REPO / quoted).exists():
                missing.append(f"{page.relative_to(REPO)}: {quoted}")
    assert not missing, "\n".join(missing)


def test_the_contract_pages_are_indexed() -> None:
    index = (REPO / "docs" / "README.md").read_text()
    assert "extended, never renamed" in index
    for page in sorted((REPO / "docs").glob("*.md")):
        if page.name != "README.md":
            assert f"]({page.name})" in index, f"docs/README.md does not list {page.name}"
    readme = (REPO / "README.md").read_text()
    assert "](docs/README.md)" in readme


def test_citation_file_cites_the_software_and_the_paper() -> None:
    cff = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["license"] == "MIT" and cff["authors"] and cff["message"]
    assert "version" not in cff  # the version lives in src/confaudit/_version.py only
    paper = cff["preferred-citation"]
    assert paper["type"] == "article"
    assert paper["title"] == "On the confidentiality of controller states under sensor attacks"
    assert [(a["given-names"], a["family-names"]) for a in paper["authors"]] == [
        ("David", "Umsonst"),
        ("Henrik", "Sandberg"),
    ]
    assert "doi" not in paper  # none is printed in the paper: none is invented
    (data,) = cff["references"]
    assert data["license"] == "MIT" and "FiniteSampleGuarantees" in data["repository-code"]


def test_licence_files() -> None:
    own = (REPO / "LICENSE").read_text()
    assert own.startswith("MIT License") and "Copyright (c) 2026 the confaudit developers" in own
    data = (REPO / "sample_logs" / "tclab" / "data" / "LICENSE.txt").read_text()
    assert "Copyright (c) 2022 David Umsonst" in data
    # the same MIT text below the copyright line
    assert own.split("\n", 3)[3] == data.split("\n", 3)[3]
