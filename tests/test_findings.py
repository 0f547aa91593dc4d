"""Findings: error summaries and the model-versus-log consistency tests."""

from __future__ import annotations

import numpy as np

from confaudit.maths.findings import (
    actuator_error,
    controller_equation_consistency,
    error_summary,
    nis_consistency,
    tail_slice,
)
from confaudit.model.records import Controller


def test_tail_is_last_ten_percent() -> None:
    assert tail_slice(1000) == slice(900, 1000)
    assert tail_slice(5) == slice(4, 5)


def test_error_summary_values() -> None:
    x = np.ones((100, 2))
    e = np.zeros((100, 2))
    e[90:] = [3.0, 4.0]  # |e| = 5 in the tail
    s = error_summary(e, x)
    assert s.final_error_rms == 5.0
    assert np.isclose(s.relative_final_error, 5.0 / np.sqrt(2))
    assert s.tail_samples == 10
    e[95:] = np.nan  # unknown rows are skipped, not counted as zero
    assert error_summary(e, x).tail_samples == 5


def test_nis_test_accepts_correct_and_rejects_wrong_scale() -> None:
    rng = np.random.default_rng(11)
    n, dof = 20_000, 2
    r = rng.standard_normal((n, dof))
    good = np.sum(r**2, axis=1)
    assert nis_consistency(good, dof).passed
    # a model that underestimates the noise variance by 10 % is caught
    assert not nis_consistency(1.1 * good, dof).passed
    assert not nis_consistency(0.9 * good, dof).passed
    gappy = good.copy()
    gappy[::7] = np.nan
    res = nis_consistency(gappy, dof)
    assert res.samples == n - len(range(0, n, 7))
    assert res.passed


def test_nis_false_alarm_rate_matches_alpha() -> None:
    rng = np.random.default_rng(5)
    trials = 2000
    nis = rng.chisquare(3, size=(trials, 200))
    rejected = sum(not nis_consistency(row, 3, alpha=0.05).passed for row in nis)
    # binomial(2000, 0.05): mean 100, sd ~9.7
    assert 60 < rejected < 140


def test_controller_equation_check() -> None:
    rng = np.random.default_rng(3)
    c = Controller([[0.5, 0.1], [0.0, 0.3]], [[1.0], [0.5]], [[1.0, 0.0]], [[0.2]], y_offset=[40.0])
    y = 40.0 + rng.normal(size=(500, 1))
    xc = np.zeros((500, 2))
    for k in range(499):
        xc[k + 1] = c.A @ xc[k] + c.B @ (y[k] - 40.0)
    assert controller_equation_consistency(c, y, xc).passed
    wrong = Controller(c.A * 1.01, c.B, c.C, c.D, y_offset=[40.0])
    assert not controller_equation_consistency(wrong, y, xc).passed
    u = xc @ c.C.T + (y - 40.0) @ c.D.T
    np.testing.assert_allclose(actuator_error(c, y, u, xc), 0.0, atol=1e-12)
    e = actuator_error(c, y, u, np.zeros_like(xc))
    np.testing.assert_allclose(e, xc @ c.C.T, atol=1e-12)


def test_chi2_tail_equals_scipy_stats() -> None:
    import scipy.stats

    nis = np.random.default_rng(2).chisquare(2, size=5000)
    res = nis_consistency(nis, 2)
    total = float(np.sum(nis))
    p = 2 * min(scipy.stats.chi2.cdf(total, 10000), scipy.stats.chi2.sf(total, 10000))
    assert np.isclose(res.p_value, min(1.0, p), rtol=1e-10)
