"""A second, independent implementation of the attacker's predictor: filterpy's.

``audit --cross-check`` replays the start of a log through
:class:`filterpy.kalman.KalmanFilter` and holds the fast engine (:mod:`._replay_kernels`) to it.
The paper's one-step predictor eq. (5)-(6) in filterpy's terms: read the prior ``x``, then
``update(y - y_offset)``, then ``predict(u=y - y_offset)`` with ``F = Az``, ``B = S R^-1``,
``H = Cz``, ``Q = blkdiag(Sw, Snu)``, ``R = Sv`` and ``P(0) = Sigma0``; ``Lz = Az K`` is then
the paper's gain. A missing sample is a prediction-only step of the correlated form,
``F = Az'``, ``Q = Q'`` and no input (see :mod:`.replay`). filterpy's
``update_correlated`` is *not* used: its convention for ``S`` differs from the paper's.

Deviation is judged per sample against the largest size the reference estimate has had so
far, ``|a(k) - b(k)|_inf / max_{j <= k} |b(j)|_inf``: rounding in a recursion scales with
what has flowed through it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit._validate import BoolArray, FloatArray
from confaudit.errors import TheoryError
from confaudit.maths.closedloop import ClosedLoop

#: Largest relative deviation from filterpy that still counts as agreement.
CROSS_CHECK_RTOL = 1e-8
#: Samples replayed through filterpy by default (it takes ~50 us a sample).
DEFAULT_CROSS_CHECK_SAMPLES = 10_000
IMPLEMENTATION = "filterpy.kalman.KalmanFilter"


@dataclass(frozen=True)
class CrossCheck:
    """The fast engine's kalman estimate beside filterpy's over the first ``samples``."""

    samples: int
    max_abs_deviation: float
    max_relative_deviation: float
    tolerance: float = CROSS_CHECK_RTOL
    implementation: str = IMPLEMENTATION

    @property
    def passed(self) -> bool:
        return bool(self.max_relative_deviation <= self.tolerance)

    def to_json(self) -> dict[str, Any]:
        return {
            "implementation": self.implementation,
            "samples": self.samples,
            "max_abs_deviation": self.max_abs_deviation,
            "max_relative_deviation": self.max_relative_deviation,
            "tolerance": self.tolerance,
            "passed": self.passed,
        }


def filterpy_priors(
    cl: ClosedLoop, y: FloatArray, y_offset: FloatArray, missing: BoolArray
) -> FloatArray:
    """``z^(k)`` from ``y(0..k-1)`` for every row of ``y``, computed by filterpy."""
    from filterpy.kalman import KalmanFilter

    if cl.Sigma0 is None:
        raise TheoryError("cross-check: the closed loop has no stationary covariance Sigma0")
    kf = KalmanFilter(dim_x=cl.n_z, dim_z=cl.n_y, dim_u=cl.n_y)
    kf.F, kf.B, kf.H = np.array(cl.Az), np.array(cl.SRinv), np.array(cl.Cz)
    kf.Q, kf.R, kf.P = np.array(cl.Q), np.array(cl.R), np.array(cl.Sigma0)
    kf.x = np.zeros((cl.n_z, 1))
    Az_p, Q_p = np.array(cl.Az_prime), np.array(cl.Q_prime)
    out = np.empty((y.shape[0], cl.n_z))
    for k in range(y.shape[0]):
        out[k] = kf.x[:, 0]
        if missing[k]:
            kf.predict(F=Az_p, Q=Q_p)
            continue
        dev = (y[k] - y_offset).reshape(-1, 1)
        kf.update(dev)
        kf.predict(u=dev)
    return out


def cross_check(
    cl: ClosedLoop,
    y: FloatArray,
    y_offset: FloatArray,
    missing: BoolArray,
    z_hat: FloatArray,
    *,
    tolerance: float = CROSS_CHECK_RTOL,
) -> CrossCheck:
    """Hold ``z_hat`` (the fast engine's priors for the rows of ``y``) to filterpy's.

    Raises
    ------
    TheoryError
        The two disagree beyond ``tolerance`` (relative, per sample, as above): one of the
        two implementations is wrong, and no verdict from them should be trusted.
    """
    ref = filterpy_priors(cl, y, y_offset, missing)
    with np.errstate(invalid="ignore"):
        diff = np.max(np.abs(np.asarray(z_hat) - ref), axis=1, initial=0.0)
        size = np.maximum.accumulate(np.max(np.abs(ref), axis=1, initial=0.0))
        rel = np.where(size > 0, diff / np.where(size > 0, size, 1.0), diff)
    result = CrossCheck(
        samples=int(y.shape[0]),
        max_abs_deviation=float(np.max(diff, initial=0.0)),
        max_relative_deviation=float(np.max(rel, initial=0.0)),
        tolerance=tolerance,
    )
    if not np.isfinite(result.max_relative_deviation) or not result.passed:
        k = int(np.nanargmax(rel)) if rel.size else 0
        raise TheoryError(
            f"cross-check failed: the kalman estimate differs from {IMPLEMENTATION}'s by "
            f"{result.max_relative_deviation:.3g} relative at k = {k} (tolerance "
            f"{tolerance:g}): one of the two implementations is wrong"
        )
    return result
