"""The attacker's Riccati recursion (eq. 6) against filterpy, scipy's DARE and its own twin."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from confaudit.maths import riccati
from confaudit.maths.closedloop import closed_loop, relative_residual, riccati_map
from confaudit.model.records import Controller, Model, Plant


def _run(cl, steps, **kw):
    return riccati.recursion(cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, steps, cl.controller_block, **kw)


@pytest.mark.parametrize("which", ["model_ks", "model_ku", "model_ki"])
def test_numba_equals_numpy(which, request) -> None:
    cl = closed_loop(request.getfixturevalue(which))
    a = _run(cl, 3000, store_diag=True, backend="numba")
    b = _run(cl, 3000, store_diag=True, backend="numpy")
    np.testing.assert_allclose(a.trace_c, b.trace_c, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.diag_c, b.diag_c, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.final, b.final, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("which", ["model_ks", "model_ku", "model_ki"])
def test_against_filterpy(which, request) -> None:
    """filterpy's covariance on the decorrelated system: read P (prior), update, predict."""
    cl = closed_loop(request.getfixturevalue(which))
    kf = KalmanFilter(dim_x=6, dim_z=2, dim_u=2)
    kf.F, kf.B, kf.H = np.array(cl.Az), np.array(cl.SRinv), np.array(cl.Cz)
    kf.Q, kf.R, kf.P, kf.x = np.array(cl.Q), np.array(cl.R), np.array(cl.Sigma0), np.zeros((6, 1))
    steps = 200
    seq = _run(cl, steps, store_diag=True)
    y = np.zeros((2, 1))  # the covariance does not depend on the data
    for k in range(steps + 1):
        np.testing.assert_allclose(np.trace(kf.P[3:, 3:]), seq.trace_c[k], rtol=1e-8, atol=1e-14)
        kf.update(y)
        kf.predict(u=y)


def test_ks_converges_at_about_26(model_ks) -> None:
    seq = _run(closed_loop(model_ks), 10_000)
    assert seq.converged_at is not None
    assert 20 <= seq.converged_at <= 35
    assert seq.trace_c[-1] < 1e-15 * seq.trace_c[0]


def test_ku_limit_equals_stabilising_dare(model_ku) -> None:
    """For rho(Ac) > 1 the limit is the stabilising solution, which scipy's DARE returns."""
    cl = closed_loop(model_ku)
    seq = _run(cl, 100_000)
    assert seq.converged_at is not None
    X = scipy.linalg.solve_discrete_are(cl.Az.T, cl.Cz.T, cl.Q, cl.R)
    np.testing.assert_allclose(seq.final, X, rtol=1e-8, atol=1e-10)
    assert relative_residual(seq.final, riccati_map(seq.final, cl.Az, cl.Cz, cl.Q, cl.R)) < 1e-12
    L = riccati.predictor_gain(seq.final, cl.Az, cl.Cz, cl.R)
    assert np.max(np.abs(np.linalg.eigvals(cl.Az - L @ cl.Cz))) < 1


@pytest.mark.slow
def test_ku_stays_symmetric_psd_for_a_million_steps(model_ku) -> None:
    cl = closed_loop(model_ku)
    seq = riccati.recursion(
        cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, 10**6, cl.controller_block, rtol=0.0
    )  # rtol = 0: never switch to the constant gain, run every step
    assert seq.converged_at is None
    assert np.all(np.isfinite(seq.trace_c))
    np.testing.assert_array_equal(seq.final, seq.final.T)
    assert np.min(np.linalg.eigvalsh(seq.final)) > -1e-12 * np.max(np.abs(seq.final))


@pytest.mark.slow
def test_ki_decays_slowly_and_stays_psd(model_ki) -> None:
    cl = closed_loop(model_ki)
    seq = _run(cl, 10**6)
    assert seq.converged_at is None
    tr = seq.trace_c
    # Proposition 3: no exponential rate. Slower than any geometric decay: the ratio over
    # each decade of k stays far from tiny, and tr Sc(k) is still positive after 10^6 steps.
    assert tr[-1] > 0
    for k in (10**3, 10**4, 10**5):
        assert tr[10 * k] / tr[k] > 0.01
    assert np.all(np.diff(tr) <= 1e-12 * tr[0])  # monotone (Sigma0 - Sigma_inf >= 0)
    assert np.min(np.linalg.eigvalsh(seq.final)) > -1e-12 * np.max(np.abs(seq.final))


def _random_loop(seed: int) -> Model | None:
    rng = np.random.default_rng(seed)
    nx, nu, ny, nc = (int(v) for v in rng.integers(1, 4, size=4))
    A = rng.normal(size=(nx, nx))
    A *= rng.uniform(0.3, 1.3) / max(np.max(np.abs(np.linalg.eigvals(A))), 1e-9)
    B = rng.normal(size=(nx, nu))
    C = rng.normal(size=(ny, nx))
    Ac = rng.normal(size=(nc, nc))
    Ac *= rng.uniform(0.1, 1.6) / max(np.max(np.abs(np.linalg.eigvals(Ac))), 1e-9)
    Bc = rng.normal(size=(nc, ny))
    Cc = 0.3 * rng.normal(size=(nu, nc))
    Dc = 0.3 * rng.normal(size=(nu, ny))
    W = rng.normal(size=(nx, nx))
    V = rng.normal(size=(ny, ny))
    plant = Plant(A, B, C, W @ W.T, V @ V.T + 0.1 * np.eye(ny))
    m = Model(1.0, Controller(Ac, Bc, Cc, Dc), plant)
    cl = closed_loop(m)
    return m if cl.Sigma0 is not None else None


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6))
def test_random_systems_twin_engines_and_psd(seed: int) -> None:
    m = _random_loop(seed)
    if m is None:
        return
    cl = closed_loop(m)
    a = _run(cl, 400, backend="numba")
    b = _run(cl, 400, backend="numpy")
    scale = np.max(np.abs(cl.Sigma0))
    np.testing.assert_allclose(a.final, b.final, rtol=1e-7, atol=1e-10 * scale)
    assert np.min(np.linalg.eigvalsh(a.final)) >= -1e-9 * scale
    np.testing.assert_array_equal(a.final, a.final.T)
    # Sigma0 - Sigma(k) >= 0 (proof of Theorem 1): the recursion never exceeds the prior
    assert np.all(a.trace_c <= a.trace_c[0] * (1 + 1e-9))
