"""The paper's Section 5.3 experiment end to end: defend K_S, record, audit, compare.

For gamma_p = 0.1 and 10 the defended model is recorded (20,000 samples) and audited; the
audit's kalman error and the logged state mean squares are held against the theory
(:mod:`confaudit.maths.defence.expect`) to 4 standard deviations of their sampling error.
"""

from __future__ import annotations

import numpy as np
import pytest

from confaudit.audit.core import AuditOptions
from confaudit.logs.read import TopicField, read_log
from confaudit.maths.defence.design import DefenceOptions, design
from confaudit.maths.defence.expect import LogExpectations, expected_log_statistics
from confaudit.maths.theory import TheoryOptions
from confaudit.model.file import bundled_model_path, load_model
from confaudit.workflows.audit_file import audit_file
from confaudit.workflows.record import record

N = 20_000
SIGMAS = 4.0


@pytest.fixture(scope="module")
def audited(tmp_path_factory) -> list[tuple[LogExpectations, dict, np.ndarray, np.ndarray]]:
    folder = tmp_path_factory.mktemp("defended")
    out = []
    ks = load_model(bundled_model_path("three-tank-KS.toml"))
    for exp in expected_log_statistics(ks):
        model = design(ks, DefenceOptions(gamma_p=exp.gamma_p)).model
        log = folder / f"ks-defended-{exp.gamma_p:g}.mcap"
        record(model, log, steps=N, seed=11)
        doc = audit_file(log, options=AuditOptions(theory=TheoryOptions(horizon=20_000))).to_json()
        x = read_log(log, controller_state=TopicField("/plant/x")).xc
        xc = read_log(log).xc
        out.append((exp, doc, x, xc))
    return out


def test_defended_logs_do_not_leak(audited) -> None:
    for exp, doc, _, _ in audited:
        assert doc["verdict"] != "leaks"
        assert doc["verdict"] == exp.verdict
        assert doc["model_matches_log"] is True


def test_attacker_error_matches_theory_and_grows_with_budget(audited) -> None:
    rms = []
    for exp, doc, _, _ in audited:
        got = doc["estimators"]["kalman"]["final_error_rms"]
        sd = exp.final_error_rms_sd(N // 10)
        assert abs(got - exp.final_error_rms) <= SIGMAS * sd, (
            exp.gamma_p,
            got,
            exp.final_error_rms,
            sd,
        )
        rms.append(got)
    assert rms[1] > 5 * rms[0]  # gamma_p 0.1 -> 10: the listener's error grows a lot


def test_plant_barely_moves_while_the_controller_state_grows(audited) -> None:
    plant, ctrl = [], []
    for exp, _, x, xc in audited:
        px = float(np.mean(np.sum(x**2, axis=1)))
        pc = float(np.mean(np.sum(xc**2, axis=1)))
        assert abs(px - exp.state_trace("plant")) <= SIGMAS * exp.state_sd("plant", N)
        assert abs(pc - exp.state_trace("controller")) <= SIGMAS * exp.state_sd("controller", N)
        plant.append(px)
        ctrl.append(pc)
    # theory: E||x||^2 changes by 0.1 %, E||xc||^2 by a factor ~6 between the two budgets
    assert abs(plant[1] - plant[0]) / plant[0] < 0.05
    assert ctrl[1] > 4 * ctrl[0]
