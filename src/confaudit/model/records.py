"""Plant, controller and model records (paper Section 2.1).

Plant (eq. 1)::

    x(k+1) = A x(k) + B u(k) + w(k),   y(k) = C x(k) + v(k)

Controller (eq. 2, with the defence noise of Section 4.1)::

    xc(k+1) = Ac xc(k) + Bc (y(k) - y_offset) + nu(k),   u(k) = Cc xc(k) + Dc (y(k) - y_offset)

All records are frozen and validated on construction; arrays are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, cast, get_args

import numpy as np
import numpy.typing as npt
import scipy.linalg

from confaudit._validate import (
    FloatArray,
    as_covariance,
    as_matrix,
    as_vector,
)
from confaudit.errors import ModelError
from confaudit.limits import MAX_ENTRY, check_sample_time
from confaudit.model._display import html_block, num, text_repr
from confaudit.model.reference import Reference

if TYPE_CHECKING:
    from confaudit.model.actuator_limits import ActuatorLimits
    from confaudit.model.statespace import SystemLike


@dataclass(frozen=True, eq=False)
class Plant:
    """Discrete-time plant of eq. (1) with its noise covariances.

    ``outputs`` and ``inputs`` optionally name the components of ``y`` and ``u`` (the
    model file's ``[plant] outputs``/``inputs``): labels for logs, reports and recordings;
    a trailing ``[unit]`` in a name is its unit (``"h1 [cm]"``).
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    Sigma_w: FloatArray
    Sigma_v: FloatArray
    outputs: tuple[str, ...] | None = None
    inputs: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "plant.A")
        n = A.shape[0]
        if A.shape[1] != n:
            raise ModelError(f"plant.A: must be square, got {A.shape[0]}x{A.shape[1]}")
        B = as_matrix(self.B, "plant.B", n, None)
        C = as_matrix(self.C, "plant.C", None, n)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "Sigma_w", as_covariance(self.Sigma_w, "plant.Sigma_w", n))
        object.__setattr__(
            self, "Sigma_v", as_covariance(self.Sigma_v, "plant.Sigma_v", C.shape[0], definite=True)
        )
        object.__setattr__(self, "outputs", _names(self.outputs, "plant.outputs", C.shape[0]))
        object.__setattr__(self, "inputs", _names(self.inputs, "plant.inputs", B.shape[1]))

    @property
    def n_x(self) -> int:
        return int(self.A.shape[0])

    @property
    def n_u(self) -> int:
        return int(self.B.shape[1])

    @property
    def n_y(self) -> int:
        return int(self.C.shape[0])


def _names(value: Any, where: str, n: int) -> tuple[str, ...] | None:
    """``value`` as ``n`` component names (or ``None``)."""
    if value is None:
        return None
    if isinstance(value, str) or not isinstance(value, list | tuple):
        raise ModelError(f"{where}: must be a list of {n} strings")
    if not all(isinstance(v, str) and v.strip() for v in value):
        raise ModelError(f"{where}: every name must be a non-empty string")
    if len(value) != n:
        raise ModelError(f"{where}: has {len(value)} names but there are {n} components")
    return tuple(value)


def split_unit(name: str) -> tuple[str, str]:
    """``"h1 [cm]"`` -> ``("h1 [cm]", "cm")``: the name kept whole, the unit from its
    trailing brackets (``""`` without, and for an index such as ``T[0]``)."""
    text = name.rstrip()
    if text.endswith("]") and "[" in text:
        unit = text[text.rindex("[") + 1 : -1].strip()
        return name, "" if unit.isdigit() else unit
    return name, ""


StateBasis = Literal["model", "identified"]


