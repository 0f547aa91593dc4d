"""A second method for a tapped attacker's limiting error.

The recursion of :mod:`confaudit.maths.taprecursion` decides the verdict; this module
recomputes its limit independently:

* predictor: the stabilising solution ``X`` of the filter ARE with cross-covariance,
  ``X = Az' X Az'^T + Q' - (Az' X H^T + Sm)(H X H^T + Rm)^- (...)^T``, by
  :func:`scipy.linalg.solve_discrete_are` (which accepts a singular ``Rm``), trusted
  only if its residual is below :data:`ARE_RTOL` and ``Az' - K H`` is stable, or (with
  noise-free rows, ``Rm`` singular) stable on the range of ``X`` and keeping it: the
  error is exactly zero along the directions the noise-free rows make known, so the
  modes of ``Az' - K H`` there are never excited. Where the limit of the recursion from
  ``Sigma0`` is not such a solution (a controller mode on the unit circle, the paper's
  Proposition 3) the check does not apply;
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
from confaudit.maths.access import CrossCheck, Estimate, TapModel, psd_sqrt
from confaudit.maths.closedloop import relative_residual, spectral_radius

#: Relative residual of the ARE solution above which it is not trusted.
ARE_RTOL = 1e-8
#: Agreement required between the two limits, relative to the prior trace.
CROSS_RTOL = 1e-6
#: Largest stacked window (rows of ``m(0..L)``) conditioned on in one step.
MAX_WINDOW_ROWS = 1024
#: Singular values of a normalised measurement factor below this count as zero (a
#: variance of 1e-12 of the row's, as the recursion's pivot tolerance).
SV_RTOL = 1e-6
#: Eigenvalues of a normalised innovation covariance below this count as zero.
EIG_RTOL = 1e-12
#: Error dynamics ``Az' - K H`` count as stable below this spectral radius.
STABLE = 1.0 - 1e-9
#: Eigenvalues of the ARE solution below this fraction of its largest are directions
#: known exactly (rounding; the recursion's known directions are far below it).
RANGE_RTOL = 1e-10
#: ``Az' - K H`` keeps the range of ``X`` when what it maps outside is below this
#: fraction of its norm.
INVARIANT_RTOL = 1e-8

ARE_METHOD = "stabilizing ARE (scipy.linalg.solve_discrete_are)"
BATCH_METHOD = "batch conditioning on the stacked window m(0..L)"


def _ginv(Om: FloatArray) -> FloatArray:
    """A generalised inverse of the PSD ``Om``: eigen-decomposition of its correlation
    matrix, eigenvalues below :data:`EIG_RTOL` dropped."""
    q = Om.shape[0]
    d = np.sqrt(np.clip(np.diag(Om), 0.0, None))
    D = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    w, V = np.linalg.eigh(D[:, None] * (0.5 * (Om + Om.T)) * D[None, :])
    keep = w > EIG_RTOL * max(1.0, float(np.max(w))) if q else np.zeros(0, dtype=bool)
    inv = (V[:, keep] / w[keep]) @ V[:, keep].T
    return np.asarray(D[:, None] * inv * D[None, :], dtype=np.float64)


def project_out(F: FloatArray, rows: FloatArray) -> FloatArray:
    """``F (I - V V^T)``, ``V`` the row space of ``rows`` (normalised rows, singular values
    below :data:`SV_RTOL` dropped): conditioning ``[a; m] = [F; rows] e`` on ``m`` leaves
    ``a`` the factor ``F (I - V V^T)``."""
    norms = np.linalg.norm(rows, axis=1)
    keep = norms > 0
    if rows.shape[0] == 0 or not np.any(keep):
        return F
    _, sv, Vt = np.linalg.svd(rows[keep] / norms[keep, None], full_matrices=False)
    V = Vt[sv > SV_RTOL * sv[0]].T
    return np.asarray(F - (F @ V) @ V.T, dtype=np.float64)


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
    F = A - M @ Gi @ H
    rho = spectral_radius(F)
    if rho < STABLE:
        return X, ""
    # Noise-free rows: the error is exactly zero along some directions, where F may have
    # any modes (the error there stays zero); the limit is X if F keeps the range of X
    # and is stable on it (the error's own dynamics).
    w, V = np.linalg.eigh(X)
    top = max(float(np.max(w)), np.finfo(float).tiny) if w.size else 1.0
    Vr = V[:, w > RANGE_RTOL * top]
    scale = max(float(np.linalg.norm(F, 2)), 1.0)
    leak = float(np.linalg.norm(F @ Vr - Vr @ (Vr.T @ F @ Vr), 2)) if Vr.shape[1] else 0.0
    rho_r = spectral_radius(Vr.T @ F @ Vr) if Vr.shape[1] else 0.0
    if leak <= INVARIANT_RTOL * scale and rho_r < STABLE:
        return X, (
            f"rho(Az' - K H) = {rho:.9g} only along directions known exactly (X is zero "
            f"there); on the range of X it is {rho_r:.9g}"
        )
    if abs(rho - 1.0) <= 1e-6 or abs(rho_r - 1.0) <= 1e-6:
        return None, (
            f"no stabilising solution (rho(Az' - K H) = {rho:.9g}): the recursion tends to "
            "a solution with a mode on the unit circle"
        )
    return None, (
        f"scipy's solution is not stabilising (rho(Az' - K H) = {rho:.9g}, "
        f"{rho_r:.9g} on the range of X)"
    )


def filtered(tm: TapModel, X: FloatArray) -> FloatArray:
    """``Cov(z(k) | m(0..k))`` from the predictor covariance ``X`` (factor form)."""
    Xh = psd_sqrt(X)
    r = tm.L_v.shape[1]
    F = project_out(np.hstack([Xh, np.zeros((tm.n_z, r))]), np.hstack([tm.H @ Xh, tm.L_v]))
    return np.asarray(F @ F.T, dtype=np.float64)


def window_smoothed(tm: TapModel, X: FloatArray, lag: int) -> FloatArray | None:
    """``Cov(z(0) | past, m(0..lag))`` with ``Cov(z(0) | past) = X`` (one conditioning,
    factor form); ``None`` when the window exceeds :data:`MAX_WINDOW_ROWS` rows."""
    A, H, L_xi, L_v = tm.Az_prime, tm.H, tm.L_xi, tm.L_v
    q, n, r = tm.n_m, tm.n_z, L_xi.shape[1]
    rows = q * (lag + 1)
    if q == 0:
        return np.array(X)
    if rows > MAX_WINDOW_ROWS:
        return None
    Xh = psd_sqrt(X)
    # columns: [z(0) factor (n); eps(0..lag) (r each)]
    M = np.zeros((rows, n + r * (lag + 1)))
    Apow = np.eye(n)
    for j in range(lag + 1):
        M[j * q : (j + 1) * q, :n] = H @ Apow @ Xh
        Apow = A @ Apow
        M[j * q : (j + 1) * q, n + j * r : n + (j + 1) * r] = L_v
        # z(j) = A^j z(0) + sum_{i<j} A^(j-1-i) xi(i)
        G = H
        for i in range(j - 1, -1, -1):
            M[j * q : (j + 1) * q, n + i * r : n + (i + 1) * r] = G @ L_xi
            G = G @ A
    target = np.zeros((n, M.shape[1]))
    target[:, :n] = Xh
    F = project_out(target, M)
    return np.asarray(F @ F.T, dtype=np.float64)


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
    return CrossCheck(ARE_METHOD, value, bool(abs(value - limit) <= tol), tol, why)
