"""The tapped attacker's optimal estimator replayed over a log (issue 12).

The attacker of :mod:`confaudit.maths.access` sees ``m = [S (y - y_offset); T u]``; its
optimal estimator of the chosen kind — predictor (``x̂c(k)`` from ``m(0..k-1)``), filter
(``m(0..k)``) or fixed-lag smoother (``m(0..k+L)``) — is replayed by the square-root
recursion of :mod:`.tapkernels` (numba) or :mod:`.tapreference` (numpy), with the
correlated noise of the closed loop and no inverse of the (possibly singular) noise
covariance. The result is a :class:`KalmanTrace`: under an attacker other than the
paper's, it is the ``kalman`` entry of the audit.

Missing samples (any tapped value not finite) are prediction steps. The smoother has no
estimate at lag ``L`` for the log's last ``L`` samples (NaN there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray, frozen
from confaudit.errors import LogError
from confaudit.maths import _tap_kernels as tk
from confaudit.maths.access import Access, Estimate, psd_sqrt, tap_model
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators import tapkernels
from confaudit.maths.estimators.kernels import BoolArray
from confaudit.maths.estimators.replay import (
    Backend,
    EstimatorOptions,
    KalmanTrace,
    measurements,
    missing_samples,
)
from confaudit.maths.estimators.tapreference import tap_replay_numpy
from confaudit.model.records import Model

#: Row acceptance of the replay: finer than the covariance recursion's, so that the
#: estimate keeps correcting the exactly known directions (an unstable controller's error
#: there otherwise grows from rounding to ``~sqrt(PIVOT_TOL)`` before it is corrected);
#: the covariance it carries is then good to ``eps / sqrt(PIVOT_TOL) = 1e-8``.
PIVOT_TOL = 1e-16
#: Rows whose pivot is below this fraction of their scale are left out of the NIS.
NIS_FLOOR = 1e-8

_KIND = {
    Estimate.PREDICTOR: tapkernels.PREDICTOR,
    Estimate.FILTER: tapkernels.FILTER,
    Estimate.SMOOTHER: tapkernels.SMOOTHER,
}


@dataclass(frozen=True, eq=False)
class TappedTrace(KalmanTrace):
    """The optimal estimator of ``access``'s kind over the tapped channels.

    Beside :class:`KalmanTrace`'s fields (``xc_hat`` and ``sigma_c_diag`` are those of the
    chosen kind; ``x_hat``, ``innovation``, ``innovation_cov`` and ``nis`` the
    predictor's, whose innovations are white under the model): ``access``, and
    ``nis_dof``, the rows of ``m`` each NIS sums over (rows known to within
    :data:`NIS_FLOOR` of their variance are not: their normalised innovation measures
    rounding, not the model).
    """

    access: Access | None = None
    nis_dof: FloatArray | None = None


def tapped_measurements(
    model: Model, access: Access, y: npt.ArrayLike, u: npt.ArrayLike | None
) -> FloatArray:
    """``m(k) = [S (y(k) - y_offset); T u(k)]`` (``N x q``).

    Raises
    ------
    LogError
        Actuator rows are tapped and ``u`` is missing or has the wrong width.
    """
    c = model.controller
    ys = measurements(y, c.n_y)
    y0 = np.zeros(c.n_y) if c.y_offset is None else np.array(c.y_offset)
    parts = [ys[:, list(access.sensors)] - y0[list(access.sensors)]]
    if access.actuators:
        if u is None:
            raise LogError(
                "the attacker taps actuator rows but the log has no actuator signal "
                "(/plant/u, or name it)",
                parameter="actuator",
            )
        n_u = c.n_u or 0
        us = measurements(u, n_u)
        if us.shape[0] != ys.shape[0]:
            raise LogError(
                f"the actuator signal has {us.shape[0]} samples, the measurements {ys.shape[0]}"
            )
        parts.append(us[:, list(access.actuators)])
    return np.ascontiguousarray(np.hstack(parts), dtype=np.float64)


def run_tapped(
    model: Model,
    access: Access,
    y: npt.ArrayLike,
    u: npt.ArrayLike | None = None,
    backend: Backend = "numba",
    *,
    options: EstimatorOptions | None = None,
    closed: ClosedLoop | None = None,
) -> TappedTrace:
    """Replay ``y`` (and ``u``) through the optimal estimator of ``access``."""
    opt = options or EstimatorOptions()
    cl = closed if closed is not None else closed_loop(model)
    tm = tap_model(model, cl, access)
    m = tapped_measurements(model, access, y, u)
    miss: BoolArray = missing_samples(m) if m.shape[1] else np.zeros(m.shape[0], dtype=np.bool_)
    N, q, nc, nx = m.shape[0], tm.n_m, tm.n_c, tm.n_x
    out = tapkernels.TapReplayOutputs(
        xc_hat=np.full((N, nc), np.nan),
        x_hat=np.empty((N, nx)),
        innovation=np.empty((N, q)),
        innovation_cov=np.empty((N, q, q)),
        nis=np.empty(N),
        dof=np.empty(N),
        diag=np.full((N, nc), np.nan),
        const=np.empty(N, dtype=np.bool_),
    )
    system = tk.TapSystem(
        A=np.ascontiguousarray(tm.Az_prime, dtype=np.float64),
        L_xi=np.ascontiguousarray(tm.L_xi, dtype=np.float64),
        H=np.ascontiguousarray(tm.H, dtype=np.float64),
        L_v=np.ascontiguousarray(tm.L_v, dtype=np.float64),
        scale=np.ascontiguousarray(tm.scale, dtype=np.float64),
    )
    blk = tm.controller_block
    smooth = access.estimate is Estimate.SMOOTHER
    rule = tapkernels.TapReplayRule(
        int(blk.start),
        int(blk.stop),
        _KIND[access.estimate],
        access.lag if smooth else 0,
        float(opt.rtol),
        int(opt.patience),
        PIVOT_TOL,
        NIS_FLOOR,
    )
    U0 = np.ascontiguousarray(psd_sqrt(np.array(tm.Sigma0)), dtype=np.float64)
    engine = tapkernels.tap_replay if backend == "numba" else tap_replay_numpy
    final, gain, conv = engine(system, rule, U0, m, miss, out)
    bad = np.flatnonzero(~np.isfinite(out.x_hat).all(axis=1))
    return TappedTrace(
        xc_hat=frozen(out.xc_hat),
        x_hat=frozen(out.x_hat),
        innovation=frozen(out.innovation),
        innovation_cov=frozen(out.innovation_cov),
        nis=frozen(out.nis),
        sigma_c_diag=frozen(out.diag),
        gain_constant=_ro(out.const),
        missing=_ro(miss),
        converged_at=None if conv < 0 else int(conv),
        gain=frozen(gain),
        final_covariance=frozen(final),
        covariance=None,
        diverged_at=int(bad[0]) if bad.size else None,
        access=access,
        nis_dof=frozen(out.dof),
    )


def _ro(a: BoolArray) -> BoolArray:
    out = np.array(a, dtype=np.bool_)
    out.setflags(write=False)
    return out
