"""Independent references for the mismatched attacker (tests only).

Written from the paper's equations with plain numpy, in the ``[z; z^]`` coordinates (not
the error coordinates of :mod:`confaudit.maths.mismatch`), so that a mistake in one of
them does not repeat in the other.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.linalg

from confaudit.maths.closedloop import closed_loop
from confaudit.model.records import Model


def perturbed(
    model: Model, eps: float, seed: int, what: str = "all", name: str = "perturbed"
) -> Model:
    """Each matrix ``M (1 + eps Delta)`` entrywise, ``Delta ~ N(0, 1)`` (seeded)."""
    rng = np.random.default_rng(seed)
    c, p = model.controller, model.plant
    assert p is not None and c.C is not None and c.D is not None

    def f(M: np.ndarray) -> np.ndarray:
        return M * (1.0 + eps * rng.standard_normal(M.shape))

    if what in ("controller", "all"):
        c = replace(c, A=f(c.A), B=f(c.B), C=f(c.C), D=f(c.D))
    if what in ("plant", "all"):
        p = replace(p, A=f(p.A), B=f(p.B), C=f(p.C))
    return Model(model.sample_time, c, p, name)


def attacker_steps(attacker: Model, steps: int, kind: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The attacker's ``(F(k), G(k))`` for ``k < steps``: its own Riccati (eq. 6, plain form)
    from its own ``Sigma0`` for ``kalman``; fixed for ``observer`` and ``replica``."""
    c = attacker.controller
    if kind == "replica":
        return [(np.array(c.A), np.array(c.B))] * steps
    cl = closed_loop(attacker)
    assert cl.Sigma0 is not None
    Az, Cz, Q, R, SRinv = cl.Az, cl.Cz, cl.Q, cl.R, cl.SRinv
    if kind == "observer":
        assert cl.Lbar is not None
        L = np.vstack([cl.Lbar, np.zeros((cl.n_c, cl.n_y))])
        return [(Az - L @ Cz, SRinv + L)] * steps
    out = []
    S = np.array(cl.Sigma0)
    for _ in range(steps):
        L = Az @ S @ Cz.T @ np.linalg.inv(Cz @ S @ Cz.T + R)
        out.append((Az - L @ Cz, SRinv + L))
        S = Az @ S @ Az.T + Q - L @ (Cz @ S @ Cz.T + R) @ L.T
    return out


def truth_noise(truth: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Az', Eeta, V, W)`` of the true loop: ``eta' = Eeta n``, ``v = V n``, ``n ~ N(0, W)``."""
    p, c = truth.plant, truth.controller
    assert p is not None and c.D is not None
    nx, nc, ny = p.n_x, c.n_c, p.n_y
    cl = closed_loop(truth)
    Eeta = np.block(
        [[np.eye(nx), p.B @ c.D, np.zeros((nx, nc))], [np.zeros((nc, nx)), c.B, np.eye(nc)]]
    )
    V = np.hstack([np.zeros((ny, nx)), np.eye(ny), np.zeros((ny, nc))])
    Snu = c.Sigma_nu if c.Sigma_nu is not None else np.zeros((nc, nc))
    return np.array(cl.Az_prime), Eeta, V, scipy.linalg.block_diag(p.Sigma_w, p.Sigma_v, Snu)


def joint_recursion(truth: Model, attacker: Model, kind: str, steps: int) -> np.ndarray:
    """``Cov(xc(k) - xc^(k))`` for ``k = 0..steps`` (``steps+1 x nc x nc``) from the
    covariance of ``[z; z^]``."""
    Azp, Eeta, V, W = truth_noise(truth)
    cl = closed_loop(truth)
    assert cl.Sigma0 is not None
    nz, nc = cl.n_z, cl.n_c
    Cz = cl.Cz
    seq = attacker_steps(attacker, steps, kind)
    nh = seq[0][0].shape[0]
    P = scipy.linalg.block_diag(cl.Sigma0, np.zeros((nh, nh)))
    M = np.zeros((nc, nz + nh))
    M[:, nz - nc : nz] = np.eye(nc)
    M[:, nz + nh - nc :] = -np.eye(nc)
    out = [M @ P @ M.T]
    for F, G in seq:
        A = np.block([[Azp, np.zeros((nz, nh))], [G @ Cz, F]])
        E = np.vstack([Eeta, G @ V])
        P = A @ P @ A.T + E @ W @ E.T
        out.append(M @ P @ M.T)
    return np.array(out)


def monte_carlo(
    truth: Model, attacker: Model, kind: str, steps: int, runs: int, seed: int
) -> np.ndarray:
    """Empirical ``mean ||xc(k) - xc^(k)||^2`` over ``runs`` seeded simulations of the true loop
    (eq. 1-2, started stationary) with the attacker's predictor listening (``k = 0..steps``)."""
    rng = np.random.default_rng(seed)
    p, c = truth.plant, truth.controller
    assert p is not None and c.C is not None and c.D is not None
    cl = closed_loop(truth)
    assert cl.Sigma0 is not None
    nx, nc = p.n_x, c.n_c
    z = rng.multivariate_normal(np.zeros(cl.n_z), cl.Sigma0, size=runs)
    x, xc = z[:, :nx], z[:, nx:]
    seq = attacker_steps(attacker, steps, kind)
    zh = np.zeros((runs, seq[0][0].shape[0]))
    out = [float(np.mean(np.sum((xc - zh[:, -nc:]) ** 2, axis=1)))]
    Snu = c.Sigma_nu
    for F, G in seq:
        v = rng.multivariate_normal(np.zeros(p.n_y), p.Sigma_v, size=runs)
        w = rng.multivariate_normal(np.zeros(nx), p.Sigma_w, size=runs)
        y = x @ p.C.T + v
        u = xc @ c.C.T + y @ c.D.T
        zh = zh @ F.T + y @ G.T
        x = x @ p.A.T + u @ p.B.T + w
        xc = xc @ c.A.T + y @ c.B.T
        if Snu is not None:
            xc = xc + rng.multivariate_normal(np.zeros(nc), Snu, size=runs)
        out.append(float(np.mean(np.sum((xc - zh[:, -nc:]) ** 2, axis=1))))
    return np.array(out)
