"""Closed-loop matrices of Section 2.1: identities, residuals, an independent simulation."""

from __future__ import annotations

import numpy as np
import pytest

from confaudit.errors import ModelError
from confaudit.maths.closedloop import closed_loop, relative_residual, riccati_map
from confaudit.model.records import Controller, Model


@pytest.mark.parametrize("which", ["model_ks", "model_ku", "model_ki"])
def test_decorrelation_identities(which, request) -> None:
    m = request.getfixturevalue(which)
    cl = closed_loop(m)
    p, c = m.plant, m.controller
    # the closed form used by the code equals the paper's definitions to rounding
    np.testing.assert_allclose(cl.Az, cl.Az_prime - cl.SRinv @ cl.Cz, atol=1e-13)
    np.testing.assert_allclose(cl.Q, cl.Q_prime - cl.SRinv @ cl.S.T, atol=1e-13)
    np.testing.assert_allclose(cl.SRinv, np.vstack([p.B @ c.D, c.B]), atol=1e-14)
    # Q' is the covariance of eta' = [w + B Dc v; Bc v]
    top = p.Sigma_w + p.B @ c.D @ p.Sigma_v @ c.D.T @ p.B.T
    np.testing.assert_allclose(cl.Q_prime[:3, :3], top, atol=1e-14)
    np.testing.assert_allclose(cl.Q_prime[3:, 3:], c.B @ p.Sigma_v @ c.B.T, atol=1e-14)


@pytest.mark.parametrize("which", ["model_ks", "model_ku", "model_ki"])
def test_stationary_solutions_have_small_residuals(which, request) -> None:
    m = request.getfixturevalue(which)
    cl = closed_loop(m)
    S0 = cl.Sigma0
    assert relative_residual(S0, cl.Az_prime @ S0 @ cl.Az_prime.T + cl.Q_prime) < 1e-12
    assert np.min(np.linalg.eigvalsh(S0)) > 0
    P = cl.P
    assert (
        relative_residual(P, riccati_map(P, m.plant.A, m.plant.C, m.plant.Sigma_w, m.plant.Sigma_v))
        < 1e-12
    )
    # Lbar stabilises the plant's predictor (Lemma 2)
    assert np.max(np.abs(np.linalg.eigvals(m.plant.A - cl.Lbar @ m.plant.C))) < 1


def test_sigma0_matches_a_long_simulation(model_ks) -> None:
    """Empirical covariance of a plain-loop simulation of eq. (3) against Sigma0."""
    cl = closed_loop(model_ks)
    rng = np.random.default_rng(7)
    n = 200_000
    L = np.linalg.cholesky(cl.Q_prime + 1e-15 * np.eye(6))
    # eta' is not independent of v, but z alone is a Markov chain driven by eta' ~ N(0, Q')
    z = rng.multivariate_normal(np.zeros(6), cl.Sigma0)
    acc = np.zeros((6, 6))
    noise = rng.standard_normal((n, 6)) @ L.T
    for k in range(n):
        acc += np.outer(z, z)
        z = cl.Az_prime @ z + noise[k]
    emp = acc / n
    # rho(Az') = 0.6: the effective sample size is about n (1 - 0.36) / (1 + 0.36) ~ 0.47 n,
    # so entries carry a relative standard error of about sqrt(2 / 0.47 n) ~ 0.5 %: allow 3 %.
    scale = np.sqrt(np.outer(np.diag(cl.Sigma0), np.diag(cl.Sigma0)))
    assert np.max(np.abs(emp - cl.Sigma0) / scale) < 0.03


def test_closed_loop_needs_plant_and_actuator_map(model_ks) -> None:
    c = model_ks.controller
    with pytest.raises(ModelError, match="plant"):
        closed_loop(Model(0.5, c))
    with pytest.raises(ModelError, match="controller.C"):
        closed_loop(Model(0.5, Controller(c.A, c.B), model_ks.plant))


def test_unstable_closed_loop_has_no_sigma0(model_ks) -> None:
    c = model_ks.controller
    bad = Model(0.5, Controller(c.A, c.B, -20 * c.C, c.D), model_ks.plant)
    cl = closed_loop(bad)
    assert cl.closed_loop_spectral_radius >= 1
    assert cl.Sigma0 is None
