"""Error covariances of the tapped attacker: predictor, filter, fixed-lag smoother.

For the measurement model of :mod:`confaudit.maths.access` (``z+ = Az' z + xi``,
``m = H z + G v``, ``xi`` correlated with ``G v``), from ``P(0) = Sigma0`` (Assumption 3)::

    Om(k)  = H P(k) H^T + Rm                      innovation covariance (may be singular)
    Kf(k)  = P H^T Om^-                           filter gain
    Pf(k)  = (I - Kf H) P (I - Kf H)^T + Kf Rm Kf^T          Cov(z(k) | m(0..k))
    K(k)   = (Az' P H^T + Sm) Om^-                predictor gain (correlated form)
    P(k+1) = F P F^T + (L_xi - K L_v)(L_xi - K L_v)^T,   F = Az' - K H
                                                         Cov(z(k+1) | m(0..k))

and, with the innovations ``e(j) = m(j) - H z^(j)`` white and ``Cov(z(k), e(k+j)) =
P(k) Phi(k+j, k)^T H^T`` (``Phi`` the product of the ``F``), the fixed-lag smoother::

    Ps(k) = P(k) - P(k) [sum_{j=0..L} Phi_j^T H^T Om(k+j)^- H Phi_j] P(k)
                                                         Cov(z(k) | m(0..k+L))

``Om^-`` is a symmetric generalised inverse (pivoted Cholesky, :func:`ginverse`): a
row of ``m`` whose conditional variance falls below ``pivot_tol`` times its prior
innovation variance is treated as already known. Because ``Cov(m, .)`` lies in the range
of ``Om``, any generalised inverse gives the same update in exact arithmetic; ``Rm`` is
never inverted. Both covariances are in Joseph form, the covariance of the error of an
estimator with that gain: PSD by construction, and an upper bound on the optimum
whenever a pivot is dropped (the information ignored is below ``pivot_tol``).

Convergence as in :mod:`confaudit.maths.riccati`: relative change ``<= rtol`` for
``patience`` steps; then ``P`` is constant and so are the filter and the smoother.
Since the process is stationary and conditioning on more data never increases a
covariance, every trace is non-increasing in ``k`` (in exact arithmetic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.maths import _tap_kernels as kern
from confaudit.maths.access import Estimate, TapModel, psd_sqrt
from confaudit.maths.riccati import DEFAULT_PATIENCE

Backend = Literal["numba", "numpy"]

#: A row of ``m`` whose residual variance is below this fraction of its prior (or
#: current) innovation variance is skipped as already known. The residual of such a row
#: carries rounding of relative size ``eps / sqrt(PIVOT_TOL)`` (1e-10) in its direction, the
#: most a kept row can misplace; a skipped, exactly known direction that an unstable
#: error dynamics amplifies is re-measured once it exceeds the tolerance.
PIVOT_TOL = 1e-12
#: Convergence of the recursion: relative change per step (the skipped rows' re-measurement
#: moves ``P`` by up to ``~PIVOT_TOL`` of the rows' scale, well below this).
TAP_RTOL = 1e-11
#: ... and ``tr Sc`` by at most this fraction of itself (or of ``TRACE_FLOOR * prior``):
#: a slowly (polynomially) falling error never counts as converged.
TRACE_RTOL = 1e-9
TRACE_FLOOR = 1e-12


@dataclass(frozen=True, eq=False)
class TapSequence:
    """The three attackers' ``tr Sc(k)`` from one recursion.

    Attributes
    ----------
    predictor, filter
        ``k = 0..steps``.
    smoother
        ``k = 0..smooth_steps`` (``None`` if not computed); entry ``k`` uses ``m(0..k+lag)``.
    *_diag
        ``diag Sc(k)`` for the same ``k`` when requested.
    final_predictor, final_filter, final_smoother
        The covariances at convergence (or at the horizon when not converged); the
        smoother's is the steady fixed-lag formula at that ``P``.
    converged_at
        First ``k`` with ``P(k)`` constant, or ``None``.
    """

    predictor: FloatArray
    filter: FloatArray
    smoother: FloatArray | None
    predictor_diag: FloatArray | None
    filter_diag: FloatArray | None
    smoother_diag: FloatArray | None
    final_predictor: FloatArray
    final_filter: FloatArray
    final_smoother: FloatArray | None
    converged_at: int | None
    lag: int
    controller_block: slice

    def trace(self, estimate: Estimate) -> FloatArray:
        if estimate is Estimate.PREDICTOR:
            return self.predictor
        if estimate is Estimate.FILTER:
            return self.filter
        if self.smoother is None:
            raise ValueError("the smoother was not computed")
        return self.smoother

    def diag(self, estimate: Estimate) -> FloatArray | None:
        if estimate is Estimate.PREDICTOR:
            return self.predictor_diag
        if estimate is Estimate.FILTER:
            return self.filter_diag
        return self.smoother_diag

    def final(self, estimate: Estimate) -> FloatArray:
        if estimate is Estimate.PREDICTOR:
            return self.final_predictor
        if estimate is Estimate.FILTER:
            return self.final_filter
        if self.final_smoother is None:
            raise ValueError("the smoother was not computed")
        return self.final_smoother

    def limit(self, estimate: Estimate) -> float:
        """``tr Sc`` of :meth:`final` (the limit when converged)."""
        blk = self.controller_block
        M = self.final(estimate)
        return float(np.trace(M[blk, blk]))


def tap_recursion(
    tm: TapModel,
    steps: int,
    *,
    lag: int = 0,
    smooth_steps: int | None = None,
    store_diag: bool = False,
    rtol: float = TAP_RTOL,
    patience: int = DEFAULT_PATIENCE,
    pivot_tol: float = PIVOT_TOL,
    backend: Backend = "numba",
) -> TapSequence:
    """Run the recursions of the module docstring for ``steps`` steps from ``Sigma0``.

    ``smooth_steps=None`` skips the smoother; else its ``Sc(k)`` is computed for
    ``k = 0..smooth_steps`` (``<= steps``) with lag ``lag`` (the recursion then runs to
    ``smooth_steps + lag`` if it has not converged), and its steady value always.
    """
    if steps < 0:
        raise ValueError("steps must be >= 0")
    ss = -1 if smooth_steps is None else int(smooth_steps)
    if ss > steps:
        raise ValueError("smooth_steps must be <= steps")
    n, n_c = tm.n_z, tm.n_c
    blk = tm.controller_block
    d = (lambda rows: np.empty((rows, n_c))) if store_diag else (lambda rows: np.empty((0, n_c)))
    out = kern.TapOutputs(
        pred=np.empty(steps + 1),
        filt=np.empty(steps + 1),
        smooth=np.empty(max(ss + 1, 0)),
        pred_diag=d(steps + 1),
        filt_diag=d(steps + 1),
        smooth_diag=d(max(ss + 1, 0)),
        final_pred=np.empty((n, n)),
        final_filt=np.empty((n, n)),
        final_smooth=np.empty((n, n)),
    )
    system = kern.TapSystem(
        A=np.ascontiguousarray(tm.Az_prime, dtype=np.float64),
        L_xi=np.ascontiguousarray(tm.L_xi, dtype=np.float64),
        H=np.ascontiguousarray(tm.H, dtype=np.float64),
        L_v=np.ascontiguousarray(tm.L_v, dtype=np.float64),
        scale=np.ascontiguousarray(tm.scale, dtype=np.float64),
    )
    rule = kern.TapRule(
        int(blk.start),
        int(blk.stop),
        int(steps),
        int(lag),
        ss,
        float(rtol),
        int(patience),
        float(pivot_tol),
        TRACE_RTOL,
        TRACE_FLOOR * tm.prior_trace,
    )
    U0 = np.ascontiguousarray(psd_sqrt(np.array(tm.Sigma0)), dtype=np.float64)
    engine = kern.tap_recursion if backend == "numba" else tap_recursion_numpy
    conv = engine(system, rule, U0, out)
    smooth = ss >= 0
    return TapSequence(
        predictor=frozen(out.pred),
        filter=frozen(out.filt),
        smoother=frozen(out.smooth) if smooth else None,
        predictor_diag=frozen(out.pred_diag) if store_diag else None,
        filter_diag=frozen(out.filt_diag) if store_diag else None,
        smoother_diag=frozen(out.smooth_diag) if store_diag and smooth else None,
        final_predictor=frozen(out.final_pred),
        final_filter=frozen(out.final_filt),
        final_smoother=frozen(out.final_smooth) if smooth else None,
        converged_at=None if conv < 0 else int(conv),
        lag=int(lag),
        controller_block=blk,
    )


# --- plain numpy reference ------------------------------------------------------------------

#: The reference works on covariances, whose rounding is ``~eps`` of their scale: its
#: pivots count as zero much earlier than the square-root kernel's.
REFERENCE_PIVOT_TOL = 1e-12


def ginverse_numpy(Om: FloatArray, ref: FloatArray, tol: float) -> FloatArray:
    """Reference generalised inverse: eigen-decomposition of ``D Om D``, ``D =
    diag(ref)^-1/2``, eigenvalues ``<= tol`` dropped (rows of zero ``ref`` dropped)."""
    q = Om.shape[0]
    if q == 0:
        return np.zeros((0, 0))
    keep = ref > 0.0
    D = np.zeros(q)
    D[keep] = 1.0 / np.sqrt(ref[keep])
    Ms = D[:, None] * (0.5 * (Om + Om.T)) * D[None, :]
    w, V = np.linalg.eigh(Ms)
    big = w > tol
    inv = (V[:, big] / w[big]) @ V[:, big].T
    return np.asarray(D[:, None] * inv * D[None, :], dtype=np.float64)


def _psd(M: FloatArray) -> FloatArray:
    """Symmetric part of ``M`` with negative eigenvalues clipped to zero."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return np.asarray((V * np.clip(w, 0.0, None)) @ V.T, dtype=np.float64)


