"""``audit --cross-check``: filterpy's KalmanFilter as a second, independent engine."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

import confaudit
from confaudit.audit.core import AuditOptions
from confaudit.cli import main
from confaudit.errors import ModelError, TheoryError
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.estimators.crosscheck import CROSS_CHECK_RTOL, cross_check
from confaudit.maths.estimators.replay import missing_samples, run_kalman
from confaudit.maths.simulate import simulate
from confaudit.maths.theory import TheoryOptions
from confaudit.model import Model
from confaudit.workflows.audit_file import audit_file

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
FAST = TheoryOptions(horizon=2000)


def test_runtime_code_imports_filterpy() -> None:
    """filterpy is a runtime dependency, so runtime code imports it (the cross-check)."""
    users = []
    for path in Path(confaudit.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("filterpy"):
                users.append(path.name)
    assert users == ["crosscheck.py"]


@pytest.mark.parametrize("which", ["KS", "KU", "KI"])
def test_kalman_agrees_with_filterpy_on_the_sample_logs(which: str) -> None:
    result = audit_file(
        SAMPLES / f"three-tank-{which}.mcap",
        options=AuditOptions(theory=FAST, cross_check=1500),
    )
    x = result.cross_check
    assert x is not None and x.samples == 1500 and x.passed
    assert x.max_relative_deviation <= CROSS_CHECK_RTOL
    assert result.to_json()["cross_check"]["implementation"] == "filterpy.kalman.KalmanFilter"


def test_gaps_take_the_correlated_prediction_step(model_ks: Model) -> None:
    sim = simulate(model_ks, 800, seed=3)
    y = np.array(sim.y)
    y[100:140] = np.nan  # a gap
    y[300, 1] = np.nan  # a partial row is missing too
    cl = closed_loop(model_ks)
    k = run_kalman(model_ks, y, closed=cl)
    z = np.hstack([k.x_hat, k.xc_hat])
    x = cross_check(cl, y, np.zeros(2), missing_samples(y), z)
    assert x.passed and x.samples == 800 and x.max_relative_deviation < 1e-12


def test_a_disagreement_fails_loudly(model_ks: Model) -> None:
    """The check can fail: an estimate off by 1e-6 of its size is refused."""
    sim = simulate(model_ks, 300, seed=4)
    cl = closed_loop(model_ks)
    k = run_kalman(model_ks, sim.y, closed=cl)
    z = np.hstack([k.x_hat, k.xc_hat])
    z[200, 3] += 1e-6 * np.max(np.abs(z[:201]))
    with pytest.raises(TheoryError, match=r"cross-check failed.* at k = 200"):
        cross_check(cl, np.array(sim.y), np.zeros(2), missing_samples(np.array(sim.y)), z)


def test_cli_reports_it_and_refuses_it_without_a_plant(tmp_path: Path, capsys) -> None:
    out = tmp_path / "a.json"
    log = str(SAMPLES / "three-tank-KS.mcap")
    assert main(["audit", log, "--cross-check", "--json", str(out), "--horizon", "2000"]) == 0
    said = capsys.readouterr().out
    assert (
        "cross-check: kalman agrees with filterpy.kalman.KalmanFilter over the first 4000 samples"
        in said
    )
    doc = json.loads(out.read_text())
    assert doc["cross_check"]["samples"] == 4000 and doc["cross_check"]["passed"] is True
    # without the option the key is there, null
    assert main(["audit", log, "--json", str(tmp_path / "b.json"), "--horizon", "2000"]) == 0
    assert json.loads((tmp_path / "b.json").read_text())["cross_check"] is None
    ctrl = tmp_path / "ctrl.toml"
    ctrl.write_text(
        "sample_time = 0.5\n[controller]\n"
        "A = [[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]]\nB = [[1, 0], [0, 1], [0, 0]]\n"
    )
    capsys.readouterr()
    assert main(["audit", log, "--model", str(ctrl), "--cross-check"]) == 2
    err = capsys.readouterr().err
    assert "--cross-check: the cross-check replays the kalman estimator" in err, err


def test_zero_samples_is_refused() -> None:
    with pytest.raises(ModelError, match="at least 1 sample"):
        audit_file(SAMPLES / "three-tank-KS.mcap", options=AuditOptions(theory=FAST, cross_check=0))
