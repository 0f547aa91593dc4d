"""The estimators there are: one :class:`EstimatorSpec` each, in report order.

Every list of estimators in confaudit (the replay, the audit and its JSON, the CLI's
``--estimators``, the report's figures and their descriptions, the ``.rrd`` recording, the
studies of an attacker with a model of its own) is read from here. The bundled ones are the
paper's three (Section 3):

``kalman``
    the optimal time-varying one-step predictor of ``z = [x; xc]``, eq. (5)-(6);
``observer``
    the same predictor with Theorem 2's fixed gain ``Lz = [Lbar; 0]``, eq. (7)-(8);
``replica``
    the controller replica ``xc^(k+1) = Ac xc^(k) + Bc (y(k) - y_offset)``, the only one
    that needs no plant model.

:func:`register` adds an estimator (a further :class:`EstimatorSpec`) and
:func:`unregister` removes it again; docs/develop.md walks an addition through.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from confaudit._validate import BoolArray, FloatArray
from confaudit.errors import ModelError
from confaudit.maths import _mismatch_kernels as kern
from confaudit.maths import mismatch as mm
from confaudit.maths import riccati
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.estimators.steppers import (
    BlockOutputs,
    PredictorStepper,
    ReplicaStepper,
    Stepper,
)
from confaudit.maths.estimators.traces import (
    EstimatorTrace,
    KalmanTrace,
    ObserverTrace,
    predictor_trace,
    replica_trace,
)
from confaudit.model.records import Model

#: An estimator's name (one of :func:`names`; checked at run time, see :func:`get`).
EstimatorName = str
Backend = riccati.Backend

#: The optimal predictor: the NIS test, the filterpy cross-check and a tapped attacker's
#: estimator take its entry.
KALMAN: EstimatorName = "kalman"
#: Theorem 2's fixed-gain observer.
OBSERVER: EstimatorName = "observer"
#: The controller replica: the estimator of an attacker without a plant model.
REPLICA: EstimatorName = "replica"

#: NIS is NaN when a Cholesky pivot of ``Cz Sz Cz^T + R`` falls to this fraction of its
#: diagonal entry (condition number ~1e12: the NIS would be rounding noise). Only an
#: estimator whose error diverges gets there; for the kalman ``Cz Sz Cz^T + R >= R``.
SINGULAR_PIVOT = 1e-12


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


#: ``(model, closed loop or None, backend, options) -> stepper at sample 0``.
StepperFactory = Callable[[Model, ClosedLoop | None, Backend, EstimatorOptions], Stepper]
#: ``(stepper, the one block of a whole log, missing flags) -> trace``.
TraceFactory = Callable[[Stepper, BlockOutputs, BoolArray], EstimatorTrace]
#: ``(model, closed loop or None) -> why the estimator is impossible, or None``.
WhyNot = Callable[[Model, ClosedLoop | None], str | None]
#: ``(attacker's model, its closed loop or None, unit-circle tolerance or None) -> the
#: estimator as the mismatch kernels take it, or None``; with a tolerance the fixed-gain
#: form whose stationary error is asked for (see :func:`attacker_estimator`).
AttackerForm = Callable[[Model, ClosedLoop | None, float | None], "kern.Attacker | None"]


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator: what it is, when it applies, how it is replayed and reported.

    Attributes
    ----------
    name
        Its key in the audit JSON (``estimators.NAME``), the CLI and the recordings
        (``/estimators/NAME/...``).
    summary
        What it is, in a sentence (the docs and ``--help``).
    description
        The caption of its figure in the report.
    needs_plant
        It needs the closed loop (a plant and the actuator map): the audit computes
        :func:`confaudit.maths.closedloop.closed_loop` for it.
    why_not
        Why it cannot be run on a model (with its closed loop when ``needs_plant``),
        ``None`` when it can.
    stepper
        Its :class:`~confaudit.maths.estimators.steppers.Stepper` for the streaming replay.
    trace
        The per-sample trace of a whole log replayed as one block.
    attacker
        Its form under an attacker with a model of its own (:mod:`confaudit.maths.mismatch`),
        or ``None``: not studied there.
    """

    name: EstimatorName
    summary: str
    description: str
    needs_plant: bool
    why_not: WhyNot
    stepper: StepperFactory
    trace: TraceFactory
    attacker: AttackerForm | None = None

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise ValueError(f"an estimator's name is an identifier, got {self.name!r}")


