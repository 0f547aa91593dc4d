"""A PID controller turned into the state-space controller of eq. (2).

The continuous parallel form, per error channel ``e = r - y``::

    u(s) = Kp e(s) + Ki e(s) / s + Kd s e(s) / (Tf s + 1)

(``Tf`` the derivative filter's time constant; MATLAB's and Simulink's filter coefficient
is ``N = 1 / Tf``). ``Kp``, ``Ki``, ``Kd`` are ``m x p`` gains: diagonal for one loop per
channel, full for a matrix PID. Each term is discretised as the code that runs it does,
by substituting ``s``:

=================  ==========================  ===================================
method             ``s`` becomes               ``1/s``, ``s/(Tf s + 1)`` become
=================  ==========================  ===================================
forward Euler      ``(z - 1) / Ts``            ``Ts/(z-1)``, ``(z-1)/(Tf (z-1) + Ts)``
backward Euler     ``(z - 1) / (Ts z)``        ``Ts z/(z-1)``, ``(z-1)/((Tf+Ts) z - Tf)``
Tustin             ``2 (z - 1) / (Ts (z+1))``  ``Ts (z+1)/(2 (z-1))``, ``2 (z-1)/((2 Tf+Ts) z - (2 Tf-Ts))``
=================  ==========================  ===================================

the transfer functions of python-control's ``c2d`` with ``method="euler"``,
``"backward_diff"`` and ``"tustin"``. Each scalar term is ``c / (z - a) + d`` with one
state; a gain ``K`` on it is factored ``K = U V`` (rank ``r``, by the SVD) so the term
takes ``r`` states (``x+ = a x + V e``, ``u = c U x + d K e``): the realization is
minimal, as the theory's Assumption on the controller asks. Derivative channels are
grouped by their ``Tf`` before the factoring.

The controller sees ``y`` (eq. 2), so ``Bc = -Be`` and ``Dc = -De`` of the ``e -> u``
system; a setpoint enters as ``Er = Be``, ``Fr = De`` (:mod:`confaudit.model.reference`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import ModelError

Discretisation = Literal["forward-euler", "backward-euler", "tustin"]
DISCRETISATIONS: tuple[str, ...] = get_args(Discretisation)

#: Singular values of a gain below this fraction of its largest are rank-deficient.
RANK_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class PID:
    """A discrete PID of the module's form: gains ``m x p``, ``Tf`` one value per error
    channel (seconds, ``0`` for an unfiltered derivative)."""

    Kp: FloatArray
    Ki: FloatArray
    Kd: FloatArray
    Tf: FloatArray
    discretisation: Discretisation

    def __post_init__(self) -> None:
        shapes = {k: np.shape(getattr(self, k)) for k in ("Kp", "Ki", "Kd")}
        if len(set(shapes.values())) != 1 or len(shapes["Kp"]) != 2:
            sizes = ", ".join(f"{k} {s[0]}x{s[1]}" for k, s in shapes.items() if len(s) == 2)
            raise ModelError(f"pid.Ki: the gains must have one shape m x p, got {sizes}")
        p = shapes["Kp"][1]
        if np.shape(self.Tf) != (p,):
            raise ModelError(f"pid.Tf: expected {p} values, one per error channel")
        if self.discretisation not in DISCRETISATIONS:
            raise ModelError(
                f"pid.discretisation: expected one of {', '.join(DISCRETISATIONS)}, "
                f"got {self.discretisation!r}"
            )
        for key in ("Kp", "Ki", "Kd", "Tf"):
            object.__setattr__(self, key, frozen(np.array(getattr(self, key), dtype=float)))
        if np.any(self.Tf < 0) or not np.all(np.isfinite(self.Tf)):
            raise ModelError("pid.Tf: the derivative filter's time constant must be >= 0")
        if not np.any(self.Ki) and not np.any(self.Kd):
            raise ModelError(
                "pid.Ki: with Ki = Kd = 0 the controller has no state: nothing to audit"
            )
        used = np.any(self.Kd != 0.0, axis=0)
        if self.discretisation == "forward-euler" and np.any(used & (self.Tf == 0.0)):
            raise ModelError(
                "pid.Tf: an unfiltered derivative has no forward-Euler form (it would need "
                "the next sample); give Tf > 0 (or N) or another discretisation"
            )

    @property
    def n_u(self) -> int:
        return int(self.Kp.shape[0])

    @property
    def n_e(self) -> int:
        return int(self.Kp.shape[1])


@dataclass(frozen=True, eq=False)
class ErrorFeedback:
    """The discrete ``e -> u`` system of a PID: ``x+ = A x + B e``, ``u = C x + D e``."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray


