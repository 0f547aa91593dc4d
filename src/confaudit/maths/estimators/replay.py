"""The attacker's estimators of ``xc`` replayed over a measurement sequence (Section 3).

Given ``y(0..N-1)`` (rows with a NaN or infinity are *missing* samples), each estimator
returns per sample ``k`` its estimate ``xc^(k)`` of the controller state from
``y(0..k-1)`` (Assumption 4: the estimate of ``xc(k)`` is ready before ``y(k)`` arrives).

``kalman`` — the optimal time-varying one-step predictor of Section 3.1, eq. (5)-(6)::

    z^(k+1) = Az z^(k) + S R^-1 y(k) + Lz(k) (y(k) - Cz z^(k)),    z^(0) = 0
    Lz(k)   = Az Sz(k) Cz^T (Cz Sz(k) Cz^T + R)^-1,                 Sz(0) = Sigma0
    Sz(k+1) = (Az - Lz Cz) Sz(k) (Az - Lz Cz)^T + Q + Lz R Lz^T   (Joseph form)

with :mod:`confaudit.maths.riccati`'s conventions: ``Sz`` re-symmetrised every step, and frozen
(constant gain, no more updates) once its relative change stays ``<= rtol`` for
``patience`` consecutive steps.

``observer`` — Theorem 2's fixed gain ``Lz = [Lbar; 0]`` in the same predictor, eq. (7);
its error covariance follows eq. (8) (the Joseph recursion with the fixed gain) from
``Sigma0``, which gives the innovation covariance its NIS needs.

``replica`` — ``xc^(k+1) = Ac xc^(k) + Bc (y(k) - y_offset)``, ``xc^(0) = 0``: the
observer's controller block, the only estimator that needs no plant model.

Measurement offset: the controller sees ``y - y_offset`` (eq. 2 with the model's
operating point), and the plant model describes deviations, so every estimator
subtracts ``y_offset`` from the log's ``y`` first; innovations are in deviations.

Missing samples. With no ``y(k)`` the decorrelated step cannot be taken: its
``S R^-1 y(k)`` term is the part of ``eta'(k)`` that ``y(k)`` reveals. The conditional
law of ``z(k+1)`` given ``y(0..k-1)`` comes from the correlated form (eq. 3),
``z(k+1) = Az' z(k) + eta'(k)`` with ``eta'(k)`` independent of the past::

    z^(k+1) = Az' z^(k),    Sz(k+1) = Az' Sz(k) Az'^T + Q'

(equivalently: in the correlated filter the gain ``(Az' Sz Cz^T + S) Sy^-1`` multiplies an
innovation that is not there). The step is prediction only and un-freezes the
recursion, which resumes at the next sample until it converges again. The observer
takes the same step with its own covariance. The replica has no model of ``y``: it
uses the unconditional mean of ``y``, i.e. ``y_offset`` (zero deviation, the
minimum-mean-square guess without a plant model), so ``xc^(k+1) = Ac xc^(k)`` there;
this injects the error ``-Bc (y(k) - y_offset)`` per missing sample, which then decays
like ``Ac^j`` (not at all if ``rho(Ac) >= 1``). Holding the last sample instead would do
better for one missing step only if the lag-1 autocorrelation of ``y`` exceeded 1/2 (it is
0.37-0.59 on the three-tank models) and does worse over long gaps. Every trace flags its
missing samples.

Two engines compute the same numbers: the numba kernels of
:mod:`confaudit.maths.estimators.kernels` and the plain numpy loops below (the reference).
"""

from __future__ import annotations

import os
from collections.abc import Collection, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import ClassVar, Literal, TypeVar, get_args

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray, finite_rows, frozen
from confaudit.errors import LogError, ModelError
from confaudit.maths import riccati
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators.kernels import BoolArray
from confaudit.maths.estimators.steppers import (
    BlockOutputs,
    PredictorStepper,
    ReplicaStepper,
    Stepper,
)
from confaudit.model._display import compact_repr
from confaudit.model.records import Model

