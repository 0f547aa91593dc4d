"""State-space systems of other libraries read as arrays and a time base.

:meth:`confaudit.model.records.Model.from_statespace` builds a model from what this module
reads; :meth:`~confaudit.model.records.Model.to_statespace` goes back through
:func:`to_control`. Accepted, duck-typed on ``A, B, C, D, dt`` so that nothing here imports
python-control (an optional extra, ``confaudit[control]``):

* a python-control ``StateSpace``: ``dt = 0`` continuous time, ``dt = True`` discrete time
  with the period left open, ``dt > 0`` discrete with that period; ``dt = None`` (time base
  unspecified) is refused, the model needs to know which it is;
* a scipy ``signal.StateSpace``: continuous for ``lti``, discrete with ``dt`` for ``dlti``;
* a tuple ``(A, B, C, D)`` (discrete, period from ``sample_time``) or ``(A, B, C, D, dt)``
  with ``dt`` as python-control's; a plant may leave ``D`` out, ``(A, B, C)``; a controller
  without a known actuator map is ``(A, B)``.

The plant of the paper (eq. 1) has no feedthrough, ``y = C x + v``: a nonzero plant ``D``
is refused. A continuous controller is refused too: how a controller is discretised (ZOH,
Tustin, matched poles) fixes the state ``xc`` it runs on, which is what the audit is
about, so only its user can say; ``control.c2d(controller, Ts, method=...)`` as it is
implemented, then pass the discrete system.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from confaudit._validate import FloatArray, as_matrix, as_positive_float
from confaudit.errors import MissingDependencyError, ModelError

Role = Literal["plant", "controller"]
#: Relative disagreement tolerated between two stated sample periods.
SAMPLE_TIME_RTOL = 1e-9


class StateSpaceLike(Protocol):
    """What is read of a state-space object (python-control's or scipy's)."""

    @property
    def A(self) -> Any: ...
    @property
    def B(self) -> Any: ...
    @property
    def C(self) -> Any: ...
    @property
    def D(self) -> Any: ...


#: A state-space object, or a tuple of arrays (see the module docstring).
SystemLike = StateSpaceLike | Sequence[Any]


@dataclass(frozen=True, eq=False)
class System:
    """One system as read: its matrices and its time base.

    ``C`` and ``D`` are ``None`` only for a controller given as ``(A, B)``; a plant's ``D``
    is not kept (it was checked to be zero). ``dt`` is the discrete period when the system
    states one, else ``None`` (continuous, or discrete with the period left open).
    """

    role: Role
    A: FloatArray
    B: FloatArray
    C: FloatArray | None
    D: FloatArray | None
    continuous: bool
    dt: float | None


def read_system(system: SystemLike, role: Role) -> System:
    """Read ``system`` (the ``role`` of the loop) as arrays and a time base.

    Raises
    ------
    ModelError
        Naming ``role``: not a state-space system, malformed matrices, a time base that
        is unspecified or invalid, a nonzero plant ``D``, a continuous controller.
    """
    if isinstance(system, tuple | list):
        parts, dt_value, dt_key = _tuple_parts(system, role)
    elif all(hasattr(system, k) for k in ("A", "B", "C", "D")):
        parts = [getattr(system, k) for k in ("A", "B", "C", "D")]
        dt_value, dt_key = _object_dt(system), f"{role}.dt"
    else:
        raise ModelError(
            f"{role}: expected a state-space system (an object with A, B, C, D and dt, such as "
            f"control.StateSpace) or a tuple (A, B, C, D[, dt]), got {type(system).__name__}"
            + _transfer_function_hint(system)
        )
    continuous, dt = _time_base(dt_value, dt_key)
    A = as_matrix(parts[0], f"{role}.A")
    n = A.shape[0]
    if A.shape[1] != n:
        raise ModelError(f"{role}.A: must be square, got {A.shape[0]}x{A.shape[1]}")
    B = as_matrix(parts[1], f"{role}.B", n, None)
    C = as_matrix(parts[2], f"{role}.C", None, n) if len(parts) > 2 else None
    D = _feedthrough(parts[3], role, C, B) if len(parts) > 3 and C is not None else None
    if role == "plant":
        if C is None:  # pragma: no cover - _tuple_parts asks a plant for C
            raise ModelError("plant.C: missing")
        if D is not None and np.any(D != 0.0):
            raise ModelError(
                "plant.D: must be zero: the plant of the paper (eq. 1) has no feedthrough, "
                f"y = C x + v (largest |D| entry {float(np.max(np.abs(D))):.6g})"
            )
        D = None
    elif continuous:
        raise ModelError(
            "controller: continuous time (dt = 0) is refused: how a controller is discretised "
            "(ZOH, Tustin, matched poles) fixes the state xc it runs on, which is what the "
            "audit is about; discretise it as it is implemented, e.g. "
            "control.c2d(controller, Ts, method='tustin'), and pass the discrete system"
        )
    elif C is not None and D is None:
        D = np.zeros((C.shape[0], B.shape[1]))
    return System(role, A, B, C, D, continuous, dt)


def common_sample_time(given: float | None, plant: System | None, controller: System) -> float:
    """The loop's sample period: ``given``, else the period the systems state.

    Every stated period (discrete ``dt``) must agree with ``given`` and with each other
    (to a relative ``1e-9``); ``given`` wins, else the first stated one.

    Raises
    ------
    ModelError
        Periods that disagree, or no period at all.
    """
    stated = [
        (f"{s.role}.dt", s.dt) for s in (plant, controller) if s is not None and s.dt is not None
    ]
    if given is not None:
        ts = as_positive_float(given, "sample_time")
        ref = "sample_time"
    elif stated:
        ref, ts = stated[0]
    else:
        raise ModelError(
            "sample_time: needed (a continuous plant is discretised by ZOH at the sample "
            "time; tuples without dt and dt=True systems state no period)"
        )
    for key, period in stated:
        if abs(period - ts) > SAMPLE_TIME_RTOL * ts:
            raise ModelError(f"{key}: {period!r} disagrees with {ref} = {ts!r}")
    return ts


def to_control(A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, dt: float) -> Any:
    """A python-control ``StateSpace`` (discrete, period ``dt``) of the given matrices.

    Raises
    ------
    MissingDependencyError
        python-control is not installed (``pip install 'confaudit[control]'``).
    """
    try:
        import control
    except ImportError:
        raise MissingDependencyError(
            "python-control is not installed: pip install 'confaudit[control]'"
        ) from None
    return control.ss(np.array(A), np.array(B), np.array(C), np.array(D), dt)


def _tuple_parts(system: Sequence[Any], role: Role) -> tuple[list[Any], object, str]:
    """The matrices of a tuple and its ``dt`` (``True``, discrete, when it has none)."""
    allowed = (3, 4, 5) if role == "plant" else (2, 4, 5)
    if len(system) not in allowed:
        first = "(A, B, C)" if role == "plant" else "(A, B)"
        raise ModelError(
            f"{role}: a tuple of {len(system)} items; expected {first}, (A, B, C, D) "
            "or (A, B, C, D, dt)"
        )
    parts = list(system[:4])
    if len(system) == 5:
        return parts, system[4], f"{role}.dt"
    return parts, True, f"{role}.dt"


def _object_dt(system: object) -> object:
    """python-control's ``dt``; scipy's continuous ``lti`` says ``dt = None`` but is continuous."""
    if any(
        c.__name__ == "lti" and c.__module__.startswith("scipy.signal")
        for c in type(system).__mro__
    ):
        return 0
    return getattr(system, "dt", 0)


def _time_base(dt: object, key: str) -> tuple[bool, float | None]:
    """``(continuous, stated period)`` of a python-control ``dt``."""
    if dt is True:
        return False, None
    if dt is None:
        raise ModelError(
            f"{key}: the time base is unspecified (dt=None); give dt=0 for continuous time, "
            "True or the sample period for discrete time"
        )
    if isinstance(dt, bool) or not isinstance(dt, int | float | np.integer | np.floating):
        raise ModelError(f"{key}: expected 0, True or a sample period, got {dt!r}")
    value = float(dt)
    if value == 0.0:
        return True, None
    if not math.isfinite(value) or value < 0.0:
        raise ModelError(f"{key}: must be 0 (continuous) or a period > 0, got {dt!r}")
    return False, value


def _feedthrough(value: Any, role: Role, C: FloatArray, B: FloatArray) -> FloatArray:
    """``D`` as an ``n_out x n_in`` matrix; a bare ``0`` stands for the zero matrix."""
    shape = (C.shape[0], B.shape[1])
    if np.ndim(value) == 0 and not isinstance(value, bool | str):
        try:
            zero = float(value) == 0.0
        except (TypeError, ValueError):
            zero = False
        if zero:
            return np.zeros(shape)
    return as_matrix(value, f"{role}.D", *shape)


def _transfer_function_hint(system: object) -> str:
    if hasattr(system, "num") and hasattr(system, "den"):
        return (
            " (a transfer function: its state coordinates are not unique, and the audit is "
            "about the controller state; give the state-space realisation that runs)"
        )
    return ""
