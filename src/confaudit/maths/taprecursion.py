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

``Om^-`` is a symmetric generalised inverse: a row of ``m`` whose conditional variance
falls below ``pivot_tol`` times its prior innovation variance is not conditioned on (its
residual is, to that tolerance, rounding). It is eliminated instead by the fixed gain
``g_a = Sigma0 H_a^T / (H_a Sigma0 H_a^T)`` (``H_a g_a = 1``): the estimate sets that
combination from the measurement, and the error becomes ``(I - g_a H_a) e``, the
reduced-order treatment of a Kalman filter with perfect measurements (the known
combination made exact, not left to the error dynamics). Since no direction of the
factor is removed for it, every covariance carried is the error covariance of an
estimator: PSD, never below the optimum (one Gaussian conditioning on all the data), and
equal to it to rounding when the skipped residual is rounding. ``Rm`` is never inverted.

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
from confaudit.maths import _interruptible
from confaudit.maths import _tap_kernels as kern
from confaudit.maths._tap_numpy import tap_recursion_numpy
from confaudit.maths.access import Estimate, TapModel, psd_sqrt
from confaudit.maths.riccati import DEFAULT_PATIENCE

Backend = Literal["numba", "numpy"]

#: A row of ``m`` whose residual variance is below this fraction of its prior (or
#: current) innovation variance is known to within rounding: it is eliminated by its fixed
#: gain instead of conditioned on. A row kept carries rounding of relative size
#: ``eps / sqrt(PIVOT_TOL)`` (1e-10) in its direction, the most it can misplace.
PIVOT_TOL = 1e-12
#: Convergence of the recursion: relative change per step.
TAP_RTOL = 1e-11
#: ... and ``tr Sc`` by at most this fraction of itself (or of ``TRACE_FLOOR * prior``):
#: a slowly (polynomially) falling error never counts as converged.
TRACE_RTOL = 1e-9
TRACE_FLOOR = 1e-12
#: A row whose prior state variance ``H_a Sigma0 H_a^T`` is at most this fraction of its
#: scale has no fixed gain (its variance is noise: skipping it ignores at most that).
NO_PRIOR = 1e-12


@dataclass(frozen=True, eq=False)
class TapSequence:
    """The three attackers' ``tr Sc(k)`` from one recursion.

    Attributes
    ----------
    predictor, filter
        ``k = 0..last``: ``last`` is ``converged_at`` (every later value equals the last
        one) or, when not converged, the horizon.
    smoother
        ``k = 0..min(last, smooth_steps)`` (``None`` if not computed); entry ``k`` uses
        ``m(0..k+lag)``.
    *_diag
        ``diag Sc(k)`` for the same ``k`` when requested.
    final_predictor, final_filter, final_smoother
        The covariances at convergence (or at the horizon when not converged); the
        smoother's is its controller block only, the steady fixed-lag value from there.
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
        M = self.final(estimate)
        if estimate is Estimate.SMOOTHER:
            return float(np.trace(M))
        blk = self.controller_block
        return float(np.trace(M[blk, blk]))


def tap_system(tm: TapModel) -> kern.TapSystem:
    """The kernels' system of ``tm``, with each row's fixed gain
    ``Sigma0 H_a^T / (H_a Sigma0 H_a^T)`` (zero when ``H_a Sigma0 H_a^T`` is at most
    :data:`NO_PRIOR` of the row's scale: no state variance to fix the row by)."""
    H = np.ascontiguousarray(tm.H, dtype=np.float64)
    S0 = np.array(tm.Sigma0, dtype=np.float64)
    SH = S0 @ H.T
    var = np.einsum("ai,ia->a", H, SH)
    ok = var > NO_PRIOR * np.asarray(tm.scale)
    gain0 = np.zeros_like(SH)
    gain0[:, ok] = SH[:, ok] / var[ok]
    return kern.TapSystem(
        A=np.ascontiguousarray(tm.Az_prime, dtype=np.float64),
        L_xi=np.ascontiguousarray(tm.L_xi, dtype=np.float64),
        H=H,
        L_v=np.ascontiguousarray(tm.L_v, dtype=np.float64),
        scale=np.ascontiguousarray(tm.scale, dtype=np.float64),
        gain0=np.ascontiguousarray(gain0),
    )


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
    stop_smoothing_at: float | None = None,
    backend: Backend = "numba",
) -> TapSequence:
    """Run the recursions of the module docstring for ``steps`` steps from ``Sigma0``.

    ``smooth_steps=None`` skips the smoother; else its ``Sc(k)`` is computed for
    ``k = 0..smooth_steps`` (``<= steps``) with lag ``lag`` (the recursion then runs to
    ``smooth_steps + lag`` if it has not converged), and its steady value always.
    ``stop_smoothing_at``: stop after the first ``k`` at which the filter's ``tr Sc`` falls
    to this value (the smoother's is no larger there): enough for the smoother's leak time.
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
        final_smooth=np.empty((n_c, n_c)),
    )
    system = tap_system(tm)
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
        -1.0 if stop_smoothing_at is None else float(stop_smoothing_at),
    )
    U0 = np.ascontiguousarray(psd_sqrt(np.array(tm.Sigma0)), dtype=np.float64)
    engine = kern.tap_recursion if backend == "numba" else tap_recursion_numpy
    # the kernel runs the whole horizon: in a worker thread, so that a stop signal is
    # handled within a fraction of a second (confaudit.maths._interruptible)
    conv, last, smoothed = _interruptible.call(engine, system, rule, U0, out)
    smooth = ss >= 0
    end, s_end = last + 1, smoothed + 1
    return TapSequence(
        predictor=frozen(out.pred[:end]),
        filter=frozen(out.filt[:end]),
        smoother=frozen(out.smooth[:s_end]) if smooth else None,
        predictor_diag=frozen(out.pred_diag[:end]) if store_diag else None,
        filter_diag=frozen(out.filt_diag[:end]) if store_diag else None,
        smoother_diag=frozen(out.smooth_diag[:s_end]) if store_diag and smooth else None,
        final_predictor=frozen(out.final_pred),
        final_filter=frozen(out.final_filt),
        final_smoother=frozen(out.final_smooth) if smooth else None,
        converged_at=None if conv < 0 else int(conv),
        lag=int(lag),
        controller_block=blk,
    )