EstimatorName = Literal["kalman", "observer", "replica"]
#: Every estimator, in report order.
ESTIMATORS: tuple[EstimatorName, ...] = get_args(EstimatorName)
Backend = riccati.Backend
#: NIS is NaN when a Cholesky pivot of ``Cz Sz Cz^T + R`` falls to this fraction of its
#: diagonal entry (condition number ~1e12: the NIS would be rounding noise). Only an
#: estimator whose error diverges gets there; for the kalman ``Cz Sz Cz^T + R >= R``.
SINGULAR_PIVOT = 1e-12

_A = TypeVar("_A", FloatArray, BoolArray)


@dataclass(frozen=True)
class EstimatorOptions:
    """Convergence rule of the covariance recursions (as in :func:`riccati.recursion`).

    Attributes
    ----------
    rtol, patience
        ``Sz`` is frozen once ``max|Sz(k+1) - Sz(k)| <= rtol max|Sz(k+1)|`` for
        ``patience`` consecutive steps.
    store_covariance
        Also return the full ``Sz(k)`` per sample (``N x n_z x n_z``; for tests and plots).
    """

    rtol: float = riccati.DEFAULT_RTOL
    patience: int = riccati.DEFAULT_PATIENCE
    store_covariance: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rtol) and self.rtol >= 0.0):
            raise ValueError(f"rtol must be a finite number >= 0, got {self.rtol!r}")
        if self.patience < 1:
            raise ValueError(f"patience must be >= 1, got {self.patience!r}")


@dataclass(frozen=True, eq=False)
class ReplicaTrace:
    """The controller replica over ``N`` samples.

    Attributes
    ----------
    xc_hat
        ``N x n_c``: ``xc^(k)`` from ``y(0..k-1)``.
    missing
        ``N`` flags: ``y(k)`` was unusable and replaced by ``y_offset``.
    diverged_at
        First ``k`` with a non-finite ``xc^(k)`` (overflow of an unstable ``Ac``), or ``None``.
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    name: ClassVar[EstimatorName] = "replica"
    xc_hat: FloatArray
    missing: BoolArray
    diverged_at: int | None


@dataclass(frozen=True, eq=False)
class PredictorTrace:
    """A one-step predictor of ``z = [x; xc]`` over ``N`` samples (kalman or observer).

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
        where the covariance has overflowed or is numerically singular (see
        :data:`SINGULAR_PIVOT`). The kalman's innovations are also white (independent
        across samples); the observer's are not, so sum only the kalman's into a chi-squared
        statistic.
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
        First ``k`` with a non-finite ``z^(k)``, or ``None``.
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    name: ClassVar[EstimatorName]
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

    name: ClassVar[EstimatorName] = "kalman"


@dataclass(frozen=True, eq=False, repr=False)
class ObserverTrace(PredictorTrace):
    """Theorem 2's fixed-gain observer ``Lz = [Lbar; 0]``, eq. (7)-(8)."""

    name: ClassVar[EstimatorName] = "observer"


EstimatorTrace = KalmanTrace | ObserverTrace | ReplicaTrace


def missing_samples(y: FloatArray) -> BoolArray:
    """Rows of ``y`` with any NaN or infinite entry (a partial row counts as missing)."""
    return ~finite_rows(y)


def applicable_estimators(
    model: Model, closed: ClosedLoop | None = None
) -> tuple[EstimatorName, ...]:
    """The estimators ``model`` supports: ``replica`` always; ``kalman`` and ``observer``
    need a plant, the actuator map and a stable closed loop (Assumption 2, for
    ``Sigma0``), the observer also the plant's Kalman gain ``Lbar``."""
    if model.plant is None or not model.controller.has_actuator_map:
        return ("replica",)
    cl = closed if closed is not None else closed_loop(model)
    if cl.Sigma0 is None:
        return ("replica",)
    if cl.Lbar is None:
        return ("kalman", "replica")
    return ESTIMATORS


