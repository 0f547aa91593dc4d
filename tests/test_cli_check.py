"""``confaudit check``: exit codes, JSON keys, one-line errors (run as a real subprocess too)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from confaudit.cli import main


@pytest.mark.parametrize(
    ("name", "verdict"),
    [
        ("three-tank-KS.toml", "leaks"),
        ("three-tank-KU.toml", "confidential"),
        ("three-tank-KI.toml", "leaks-slowly"),
    ],
)
def test_check_json_verdicts(name, verdict, capsys) -> None:
    assert main(["check", name, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["verdict"] == verdict
    assert doc["controller_spectral_radius"] > 0
    assert 0 < doc["closed_loop_spectral_radius"] < 1


def test_check_human_output(capsys) -> None:
    assert main(["check", "three-tank-KU.toml"]) == 0
    out = capsys.readouterr().out
    assert "CONFIDENTIAL" in out and "rho(Ac)" in out and "sensitivity" in out
    assert main(["check", "three-tank-KI.toml"]) == 0
    assert "Proposition 3" in capsys.readouterr().out


def test_bad_model_is_one_line_exit_2(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("sample_time = 1\n[controller]\nA = [[1, 2]]\nB = [[1]]\n")
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.A" in err


def test_bad_option_is_one_line_exit_2(capsys) -> None:
    assert main(["check", "three-tank-KS.toml", "--epsilon", "2"]) == 2
    assert "--epsilon" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["check"])
    assert info.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.slow
def test_subprocess_no_traceback(tmp_path) -> None:
    missing = tmp_path / "missing.toml"
    proc = subprocess.run(
        [sys.executable, "-m", "confaudit", "check", str(missing)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().endswith("model file not found")


def test_cli_defaults_equal_library_defaults() -> None:
    from confaudit.cli import build_parser
    from confaudit.maths.theory import TheoryOptions

    args = build_parser().parse_args(["check", "x.toml"])
    d = TheoryOptions()
    assert (args.epsilon, args.min_residual, args.unit_circle_tol, args.horizon) == (
        d.epsilon,
        d.min_residual,
        d.unit_circle_tol,
        d.horizon,
    )
