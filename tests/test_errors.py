"""Library errors speak of the problem; the command line speaks of its flags."""

from __future__ import annotations

import ast
import pickle
import re
from pathlib import Path

import pytest

import confaudit
from confaudit.cli import main
from confaudit.errors import ConfauditError, LogError, OutputError
from confaudit.workflows.audit_file import audit_file

SRC = Path(confaudit.__file__).parent
FLAG = re.compile(r"(^|[\s(])--[a-z]")


def _raised_strings(tree: ast.AST) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            for sub in ast.walk(node.exc):
                if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                    out.append((sub.lineno, sub.value))
    return out


def test_no_library_error_names_a_command_line_flag() -> None:
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        if "cli" in path.relative_to(SRC).parts:
            continue
        for line, text in _raised_strings(ast.parse(path.read_text())):
            if FLAG.search(text):
                bad.append(f"{path.relative_to(SRC)}:{line}: {text!r}")
    assert not bad, "\n".join(bad)


def test_the_scan_sees_a_flag_in_a_raise() -> None:
    tree = ast.parse("def f():\n    raise ValueError(f'--model: missing {1}')\n")
    assert [t for _, t in _raised_strings(tree) if FLAG.search(t)] == ["--model: missing "]


def test_parameter_and_fix_in_library_terms() -> None:
    exc = OutputError("out.json: exists already, not overwritten", parameter="json", fix="force")
    assert str(exc) == "json: out.json: exists already, not overwritten (set force)"
    assert exc.detail == "out.json: exists already, not overwritten"
    assert exc.render(lambda p: f"--{p}", "use") == (
        "--json: out.json: exists already, not overwritten (use --force)"
    )
    again = pickle.loads(pickle.dumps(exc))  # batch workers send errors across processes
    assert (again.parameter, again.fix, str(again)) == ("json", "force", str(exc))
    assert isinstance(again, OSError) and isinstance(again, ConfauditError)


def test_api_error_names_the_argument_not_the_flag(tmp_path) -> None:
    log = tmp_path / "plain.mcap"
    from confaudit.logs.write import write_arrays

    with open(log, "wb") as fh:
        write_arrays(fh, {"y": [[1.0, 2.0]] * 5}, sample_time=0.5)
    with pytest.raises(LogError) as info:
        audit_file(log)
    assert "no model.toml attachment" in str(info.value)
    assert str(info.value).endswith("(set model)") and "--" not in str(info.value)


def test_cli_names_its_flags(tmp_path, capsys) -> None:
    log = tmp_path / "plain.mcap"
    from confaudit.logs.write import write_arrays

    with open(log, "wb") as fh:
        write_arrays(fh, {"y": [[1.0, 2.0]] * 5}, sample_time=0.5)
    assert main(["audit", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("confaudit audit: ") and err.rstrip().endswith("(use --model)"), err
    assert main(["audit", str(log), "--model", "three-tank-KS", "--start", "nan"]) == 2
    err = capsys.readouterr().err
    assert "confaudit audit: --start: must be a finite number of seconds" in err, err
    out = tmp_path / "o.json"
    out.write_text("{}")
    assert main(["batch", str(log), "--out", str(out)]) == 2
    assert "confaudit batch: --out: " in capsys.readouterr().err


def test_cli_names_a_choice_made_of_two_flags(tmp_path, capsys) -> None:
    """``defend``: the library's ``existing`` choice is ``--replace`` or ``--add`` there."""
    from confaudit.maths.defence import DefenceOptions, design
    from confaudit.model import open_model, save_model

    model, _ = open_model("three-tank-KS")
    defended = tmp_path / "defended.toml"
    save_model(design(model, DefenceOptions(gamma_p=1.0)).model, defended)
    assert main(["defend", str(defended), "--gamma", "1", "-o", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err
    assert err.rstrip().endswith("(use --replace or --add)"), err
