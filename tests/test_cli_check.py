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


_HAND_PI = """name = "hand-written PI"
sample_time = 0.1
[controller]
A = [[1.0]]
B = [[0.1]]
C = [[-0.5]]
D = [[-2.0]]
"""
_PLANT = """[plant]
A = [[0.9]]
B = [[0.1]]
C = [[1.0]]
Sigma_w = [[0.01]]
Sigma_v = [[0.01]]
"""


@pytest.mark.parametrize("with_plant", [False, True])
def test_check_of_a_hand_written_pi_follows_proposition_3(with_plant, tmp_path, capsys) -> None:
    """An integrator (rho(Ac) = 1) leaks slowly, with or without the plant: the verdict
    and 'perfectly estimable' never contradict each other."""
    path = tmp_path / "pi.toml"
    path.write_text(
        _HAND_PI.replace("[controller]", (_PLANT if with_plant else "") + "[controller]")
    )
    argv = ["check", str(path), "--horizon", "2000"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    first = out.splitlines()[1]
    assert first.startswith("LEAKS SLOWLY:"), out
    assert "UNKNOWN" not in out and "No verdict" not in out
    assert "perfectly estimable (Corollary 1)    yes" in out
    assert "Proposition 3" in out
    assert main([*argv, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["verdict"] == "leaks-slowly"
    assert doc["convergence"] == "sub-exponential"
    assert doc["perfectly_estimable"] is True
    assert doc["attacker_error_trace"] == 0.0
    assert main([*argv, "--fail-on-leak"]) == 3
    capsys.readouterr()


def test_controller_only_verdict_matches_perfect_estimability(tmp_path, capsys) -> None:
    """Across stable, marginal and unstable controllers without a plant, a controller that
    is perfectly estimable (Corollary 1) is never reported without a verdict."""
    for a, verdict in ((0.5, "leaks"), (1.0, "leaks-slowly"), (1.5, "unknown")):
        path = tmp_path / f"c{a}.toml"
        path.write_text(_HAND_PI.replace("A = [[1.0]]", f"A = [[{a}]]"))
        assert main(["check", str(path), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["verdict"] == verdict
        assert doc["perfectly_estimable"] is (a <= 1.0)
