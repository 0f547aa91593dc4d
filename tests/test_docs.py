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


def test_the_readme_synopsis_is_the_contracts() -> None:
    """Regression: the README's synopsis of ``audit`` had lost --sample-time, --estimators
    and the theory options; it is now the contract's, and stays so."""
    readme = (REPO / "README.md").read_text()
    contract = (DOCS / "commands.md").read_text()

    def synopsis(text: str) -> str:
        m = re.search(r"^```\n(confaudit check.*?)```$", text, re.S | re.M)
        assert m is not None
        return m.group(1)

    # the README's may leave commands out (``kernels``), never change one
    def commands(text: str) -> tuple[list[str], str]:
        usage, options = synopsis(text).split("\n\n", 1)
        return re.split(r"\n(?=confaudit )", usage), options

    (ours, options), (theirs, their_options) = commands(readme), commands(contract)
    assert options == their_options and all(c in theirs for c in ours)
    audit = synopsis(readme).split("confaudit audit", 1)[1].split("confaudit view", 1)[0]
    for option in ("--sample-time", "--estimators", "THEORY OPTIONS", "--cross-check"):
        assert option in audit
    assert "--epsilon" in synopsis(readme)
