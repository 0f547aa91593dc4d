"""Simulated logs audited with partial taps: measured error against the theoretical limit.

Each case records a real MCAP log (seeded), audits it with ``--sensors``/``--actuators``/
``--estimate`` through :func:`confaudit.workflows.audit_file.audit_file`, and compares the
``kalman`` entry's mean squared error ``||xc - xc^||^2`` over the samples after the
transient with the theory's limiting ``tr Sc``. Tolerance: 4 standard errors of the mean,
the standard error from 50 batch means (the errors are correlated in time), plus 2 % of
the limit (the batches are not quite independent). A leaking attacker's error must sit at
the rounding level instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from confaudit.audit.core import AuditOptions
from confaudit.maths.access import AccessRequest
from confaudit.maths.defence.design import DefenceOptions, design
from confaudit.maths.theory import TheoryOptions, Verdict
from confaudit.model.file import bundled_model_path, load_model
from confaudit.workflows.audit_file import audit_file
from confaudit.workflows.record import record

STEPS = 30_000
SKIP = 500
BATCHES = 50
FAST = TheoryOptions(horizon=20_000)


def _audit(model, tmp: Path, request: AccessRequest, seed: int):
    log = tmp / f"log-{seed}.mcap"
    record(model, log, steps=STEPS, seed=seed, force=True)
    return audit_file(log, options=AuditOptions(theory=FAST, access=request), keep_traces=True)


def _mse_and_se(error: np.ndarray) -> tuple[float, float]:
    sq = np.sum(error**2, axis=1)[SKIP:]
    sq = sq[np.isfinite(sq)]
    n = sq.size // BATCHES * BATCHES
    means = sq[:n].reshape(BATCHES, -1).mean(axis=1)
    return float(sq.mean()), float(means.std(ddof=1) / np.sqrt(BATCHES))


CASES = [
    ("KS", AccessRequest("0", None, "predictor"), 11),
    ("KU", AccessRequest("all", None, "filter"), 12),
    ("KU", AccessRequest("0", "0", "smoother", 5), 13),
    ("KU", AccessRequest("1", None, "smoother", 20), 14),
    ("KI", AccessRequest("1", "0,1", "predictor"), 15),
]


@pytest.mark.parametrize(("which", "request_", "seed"), CASES)
def test_measured_tail_error_matches_the_limit(tmp_path, which, request_, seed) -> None:
    model = load_model(bundled_model_path(f"three-tank-{which}.toml"))
    res = _audit(model, tmp_path, request_, seed)
    th = res.theory
    assert th.basis == "numerical" and th.attacker_error_trace is not None
    kal = res.estimators["kalman"]
    assert kal.error is not None
    mse, se = _mse_and_se(kal.error)
    limit = th.attacker_error_trace
    assert abs(mse - limit) <= 4 * se + 0.02 * limit, (mse, limit, se)
    # the trace's own band ends at the same limit
    band = np.nanmean(np.sum(kal.band[-1000:] ** 2, axis=1))
    assert band == pytest.approx(limit, rel=1e-6)
    assert res.consistency.passed is True


def test_defended_loop_against_a_filter_tapping_actuator_2(tmp_path, model_ks) -> None:
    d10 = design(model_ks, DefenceOptions(gamma_p=10.0)).model
    res = _audit(d10, tmp_path, AccessRequest("all", "1", "filter"), 21)
    assert res.theory.verdict is Verdict.PARTIAL
    mse, se = _mse_and_se(res.estimators["kalman"].error)
    limit = res.theory.attacker_error_trace
    assert abs(mse - limit) <= 4 * se + 0.02 * limit, (mse, limit, se)
    assert res.consistency.passed is True


@pytest.mark.parametrize("actuator", ["0", "1"])
def test_one_actuator_tap_leaks_the_unstable_controller_in_the_log(
    tmp_path, model_ku, actuator
) -> None:
    res = _audit(model_ku, tmp_path, AccessRequest(None, actuator), 31)
    assert res.theory.verdict is Verdict.LEAKS
    kal = res.estimators["kalman"]
    rel = kal.summary.relative_final_error
    # rounding of the exactly known state: the directions known only through several
    # samples grow with K_U's unstable Ac until a row passes the replay's row tolerance
    # (1e-12 of its variance: ~1e-6 of the scale; measured 1.8e-6)
    assert rel is not None and rel < 1e-5
    assert kal.observed_leak_time is not None and kal.observed_leak_time <= 5
    doc = res.to_json()
    assert doc["access"]["actuators"] == [int(actuator)]
    assert doc["stronger_attackers"]["changes_verdict"] is False
