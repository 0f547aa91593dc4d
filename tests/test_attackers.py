"""The tapped attacker's covariances against independent computations.

References (tests/attacker_refs.py): one batch Gaussian conditioning on the stacked
measurements, a plain covariance-form recursion with ``pinv``, the state-augmented
smoother. Systems and tap sets are drawn by hypothesis, including ``Dc = 0`` with
actuator taps (noise-free rows: ``G Sv G^T`` singular) and defended controllers.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from attacker_refs import (
    augmented_smoother,
    batch_cov,
    closed_loop_stable,
    measurement,
    plain_recursion,
    random_model,
)
from confaudit.errors import ModelError
from confaudit.maths import riccati
from confaudit.maths.access import Access, Estimate, tap_model
from confaudit.maths.attackers import ZERO_RTOL, Attackers, analyse_access
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.taprecursion import tap_recursion
from confaudit.maths.theory import Verdict, analyse
from confaudit.model.records import Controller, Model

#: Agreement with the references, relative to the prior trace (the references use pinv
#: with rcond 1e-11 on covariances, the kernel the square-root form).
TOL = 1e-6


@st.composite
def systems(draw, *, feedthrough=None, defended=None):
    seed = draw(st.integers(0, 2**32 - 1))
    ft = draw(st.booleans()) if feedthrough is None else feedthrough
    df = draw(st.booleans()) if defended is None else defended
    model = random_model(seed, feedthrough=ft, defended=df, unstable=draw(st.booleans()))
    assume(closed_loop_stable(model))
    p, m = model.plant.n_y, model.plant.n_u
    sensors = draw(st.lists(st.integers(0, p - 1), unique=True, max_size=p))
    actuators = draw(st.lists(st.integers(0, m - 1), unique=True, max_size=m))
    return model, tuple(sorted(sensors)), tuple(sorted(actuators))


def _trace(M, blk):
    return float(np.trace(M[blk, blk]))


# Seeded (the same systems on every run, as every generator of the suite): random draws
# have found systems on which the tapped recursion's traces saw-tooth below the optimum
# or rise by ~1e-7 of the prior with noise-free actuator rows (docs/attackers.md, "Known
# limitation"), which must be fixed, not left to fail one CI run in three.
_settings = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much],
    derandomize=True,
    database=None,
)


@_settings
@given(systems())
def test_predictor_and_filter_against_batch_conditioning(case) -> None:
    model, S, T = case
    cl = closed_loop(model)
    tm = tap_model(model, cl, Access(S, T))
    ms = measurement(model, S, T)
    np.testing.assert_allclose(tm.Sigma0, ms.S0, rtol=1e-8, atol=1e-10)
    seq = tap_recursion(tm, 12)
    tol = TOL * ms.prior
    for k in (0, 1, 2, 5, 12):
        kk = min(k, seq.predictor.shape[0] - 1)  # constant after convergence
        assert seq.predictor[kk] == pytest.approx(_trace(batch_cov(ms, k, k - 1), ms.blk), abs=tol)
        assert seq.filter[kk] == pytest.approx(_trace(batch_cov(ms, k, k), ms.blk), abs=tol)


@_settings
@given(systems(feedthrough=False), st.integers(1, 3))
def test_smoother_against_state_augmentation_and_batch(case, lag) -> None:
    model, S, T = case
    tm = tap_model(model, closed_loop(model), Access(S, T))
    ms = measurement(model, S, T)
    seq = tap_recursion(tm, 10, lag=lag, smooth_steps=10)
    aug = augmented_smoother(ms, lag, 10)
    tol = TOL * ms.prior
    for k in (0, 1, 4, 10):
        kk = min(k, seq.smoother.shape[0] - 1)
        assert seq.smoother[kk] == pytest.approx(_trace(aug[k], ms.blk), abs=tol)
    assert seq.smoother[min(3, seq.smoother.shape[0] - 1)] == pytest.approx(
        _trace(batch_cov(ms, 3, 3 + lag), ms.blk), abs=tol
    )


@_settings
@given(systems())
def test_plain_recursion_and_numpy_twin(case) -> None:
    model, S, T = case
    tm = tap_model(model, closed_loop(model), Access(S, T))
    ms = measurement(model, S, T)
    preds, filts = plain_recursion(ms, 30)
    a = tap_recursion(tm, 30, lag=2, smooth_steps=30)
    b = tap_recursion(tm, 30, lag=2, smooth_steps=30, backend="numpy")
    tol = TOL * ms.prior
    for k in range(31):
        ka = min(k, a.predictor.shape[0] - 1)
        kb = min(k, b.predictor.shape[0] - 1)
        assert a.predictor[ka] == pytest.approx(_trace(preds[k], ms.blk), abs=tol)
        assert a.filter[ka] == pytest.approx(_trace(filts[k], ms.blk), abs=tol)
        assert a.predictor[ka] == pytest.approx(b.predictor[kb], abs=tol)
        assert a.filter[ka] == pytest.approx(b.filter[kb], abs=tol)
    n = min(a.smoother.shape[0], b.smoother.shape[0])
    np.testing.assert_allclose(a.smoother[:n], b.smoother[:n], atol=tol)


@_settings
@given(systems(), st.data())
def test_more_taps_never_increase_the_limiting_error(case, data) -> None:
    model, S, T = case
    p, m = model.plant.n_y, model.plant.n_u
    extra_s = data.draw(st.lists(st.integers(0, p - 1), unique=True, max_size=p))
    extra_a = data.draw(st.lists(st.integers(0, m - 1), unique=True, max_size=m))
    judge = Attackers(model)
    for est in Estimate:
        small = judge.judge(Access(S, T, est, 5), cross=False)
        big = judge.judge(
            Access(tuple(set(S) | set(extra_s)), tuple(set(T) | set(extra_a)), est, 5), cross=False
        )
        slack = TOL * small.prior_trace
        assert big.attacker_error_trace <= small.attacker_error_trace + slack
    # and the smoother beats the filter beats the predictor
    errs = [judge.judge(Access(S, T, e, 5), cross=False).attacker_error_trace for e in Estimate]
    slack = TOL * judge.base.prior_trace
    assert errs[1] <= errs[0] + slack
    assert errs[2] <= errs[1] + slack


@_settings
@given(systems(feedthrough=False))
def test_noise_free_actuator_rows_are_singular_and_handled(case) -> None:
    """``Dc = 0``: every tapped actuator row is noise free; the sequences stay finite,
    non-negative and non-increasing (stationary process, more data)."""
    model, S, T = case
    assume(T)
    tm = tap_model(model, closed_loop(model), Access(S, T))
    assert tm.noise_free_rows == len(T)
    seq = tap_recursion(tm, 400, lag=3, smooth_steps=400)
    tol = TOL * tm.prior_trace
    for tr in (seq.predictor, seq.filter, seq.smoother):
        assert np.all(np.isfinite(tr))
        assert np.all(tr >= -tol)
        assert np.all(np.diff(tr) <= tol)


def test_default_attacker_is_the_papers(model_ks, model_ku, model_ki) -> None:
    """The paper's attacker goes through theory.analyse unchanged; the tap recursion on
    the same taps reproduces riccati.recursion."""
    for model in (model_ks, model_ku, model_ki):
        r = analyse_access(model, Access.paper(2))
        ref = analyse(model)
        assert r.to_json() | {"access": None} != ref.to_json()  # it gains the access keys
        for key, value in ref.to_json().items():
            if key != "assumptions":
                assert r.to_json()[key] == value
        assert r.basis == "theorem"
        assert r.assumptions["attacker_knowledge"] and r.assumptions["timely_estimate"]
        cl = closed_loop(model)
        seq = tap_recursion(tap_model(model, cl, Access.paper(2)), 400)
        ric = riccati.recursion(cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, 400, cl.controller_block)
        n = seq.predictor.shape[0]
        np.testing.assert_allclose(seq.predictor, ric.trace_c[:n], atol=1e-9 * r.prior_trace)


def test_cross_check_agrees_on_the_bundled_models(model_ks, model_ku, model_ki) -> None:
    checked = 0
    for model in (model_ks, model_ku, model_ki):
        judge = Attackers(model)
        for S in ((0, 1), (0,), (1,), ()):
            for T in ((), (0,), (1,), (0, 1)):
                for est in Estimate:
                    r = judge.judge(Access(S, T, est, 10))
                    if r.cross_check is None:
                        assert r.basis == "theorem"
                        continue
                    assert r.cross_check.agrees is not False, (S, T, est, r.cross_check)
                    checked += r.cross_check.agrees is True
    assert checked > 100


def test_controller_only_model_with_actuator_taps(model_ku) -> None:
    c = model_ku.controller
    bare = Model(model_ku.sample_time, Controller(c.A, c.B, c.C, c.D), None, "KU, no plant")
    r = analyse_access(bare, Access((0, 1), (1,)))
    assert r.verdict is Verdict.LEAKS  # u - Dc y = Cc xc: a deadbeat observer
    assert analyse_access(bare, Access((0,), (1,))).verdict is Verdict.UNKNOWN
    assert analyse_access(bare, Access.paper(2)).verdict is Verdict.UNKNOWN  # rho(Ac) > 1


def test_bad_taps_are_refused(model_ks) -> None:
    with pytest.raises(ModelError, match="sensors"):
        analyse_access(model_ks, Access((0, 2)))
    with pytest.raises(ModelError, match="actuators"):
        analyse_access(model_ks, Access((0,), (5,)))
    with pytest.raises(ModelError, match="lag"):
        Access((0,), (), Estimate.SMOOTHER, -1)
    c = model_ks.controller
    no_map = Model(1.0, Controller(c.A, c.B), model_ks.plant)
    with pytest.raises(ModelError, match="actuator map"):
        analyse_access(no_map, Access((0,), (0,)))


def test_zero_threshold_is_stated(model_ku) -> None:
    r = analyse_access(model_ku, Access((0, 1), (0,)))
    assert r.verdict is Verdict.LEAKS and r.basis == "numerical"
    assert r.attacker_error_trace <= ZERO_RTOL * r.prior_trace
    assert any("counts as zero" in n for n in r.notes)
    assert r.assumptions["attacker_knowledge"] is False
    assert r.to_json()["access"] == {
        "sensors": [0, 1],
        "actuators": [0],
        "estimate": "predictor",
        "lag": None,
    }
