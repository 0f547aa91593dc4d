"""The closed loop of Section 2.1 and its decorrelated form.

With ``z = [x; xc]`` (paper eq. 3)::

    Az' = [[A + B Dc C, B Cc], [Bc C, Ac]]
    eta' = [w + B Dc v; Bc v (+ nu)],   E[eta' eta'^T] = Q',   E[eta' v^T] = S = [B Dc Sv; Bc Sv]

and, subtracting ``S R^-1 (y - Cz z)``, the decorrelated system used by the attacker::

    Az = Az' - S R^-1 Cz = [[A, B Cc], [0, Ac]],   Q = Q' - S R^-1 S^T = blkdiag(Sw, Snu).

``Sigma0`` solves ``Sigma0 = Az' Sigma0 Az'^T + Q'`` (Assumption 3); ``P`` solves the
plant's filter ARE (Proposition 1) and ``Lbar = A P C^T (C P C^T + Sv)^-1``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from confaudit._validate import FloatArray, frozen
from confaudit.errors import ModelError, TheoryError
from confaudit.model.records import Model

#: Relative residual above which a Lyapunov or Riccati solution is not trusted.
RESIDUAL_RTOL = 1e-8


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Closed-loop matrices of Section 2.1 (both noise forms) and their stationary solutions.

    ``Sigma0`` is ``None`` when the closed loop is not stable (Assumption 2 fails) and
    ``P``/``Lbar`` are ``None`` when the plant's filter ARE has no stabilising solution.
    """

    n_x: int
    n_c: int
    Az_prime: FloatArray
    Q_prime: FloatArray
    S: FloatArray
    R: FloatArray
    Az: FloatArray
    Q: FloatArray
    Cz: FloatArray
    SRinv: FloatArray
    Sigma0: FloatArray | None
    P: FloatArray | None
    Lbar: FloatArray | None
    closed_loop_spectral_radius: float

    @property
    def n_z(self) -> int:
        return self.n_x + self.n_c

    @property
    def n_y(self) -> int:
        return int(self.Cz.shape[0])

    @property
    def controller_block(self) -> slice:
        """Index range of ``xc`` inside ``z``."""
        return slice(self.n_x, self.n_x + self.n_c)


def spectral_radius(M: FloatArray) -> float:
    """``rho(M)``, the largest eigenvalue modulus."""
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def relative_residual(lhs: FloatArray, rhs: FloatArray) -> float:
    """``||lhs - rhs||_F / max(||lhs||_F, ||rhs||_F)`` (0 for two zero matrices)."""
    scale = max(float(np.linalg.norm(lhs)), float(np.linalg.norm(rhs)))
    return float(np.linalg.norm(lhs - rhs)) / scale if scale > 0 else 0.0


def symmetrised(M: FloatArray) -> FloatArray:
    return 0.5 * (M + M.T)


def lyapunov(A: FloatArray, Q: FloatArray, what: str) -> FloatArray:
    """Solve ``X = A X A^T + Q`` by scipy and check the residual (``rho(A) < 1`` required)."""
    X = symmetrised(np.asarray(scipy.linalg.solve_discrete_lyapunov(A, Q), dtype=float))
    res = relative_residual(X, A @ X @ A.T + Q)
    if not np.isfinite(res) or res > RESIDUAL_RTOL:
        raise TheoryError(f"{what}: Lyapunov solution inaccurate (relative residual {res:.2e})")
    return X


def riccati_map(
    Sigma: FloatArray, A: FloatArray, C: FloatArray, Q: FloatArray, R: FloatArray
) -> FloatArray:
    """One step of the one-step-ahead Riccati map, eq. (6)."""
    ASC = A @ Sigma @ C.T
    return A @ Sigma @ A.T + Q - ASC @ np.linalg.solve(C @ Sigma @ C.T + R, ASC.T)


def plant_filter_are(
    A: FloatArray, C: FloatArray, Sw: FloatArray, Sv: FloatArray
) -> FloatArray | None:
    """``P`` of Proposition 1 by scipy's DARE, residual-checked; ``None`` if it has no solution."""
    # scipy warns (and may return garbage) on ill-posed problems; the residual check decides
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            P = np.asarray(scipy.linalg.solve_discrete_are(A.T, C.T, Sw, Sv), dtype=float)
    except (np.linalg.LinAlgError, ValueError):
        return None
    P = symmetrised(P)
    res = relative_residual(P, riccati_map(P, A, C, Sw, Sv))
    if not np.isfinite(res) or res > RESIDUAL_RTOL:
        return None
    return P


def closed_loop(model: Model) -> ClosedLoop:
    """Build the closed loop of ``model`` (which needs a plant and the actuator map)."""
    plant, ctrl = model.plant, model.controller
    if plant is None:
        raise ModelError("plant: the closed loop needs a [plant] table")
    if ctrl.C is None or ctrl.D is None:
        raise ModelError("controller.C: the closed loop needs the actuator map (C and D)")
    A, B, C = plant.A, plant.B, plant.C
    Ac, Bc, Cc, Dc = ctrl.A, ctrl.B, ctrl.C, ctrl.D
    Sw, Sv = plant.Sigma_w, plant.Sigma_v
    n_x, n_c, n_y = plant.n_x, ctrl.n_c, plant.n_y
    Snu = ctrl.Sigma_nu if ctrl.Sigma_nu is not None else np.zeros((n_c, n_c))

    Az_prime = np.block([[A + B @ Dc @ C, B @ Cc], [Bc @ C, Ac]])
    # eta' = G [w; v; nu] with G = [[I, B Dc, 0], [0, Bc, I]]
    G = np.block(
        [
            [np.eye(n_x), B @ Dc, np.zeros((n_x, n_c))],
            [np.zeros((n_c, n_x)), Bc, np.eye(n_c)],
        ]
    )
    W = scipy.linalg.block_diag(Sw, Sv, Snu)
    Q_prime = symmetrised(G @ W @ G.T)
    S = np.vstack([B @ Dc @ Sv, Bc @ Sv])
    R = np.array(Sv)
    Cz = np.hstack([C, np.zeros((n_y, n_c))])
    SRinv = np.linalg.solve(R.T, S.T).T
    # Decorrelation (Az = Az' - S R^-1 Cz, Q = Q' - S R^-1 S^T) has an exact closed form;
    # using it keeps rounding from leaking plant noise into the controller block.
    Az = np.block([[A, B @ Cc], [np.zeros((n_c, n_x)), Ac]])
    Q = scipy.linalg.block_diag(Sw, Snu)

    rho = spectral_radius(Az_prime)
    Sigma0 = lyapunov(Az_prime, Q_prime, "Sigma0") if rho < 1.0 else None
    P = plant_filter_are(A, C, Sw, Sv)
    Lbar = None if P is None else A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + Sv)
    return ClosedLoop(
        n_x=n_x,
        n_c=n_c,
        Az_prime=frozen(Az_prime),
        Q_prime=frozen(Q_prime),
        S=frozen(S),
        R=frozen(R),
        Az=frozen(Az),
        Q=frozen(Q),
        Cz=frozen(Cz),
        SRinv=frozen(SRinv),
        Sigma0=None if Sigma0 is None else frozen(Sigma0),
        P=None if P is None else frozen(P),
        Lbar=None if Lbar is None else frozen(Lbar),
        closed_loop_spectral_radius=rho,
    )
