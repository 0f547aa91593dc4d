"""What one estimator's replay of a whole log gives, per sample (the in-memory traces).

:class:`ReplicaTrace` is the trace of an estimator that is not a predictor of ``z`` (only
``xc^``); :class:`PredictorTrace` that of a one-step predictor of ``z = [x; xc]`` with its
innovations and covariances (Section 3.1, eq. 5-8). The registry of estimators
(:mod:`confaudit.maths.estimators.registry`) says which trace each estimator gives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from confaudit._validate import BoolArray, FloatArray, finite_rows, frozen
from confaudit.maths.estimators.steppers import BlockOutputs, PredictorStepper, Stepper
from confaudit.model._display import compact_repr

_A = TypeVar("_A", FloatArray, BoolArray)


@dataclass(frozen=True, eq=False)
class ReplicaTrace:
    """An estimate of ``xc`` alone over ``N`` samples (the controller replica's).

    Attributes
    ----------
    xc_hat
        ``N x n_c``: ``xc^(k)`` from ``y(0..k-1)``.
    missing
        ``N`` flags: ``y(k)`` was unusable and replaced by ``y_offset``.
    diverged_at
        First ``k`` with a non-finite ``xc^(k)`` (overflow of an unstable ``Ac``), or ``None``;
        in an audit's trace the earlier ``k`` where the error first outgrew the logged
        signal, when it did (:class:`confaudit.maths.blockstats.Growth`).
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    xc_hat: FloatArray
    missing: BoolArray
    diverged_at: int | None


@dataclass(frozen=True, eq=False)
class PredictorTrace:
    """A one-step predictor of ``z = [x; xc]`` over ``N`` samples.

    Attributes
    ----------
    xc_hat, x_hat
        ``N x n_c`` and ``N x n_x``: the prior estimate ``z^(k)`` split into its blocks
        (read-only strided views of one ``N x n_z`` array).
    innovation
        ``N x n_y``: ``r(k) = y(k) - y_offset - Cz z^(k)`` (NaN where ``y(k)`` is missing).
    innovation_cov
        ``N x n_y x n_y``: its covariance ``Cz Sz(k) Cz^T + R`` under the model.
    nis
        ``N``: ``r^T (Cz Sz Cz^T + R)^-1 r``, chi-squared with ``n_y`` degrees of freedom
        per sample when the model describes the log. NaN where ``y(k)`` is missing and
        where the covariance has overflowed or is numerically singular. The optimal
        predictor's innovations are also white (independent across samples); a fixed-gain
        observer's are not, so sum only the optimal one's into a chi-squared statistic.
    sigma_c_diag
        ``N x n_c``: ``diag Sc(k)``, the theoretical error variances of ``xc^(k)``.
    gain_constant
        ``N`` flags: ``Sz(k)`` was frozen (converged), so the step used a constant gain.
    missing
        ``N`` flags: ``y(k)`` unusable, the step was prediction only.
    converged_at
        First ``k`` at which ``Sz`` froze, or ``None``.
    gain
        The gain used last (for the observer, ``[Lbar; 0]``).
    final_covariance
        ``Sz(N)`` (NaN if the error covariance diverged).
    covariance
        ``N x n_z x n_z`` ``Sz(k)`` when requested, else ``None``.
    diverged_at
        First ``k`` with a non-finite ``z^(k)``, or ``None`` (in an audit's trace, as
        :attr:`ReplicaTrace.diverged_at`).
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    xc_hat: FloatArray
    x_hat: FloatArray
    innovation: FloatArray
    innovation_cov: FloatArray
    nis: FloatArray
    sigma_c_diag: FloatArray
    gain_constant: BoolArray
    missing: BoolArray
    converged_at: int | None
    gain: FloatArray
    final_covariance: FloatArray
    covariance: FloatArray | None
    diverged_at: int | None


@dataclass(frozen=True, eq=False, repr=False)
class KalmanTrace(PredictorTrace):
    """The optimal time-varying predictor, eq. (5)-(6)."""


@dataclass(frozen=True, eq=False, repr=False)
class ObserverTrace(PredictorTrace):
    """Theorem 2's fixed-gain observer ``Lz = [Lbar; 0]``, eq. (7)-(8)."""


EstimatorTrace = PredictorTrace | ReplicaTrace


def replica_trace(stepper: Stepper, o: BlockOutputs, miss: BoolArray) -> ReplicaTrace:
    """The trace of an estimate of ``xc`` alone, replayed as the one block ``o``."""
    return ReplicaTrace(xc_hat=_ro(o.xc_hat), missing=miss, diverged_at=first_nonfinite(o.xc_hat))


def predictor_trace(
    cls: type[PredictorTrace], stepper: Stepper, o: BlockOutputs, miss: BoolArray
) -> PredictorTrace:
    """The trace (of class ``cls``) of a :class:`PredictorStepper` replayed as one block."""
    assert isinstance(stepper, PredictorStepper)
    assert o.z is not None and o.innovation is not None and o.innovation_cov is not None
    assert o.nis is not None and o.sigma_c_diag is not None and o.gain_constant is not None
    return cls(
        xc_hat=_ro_view(o.xc_hat),
        x_hat=_ro_view(o.z[:, : stepper.cl.n_x]),
        innovation=_ro(o.innovation),
        innovation_cov=_ro(o.innovation_cov),
        nis=_ro(o.nis),
        sigma_c_diag=_ro(o.sigma_c_diag),
        gain_constant=_ro(o.gain_constant),
        missing=miss,
        converged_at=stepper.converged_at,
        gain=frozen(stepper.gain),
        final_covariance=frozen(stepper.final_covariance),
        covariance=None if o.covariance is None else _ro(o.covariance),
        diverged_at=first_nonfinite(o.z),
    )


def first_nonfinite(a: FloatArray) -> int | None:
    """The first row of ``a`` with a non-finite entry, or ``None``."""
    bad = np.flatnonzero(~finite_rows(a))
    return int(bad[0]) if bad.size else None


def _ro(a: _A) -> _A:
    """``a`` made read-only in place (contiguous; the arrays are the replay's own)."""
    out = np.ascontiguousarray(a)
    out.setflags(write=False)
    return out


def _ro_view(a: FloatArray) -> FloatArray:
    """A read-only view (no copy: a block of the ``N x n_z`` estimate is ~50 MB at 10^6)."""
    out = a.view()
    out.setflags(write=False)
    return out
