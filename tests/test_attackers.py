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
    batch_traces,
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


# Seeded: the same systems on every run, as every generator of the suite.
_settings = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much],
    derandomize=True,
    database=None,
)


def _trace(M, blk):
    return float(np.trace(M[blk, blk]))


@st.composite
def noise_free_systems(draw):
    """Loops with ``Dc = 0`` (every tapped actuator row noise free) and an observer gain
    scaled away from the Kalman gain (often unstable error dynamics), every actuator or
    some tapped, a few sensors or none: where a row known only in exact arithmetic used
    to be re-measured from amplified rounding."""
    seed = draw(st.integers(0, 2**32 - 1))
    model = random_model(seed, feedthrough=False, defended=draw(st.booleans()), unstable=True)
    assume(closed_loop_stable(model))
    p, m = model.plant.n_y, model.plant.n_u
    sensors = draw(st.lists(st.integers(0, p - 1), unique=True, max_size=p))
    actuators = draw(
        st.one_of(
            st.just(list(range(m))),
            st.lists(st.integers(0, m - 1), unique=True, min_size=1, max_size=m),
        )
    )
    return model, tuple(sorted(sensors)), tuple(sorted(actuators))


#: Never below the optimum by more than this (relative), nor by more than ``ABS_FLOOR``
#: of the prior where the optimum is at the rounding level.
BELOW_RTOL = 1e-7
ABS_FLOOR = 1e-12

#: The systems on which the traces were found below the optimum (docs/attackers.md).
ISSUE_SYSTEMS = [
    pytest.param(271788, (), (0, 1), id="random-271788"),
    pytest.param(119, (1,), (0, 1), id="random-119"),
]


def _assert_never_below_batch(model, S, T, steps, lag) -> None:
    """Predictor, filter and smoother traces (both backends) at every step against one
    Gaussian conditioning on all the stacked data: never below it by more than
    :data:`BELOW_RTOL`, and within :data:`TOL` of the prior of it."""
    tm = tap_model(model, closed_loop(model), Access(S, T))
    ms = measurement(model, S, T)
    floor = ABS_FLOOR * ms.prior
    refs = batch_traces(ms, steps, lag)
    for backend in ("numba", "numpy"):
        seq = tap_recursion(tm, steps, lag=lag, smooth_steps=steps, backend=backend)
        for name, ref in refs.items():
            got = getattr(seq, name)
            for k, r in enumerate(ref):
                value = got[min(k, got.shape[0] - 1)]
                assert value >= r * (1 - BELOW_RTOL) - floor, (backend, name, k, value, r)
                assert value == pytest.approx(r, abs=TOL * ms.prior), (backend, name, k)


@pytest.mark.parametrize(("seed", "S", "T"), ISSUE_SYSTEMS)
def test_never_below_the_optimum_on_the_systems_found(seed, S, T) -> None:
    model = random_model(seed, feedthrough=False, defended=False, unstable=True)
    _assert_never_below_batch(model, S, T, 40, 2)
    # the grown row space is the one conditioning of batch_cov
    ms = measurement(model, S, T)
    refs = batch_traces(ms, 12, 2)
    for name, last in (("predictor", 11), ("filter", 12), ("smoother", 14)):
        assert refs[name][12] == pytest.approx(
            _trace(batch_cov(ms, 12, last), ms.blk), rel=1e-9, abs=1e-12 * ms.prior
        )


@settings(_settings, max_examples=25)
@given(noise_free_systems())
def test_never_below_the_optimum_with_noise_free_rows(case) -> None:
    model, S, T = case
    _assert_never_below_batch(model, S, T, 40, 2)


@pytest.mark.parametrize(("seed", "S", "T"), ISSUE_SYSTEMS)
def test_an_exact_filter_leaks_and_the_are_agrees(seed, S, T) -> None:
    """The filter's error is zero from ``k = 1``: ``leaks`` (exponential), not
    ``leaks-slowly``; the ARE's solution is the limit (``Az' - K H`` is unstable only
    along directions the noise-free rows make known) and the cross-check says so."""
    model = random_model(seed, feedthrough=False, defended=False, unstable=True)
    judge = Attackers(model)
    pred = judge.judge(Access(S, T, Estimate.PREDICTOR))
    filt = judge.judge(Access(S, T, Estimate.FILTER))
    assert filt.verdict is Verdict.LEAKS and filt.converged_at is not None
    assert pred.verdict is Verdict.CONFIDENTIAL and pred.converged_at is not None
    for r in (pred, filt):
        assert r.cross_check is not None and r.cross_check.agrees is True, r.cross_check
        assert "unit circle" not in r.cross_check.note
        assert not any("upper bound" in n for n in r.notes)
    ms = measurement(model, S, T)
    assert pred.attacker_error_trace == pytest.approx(
        _trace(batch_cov(ms, 30, 29), ms.blk), rel=1e-4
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
