"""Which channels the attacker taps, and what it sees (paper Sections 2.1, 3).

The paper's attacker hears every sensor row of ``y`` and no actuator row of ``u``
(Assumption 4) and predicts (Assumption 5). A general attacker taps a subset ``S`` of the
sensor rows and a subset ``T`` of the actuator rows of ``u = Cc xc + Dc y`` and sees::

    m(k) = H z(k) + G v(k),   H = [S C, 0; T Dc C, T Cc],   G = [S; T Dc]

(``S``, ``T`` here are the 0/1 selection matrices of the tapped rows). The closed loop of
eq. (3), ``z(k+1) = Az' z(k) + xi(k)`` with ``xi = [w + B Dc v; Bc v + nu]``, has noise
correlated with ``G v(k)``. With ``eps = [w; v; nu]`` standardised (``eps ~ N(0, I)``)::

    [xi; G v] = [L_xi; L_v] eps,   Q' = L_xi L_xi^T,   Sm = L_xi L_v^T,   Rm = L_v L_v^T

``Rm = G Sv G^T`` is singular whenever a combination of the tapped rows carries no
noise (``Dc = 0`` and an actuator tapped: ``u = Cc xc`` exactly). Nothing here or in the
recursions inverts it: see :mod:`confaudit.maths.taprecursion`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np

from confaudit import limits
from confaudit._validate import FloatArray, frozen
from confaudit.errors import ModelError
from confaudit.maths.closedloop import ClosedLoop
from confaudit.model.channels import channel_names, resolve_channels
from confaudit.model.records import Model

#: Fixed lag of the smoother when none is given (``--lag``).
DEFAULT_LAG = 50
#: Longest lag accepted (the smoother's cost grows linearly with it): the bound of
#: :mod:`confaudit.limits`.
MAX_LAG = limits.MAX_LAG


class Estimate(StrEnum):
    """What the attacker computes from the tapped channels ``m``.

    ``predictor``: ``xc(k)`` from ``m(0..k-1)`` (the paper's, Assumption 5);
    ``filter``: from ``m(0..k)``; ``smoother``: from ``m(0..k+L)``, fixed lag ``L``
    (someone holding the recording).
    """

    PREDICTOR = "predictor"
    FILTER = "filter"
    SMOOTHER = "smoother"


@dataclass(frozen=True)
class Access:
    """An attacker: tapped sensor rows, tapped actuator rows (0-based), estimate, lag.

    ``lag`` is only meaningful for the smoother (it is kept as given otherwise, and
    reported as null). Indices are sorted and unique after construction.
    """

    sensors: tuple[int, ...]
    actuators: tuple[int, ...] = ()
    estimate: Estimate = Estimate.PREDICTOR
    lag: int = DEFAULT_LAG

    def __post_init__(self) -> None:
        object.__setattr__(self, "sensors", _indices(self.sensors, "sensors"))
        object.__setattr__(self, "actuators", _indices(self.actuators, "actuators"))
        object.__setattr__(self, "estimate", Estimate(self.estimate))
        if isinstance(self.lag, bool) or not isinstance(self.lag, int | np.integer):
            raise ModelError(f"expected an integer, got {self.lag!r}", parameter="lag")
        if not 0 <= int(self.lag) <= MAX_LAG:
            raise ModelError(f"must be between 0 and {MAX_LAG}, got {self.lag}", parameter="lag")
        object.__setattr__(self, "lag", int(self.lag))

    @classmethod
    def paper(cls, n_y: int) -> Access:
        """The paper's attacker: every sensor, no actuator, the one-step predictor."""
        return cls(tuple(range(n_y)))

    def with_(self, **changes: Any) -> Access:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @property
    def effective_lag(self) -> int | None:
        """The lag if the attacker smooths, else ``None``."""
        return self.lag if self.estimate is Estimate.SMOOTHER else None

    def is_paper(self, n_y: int) -> bool:
        """True for the paper's attacker (Assumptions 4 and 5 hold)."""
        return (
            self.sensors == tuple(range(n_y))
            and not self.actuators
            and self.estimate is Estimate.PREDICTOR
        )

    def all_sensors(self, n_y: int) -> bool:
        return self.sensors == tuple(range(n_y))

    def check(self, model: Model) -> None:
        """Raise :class:`ModelError` unless the tapped rows exist in ``model``."""
        n_y = model.controller.n_y
        bad = [i for i in self.sensors if i >= n_y]
        if bad:
            raise ModelError(
                f"row {bad[0]} out of range (the model has {n_y})", parameter="sensors"
            )
        if self.actuators:
            n_u = model.controller.n_u
            if n_u is None:
                raise ModelError(
                    "the model has no actuator map (controller.C, controller.D) to tap",
                    parameter="actuators",
                )
            bad = [i for i in self.actuators if i >= n_u]
            if bad:
                raise ModelError(
                    f"row {bad[0]} out of range (the model has {n_u})", parameter="actuators"
                )

    def label(self, sensor_names: Iterable[str] = (), actuator_names: Iterable[str] = ()) -> str:
        """A short human label, e.g. ``filter on y[0,1] + u[1]``."""
        s_names, a_names = list(sensor_names), list(actuator_names)
        parts = []
        if self.sensors:
            parts.append(_channels("y", self.sensors, s_names))
        if self.actuators:
            parts.append(_channels("u", self.actuators, a_names))
        taps = " + ".join(parts) if parts else "no channel"
        what = str(self.estimate)
        if self.estimate is Estimate.SMOOTHER:
            what += f" (lag {self.lag})"
        return f"{what} on {taps}"

    def to_json(self) -> dict[str, Any]:
        """The ``access`` object of the JSON outputs."""
        return {
            "sensors": list(self.sensors),
            "actuators": list(self.actuators),
            "estimate": str(self.estimate),
            "lag": self.effective_lag,
        }


def _indices(values: Iterable[int], what: str) -> tuple[int, ...]:
    out = set()
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ModelError(f"expected 0-based row indices, got {v!r}", parameter=what)
        out.add(int(v))
    return tuple(sorted(out))


def _channels(symbol: str, idx: tuple[int, ...], names: list[str]) -> str:
    if names and all(i < len(names) for i in idx):
        return ", ".join(names[i] for i in idx)
    return f"{symbol}[{','.join(str(i) for i in idx)}]"


@dataclass(frozen=True)
class AccessRequest:
    """An attacker as the user writes it (strings or index lists; ``None``: default)."""

    sensors: str | tuple[int, ...] | None = None
    actuators: str | tuple[int, ...] | None = None
    estimate: Estimate | str = Estimate.PREDICTOR
    lag: int = DEFAULT_LAG

    def resolve(self, model: Model) -> Access:
        """The :class:`Access` this names in ``model``.

        Raises
        ------
        ModelError
            An unknown channel, a row out of range, actuator rows without an actuator map.
        """
        names_y, names_u = channel_names(model)
        c = model.controller
        sensors = resolve_channels(
            self.sensors, c.n_y, names_y, parameter="sensors", default_all=True
        )
        wanted = self.actuators
        if (
            c.n_u is None
            and wanted is not None
            and str(wanted).strip().lower() not in ("none", "", "()")
        ):
            raise ModelError(
                "the model has no actuator map (controller.C, controller.D) to tap",
                parameter="actuators",
            )
        actuators = resolve_channels(
            wanted, c.n_u or 0, names_u, parameter="actuators", default_all=False
        )
        access = Access(sensors, actuators, Estimate(self.estimate), self.lag)
        access.check(model)
        return access


@dataclass(frozen=True, eq=False)
class TapModel:
    """The measurement model of one tap set over the closed loop (module docstring).

    Attributes
    ----------
    H, L_v
        ``m = H z + L_v eps`` (``L_v = G Sv^1/2`` padded with zeros for ``w``, ``nu``).
    L_xi
        ``xi = L_xi eps``.
    R, S
        ``Rm = L_v L_v^T`` (possibly singular) and ``Sm = E[xi (G v)^T] = L_xi L_v^T``.
    scale
        Per tapped row, its prior innovation variance ``(H Sigma0 H^T + Rm)_ii``: the unit
        in which a pivot of the innovation covariance counts as zero.
    """

    access: Access
    n_x: int
    n_c: int
    Az_prime: FloatArray
    Q_prime: FloatArray
    Sigma0: FloatArray
    H: FloatArray
    L_xi: FloatArray
    L_v: FloatArray
    R: FloatArray
    S: FloatArray
    scale: FloatArray

    @property
    def n_z(self) -> int:
        return self.n_x + self.n_c

    @property
    def n_m(self) -> int:
        return int(self.H.shape[0])

    @property
    def controller_block(self) -> slice:
        return slice(self.n_x, self.n_x + self.n_c)

    @property
    def prior_trace(self) -> float:
        blk = self.controller_block
        return float(np.trace(self.Sigma0[blk, blk]))

    @property
    def noise_free_rows(self) -> int:
        """Dimension of the null space of ``Rm``: combinations of ``m`` without noise."""
        if self.n_m == 0:
            return 0
        w = np.linalg.eigvalsh(self.R)
        top = max(float(np.max(np.abs(w))), float(np.max(self.scale)), np.finfo(float).tiny)
        return int(np.sum(w <= 1e-12 * top))


@dataclass(frozen=True)
class CrossCheck:
    """A verdict's limit recomputed by a second method.

    ``agrees`` is ``None`` when the method does not apply (``note`` says why); else whether
    both limits agree to ``tolerance`` (absolute, in the units of ``tr Sc``).
    """

    method: str
    attacker_error_trace: float | None
    agrees: bool | None
    tolerance: float | None
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "attacker_error_trace": self.attacker_error_trace,
            "agrees": self.agrees,
            "tolerance": self.tolerance,
            "note": self.note,
        }