def integrator_term(method: Discretisation, ts: float) -> tuple[float, float]:
    """``(a, d)`` of ``1/s`` discretised: ``Ts/(z - a) + d``, ``a = 1``."""
    d = {"forward-euler": 0.0, "backward-euler": ts, "tustin": ts / 2.0}[method]
    return 1.0, d


def derivative_term(method: Discretisation, ts: float, tf: float) -> tuple[float, float, float]:
    """``(a, c, d)`` of ``s / (Tf s + 1)`` discretised: ``c / (z - a) + d``."""
    if method == "forward-euler":
        a, g = 1.0 - ts / tf, 1.0 / tf
    elif method == "backward-euler":
        a, g = tf / (tf + ts), 1.0 / (tf + ts)
    else:
        a, g = (2.0 * tf - ts) / (2.0 * tf + ts), 2.0 / (2.0 * tf + ts)
    # (z - 1) g / (z - a) = g + g (a - 1) / (z - a)
    return a, g * (a - 1.0), g


def _factor(K: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``K = U V`` with ``r = rank K`` columns of ``U`` (singular values split evenly)."""
    u, s, vt = np.linalg.svd(K, full_matrices=False)
    keep = s > RANK_RTOL * (s[0] if s.size else 0.0)
    root = np.sqrt(s[keep])
    return u[:, keep] * root, root[:, None] * vt[keep]


def error_feedback(pid: PID, sample_time: float) -> ErrorFeedback:
    """The minimal discrete state-space form of ``pid`` from ``e`` to ``u`` (module
    docstring): integrator states first, then one block per derivative filter ``Tf``."""
    ts = float(sample_time)
    m, p = pid.n_u, pid.n_e
    blocks_a: list[FloatArray] = []
    blocks_b: list[FloatArray] = []
    blocks_c: list[FloatArray] = []
    D = np.array(pid.Kp, dtype=float)
    a_i, d_i = integrator_term(pid.discretisation, ts)
    if np.any(pid.Ki):
        U, V = _factor(pid.Ki)
        blocks_a.append(a_i * np.eye(U.shape[1]))
        blocks_b.append(ts * V)
        blocks_c.append(U)
        D = D + d_i * pid.Ki
    for tf in np.unique(pid.Tf):
        cols = (pid.Tf == tf) & np.any(pid.Kd != 0.0, axis=0)
        if not np.any(cols):
            continue
        Kd = np.where(cols[None, :], pid.Kd, 0.0)
        a, c, d = derivative_term(pid.discretisation, ts, float(tf))
        U, V = _factor(Kd)
        blocks_a.append(a * np.eye(U.shape[1]))
        blocks_b.append(V)
        blocks_c.append(c * U)
        D = D + d * Kd
    n = sum(b.shape[0] for b in blocks_a)
    A = np.zeros((n, n))
    i = 0
    for blk in blocks_a:
        k = blk.shape[0]
        A[i : i + k, i : i + k] = blk
        i += k
    B = np.vstack(blocks_b) if blocks_b else np.zeros((0, p))
    C = np.hstack(blocks_c) if blocks_c else np.zeros((m, 0))
    return ErrorFeedback(frozen(A), frozen(B), frozen(C), frozen(D))