def make_steppers(
    model: Model,
    which: Collection[EstimatorName] | None = None,
    backend: Backend = "numba",
    *,
    options: EstimatorOptions | None = None,
    closed: ClosedLoop | None = None,
) -> dict[EstimatorName, Stepper]:
    """One :class:`~confaudit.maths.estimators.steppers.Stepper` per estimator ``which``
    (``None``: :func:`applicable_estimators`), each at sample 0, in report order.

    Raises
    ------
    ModelError
        An estimator was asked for that the model does not support.
    """
    names = _requested(which)
    needs_plant = any(name != "replica" for name in names)
    cl = closed
    if needs_plant and cl is None and model.plant is not None and model.controller.has_actuator_map:
        cl = closed_loop(model)
    possible = applicable_estimators(model, cl) if needs_plant else ("replica",)
    if which is None:
        names = possible
    for name in names:
        if name not in possible:
            raise ModelError(_why_not(model, cl, name))
    opt = options or EstimatorOptions()
    out: dict[EstimatorName, Stepper] = {}
    for name in ESTIMATORS:
        if name not in names:
            continue
        if name == "replica":
            out[name] = ReplicaStepper(model.controller, backend)
        else:
            assert cl is not None
            out[name] = PredictorStepper(
                name,
                cl,
                model.controller,
                backend,
                rtol=opt.rtol,
                patience=opt.patience,
                singular_pivot=SINGULAR_PIVOT,
                store_covariance=opt.store_covariance,
            )
    return out


def run_estimators(
    model: Model,
    y: npt.ArrayLike,
    which: Collection[EstimatorName] | None = None,
    backend: Backend = "numba",
    *,
    options: EstimatorOptions | None = None,
    closed: ClosedLoop | None = None,
) -> dict[EstimatorName, EstimatorTrace]:
    """Replay ``y`` (``N x n_y``, NaN rows missing) through the estimators ``which``.

    ``which=None`` runs :func:`applicable_estimators`. ``closed`` may pass the model's
    :func:`closed_loop` when the caller has it already. Results are in report order.

    Raises
    ------
    ModelError
        An estimator was asked for that the model does not support.
    LogError
        ``y`` is not a 2-D array with one column per controller input.
    """
    steps = make_steppers(model, which, backend, options=options, closed=closed)
    ys = measurements(y, model.controller.n_y)
    miss = missing_samples(ys)
    order = list(steps)

    def one(name: EstimatorName) -> EstimatorTrace:
        stepper = steps[name]
        return trace_of(stepper, stepper.step(ys, miss), miss)

    # The numba kernels release the GIL (nogil=True): on a multi-core machine the
    # estimators run side by side; the numpy reference stays sequential.
    workers = min(len(order), os.cpu_count() or 1) if backend == "numba" else 1
    if workers > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            traces = list(pool.map(one, order))
    else:
        traces = [one(name) for name in order]
    out: dict[EstimatorName, EstimatorTrace] = dict(zip(order, traces, strict=True))
    miss.setflags(write=False)  # shared by every trace; read-only only now, numba types differ
    return out


def trace_of(stepper: Stepper, o: BlockOutputs, miss: BoolArray) -> EstimatorTrace:
    """The trace of a whole log replayed as the one block ``o``."""
    if not isinstance(stepper, PredictorStepper):
        return ReplicaTrace(
            xc_hat=_ro(o.xc_hat), missing=miss, diverged_at=_first_nonfinite(o.xc_hat)
        )
    assert o.z is not None and o.innovation is not None and o.innovation_cov is not None
    assert o.nis is not None and o.sigma_c_diag is not None and o.gain_constant is not None
    cls = KalmanTrace if stepper.name == "kalman" else ObserverTrace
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
        diverged_at=_first_nonfinite(o.z),
    )


def run_kalman(
    model: Model,
    y: npt.ArrayLike,
    backend: Backend = "numba",
    *,
    options: EstimatorOptions | None = None,
    closed: ClosedLoop | None = None,
) -> KalmanTrace:
    """The ``kalman`` estimator alone (see :func:`run_estimators`)."""
    only: tuple[EstimatorName] = ("kalman",)
    trace = run_estimators(model, y, only, backend, options=options, closed=closed)
    result = trace["kalman"]
    assert isinstance(result, KalmanTrace)
    return result


