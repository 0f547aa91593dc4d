"""A second method for a tapped attacker's limiting error (issue 12).

The recursion of :mod:`confaudit.maths.taprecursion` decides the verdict; this module
recomputes its limit independently:

* predictor: the stabilising solution ``X`` of the filter ARE with cross-covariance,
  ``X = Az' X Az'^T + Q' - (Az' X H^T + Sm)(H X H^T + Rm)^- (...)^T``, by
  :func:`scipy.linalg.solve_discrete_are` (which accepts a singular ``Rm``), trusted
  only if its residual is below :data:`ARE_RTOL` and ``Az' - K H`` is stable. Where the
  limit of the recursion from ``Sigma0`` is not a stabilising solution (a controller mode
  on the unit circle, the paper's Proposition 3) the check does not apply;
* filter: ``X - X H^T Om^- H X``;
* smoother: batch conditioning of ``z(0) ~ N(., X)`` on the stacked window
  ``m(0..L) = O z(0) + N eps``, ``O = [H; H A; ...; H A^L]`` (the future noise ``eps``
  is independent of ``z(0)`` and of the past data), i.e. the state augmented by the
  whole window, solved in one Gaussian conditioning instead of a recursion.

Agreement is judged to ``CROSS_RTOL * prior_trace``.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg

from confaudit._validate import FloatArray
from confaudit.maths.access import CrossCheck, Estimate, TapModel
from confaudit.maths.closedloop import relative_residual, spectral_radius
from confaudit.maths.taprecursion import REFERENCE_PIVOT_TOL, ginverse_numpy

#: Relative residual of the ARE solution above which it is not trusted.
ARE_RTOL = 1e-8
#: Agreement required between the two limits, relative to the prior trace.
CROSS_RTOL = 1e-6
#: Largest stacked window (rows of ``m(0..L)``) conditioned on in one step.
MAX_WINDOW_ROWS = 1024

ARE_METHOD = "stabilizing ARE (scipy.linalg.solve_discrete_are)"
BATCH_METHOD = "batch conditioning on the stacked window m(0..L)"


def _ginv(Om: FloatArray) -> FloatArray:
    return ginverse_numpy(Om, np.abs(np.diag(Om)), REFERENCE_PIVOT_TOL)


def stabilizing_are(tm: TapModel) -> tuple[FloatArray | None, str]:
    """The stabilising ARE solution for ``tm``, or ``None`` and why not."""
    A, H, Q, R, S = tm.Az_prime, tm.H, tm.Q_prime, tm.R, tm.S
    if tm.n_m == 0:
        return np.array(tm.Sigma0), ""
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            X = np.asarray(scipy.linalg.solve_discrete_are(A.T, H.T, Q, R, s=S), dtype=float)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return None, f"scipy found no stabilising solution ({exc})"
    X = 0.5 * (X + X.T)
    if not np.all(np.isfinite(X)) or np.min(np.linalg.eigvalsh(X)) < -1e-8 * max(
        1.0, float(np.max(np.abs(X)))
    ):
        return None, "scipy's solution is not PSD"
    M = A @ X @ H.T + S
    Gi = _ginv(H @ X @ H.T + R)
    res = relative_residual(X, A @ X @ A.T + Q - M @ Gi @ M.T)
    if not np.isfinite(res) or res > ARE_RTOL:
        return None, f"scipy's solution has relative residual {res:.1e}"
    rho = spectral_radius(A - M @ Gi @ H)
    if rho >= 1.0 - 1e-9:
        return None, (
            f"no stabilising solution (rho(Az' - K H) = {rho:.9g}): the recursion tends to "
            "a solution with a mode on the unit circle"
        )
    return X, ""


def filtered(tm: TapModel, X: FloatArray) -> FloatArray:
    """``Cov(z(k) | m(0..k))`` from the predictor covariance ``X``."""
    H = tm.H
    if tm.n_m == 0:
        return np.array(X)
    Gi = _ginv(H @ X @ H.T + tm.R)
    out = X - X @ H.T @ Gi @ H @ X
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


def window_smoothed(tm: TapModel, X: FloatArray, lag: int) -> FloatArray | None:
    """``Cov(z(0) | past, m(0..lag))`` with ``Cov(z(0) | past) = X`` (batch conditioning);
    ``None`` when the window exceeds :data:`MAX_WINDOW_ROWS` rows."""
    A, H, L_xi, L_v = tm.Az_prime, tm.H, tm.L_xi, tm.L_v
    q, n, r = tm.n_m, tm.n_z, L_xi.shape[1]
    rows = q * (lag + 1)
    if q == 0:
        return np.array(X)
    if rows > MAX_WINDOW_ROWS:
        return None
    O = np.zeros((rows, n))
    N = np.zeros((rows, r * (lag + 1)))
    Apow = np.eye(n)
    for j in range(lag + 1):
        O[j * q : (j + 1) * q] = H @ Apow
        Apow = A @ Apow
        N[j * q : (j + 1) * q, j * r : (j + 1) * r] = L_v
        # z(j) = A^j z(0) + sum_{i<j} A^(j-1-i) xi(i)
        G = H
        for i in range(j - 1, -1, -1):
            N[j * q : (j + 1) * q, i * r : (i + 1) * r] = G @ L_xi
            G = G @ A
    C = X @ O.T
    Om = O @ X @ O.T + N @ N.T
    out = X - C @ _ginv(Om) @ C.T
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


def cross_check(
    tm: TapModel, estimate: Estimate, lag: int, limit: float, P_limit: FloatArray
) -> CrossCheck:
    """Recompute ``tr Sc`` of the attacker's limit (see module docstring).

    ``P_limit`` is the recursion's limiting predictor covariance: the smoother's window
    is conditioned on it when the ARE does not apply (then only the smoothing step is
    checked, as the method string says).
    """
    blk = tm.controller_block
    tol = CROSS_RTOL * tm.prior_trace
    X, why = stabilizing_are(tm)
    if estimate is Estimate.SMOOTHER:
        base = X if X is not None else np.array(P_limit)
        method = BATCH_METHOD + (
            ", from the ARE's predictor" if X is not None else ", from the recursion's predictor"
        )
        Ps = window_smoothed(tm, base, lag)
        if Ps is None:
            return CrossCheck(
                method, None, None, tol, f"window of {tm.n_m * (lag + 1)} rows: too large"
            )
        value = float(np.trace(Ps[blk, blk]))
        return CrossCheck(method, value, bool(abs(value - limit) <= tol), tol, why)
    if X is None:
        return CrossCheck(ARE_METHOD, None, None, tol, why)
    M = X if estimate is Estimate.PREDICTOR else filtered(tm, X)
    value = float(np.trace(M[blk, blk]))
    return CrossCheck(ARE_METHOD, value, bool(abs(value - limit) <= tol), tol)