def _parts(sy: kern.TapSystem, P: FloatArray, tol: float) -> tuple[FloatArray, FloatArray]:
    """Covariance form: ``Pf(k)`` and ``P(k+1)`` from ``P(k)``."""
    A, L_xi, H, L_v, scale = sy
    R = L_v @ L_v.T
    S = L_xi @ L_v.T
    Om = H @ P @ H.T + R
    Gi = ginverse_numpy(Om, np.maximum(np.diag(Om), scale), tol)
    Kf = P @ H.T @ Gi
    Pf = _psd(P - Kf @ H @ P)
    M = A @ P @ H.T + S
    Pn = _psd(A @ P @ A.T + L_xi @ L_xi.T - M @ Gi @ M.T)
    return Pf, Pn


def _augmented(sy: kern.TapSystem, lag: int) -> kern.TapSystem:
    """The system of ``zeta(k) = [z(k); z(k-1); ...; z(k-lag)]`` (state augmentation)."""
    A, L_xi, H, L_v, scale = sy
    n = A.shape[0]
    N = n * (lag + 1)
    A_aug = np.zeros((N, N))
    A_aug[:n, :n] = A
    for j in range(lag):
        A_aug[(j + 1) * n : (j + 2) * n, j * n : (j + 1) * n] = np.eye(n)
    L_aug = np.zeros((N, L_xi.shape[1]))
    L_aug[:n] = L_xi
    H_aug = np.hstack([H, np.zeros((H.shape[0], N - n))])
    return kern.TapSystem(A_aug, L_aug, H_aug, L_v, scale)


