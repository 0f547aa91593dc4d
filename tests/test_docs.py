"""docs/ is the contract: every option and every JSON key that exists is documented there.

The references are the code itself: the command-line parsers (every option string of
every command) and the JSON documents the commands write for real inputs (the sample
logs, a log without the controller state, a failed batch row). A key or option added
without documentation fails here; so does a documented command that no longer exists.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from confaudit.cli import COMMANDS, EXIT_BAD_INPUT, build_parser, main
from confaudit.cli.audit import EXIT_LEAK
from confaudit.logs.read import read_log

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
SAMPLES = REPO / "sample_logs"
#: A short Riccati horizon: the keys do not depend on it, the run time does.
FAST = ["--horizon", "2000"]


def _sections(text: str) -> dict[str, str]:
    """``## heading`` -> the text up to the next ``##`` heading."""
    parts = re.split(r"^## +(.+)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _ticked(text: str) -> set[str]:
    """Every `code span` of a Markdown text."""
    return set(re.findall(r"`([^`\n]+)`", text))


# --- commands.md -----------------------------------------------------------------------


def test_every_command_has_its_section_and_no_other() -> None:
    sections = _sections((DOCS / "commands.md").read_text())
    documented = {m.group(1) for h in sections if (m := re.fullmatch(r"`confaudit (\w+)`", h))}
    assert documented == set(COMMANDS) == set(_subparsers())


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_option_is_documented_in_its_section(command: str) -> None:
    sections = _sections((DOCS / "commands.md").read_text())
    text = sections[f"`confaudit {command}`"]
    theory = sections["Theory options"]
    p = _subparsers()[command]
    missing = []
    for action in p._actions:
        for opt in action.option_strings:
            if opt in ("-h", "--help"):
                continue
            where = theory if opt in _theory_options() else text
            # written as `--opt` or `--opt VALUE` (or `-o`, `--output X` for short forms)
            if not re.search(rf"`{re.escape(opt)}(?:[ `])", where):
                missing.append(opt)
    assert not missing, f"docs/commands.md, confaudit {command}: undocumented {missing}"
    # the synopsis at the top names the command too
    assert re.search(rf"^confaudit {command}\b", (DOCS / "commands.md").read_text(), re.M)


def _theory_options() -> set[str]:
    p = argparse.ArgumentParser()
    from confaudit.cli.check import add_theory_options

    add_theory_options(p)
    return {o for a in p._actions for o in a.option_strings if o not in ("-h", "--help")}


def test_theory_options_and_their_defaults_are_documented() -> None:
    theory = _sections((DOCS / "commands.md").read_text())["Theory options"]
    p = argparse.ArgumentParser()
    from confaudit.cli.check import add_theory_options

    add_theory_options(p)
    for a in p._actions:
        if a.option_strings and a.option_strings[0] != "-h":
            row = re.search(rf"^\| `{a.option_strings[0]}[^`]*` \| `([^`]+)` \|", theory, re.M)
            assert row is not None, a.option_strings
            assert float(row.group(1)) == a.default, (a.option_strings, a.default)


def test_exit_statuses_are_documented() -> None:
    table = _sections((DOCS / "commands.md").read_text())["Exit status"]
    codes = {int(c) for c in re.findall(r"^\| (\d+) \|", table, re.M)}
    import importlib

    from confaudit.cli import COMMANDS

    defined = {
        value
        for module, _ in COMMANDS.values()
        for name, value in vars(importlib.import_module(f"confaudit.cli.{module}")).items()
        if name.startswith("EXIT_") and isinstance(value, int)
    }
    assert {EXIT_BAD_INPUT, EXIT_LEAK} <= defined
    assert codes == {0, 130, 141, 143} | defined  # signals and SIGPIPE: cli/__init__.py


# --- json.md ---------------------------------------------------------------------------


@contextlib.contextmanager
def _stdout() -> Iterator[io.StringIO]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        yield buf


def _run_json(args: list[str]) -> dict[str, Any]:
    with _stdout() as out:
        assert main(args) == 0, args
    doc: dict[str, Any] = json.loads(out.getvalue())
    return doc


def _write_json(args: list[str], path: Path) -> dict[str, Any]:
    with _stdout():
        assert main(args) == 0, args
    doc: dict[str, Any] = json.loads(path.read_text())
    return doc


#: A PID tracking a random-walk setpoint: the `reference` keys of `check --json`.
PID_SETPOINT = """sample_time = 0.1
[plant]
A = 0.9
B = 0.1
C = 1.0
Sigma_w = 0.01
Sigma_v = 0.01
[pid]
Kp = 2.0
Ki = 0.5
discretisation = "tustin"
[reference]
Sigma = 0.01
Sigma0 = 1.0
"""


@pytest.fixture(scope="module")
def documents(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The JSON each command writes for real inputs."""
    tmp = tmp_path_factory.mktemp("docs")
    ks = str(SAMPLES / "three-tank-KS.mcap")
    docs: dict[str, Any] = {}
    docs["check"] = _run_json(["check", "three-tank-KS.toml", "--json", *FAST])
    docs["check-replica"] = _run_json(
        ["check", str(SAMPLES / "tclab" / "tclab-controller.toml"), "--json", *FAST]
    )
    (tmp / "pid.toml").write_text(PID_SETPOINT)
    docs["check-setpoint"] = _run_json(["check", str(tmp / "pid.toml"), "--json", *FAST])
    docs["audit"] = _write_json(["audit", ks, "--json", str(tmp / "a.json"), *FAST], tmp / "a.json")
    # a log with y and u but no controller state: the actuator-channel keys
    log = read_log(ks)
    np.savez(tmp / "yu.npz", y=log.y, u=log.u)
    with _stdout():
        args = ["import", str(tmp / "yu.npz"), "-o", str(tmp / "yu.mcap"), "--y", "y"]
        assert main([*args, "--u", "u", "--model", "three-tank-KS.toml"]) == 0
    docs["audit-u"] = _write_json(
        ["audit", str(tmp / "yu.mcap"), "--json", str(tmp / "u.json"), *FAST], tmp / "u.json"
    )
    # the attacker's own model: a copy of K_S with its controller off by 1 %
    from dataclasses import replace

    from confaudit.model.file import open_model, save_model

    ks_model, _ = open_model("three-tank-KS.toml")
    c = ks_model.controller
    save_model(replace(ks_model, controller=replace(c, A=c.A * 1.01)), tmp / "off.toml")
    other = ["--attacker-model", str(tmp / "off.toml")]
    docs["check-mismatch"] = _run_json(["check", "three-tank-KS.toml", "--json", *other, *FAST])
    tapped = ["--sensors", "0", "--actuators", "1", "--estimate", "filter"]
    docs["check-mismatch-tapped"] = _run_json(
        ["check", "three-tank-KS.toml", "--json", *other, *tapped, *FAST]
    )
    docs["audit-mismatch"] = _write_json(
        ["audit", ks, "--json", str(tmp / "m.json"), *other, *FAST], tmp / "m.json"
    )
    study = ["robustness", "three-tank-KS.toml", "--draws", "2", "--levels", "0.01,0.1"]
    docs["robustness"] = _write_json(
        [*study, "--identify", "100", "--json", str(tmp / "r.json"), *FAST], tmp / "r.json"
    )
    docs["exposure"] = _write_json(
        [
            "exposure",
            "three-tank-KU.toml",
            "--estimate",
            "all",
            "--json",
            str(tmp / "e.json"),
            *FAST,
        ],
        tmp / "e.json",
    )
    design = ["--gamma", "1", "-o", str(tmp / "d.toml")]
    sweep = ["--sweep", "1", "--plot", str(tmp / "sweep.png")]
    docs["defend"] = _run_json(["defend", "three-tank-KS.toml", *design, *sweep, "--json", *FAST])
    docs["identify"] = _run_json(["identify", ks, "-o", str(tmp / "id.toml"), "--json"])
    io = ["identify", ks, "--from-io", "-o", str(tmp / "io.toml"), "--json"]
    docs["identify-io"] = _run_json(io)
    with _stdout():
        out = tmp / "batch"
        (tmp / "junk.mcap").write_bytes(b"not a log")  # a failed row
        assert main(["batch", ks, str(tmp / "junk.mcap"), "--out", str(out), *FAST]) == 0
    docs["batch-log"] = json.loads((out / "three-tank-KS.json").read_text())
    docs["batch-failed"] = json.loads((out / "junk.json").read_text())
    docs["summary"] = json.loads((out / "summary.json").read_text())
    with open(out / "summary.csv", newline="") as fh:
        docs["summary-csv"] = next(csv.reader(fh))
    return docs


def _paths(doc: Any, prefix: str = "") -> Iterator[str]:
    """Dotted key paths of a JSON document (estimator names read as NAME; lists of objects
    are entered through their first item)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            name = "NAME" if prefix == "estimators." else k
            path = f"{prefix}{name}"
            yield path
            yield from _paths(v, f"{path}.")
    elif isinstance(doc, list) and doc and isinstance(doc[0], dict):
        yield from _paths(doc[0], prefix)


def _components(ticked: set[str]) -> set[str]:
    return {part for t in ticked for part in t.split(".") if part}


#: Children named by data, not by the contract: verdict counts and the assumption names
#: (documented in prose); and the lists of summary rows, documented as columns.
_BY_NAME = ("assumptions.", "verdicts.", "rows.", "batch.outputs.", "attacker_model.stationary.")


@pytest.mark.parametrize(
    "which",
    [
        "check",
        "check-replica",
        "check-mismatch",
        "check-mismatch-tapped",
        "audit",
        "audit-u",
        "audit-mismatch",
        "batch-log",
        "batch-failed",
    ],
)
def test_every_key_of_the_verdict_and_audit_json_is_documented(
    documents: dict[str, Any], which: str
) -> None:
    """Strict: each key by its full dotted path (``damage.chunks_lost``,
    ``estimators.NAME.final_error_rms``), as json.md writes them."""
    ticked = _ticked((DOCS / "json.md").read_text())
    parts = _components(ticked)
    missing = []
    for path in _paths(documents[which]):
        if path.startswith(_BY_NAME):
            if path.rsplit(".", 1)[-1] not in parts:
                missing.append(path)
        elif path not in ticked:
            missing.append(path)
    assert not missing, f"docs/json.md lacks {missing}"


@pytest.mark.parametrize(
    "which", ["defend", "identify", "identify-io", "robustness", "summary", "exposure"]
)
def test_every_key_of_the_other_documents_is_documented(
    documents: dict[str, Any], which: str
) -> None:
    """Each key name appears in a code span of json.md (nested ones may be abbreviated)."""
    parts = _components(_ticked((DOCS / "json.md").read_text()))
    missing = [p for p in _paths(documents[which]) if p.rsplit(".", 1)[-1] not in parts]
    assert not missing, f"docs/json.md lacks {missing}"


def test_the_summary_columns_are_documented_in_order(documents: dict[str, Any]) -> None:
    text = (DOCS / "json.md").read_text()
    table = text[text.index("| column | meaning |") :]
    columns = re.findall(r"^\| `(\w+)` \|", table, re.M)
    assert columns[: len(documents["summary-csv"])] == documents["summary-csv"]


def test_the_model_file_keys_are_documented() -> None:
    from confaudit.model import file as model_file

    text = (DOCS / "model-file.md").read_text()
    ticked = _ticked(text)
    for key in model_file._TOP_KEYS:
        assert f"`{key}`" in text or f"`[{key}]`" in text, key
    for key in model_file._PLANT_KEYS:
        assert f"plant.{key}" in " ".join(ticked), key
    for key in model_file._CONTROLLER_KEYS:
        assert f"controller.{key}" in " ".join(ticked), key
    for name in model_file.BUNDLED_MODELS:
        assert f"`{name}`" in text, name


# --- README.md, performance.md, develop.md: held to the code where they name it ----------

README = REPO / "README.md"
#: The pages for users and developers whose names of files and commands are checked.
NAMING_PAGES = (README, DOCS / "performance.md", DOCS / "develop.md")
#: Subpackages a page may name a module of without the ``src/confaudit/`` prefix.
SUBPACKAGES = ("cli", "workflows", "outputs", "audit", "maths", "logs", "model")
#: Spelt in pieces so that this file does not contain what it forbids.
HISTORY = re.compile(r"\biss" + r"ues?\s+\d", re.I)


def _named_paths(text: str) -> set[str]:
    """Repository paths a page names: ``src/...``, ``tests/...``, ``bench/...``,
    ``docs/...`` anywhere in it, and ``<subpackage>/<module>.py`` (under src/confaudit).
    A pattern with a placeholder (``tests/test_<topic>.py``) names no file."""
    found = set()
    for m in re.finditer(r"(?<![\w./-])((?:src|tests|bench|docs)/[\w./-]*+)(?!<)", text):
        found.add(m.group(1).rstrip(".,"))
    for m in re.finditer(rf"(?<![\w./-])((?:{'|'.join(SUBPACKAGES)})/[\w/]+\.py)\b", text):
        found.add(f"src/confaudit/{m.group(1)}")
    return found


def _named_commands(text: str) -> set[str]:
    """``confaudit WORD`` where a page shows a command: in a code span, or at the start of
    a line of a fenced block (after an optional ``$`` prompt)."""
    spans = re.findall(r"`+\s*confaudit ([a-z][\w-]*)", text)
    blocks = re.findall(r"^```[^\n]*\n(.*?)^```", text, re.M | re.S)
    lines = [ln for b in blocks for ln in b.splitlines()]
    starts = [m.group(1) for ln in lines if (m := re.match(r"(?:\$ )?confaudit ([a-z][\w-]*)", ln))]
    return {*spans, *starts}


def test_the_path_and_command_finders_find_them() -> None:
    text = (
        "see `bench/bench_x.py`, src/confaudit/cli/, `cli/view.py` and docs/a.md.\n"
        "named `tests/test_<topic>.py`\n"
        "run `confaudit audit LOG` or `` `confaudit view` ``, not confaudit prose\n"
        "```sh\n$ confaudit check M\nconfaudit record M -o L\n.venv/bin/confaudit --help\n```\n"
    )
    assert _named_paths(text) == {
        "bench/bench_x.py",
        "src/confaudit/cli/",
        "src/confaudit/cli/view.py",
        "docs/a.md",
    }
    assert _named_commands(text) == {"audit", "view", "check", "record"}


@pytest.mark.parametrize("page", NAMING_PAGES, ids=lambda p: p.name)
def test_every_path_a_page_names_exists(page: Path) -> None:
    missing = sorted(p for p in _named_paths(page.read_text()) if not (REPO / p).exists())
    assert not missing, f"{page.relative_to(REPO)} names files that do not exist: {missing}"


@pytest.mark.parametrize("page", NAMING_PAGES, ids=lambda p: p.name)
def test_every_command_a_page_names_exists(page: Path) -> None:
    unknown = sorted(_named_commands(page.read_text()) - set(_subparsers()))
    assert not unknown, f"{page.relative_to(REPO)} names commands that do not exist: {unknown}"


def test_the_performance_page_lists_every_benchmark() -> None:
    text = (DOCS / "performance.md").read_text()
    scripts = {p.name for p in (REPO / "bench").glob("bench_*.py")}
    listed = set(re.findall(r"`bench/(bench_\w+\.py)`", text))
    assert scripts <= listed, f"docs/performance.md does not list {sorted(scripts - listed)}"


def test_the_readme_is_short_and_names_every_command() -> None:
    """The README is for someone deciding whether to use confaudit: at most 150 lines, one
    line per command, the synopsis left to docs/commands.md."""
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    section = _sections(text)["What else it does"]
    assert "](docs/commands.md)" in section
    assert set(re.findall(r"^\* `confaudit (\w+)", section, re.M)) == set(_subparsers())
    assert "make demo" in text and "make test" in text


def test_the_index_lists_the_developer_pages() -> None:
    index = (DOCS / "README.md").read_text()
    for page in ("performance.md", "develop.md"):
        assert f"]({page})" in index and (DOCS / page).is_file(), page
    for heading in ("Layers and where things live", "Adding a command", "Commits"):
        assert heading in _sections((DOCS / "develop.md").read_text()), heading


def _text_files(root: Path) -> Iterator[Path]:
    for path in sorted(root.rglob("*")):
        skip = {"__pycache__", ".pytest_cache"} & set(path.parts) or any(
            part.endswith(".egg-info") for part in path.parts
        )
        if path.is_file() and not skip:
            yield path


def test_no_project_history_in_code_or_docs() -> None:
    """Code and docs say what the code does and why; the history of a change (which issue
    asked for it) belongs in its commit message."""
    found = []
    files = [README, *(p for d in ("src", "tests", "bench", "docs") for p in _text_files(REPO / d))]
    for path in files:
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary: a figure, a compiled kernel
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if HISTORY.search(line):
                found.append(f"{path.relative_to(REPO)}:{n}: {line.strip()}")
    assert not found, "\n".join(found)


def test_the_history_pattern_finds_history() -> None:
    word = "iss" + "ue"
    assert HISTORY.search(f"as {word.title()} 12 asks") and HISTORY.search(f"({word}s 12, 13)")
    assert not HISTORY.search(f"scipy {word} #6072") and not HISTORY.search(f"the {word} is 3 s")
