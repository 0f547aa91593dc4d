"""The attacker's estimators of ``xc`` replayed over a measurement sequence (Section 3).

Given ``y(0..N-1)`` (rows with a NaN or infinity are *missing* samples), each estimator
returns per sample ``k`` its estimate ``xc^(k)`` of the controller state from
``y(0..k-1)`` (Assumption 4: the estimate of ``xc(k)`` is ready before ``y(k)`` arrives).
Which estimators there are, when each applies and how its stepper is made is read from
:mod:`confaudit.maths.estimators.registry`; the bundled three are:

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
:mod:`confaudit.maths.estimators._replay_kernels` and the plain numpy loops below (the reference).
"""

from __future__ import annotations

import os
from collections.abc import Collection, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import numpy.typing as npt

from confaudit._validate import BoolArray, FloatArray, finite_rows
from confaudit.errors import LogError, ModelError
from confaudit.maths import riccati
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import (
    KALMAN,
    OBSERVER,
    REPLICA,
    SINGULAR_PIVOT,
    EstimatorName,
    EstimatorOptions,
)
from confaudit.maths.estimators.steppers import BlockOutputs, Stepper
from confaudit.maths.estimators.traces import (
    EstimatorTrace,
    KalmanTrace,
    ObserverTrace,
    PredictorTrace,
    ReplicaTrace,
)
from confaudit.model.records import Model

__all__ = [
    "ESTIMATORS",
    "SINGULAR_PIVOT",
    "Backend",
    "EstimatorName",
    "EstimatorOptions",
    "EstimatorTrace",
    "KalmanTrace",
    "ObserverTrace",
    "PredictorTrace",
    "ReplicaTrace",
    "applicable_estimators",
    "make_steppers",
    "measurements",
    "missing_samples",
    "parse_estimators",
    "run_estimators",
    "run_kalman",
    "run_observer",
    "run_replica",
    "trace_of",
]

#: The bundled estimators, in report order (:func:`registry.names` lists registered ones too).
ESTIMATORS: tuple[EstimatorName, ...] = registry.BUNDLED
Backend = riccati.Backend


def missing_samples(y: FloatArray) -> BoolArray:
    """Rows of ``y`` with any NaN or infinite entry (a partial row counts as missing)."""
    return ~finite_rows(y)


def applicable_estimators(
    model: Model, closed: ClosedLoop | None = None
) -> tuple[EstimatorName, ...]:
    """The estimators ``model`` supports, in report order: each registered one whose
    :attr:`~confaudit.maths.estimators.registry.EstimatorSpec.why_not` has no objection
    (the replica always; the kalman and the observer need a plant, the actuator map and
    a stable closed loop, Assumption 2, for ``Sigma0``, the observer also the plant's
    Kalman gain ``Lbar``)."""
    cl = closed if closed is not None else _closed_loop_for(model, registry.names())
    return tuple(s.name for s in registry.specs() if s.why_not(model, cl) is None)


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
        An estimator was asked for that the model does not support, or one that does not
        exist.
    """
    names = registry.names() if which is None else registry.ordered(which)
    cl = closed if closed is not None else _closed_loop_for(model, names)
    possible = tuple(n for n in names if registry.get(n).why_not(model, cl) is None)
    if which is None:
        names = possible
    for name in names:
        reason = registry.get(name).why_not(model, cl)
        if reason is not None:
            raise ModelError(reason)
    opt = options or EstimatorOptions()
    return {name: registry.get(name).stepper(model, cl, backend, opt) for name in names}


def _closed_loop_for(model: Model, names: Collection[EstimatorName]) -> ClosedLoop | None:
    """The closed loop, when one of ``names`` needs it and the model has one."""
    has_loop = model.plant is not None and model.controller.has_actuator_map
    return closed_loop(model) if has_loop and registry.needs_plant(names) else None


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
    """The trace of a whole log replayed as the one block ``o`` (its estimator's kind)."""
    return registry.get(stepper.name).trace(stepper, o, miss)


def run_kalman(
    model: Model,
    y: npt.ArrayLike,
    backend: Backend = "numba",
    *,
    options: EstimatorOptions | None = None,
    closed: ClosedLoop | None = None,
) -> KalmanTrace:
    """The ``kalman`` estimator alone (see :func:`run_estimators`)."""
    only: tuple[EstimatorName] = (KALMAN,)
    trace = run_estimators(model, y, only, backend, options=options, closed=closed)
    result = trace[KALMAN]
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
    only: tuple[EstimatorName] = (OBSERVER,)
    trace = run_estimators(model, y, only, backend, options=options, closed=closed)
    result = trace[OBSERVER]
    assert isinstance(result, ObserverTrace)
    return result


def run_replica(model: Model, y: npt.ArrayLike, backend: Backend = "numba") -> ReplicaTrace:
    """The ``replica`` estimator alone (needs only ``model.controller``)."""
    only: tuple[EstimatorName] = (REPLICA,)
    result = run_estimators(model, y, only, backend)[REPLICA]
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
    """Estimator names as a user writes them (``"kalman,replica"`` or a list), checked.

    Raises
    ------
    ModelError
        An unknown name, an empty item (``"kalman,,"``), no name at all (``[]``, ``""``),
        a name given twice, or something that is no list of names.
    """
    if names is None:
        return None
    if isinstance(names, str):
        items: list[Any] = [t.strip() for t in names.split(",")]
    elif isinstance(names, list | tuple):
        items = list(names)
    else:
        raise ModelError(
            f"expected names separated by commas or a list of names, got {type(names).__name__}",
            parameter="estimators",
        )
    if not [i for i in items if i != ""]:
        raise ModelError(
            f"no estimator named (have {', '.join(registry.names())})", parameter="estimators"
        )
    out: list[EstimatorName] = []
    for raw in items:
        if raw == "":
            raise ModelError(f"an empty item in {names!r}", parameter="estimators")
        name = registry.get(raw).name
        if name in out:
            raise ModelError(f"{name!r} given twice", parameter="estimators")
        out.append(name)
    return tuple(out)