@dataclass(frozen=True, eq=False)
class Controller:
    """Output-feedback controller of eq. (2).

    ``C`` and ``D`` are ``None`` when the actuator map is unknown: the controller
    state can still be audited, the actuator signal cannot.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray | None = None
    D: FloatArray | None = None
    Sigma_nu: FloatArray | None = None
    y_offset: FloatArray | None = None
    #: ``identified``: a realization found from ``y`` and ``u`` alone, whose state is
    #: defined only up to a change of basis (compare ``Cc xc``, never ``xc`` entrywise).
    state_basis: StateBasis = "model"

    def __post_init__(self) -> None:
        if self.state_basis not in get_args(StateBasis):
            raise ModelError(
                f"controller.state_basis: expected model or identified, got {self.state_basis!r}"
            )
        A = as_matrix(self.A, "controller.A")
        n = A.shape[0]
        if A.shape[1] != n:
            raise ModelError(f"controller.A: must be square, got {A.shape[0]}x{A.shape[1]}")
        B = as_matrix(self.B, "controller.B", n, None)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        if (self.C is None) != (self.D is None):
            missing = "controller.D" if self.D is None else "controller.C"
            raise ModelError(f"{missing}: give both controller.C and controller.D, or neither")
        if self.C is not None and self.D is not None:
            C = as_matrix(self.C, "controller.C", None, n)
            object.__setattr__(self, "C", C)
            object.__setattr__(self, "D", as_matrix(self.D, "controller.D", C.shape[0], B.shape[1]))
        if self.Sigma_nu is not None:
            object.__setattr__(
                self, "Sigma_nu", as_covariance(self.Sigma_nu, "controller.Sigma_nu", n)
            )
        if self.y_offset is not None:
            object.__setattr__(
                self, "y_offset", as_vector(self.y_offset, "controller.y_offset", B.shape[1])
            )

    @property
    def n_c(self) -> int:
        return int(self.A.shape[0])

    @property
    def n_y(self) -> int:
        return int(self.B.shape[1])

    @property
    def n_u(self) -> int | None:
        return None if self.C is None else int(self.C.shape[0])

    @property
    def has_actuator_map(self) -> bool:
        return self.C is not None

    @property
    def defended(self) -> bool:
        """True when the controller injects noise with a nonzero covariance (Section 4.1)."""
        return self.Sigma_nu is not None and bool(np.any(self.Sigma_nu != 0.0))


@dataclass(frozen=True, eq=False)
class Model:
    """A closed loop as a model file describes it: controller, optional plant, ``Ts``."""

    sample_time: float
    controller: Controller
    plant: Plant | None = None
    name: str | None = field(default=None)
    #: The controller's reference input ``r`` and its model (the model file's
    #: ``[reference]``), or ``None``.
    reference: Reference | None = None
    #: The ``[actuator_limits]`` table (:mod:`confaudit.model.actuator_limits`), or None.
    actuator_limits: ActuatorLimits | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        object.__setattr__(self, "sample_time", check_sample_time(self.sample_time))
        p, c = self.plant, self.controller
        if self.reference is not None:
            self.reference.check_against(c.n_c, c.n_u)
        if p is None:
            return
        if c.n_y != p.n_y:
            raise ModelError(f"controller.B: has {c.n_y} columns but the plant has {p.n_y} outputs")
        if c.C is not None and c.D is not None and c.C.shape[0] != p.n_u:
            raise ModelError(
                f"controller.C: has {c.C.shape[0]} rows but the plant has {p.n_u} inputs"
            )

    @property
    def has_plant(self) -> bool:
        return self.plant is not None

    def _display_rows(self) -> list[tuple[str, str]]:
        c, p = self.controller, self.plant
        rows = [
            ("sample time", f"{self.sample_time:g} s"),
            (
                "controller",
                f"n_c = {c.n_c} states, n_y = {c.n_y} inputs, n_u = {num(c.n_u)} outputs",
            ),
            ("controller noise", "Sigma_nu (defended)" if c.defended else "none"),
        ]
        if self.reference is not None:
            rows.append(("setpoint", f"r with {self.reference.n_r} inputs ([reference])"))
        if p is None:
            rows.append(("plant", "none (a controller-only model)"))
        else:
            rows.append(
                ("plant", f"n_x = {p.n_x} states, n_u = {p.n_u} inputs, n_y = {p.n_y} outputs")
            )
            if p.outputs:
                rows.append(("outputs", ", ".join(p.outputs)))
        return rows

    def __repr__(self) -> str:
        return text_repr("Model", repr(self.name) if self.name else "unnamed", self._display_rows())

    def _repr_html_(self) -> str:
        what = "a closed loop" if self.has_plant else "a controller without its plant"
        return html_block(f"Model {self.name or '(unnamed)'}", f"{what}.", self._display_rows())

    def with_controller(self, controller: Controller, name: str | None = None) -> Model:
        """The same loop with another controller (e.g. with a defence ``Sigma_nu``)."""
        return Model(
            self.sample_time,
            controller,
            self.plant,
            self.name if name is None else name,
            self.reference,
            actuator_limits=self.actuator_limits,
        )

    @classmethod
    def from_statespace(
        cls,
        plant: SystemLike | None,
        controller: SystemLike,
        *,
        sample_time: float | None = None,
        Sigma_w: npt.ArrayLike | None = None,
        Sigma_v: npt.ArrayLike | None = None,
        Sigma_nu: npt.ArrayLike | None = None,
        y_offset: npt.ArrayLike | None = None,
        name: str | None = None,
    ) -> Model:
        """The loop of a plant and a controller given as state-space systems.

        Parameters
        ----------
        plant
            A python-control ``StateSpace`` (or scipy ``signal.StateSpace``), or a tuple
            ``(A, B, C[, D][, dt])`` (see :mod:`confaudit.model.statespace`); ``None`` for a
            controller-only model. Continuous time (``dt = 0``) is discretised by ZOH at
            ``sample_time`` (:func:`zoh`, as ``continuous = true`` in a model file). ``D``
            must be zero: the plant of eq. (1) has no feedthrough.
        controller
            The same kinds, in discrete time: a continuous controller is refused, since
            how it is discretised (ZOH, Tustin, ...) fixes the state ``xc`` the audit is
            about; discretise it as implemented (``control.c2d``). ``(A, B)`` gives a
            controller whose actuator map is unknown.
        sample_time
            Seconds; may be left out when a system states its period (``dt > 0``), and must
            agree with every stated period.
        Sigma_w, Sigma_v
            Covariances of the discrete-time plant noise ``w(k)``, ``v(k)`` of eq. (1) (not
            continuous spectral densities); required with a plant.
        Sigma_nu, y_offset, name
            As in the model file: the controller's noise (Section 4.1), its operating point,
            the model's name.

        Raises
        ------
        ModelError
            Naming the key: a system that is not one, a nonzero plant ``D``, a continuous
            controller, sample periods that disagree or are missing, dimensions that do not
            fit, covariances missing or not symmetric PSD.
        """
        from confaudit.model.statespace import common_sample_time, read_system

        p = None if plant is None else read_system(plant, "plant")
        c = read_system(controller, "controller")
        ts = common_sample_time(sample_time, p, c)
        plant_record = None
        if p is not None:
            for key, value in (("Sigma_w", Sigma_w), ("Sigma_v", Sigma_v)):
                if value is None:
                    raise ModelError(f"plant.{key}: missing (the plant's noise covariance)")
            A, B = zoh(p.A, p.B, ts) if p.continuous else (p.A, p.B)
            # read_system gives a plant its C; the records coerce and validate the rest
            plant_record = Plant(
                A, B, cast(FloatArray, p.C), cast(FloatArray, Sigma_w), cast(FloatArray, Sigma_v)
            )
        elif Sigma_w is not None or Sigma_v is not None:
            raise ModelError("plant.Sigma_w: given, but there is no plant")
        ctrl = Controller(
            c.A, c.B, c.C, c.D, cast(FloatArray | None, Sigma_nu), cast(FloatArray | None, y_offset)
        )
        return cls(ts, ctrl, plant_record, name)

    def to_statespace(self) -> tuple[Any, Any]:
        """``(plant, controller)`` as python-control ``StateSpace`` objects.

        Both discrete with ``dt = sample_time``; the plant's ``D`` is zero; ``plant`` is
        ``None`` for a controller-only model. The covariances, ``y_offset`` and the name
        are not part of a ``StateSpace``: give them back to :meth:`from_statespace`.

        Raises
        ------
        ModelError
            The controller has no actuator map (``C``, ``D``).
        MissingDependencyError
            python-control is not installed (``pip install 'confaudit[control]'``).
        """
        from confaudit.model.statespace import to_control

        c, p, ts = self.controller, self.plant, self.sample_time
        if c.C is None or c.D is None:
            raise ModelError("controller.C: no actuator map (C, D): not a state-space system")
        plant = None if p is None else to_control(p.A, p.B, p.C, np.zeros((p.n_y, p.n_u)), ts)
        return plant, to_control(c.A, c.B, c.C, c.D, ts)


def observer_based_controller(
    plant: Plant, K: npt.ArrayLike, L: npt.ArrayLike, *, key: str = "controller"
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Matrices of the observer-based controller of Section 2.1.

    ``Ac = A - B K - L C``, ``Bc = L``, ``Cc = -K``, ``Dc = 0``.
    """
    K_ = as_matrix(K, f"{key}.K", plant.n_u, plant.n_x)
    L_ = as_matrix(L, f"{key}.L", plant.n_x, plant.n_y)
    Ac = plant.A - plant.B @ K_ - L_ @ plant.C
    return Ac, np.array(L_), -K_, np.zeros((plant.n_u, plant.n_y))


def zoh(A: npt.ArrayLike, B: npt.ArrayLike, sample_time: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretisation of ``dx/dt = A x + B u``.

    ``expm([[A, B], [0, 0]] Ts) = [[Ad, Bd], [0, I]]``: the formula of scipy's
    ``signal.cont2discrete(method="zoh")``, with scipy's ``linalg.expm``, without importing
    ``scipy.signal`` (0.6 s at every start of the command line).
    """
    A_ = as_matrix(A, "plant.A")
    n = A_.shape[0]
    if A_.shape[1] != n:
        raise ModelError(f"plant.A: must be square, got {A_.shape[0]}x{A_.shape[1]}")
    B_ = as_matrix(B, "plant.B", n, None)
    m = B_.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A_
    M[:n, n:] = B_
    with np.errstate(all="ignore"):  # an overflow is judged below, not printed
        E = scipy.linalg.expm(M * sample_time)
    if not np.all(np.isfinite(E)) or np.max(np.abs(E)) > MAX_ENTRY:
        raise ModelError(
            f"plant.A: the continuous plant's exp(A Ts) overflows at sample_time {sample_time:g} s "
            "(the discretised plant has entries beyond 1e+100)"
        )
    return np.array(E[:n, :n]), np.array(E[:n, n:])