_REGISTRY: dict[EstimatorName, EstimatorSpec] = {}


def register(spec: EstimatorSpec) -> EstimatorSpec:
    """Add ``spec`` after the estimators there are (report order is registration order).

    Raises
    ------
    ValueError
        An estimator of that name exists.
    """
    if spec.name in _REGISTRY:
        raise ValueError(f"an estimator named {spec.name!r} is registered already")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: EstimatorName) -> EstimatorSpec:
    """Remove the estimator ``name`` (e.g. one a test registered); its spec."""
    return _REGISTRY.pop(get(name).name)


@contextmanager
def registered(spec: EstimatorSpec) -> Iterator[EstimatorSpec]:
    """``spec`` registered for the duration of a ``with`` block."""
    register(spec)
    try:
        yield spec
    finally:
        unregister(spec.name)


def names() -> tuple[EstimatorName, ...]:
    """Every estimator's name, in report order."""
    return tuple(_REGISTRY)


def specs() -> tuple[EstimatorSpec, ...]:
    """Every estimator, in report order."""
    return tuple(_REGISTRY.values())


def get(name: object) -> EstimatorSpec:
    """The estimator ``name``.

    Raises
    ------
    ModelError
        No estimator has that name (``parameter="estimators"``).
    """
    spec = _REGISTRY.get(name) if isinstance(name, str) else None
    if spec is None:
        raise ModelError(
            f"unknown estimator {name!r} (have {', '.join(_REGISTRY)})", parameter="estimators"
        )
    return spec


def check(which: Iterable[str]) -> tuple[EstimatorName, ...]:
    """The names ``which``, each checked against the registry, as given."""
    return tuple(get(n).name for n in which)


def ordered(which: Iterable[str]) -> tuple[EstimatorName, ...]:
    """The names in ``which`` (each checked), in report order, each once."""
    asked = set(check(which))
    return tuple(n for n in _REGISTRY if n in asked)


def needs_plant(which: Iterable[str]) -> bool:
    """Whether any of the estimators ``which`` needs the closed loop."""
    return any(get(n).needs_plant for n in check(which))


def attacker_form(
    name: EstimatorName, attacker: Model, acl: ClosedLoop | None, stationary_tol: float | None
) -> kern.Attacker | None:
    """Estimator ``name`` built from ``attacker``'s model (its closed loop ``acl``) for the
    mismatch kernels, or ``None`` where it has no form under this attacker.

    ``stationary_tol=None``: the estimator as it runs (the kalman time-varying, from its own
    ``Sigma0^``); a unit-circle tolerance: its fixed-gain form whose stationary error is
    asked for (the kalman at its limiting gain).
    """
    spec = get(name)
    return None if spec.attacker is None else spec.attacker(attacker, acl, stationary_tol)


def attacker_estimator(
    name: EstimatorName, attacker: Model, acl: ClosedLoop | None
) -> kern.Attacker:
    """:func:`attacker_form` as the estimator runs.

    Raises
    ------
    ModelError
        The estimator has no form under this attacker (no plant, no stable closed loop, no
        Riccati solution), or none is defined for it.
    """
    form = attacker_form(name, attacker, acl, None)
    if form is None:
        raise ModelError(
            f"the attacker's {name} cannot be built from its model (it needs its own plant, "
            "a stable closed loop and, for a fixed gain, its plant filter Riccati solution)",
            parameter="attacker_model",
        )
    return form


# -- the bundled estimators ------------------------------------------------------------------


def _closed_loop_why_not(name: EstimatorName, *, needs_lbar: bool) -> WhyNot:
    """Assumption 2 (a stable closed loop, for ``Sigma0``), and ``Lbar`` when needed."""

    def why_not(model: Model, cl: ClosedLoop | None) -> str | None:
        if model.plant is None:
            return f"plant: the {name} estimator needs a [plant] table (only replica is possible)"
        if not model.controller.has_actuator_map:
            return f"controller.C: the {name} estimator needs the actuator map (C and D)"
        if cl is None:
            return None  # decided once the closed loop is computed
        if cl.Sigma0 is None:
            return (
                f"controller: the closed loop is unstable (rho(Az') = "
                f"{cl.closed_loop_spectral_radius:.6g}), the {name} estimator has no Sigma0"
            )
        if needs_lbar and cl.Lbar is None:
            return f"plant: the plant's filter Riccati equation has no solution, no {name} gain"
        return None

    return why_not