def psd_sqrt(M: FloatArray) -> FloatArray:
    """A factor ``F`` with ``F F^T = M`` for a PSD ``M`` (eigen-decomposition, clipped)."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return np.asarray(V * np.sqrt(np.clip(w, 0.0, None)), dtype=np.float64)


def tap_model(model: Model, closed: ClosedLoop, access: Access) -> TapModel:
    """Build the measurement model of ``access`` (see the module docstring).

    Raises
    ------
    ModelError
        The model has no plant or actuator map, the closed loop is unstable (no
        ``Sigma0``), or a tapped row does not exist.
    """
    access.check(model)
    plant, ctrl = model.plant, model.controller
    if plant is None or ctrl.C is None or ctrl.D is None:
        raise ModelError("plant: the attacker's measurement model needs the plant and C, D")
    if closed.Sigma0 is None:
        raise ModelError("controller: the closed loop is unstable, no stationary Sigma0")
    n_x, n_c, n_y, n_u = plant.n_x, ctrl.n_c, plant.n_y, plant.n_u
    C, Cc, Dc = plant.C, ctrl.C, ctrl.D
    Es = np.eye(n_y)[list(access.sensors)]
    Et = np.eye(n_u)[list(access.actuators)]
    H = np.vstack(
        [
            np.hstack([Es @ C, np.zeros((Es.shape[0], n_c))]),
            np.hstack([Et @ Dc @ C, Et @ Cc]),
        ]
    )
    G = np.vstack([Es, Et @ Dc])
    Snu = ctrl.Sigma_nu if ctrl.Sigma_nu is not None else np.zeros((n_c, n_c))
    Wh = psd_sqrt(plant.Sigma_w)
    Vh = psd_sqrt(plant.Sigma_v)
    Nh = psd_sqrt(Snu)
    B = plant.B
    L_xi = np.block(
        [
            [Wh, B @ Dc @ Vh, np.zeros((n_x, n_c))],
            [np.zeros((n_c, n_x)), ctrl.B @ Vh, Nh],
        ]
    )
    L_v = np.hstack([np.zeros((H.shape[0], n_x)), G @ Vh, np.zeros((H.shape[0], n_c))])
    R = L_v @ L_v.T
    S = L_xi @ L_v.T
    Sigma0 = np.array(closed.Sigma0)
    scale = np.diag(H @ Sigma0 @ H.T + R).copy()
    return TapModel(
        access=access,
        n_x=n_x,
        n_c=n_c,
        Az_prime=frozen(closed.Az_prime),
        Q_prime=frozen(closed.Q_prime),
        Sigma0=frozen(Sigma0),
        H=frozen(H),
        L_xi=frozen(L_xi),
        L_v=frozen(L_v),
        R=frozen(0.5 * (R + R.T)),
        S=frozen(S),
        scale=frozen(scale),
    )