def _smoother_numpy(
    sy: kern.TapSystem, rule: kern.TapRule, P0: FloatArray, out: kern.TapOutputs, cap: int
) -> None:
    """The smoother by state augmentation: the last block of the augmented filter's
    covariance at ``t`` is ``Cov(z(t - lag) | m(0..t))``."""
    c0, c1, _, lag, smooth_steps, rtol, patience, *_ = rule
    n = P0.shape[0]
    aug = _augmented(sy, lag)
    A = sy.A
    N = n * (lag + 1)
    # the stationary joint covariance of z(0), z(-1), ..., z(-lag): Cov(z(i), z(j)) = A^(i-j) S0
    P = np.zeros((N, N))
    powers = [np.eye(n)]
    for _ in range(lag):
        powers.append(A @ powers[-1])
    for i in range(lag + 1):
        for j in range(lag + 1):
            blk = powers[j - i] @ P0 if j >= i else (powers[i - j] @ P0).T
            P[i * n : (i + 1) * n, j * n : (j + 1) * n] = blk
    P = _psd(P)
    tail = slice(lag * n, (lag + 1) * n)
    cblk = slice(lag * n + c0, lag * n + c1)
    streak, t, Pf = 0, 0, P
    done_at = -1
    while True:
        Pf, Pn = _parts(aug, P, REFERENCE_PIVOT_TOL)
        k = t - lag
        if 0 <= k <= smooth_steps:
            out.smooth[k] = np.trace(Pf[cblk, cblk])
            if out.smooth_diag.shape[0]:
                out.smooth_diag[k] = np.diag(Pf)[cblk]
        change = float(np.max(np.abs(Pn - P)))
        streak = streak + 1 if change <= rtol * float(np.max(np.abs(Pn))) else 0
        if streak >= patience and t >= lag and done_at < 0:
            done_at = k
        if (done_at >= 0 and k >= min(smooth_steps, done_at)) or t >= cap:
            break
        P = Pn
        t += 1
    last = t - lag
    for kk in range(max(last + 1, 0), smooth_steps + 1):
        out.smooth[kk] = out.smooth[last]
        if out.smooth_diag.shape[0]:
            out.smooth_diag[kk] = out.smooth_diag[last]
    out.final_smooth[:] = Pf[tail, tail]