def _predictor_stepper(name: EstimatorName, optimal: bool) -> StepperFactory:
    def make(
        model: Model, cl: ClosedLoop | None, backend: Backend, opt: EstimatorOptions
    ) -> Stepper:
        assert cl is not None
        return PredictorStepper(
            name,
            cl,
            model.controller,
            backend,
            optimal=optimal,
            rtol=opt.rtol,
            patience=opt.patience,
            singular_pivot=SINGULAR_PIVOT,
            store_covariance=opt.store_covariance,
        )

    return make


def _replica_stepper(
    model: Model, cl: ClosedLoop | None, backend: Backend, opt: EstimatorOptions
) -> Stepper:
    return ReplicaStepper(model.controller, backend, name=REPLICA)


def _kalman_trace(stepper: Stepper, o: BlockOutputs, miss: BoolArray) -> EstimatorTrace:
    return predictor_trace(KalmanTrace, stepper, o, miss)


def _observer_trace(stepper: Stepper, o: BlockOutputs, miss: BoolArray) -> EstimatorTrace:
    return predictor_trace(ObserverTrace, stepper, o, miss)


def _kalman_attacker(
    attacker: Model, acl: ClosedLoop | None, stationary_tol: float | None
) -> kern.Attacker | None:
    if acl is None or acl.Sigma0 is None:
        return None
    gain: FloatArray | None = None
    if stationary_tol is not None:
        gain = mm.kalman_limit_gain(attacker, acl, stationary_tol)
        if gain is None:
            return None
    return mm.fixed_gain_predictor(attacker, acl, gain)


def _observer_attacker(
    attacker: Model, acl: ClosedLoop | None, stationary_tol: float | None
) -> kern.Attacker | None:
    if acl is None or acl.Sigma0 is None or acl.Lbar is None:
        return None
    gain = np.vstack([acl.Lbar, np.zeros((acl.n_c, acl.n_y))])
    return mm.fixed_gain_predictor(attacker, acl, gain)


def _replica_attacker(
    attacker: Model, acl: ClosedLoop | None, stationary_tol: float | None
) -> kern.Attacker | None:
    return mm.replica_predictor(attacker)


def _always(model: Model, cl: ClosedLoop | None) -> str | None:
    return None


register(
    EstimatorSpec(
        name=KALMAN,
        summary="the optimal time-varying one-step predictor of [x; xc] (Section 3.1, eq. 5-6)",
        description="optimal time-varying Kalman predictor (Section 3.1, eq. 5-6)",
        needs_plant=True,
        why_not=_closed_loop_why_not(KALMAN, needs_lbar=False),
        stepper=_predictor_stepper(KALMAN, optimal=True),
        trace=_kalman_trace,
        attacker=_kalman_attacker,
    )
)
register(
    EstimatorSpec(
        name=OBSERVER,
        summary="the predictor with Theorem 2's fixed gain Lz = [Lbar; 0] (eq. 7-8)",
        description="fixed-gain observer Lz = [L̄; 0] (Theorem 2)",
        needs_plant=True,
        why_not=_closed_loop_why_not(OBSERVER, needs_lbar=True),
        stepper=_predictor_stepper(OBSERVER, optimal=False),
        trace=_observer_trace,
        attacker=_observer_attacker,
    )
)
register(
    EstimatorSpec(
        name=REPLICA,
        summary="the controller replica xc^(k+1) = Ac xc^(k) + Bc (y(k) - y_offset), "
        "which needs no plant model",
        description="controller replica x̂c(k+1) = Ac x̂c(k) + Bc y(k) (needs no plant model)",
        needs_plant=False,
        why_not=_always,
        stepper=_replica_stepper,
        trace=replica_trace,
        attacker=_replica_attacker,
    )
)
#: The bundled estimators, in report order (:func:`names` also lists registered ones).
BUNDLED: tuple[EstimatorName, ...] = names()
