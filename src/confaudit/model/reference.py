"""A reference input (setpoint) ``r`` of the controller, and its model for an attacker
that does not know it.

The controller of eq. (2) with a reference::

    xc(k+1) = Ac xc(k) + Bc (y(k) - y_offset) + Er r(k) + nu(k)
    u(k)    = Cc xc(k) + Dc (y(k) - y_offset) + Fr r(k)

An attacker that knows ``r`` (a logged or published setpoint) has a known input: it shifts
the means of ``x`` and ``xc``, never their covariances. An attacker that does not know it
needs a model of it; the one stated here is linear and Gaussian::

    r(k+1) = Ar r(k) + q(k),   q ~ N(0, Sigma),   r(0) ~ N(mean, Sigma0)

(``Ar = I`` by default: a random walk of increment covariance ``Sigma``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from confaudit._validate import FloatArray, as_covariance, as_matrix
from confaudit.errors import ModelError


@dataclass(frozen=True, eq=False)
class Reference:
    """``Er``, ``Fr`` and the model of ``r`` (module docstring).

    ``F`` is ``None`` when the controller has no actuator map; ``Sigma`` is ``None`` when
    no model of ``r`` is stated (the attacker that does not know ``r`` is then not judged);
    ``Sigma0`` is ``None`` for the stationary spread of a stable ``Ar``.
    """

    E: FloatArray
    F: FloatArray | None = None
    A: FloatArray | None = None
    Sigma: FloatArray | None = None
    Sigma0: FloatArray | None = None

    def __post_init__(self) -> None:
        E = as_matrix(self.E, "reference.E")
        n_r = E.shape[1]
        object.__setattr__(self, "E", E)
        if self.F is not None:
            object.__setattr__(self, "F", as_matrix(self.F, "reference.F", None, n_r))
        A = np.eye(n_r) if self.A is None else as_matrix(self.A, "reference.A", n_r, n_r)
        object.__setattr__(self, "A", A)
        if self.Sigma is not None:
            object.__setattr__(self, "Sigma", as_covariance(self.Sigma, "reference.Sigma", n_r))
        if self.Sigma0 is not None:
            if self.Sigma is None:
                raise ModelError("reference.Sigma0: given without reference.Sigma")
            object.__setattr__(self, "Sigma0", as_covariance(self.Sigma0, "reference.Sigma0", n_r))
        elif self.Sigma is not None and not self.stationary:
            raise ModelError(
                "reference.Sigma0: missing (r(k+1) = A r(k) + q(k) with rho(A) >= 1, e.g. a "
                "random walk, has no stationary spread: give the covariance of r(0))"
            )

    @property
    def n_r(self) -> int:
        return int(self.E.shape[1])

    @property
    def stationary(self) -> bool:
        """``rho(Ar) < 1``: ``r`` has a stationary covariance."""
        assert self.A is not None
        return bool(np.max(np.abs(np.linalg.eigvals(self.A))) < 1.0)

    @property
    def modelled(self) -> bool:
        """A model of ``r`` is stated: the attacker that does not know it can be judged."""
        return self.Sigma is not None

    def check_against(self, n_c: int, n_u: int | None) -> None:
        """Shapes against the controller (``n_u`` ``None``: no actuator map)."""
        if self.E.shape[0] != n_c:
            raise ModelError(
                f"reference.E: has {self.E.shape[0]} rows but the controller has {n_c} states"
            )
        if self.F is not None and n_u is not None and self.F.shape[0] != n_u:
            raise ModelError(
                f"reference.F: has {self.F.shape[0]} rows but the controller has {n_u} outputs"
            )
        if self.F is not None and n_u is None:
            raise ModelError("reference.F: given, but the controller has no actuator map (C, D)")

    def feedthrough(self, n_u: int) -> FloatArray:
        """``Fr`` (zero when not given)."""
        return np.zeros((n_u, self.n_r)) if self.F is None else np.array(self.F)
