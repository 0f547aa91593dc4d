"""The SDP of Proposition 5 (Section 4.1): the defence noise ``Sigma_nu`` under a budget.

Over ``Sigma_nu`` and ``St`` (the attacker's steady-state error covariance with the
defence, ``Sigma~_inf``)::

    max  tr St                      (objective "whole", the paper's)
         or tr St_cc                (objective "controller": only the xc block)
    s.t. [[Az St Az^T + Q + dQ - St,  Az St Cz^T      ],
          [(Az St Cz^T)^T,            Cz St Cz^T + R  ]]  >= 0      (Riccati LMI)
         tr dS0 <= gamma_p,   dS0 = Az' dS0 Az'^T + dQ               (eq. 10)
         Sigma_nu >= gamma_c I (Remark 4; gamma_c = 0 by default),   St >= 0

with ``dQ = blkdiag(0, Sigma_nu)``. The maximal solution of the Riccati inequality is
the stabilising ARE solution, so for a fixed ``Sigma_nu`` every ``St`` the LMI admits
satisfies ``St <= St+``; both objectives are therefore maximised at ``St = St+``, and
the ``controller`` objective really maximises the attacker's error on ``xc``.

The budget enters through its adjoint: ``tr dS0 = sum_k tr(Az'^k E Snu E^T Az'^kT)
= <Wc, Sigma_nu>``, where ``Wc = E^T Wo E`` is the controller block of the observability
Gramian ``Wo = Az'^T Wo Az' + I`` (``E = [0; I]``). This is eq. (10) with ``dS0``
eliminated. With ``dS0`` kept as a variable under the matrix equality, Clarabel stopped
with NumericalError or AlmostSolved on 4 of 12 K_S problems (gamma_p from 1e-3 to 1e3,
both objectives; the full-matrix and the triangle-only equality alike), while the
eliminated form solved all 12. ``dS0`` itself is recomputed afterwards by the Lyapunov
solver (:mod:`confaudit.maths.defence.design`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import DefenceError
from confaudit.maths.closedloop import ClosedLoop, lyapunov

SolverName = Literal["clarabel", "scs"]
SolverChoice = Literal["auto", "clarabel", "scs"]
Tolerance = Literal["default", "tight"]

CVXPY_NAME: dict[SolverName, str] = {"clarabel": "CLARABEL", "scs": "SCS"}
# Tolerances of the second attempt, used when the solver's defaults do not reproduce
# the recomputation (see confaudit.maths.defence.design.VERIFY_RTOL).
_TIGHT: dict[SolverName, dict[str, Any]] = {
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 400},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200_000},
}


class Objective(StrEnum):
    """What the SDP maximises: ``tr St`` (the paper's) or only its controller block."""

    WHOLE = "whole"
    CONTROLLER = "controller"


@dataclass(frozen=True, eq=False)
class SdpSolution:
    """What the solver returned (unscaled), before any clean-up.

    ``budget`` is the SDP's own ``tr dS0 = <Wc, Sigma_nu>``; ``fallback`` says why the
    first solver was not used (``None`` when it was).
    """

    Sigma_nu: FloatArray
    Sigma_inf: FloatArray
    objective: float
    budget: float
    solver: SolverName
    status: str
    iterations: int | None
    tolerance: Tolerance
    fallback: str | None


def budget_weight(cl: ClosedLoop) -> FloatArray:
    """``Wc`` with ``tr dS0 = <Wc, Sigma_nu>`` for eq. (10): the controller block of
    the observability Gramian ``Wo = Az'^T Wo Az' + I``."""
    if cl.closed_loop_spectral_radius >= 1.0:
        raise DefenceError(unstable_message(cl))
    Wo = lyapunov(np.asarray(cl.Az_prime.T), np.eye(cl.n_z), "observability Gramian of Az'")
    blk = cl.controller_block
    return frozen(Wo[blk, blk])


def minimal_degradation(cl: ClosedLoop, floor: float) -> float:
    """The least ``tr dS0`` any ``Sigma_nu >= floor I`` costs: ``floor tr Wc`` (at ``floor I``)."""
    return float(floor * np.trace(budget_weight(cl)))


def unstable_message(cl: ClosedLoop) -> str:
    return (
        f"closed loop unstable (rho(Az') = {cl.closed_loop_spectral_radius:.6g} >= 1): "
        "no stationary covariance, so no degradation budget tr dS0 (Assumption 2)"
    )


def _cvxpy() -> Any:
    """cvxpy, imported on first use (it takes a second), typed loosely (partial stubs)."""
    import cvxpy

    return cvxpy


def _installed(name: SolverName) -> bool:
    cp = _cvxpy()
    return CVXPY_NAME[name] in cp.installed_solvers()


class _SolveFailed(Exception):
    def __init__(self, message: str, certificate: bool) -> None:
        super().__init__(message)
        self.certificate = certificate


def solve_sdp(
    cl: ClosedLoop,
    gamma_p: float,
    objective: Objective = Objective.WHOLE,
    floor: float = 0.0,
    solver: SolverChoice = "auto",
    tolerance: Tolerance = "default",
) -> SdpSolution:
    """Solve the SDP of Proposition 5 for the closed loop ``cl`` (see module docstring).

    ``Q`` of ``cl`` already holds any ``Sigma_nu`` of its model, so the result is the
    additional noise. With ``solver = "auto"`` SCS is tried when Clarabel is not
    installed or fails without a certificate; an infeasibility or unboundedness
    certificate is final.

    Raises
    ------
    DefenceError
        Unstable closed loop, infeasible floor, or no solver reached ``optimal``.
    """
    if cl.Sigma0 is None:
        raise DefenceError(unstable_message(cl))
    Wc = budget_weight(cl)
    if floor > 0:
        need = minimal_degradation(cl, floor)
        if need > gamma_p:
            raise DefenceError(
                f"floor gamma_c={floor:g} needs tr dS0 >= {need:.6g} > gamma_p={gamma_p:g} "
                "(Remark 4: the floor alone exceeds the budget)"
            )
    order: list[SolverName] = ["clarabel", "scs"] if solver == "auto" else [solver]
    failures: list[str] = []
    for name in order:
        if not _installed(name):
            failures.append(f"{CVXPY_NAME[name]} is not installed")
            continue
        try:
            return _solve_once(
                cl, Wc, gamma_p, objective, floor, name, tolerance, "; ".join(failures) or None
            )
        except _SolveFailed as exc:
            failures.append(str(exc))
            if exc.certificate:
                break
    hint = ""
    if floor > 0 and float(floor * np.trace(Wc)) > gamma_p * (1 - 1e-6):
        hint = f" (the floor gamma_c={floor:g} leaves almost no room in the budget)"
    raise DefenceError("defence SDP not solved: " + "; ".join(failures) + hint)


def _solve_once(
    cl: ClosedLoop,
    Wc: FloatArray,
    gamma_p: float,
    objective: Objective,
    floor: float,
    name: SolverName,
    tolerance: Tolerance,
    fallback: str | None,
) -> SdpSolution:
    cp = _cvxpy()
    assert cl.Sigma0 is not None
    nx, nc, nz = cl.n_x, cl.n_c, cl.n_z
    # Covariances scale together (the LMI is homogeneous in St, Q, dQ, R): divide by the
    # size of the defended prior, which bounds tr St, so every variable is O(1).
    s = (float(np.trace(cl.Sigma0)) + gamma_p) / nz
    X = cp.Variable((nz, nz), symmetric=True)
    N = cp.Variable((nc, nc), symmetric=True)
    dQ = cp.bmat([[np.zeros((nx, nx)), np.zeros((nx, nc))], [np.zeros((nc, nx)), N]])
    Az, Cz = np.asarray(cl.Az), np.asarray(cl.Cz)
    off = Az @ X @ Cz.T
    lmi = cp.bmat([[Az @ X @ Az.T + cl.Q / s + dQ - X, off], [off.T, Cz @ X @ Cz.T + cl.R / s]])
    # The blocks are symmetric only up to cvxpy's expression tree: say so explicitly.
    lmi = 0.5 * (lmi + lmi.T)
    constraints = [
        lmi >> 0,
        X >> 0,
        N >> (floor / s) * np.eye(nc),
        cp.trace(Wc @ N) <= gamma_p / s,
    ]
    blk = cl.controller_block
    target = cp.trace(X) if objective is Objective.WHOLE else cp.trace(X[blk, blk])
    problem = cp.Problem(cp.Maximize(target), constraints)
    opts = _TIGHT[name] if tolerance == "tight" else {}
    label = CVXPY_NAME[name]
    try:
        with warnings.catch_warnings():
            # cvxpy warns about inaccurate solutions; the status is checked below instead.
            warnings.filterwarnings("ignore", "Solution may be inaccurate", UserWarning)
            problem.solve(solver=label, **opts)
    except cp.SolverError as exc:
        raise _SolveFailed(f"{label} failed ({' '.join(str(exc).split())})", False) from None
    status = str(problem.status)
    iters = problem.solver_stats.num_iters if problem.solver_stats is not None else None
    if status != cp.OPTIMAL:
        certificate = status in (cp.INFEASIBLE, cp.UNBOUNDED)
        what = {
            cp.INFEASIBLE: " (the constraints admit no Sigma_nu)",
            cp.UNBOUNDED: " (the attacker's error is unbounded: is (Az, Cz) detectable?)",
        }.get(status, "")
        raise _SolveFailed(f"{label} stopped with status {status}{what}", certificate)
    Nv = np.asarray(N.value, dtype=float) * s
    Nv = 0.5 * (Nv + Nv.T)
    return SdpSolution(
        Sigma_nu=frozen(Nv),
        Sigma_inf=frozen(0.5 * (X.value + X.value.T) * s),
        objective=float(problem.value) * s,
        budget=float(np.sum(Wc * Nv)),
        solver=name,
        status=status,
        iterations=None if iters is None else int(iters),
        tolerance=tolerance,
        fallback=fallback,
    )