def tap_recursion_numpy(
    sy: kern.TapSystem, rule: kern.TapRule, U0: FloatArray, out: kern.TapOutputs
) -> int:
    """Reference twin of :func:`confaudit.maths._tap_kernels.tap_recursion` (same contract),
    in covariance form (clipped to PSD each step) with its own pivot tolerance
    (:data:`REFERENCE_PIVOT_TOL`, replacing ``rule.pivot_tol``); the smoother by state
    augmentation (dimension ``n (lag + 1)``: slow for long lags)."""
    c0, c1, steps, lag, smooth_steps, rtol, patience, _, trace_rtol, floor = rule
    tol = REFERENCE_PIVOT_TOL
    blk = slice(c0, c1)
    P = U0 @ U0.T
    streak, conv, k = 0, -1, 0
    k_end = max(steps, smooth_steps + lag) if smooth_steps >= 0 else steps
    Pprev = P
    while True:
        Pf, Pn = _parts(sy, P, tol)
        if k > 0:
            change = float(np.max(np.abs(P - Pprev)))
            tr, tr_prev = float(np.trace(P[blk, blk])), float(np.trace(Pprev[blk, blk]))
            quiet = change <= rtol * float(np.max(np.abs(P))) and abs(tr - tr_prev) <= (
                trace_rtol * max(abs(tr), floor)
            )
            streak = streak + 1 if quiet else 0
            if streak >= patience:
                conv = k
        if k <= steps:
            out.pred[k] = np.trace(P[blk, blk])
            out.filt[k] = np.trace(Pf[blk, blk])
            if out.pred_diag.shape[0]:
                out.pred_diag[k] = np.diag(P)[blk]
                out.filt_diag[k] = np.diag(Pf)[blk]
        if conv >= 0 or k >= k_end:
            break
        Pprev, P = P, Pn
        k += 1
    last = k
    for kk in range(last + 1, steps + 1):
        out.pred[kk] = out.pred[last]
        out.filt[kk] = out.filt[last]
        if out.pred_diag.shape[0]:
            out.pred_diag[kk] = out.pred_diag[last]
            out.filt_diag[kk] = out.filt_diag[last]
    out.final_pred[:] = P
    out.final_filt[:] = Pf
    if smooth_steps < 0:
        return conv
    _smoother_numpy(sy, rule, U0 @ U0.T, out, cap=k_end + 2 * lag + patience + 1)
    return conv