def run_observer(
    model: Model,
    y: npt.ArrayLike,
    backend: Backend = "numba",
    *,
    options: EstimatorOptions | None = None,
    closed: ClosedLoop | None = None,
) -> ObserverTrace:
    """The ``observer`` estimator alone (see :func:`run_estimators`)."""
    only: tuple[EstimatorName] = ("observer",)
    trace = run_estimators(model, y, only, backend, options=options, closed=closed)
    result = trace["observer"]
    assert isinstance(result, ObserverTrace)
    return result


def run_replica(model: Model, y: npt.ArrayLike, backend: Backend = "numba") -> ReplicaTrace:
    """The ``replica`` estimator alone (needs only ``model.controller``)."""
    only: tuple[EstimatorName] = ("replica",)
    result = run_estimators(model, y, only, backend)["replica"]
    assert isinstance(result, ReplicaTrace)
    return result


def measurements(y: npt.ArrayLike, n_y: int) -> FloatArray:
    """``y`` as a C-contiguous float64 ``N x n_y`` array (``N >= 0``).

    Raises
    ------
    LogError
        Wrong dimensions or column count, or entries that are not numbers.
    """
    try:
        arr = np.ascontiguousarray(y, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LogError(f"measurements: not an array of numbers ({exc})") from None
    if arr.ndim == 1 and n_y == 1:
        arr = arr.reshape(-1, 1)
    if not arr.flags.writeable:
        arr = arr.copy()  # a read-only array is another numba type: another compilation
    if arr.ndim != 2 or arr.shape[1] != n_y:
        raise LogError(
            f"measurements: expected an N x {n_y} array (one column per controller input), "
            f"got shape {arr.shape}"
        )
    return arr


def parse_estimators(names: Sequence[str] | str | None) -> tuple[EstimatorName, ...] | None:
    """Estimator names as a user writes them (``"kalman,replica"`` or a list), checked."""
    if names is None:
        return None
    items = names.split(",") if isinstance(names, str) else list(names)
    out: list[EstimatorName] = []
    for raw in items:
        name = raw.strip() if isinstance(raw, str) else raw
        if not name and isinstance(names, str):
            continue
        if name not in ESTIMATORS:
            raise ModelError(
                f"unknown estimator {name!r} (have {', '.join(ESTIMATORS)})",
                parameter="estimators",
            )
        out.append(name)
    return tuple(out)


def _requested(which: Collection[EstimatorName] | None) -> tuple[EstimatorName, ...]:
    if which is None:
        return ESTIMATORS
    unknown = [w for w in which if w not in ESTIMATORS]
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}; choose from {list(ESTIMATORS)}")
    return tuple(name for name in ESTIMATORS if name in which)


def _why_not(model: Model, cl: ClosedLoop | None, name: EstimatorName) -> str:
    if model.plant is None:
        return f"plant: the {name} estimator needs a [plant] table (only replica is possible)"
    if not model.controller.has_actuator_map:
        return f"controller.C: the {name} estimator needs the actuator map (C and D)"
    if cl is not None and cl.Sigma0 is None:
        return (
            f"controller: the closed loop is unstable (rho(Az') = "
            f"{cl.closed_loop_spectral_radius:.6g}), the {name} estimator has no Sigma0"
        )
    return f"plant: the plant's filter Riccati equation has no solution, no {name} gain"


def _first_nonfinite(a: FloatArray) -> int | None:
    bad = np.flatnonzero(~finite_rows(a))
    return int(bad[0]) if bad.size else None


def _ro(a: _A) -> _A:
    """``a`` made read-only in place (contiguous; the arrays are this module's own)."""
    out = np.ascontiguousarray(a)
    out.setflags(write=False)
    return out


def _ro_view(a: FloatArray) -> FloatArray:
    """A read-only view (no copy: a block of the ``N x n_z`` estimate is ~50 MB at 10^6)."""
    out = a.view()
    out.setflags(write=False)
    return out
