"""The tapped attacker's optimal estimator replayed over a log.

The attacker of :mod:`confaudit.maths.access` sees ``m = [S (y - y_offset); T u]``; its
optimal estimator of the chosen kind — predictor (``x̂c(k)`` from ``m(0..k-1)``), filter
(``m(0..k)``) or fixed-lag smoother (``m(0..k+L)``) — is replayed by the square-root
recursion of :mod:`._tap_replay_kernels` (numba) or :mod:`._tap_replay_numpy` (numpy), with the
correlated noise of the closed loop and no inverse of the (possibly singular) noise
covariance. The result is a :class:`KalmanTrace`: under an attacker other than the
paper's, it is the ``kalman`` entry of the audit.

Missing samples (any tapped value not finite) are prediction steps. The smoother has no
estimate at lag ``L`` for the log's last ``L`` samples (NaN there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from confaudit._validate import BoolArray, FloatArray, finite_rows, frozen
from confaudit.errors import LogError
from confaudit.maths import _interruptible, taprecursion
from confaudit.maths.access import Access, Estimate, psd_sqrt, tap_model
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators import _tap_replay_kernels as tapkernels
from confaudit.maths.estimators import registry
from confaudit.maths.estimators._tap_replay_numpy import tap_step_numpy
from confaudit.maths.estimators.replay import (
    Backend,
    EstimatorOptions,
    KalmanTrace,
    measurements,
    missing_samples,
)
from confaudit.maths.estimators.steppers import BlockOutputs
from confaudit.maths.taprecursion import tap_system
from confaudit.model.records import Model

#: Row acceptance of the replay: the covariance recursion's. A row known to within it is
#: eliminated by its fixed gain, which sets the estimate along it from the measurement
#: (a finer tolerance would condition on rounding that the error dynamics amplify).
PIVOT_TOL = taprecursion.PIVOT_TOL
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


class TappedStepper:
    """The tapped attacker's optimal estimator as a stepper (the ``kalman`` entry under an
    attacker other than the paper's; :class:`~confaudit.maths.estimators.steppers.Stepper`).

    Each :meth:`step` takes a block of ``y`` (and ``u`` when actuators are tapped) and
    returns the outputs of the samples that are final: the predictor's and the filter's
    at once, the fixed-lag smoother's ``L`` samples later (its estimate of ``k`` needs
    ``m(k+L)``), so a smoother's block outputs begin up to ``delay = L`` samples before
    the block and the last step (``last=True``) hands on the rest, NaN where the log
    ended before ``k + L``. Replayed in blocks, the outputs are bit for bit those of one
    block (tests/test_estimator_blocks.py).
    """

    name = registry.KALMAN
    predictor = True

    def __init__(
        self,
        model: Model,
        access: Access,
        backend: Backend = "numba",
        *,
        options: EstimatorOptions | None = None,
        closed: ClosedLoop | None = None,
    ) -> None:
        opt = options or EstimatorOptions()
        cl = closed if closed is not None else closed_loop(model)
        tm = tap_model(model, cl, access)
        self.model, self.access, self.backend = model, access, backend
        self.q, self.nc, self.nx = tm.n_m, tm.n_c, tm.n_x
        self.system = tap_system(tm)
        blk = tm.controller_block
        smooth = access.estimate is Estimate.SMOOTHER
        self.delay = access.lag if smooth else 0
        self.rule = tapkernels.TapReplayRule(
            int(blk.start),
            int(blk.stop),
            _KIND[access.estimate],
            self.delay,
            float(opt.rtol),
            int(opt.patience),
            PIVOT_TOL,
            NIS_FLOOR,
        )
        U0 = np.ascontiguousarray(psd_sqrt(np.array(tm.Sigma0)), dtype=np.float64)
        slots = self.delay + 1 if smooth else 1
        self.state = tapkernels.tap_state(U0, self.q, self.nc, slots)
        self.engine = tapkernels.tap_step if backend == "numba" else tap_step_numpy
        #: The outputs of the samples whose smoothed estimate is still open.
        self.pending: tuple[tapkernels.TapReplayOutputs, BoolArray] | None = None

    def _outputs(self, rows: int) -> tapkernels.TapReplayOutputs:
        q, nc = self.q, self.nc
        return tapkernels.TapReplayOutputs(
            xc_hat=np.full((rows, nc), np.nan),
            x_hat=np.empty((rows, self.nx)),
            innovation=np.empty((rows, q)),
            innovation_cov=np.empty((rows, q, q)),
            nis=np.empty(rows),
            dof=np.empty(rows),
            diag=np.full((rows, nc), np.nan),
            const=np.empty(rows, dtype=np.bool_),
        )

    def step(
        self,
        y: FloatArray,
        missing: BoolArray,
        *,
        reuse: bool = False,
        u: FloatArray | None = None,
        last: bool = False,
    ) -> BlockOutputs:
        """The outputs of the samples made final by the block ``y`` (``u``); ``missing``
        (of ``y``) is not used: a sample is missing when a tapped value is not finite."""
        m = tapped_measurements(self.model, self.access, y, u)
        miss: BoolArray = missing_samples(m) if m.shape[1] else np.zeros(m.shape[0], dtype=np.bool_)
        T = int(self.state.flags[tapkernels.T_NEXT])
        held = 0 if self.pending is None else self.pending[1].shape[0]
        total = held + m.shape[0]
        out = self._outputs(total)
        flags = np.empty(total, dtype=np.bool_)
        flags[held:] = miss
        if self.pending is not None:
            for mine, old in zip(out, self.pending[0], strict=True):
                mine[:held] = old
            flags[:held] = self.pending[1]
        _interruptible.call(self.engine, self.system, self.rule, self.state, m, miss, out, T - held)
        done = total if last else max(0, total - self.delay)
        self.pending = (
            None if done == total else (_rows(out, slice(done, None), copy=True), flags[done:])
        )
        o = _rows(out, slice(0, done))
        return BlockOutputs(
            k0=T - held,
            xc_hat=o.xc_hat,
            z=o.x_hat,
            innovation=o.innovation,
            innovation_cov=o.innovation_cov,
            nis=o.nis,
            sigma_c_diag=o.diag,
            gain_constant=o.const,
            missing=flags[:done],
            dof=o.dof,
        )

    @property
    def converged_at(self) -> int | None:
        """First sample at which the covariance had converged so far, or ``None``."""
        k = int(self.state.flags[tapkernels.CONV])
        return None if k < 0 else k

    @property
    def final_covariance(self) -> FloatArray:
        """The predictor covariance after the last sample stepped."""
        U = self.state.U
        return tapkernels.covariance_of(U) if self.backend == "numba" else U @ U.T

    @property
    def gain(self) -> FloatArray:
        """The last predictor gain (``n x q``, zero columns for rows not used)."""
        return self.state.gain


def tapped_trace(stepper: TappedStepper, o: BlockOutputs) -> TappedTrace:
    """The trace of a whole log replayed as the one block ``o`` (``last=True``)."""
    assert o.z is not None and o.innovation is not None and o.innovation_cov is not None
    assert o.nis is not None and o.sigma_c_diag is not None and o.gain_constant is not None
    assert o.missing is not None and o.dof is not None
    bad = np.flatnonzero(~finite_rows(o.z))
    return TappedTrace(
        xc_hat=frozen(o.xc_hat),
        x_hat=frozen(o.z),
        innovation=frozen(o.innovation),
        innovation_cov=frozen(o.innovation_cov),
        nis=frozen(o.nis),
        sigma_c_diag=frozen(o.sigma_c_diag),
        gain_constant=_ro(o.gain_constant),
        missing=_ro(o.missing),
        converged_at=stepper.converged_at,
        gain=frozen(stepper.gain),
        final_covariance=frozen(stepper.final_covariance),
        covariance=None,
        diverged_at=int(bad[0]) if bad.size else None,
        access=stepper.access,
        nis_dof=frozen(o.dof),
    )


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
    stepper = TappedStepper(model, access, backend, options=options, closed=closed)
    c = model.controller
    ys = measurements(y, c.n_y)
    us = None if u is None else np.asarray(u, dtype=np.float64)
    out = stepper.step(ys, missing_samples(ys), u=us, last=True)
    return tapped_trace(stepper, out)


def _rows(
    o: tapkernels.TapReplayOutputs, rows: slice, *, copy: bool = False
) -> tapkernels.TapReplayOutputs:
    """The outputs of ``rows`` (views, or copies)."""

    def take(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
        return a[rows].copy() if copy else a[rows]

    return tapkernels.TapReplayOutputs(
        xc_hat=take(o.xc_hat),
        x_hat=take(o.x_hat),
        innovation=take(o.innovation),
        innovation_cov=take(o.innovation_cov),
        nis=take(o.nis),
        dof=take(o.dof),
        diag=take(o.diag),
        const=take(o.const),
    )


def _ro(a: BoolArray) -> BoolArray:
    out = np.array(a, dtype=np.bool_)
    out.setflags(write=False)
    return out
