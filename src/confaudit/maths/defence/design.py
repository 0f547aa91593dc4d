"""The noise-injection defence of Section 4.1, designed and then verified.

:func:`design` solves the SDP of Proposition 5 (:mod:`confaudit.maths.defence.sdp`) and trusts
none of its output: ``Sigma_nu`` is symmetrised and clipped to PSD; ``dS0`` is recomputed
by :func:`confaudit.maths.closedloop.lyapunov` from eq. (10) (``Sigma_nu`` is scaled down if
the recomputed ``tr dS0`` exceeds ``gamma_p``); the attacker's steady-state error ``St``
is recomputed by the Riccati recursion (eq. 6) with ``Q + dQ``, started at the defended
``Sigma0 + dS0`` and run until converged; the optimum must match that recomputation to
``rtol`` (1e-5), else the SDP is solved again with tightened tolerances, else the design
is rejected. The verdict on the defended model comes from :func:`confaudit.maths.theory.analyse`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any, Literal

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import DefenceError
from confaudit.maths import riccati
from confaudit.maths.closedloop import ClosedLoop, closed_loop, lyapunov, relative_residual
from confaudit.maths.defence.sdp import (
    CVXPY_NAME,
    Objective,
    SdpSolution,
    SolverChoice,
    solve_sdp,
    unstable_message,
)
from confaudit.maths.theory import TheoryOptions, TheoryResult, analyse
from confaudit.model.records import Controller, Model

#: Relative agreement required between the SDP optimum and its recomputation.
VERIFY_RTOL = 1e-5
#: Relative margin below ``gamma_p`` kept when ``Sigma_nu`` is scaled down to the budget.
BUDGET_HAIR = 1e-12
#: Eigenvalues of ``Sigma_nu`` below this fraction of the largest count as zero in its rank.
RANK_RTOL = 1e-6


class ExistingNoise(StrEnum):
    """What to do with a model that already has a nonzero ``Sigma_nu``.

    ``refuse`` raises; ``replace`` discards it and designs from the undefended loop;
    ``add`` keeps it (it is part of ``Q`` and of ``Sigma0``) and designs an additional
    ``Sigma_nu`` whose own degradation ``tr dS0`` is within ``gamma_p``; the model
    written then carries the sum.
    """

    REFUSE = "refuse"
    REPLACE = "replace"
    ADD = "add"


@dataclass(frozen=True)
class DefenceOptions:
    """The budget and choices of one design (Proposition 5, Remark 4).

    Attributes
    ----------
    gamma_p
        Budget on the performance degradation ``tr dS0`` (> 0).
    objective
        ``whole`` (``tr St``, the paper's) or ``controller`` (``tr St_cc``).
    floor
        ``gamma_c`` of Remark 4: ``Sigma_nu >= gamma_c I`` (0: plain ``Sigma_nu >= 0``).
    solver
        ``auto`` (Clarabel, SCS if Clarabel fails or is missing), ``clarabel`` or ``scs``.
    existing
        Policy for a model that already injects noise (:class:`ExistingNoise`).
    rtol
        Required relative agreement of the SDP optimum with its recomputation.
    theory
        Options of the verdict on the defended model.
    """

    gamma_p: float
    objective: Objective = Objective.WHOLE
    floor: float = 0.0
    solver: SolverChoice = "auto"
    existing: ExistingNoise = ExistingNoise.REFUSE
    rtol: float = VERIFY_RTOL
    theory: TheoryOptions = field(default_factory=TheoryOptions)

    def __post_init__(self) -> None:
        g = self.gamma_p
        if isinstance(g, bool) or not isinstance(g, int | float) or not math.isfinite(g) or g <= 0:
            raise DefenceError(f"gamma_p: the budget must be a finite number > 0, got {g!r}")
        f = self.floor
        if isinstance(f, bool) or not isinstance(f, int | float) or not math.isfinite(f) or f < 0:
            raise DefenceError(f"floor: gamma_c must be a finite number >= 0, got {f!r}")
        if self.solver not in ("auto", "clarabel", "scs"):
            raise DefenceError(f"solver: expected auto, clarabel or scs, got {self.solver!r}")
        if not 0.0 < self.rtol < 1.0:
            raise DefenceError(f"rtol: must be in (0, 1), got {self.rtol!r}")
        object.__setattr__(self, "gamma_p", float(g))
        object.__setattr__(self, "floor", float(f))
        object.__setattr__(self, "objective", Objective(self.objective))
        object.__setattr__(self, "existing", ExistingNoise(self.existing))


@dataclass(frozen=True, eq=False)
class DefenceResult:
    """A verified design: the SDP's values beside their recomputation, and the verdicts.

    ``Sigma_nu`` is the designed noise (the addition, with ``existing = add``);
    ``model`` is the defended model (its ``Sigma_nu`` is what gets written).
    ``attacker_before``/``Sigma_inf`` are the attacker's steady-state error covariances
    without/with the designed noise (Riccati recursion), ``Sigma0_before``/``Sigma0_after``
    the closed-loop state covariances (Lyapunov), ``delta_Sigma0`` their difference by
    eq. (10).
    """

    options: DefenceOptions
    model: Model
    n_x: int
    n_c: int
    Sigma_nu: FloatArray
    Sigma_nu_eigenvalues: FloatArray
    sdp: SdpSolution
    Sigma_inf: FloatArray
    objective: float
    objective_rel_diff: float
    Sigma_inf_rel_diff: float
    riccati_converged_at: int | None
    delta_Sigma0: FloatArray
    budget_rel_diff: float
    budget_scale: float
    attacker_before: FloatArray
    Sigma0_before: FloatArray
    Sigma0_after: FloatArray
    verdict_before: TheoryResult
    verdict_after: TheoryResult
    notes: tuple[str, ...] = ()

    @property
    def _x(self) -> slice:
        return slice(0, self.n_x)

    @property
    def _c(self) -> slice:
        return slice(self.n_x, self.n_x + self.n_c)

    def _tr(self, M: FloatArray, blk: slice | None = None) -> float:
        return float(np.trace(M if blk is None else M[blk, blk]))

    @property
    def rank(self) -> int:
        """Numerical rank of ``Sigma_nu`` (eigenvalues above ``RANK_RTOL`` of the largest)."""
        w = self.Sigma_nu_eigenvalues
        top = float(w[-1]) if w.size else 0.0
        return int(np.sum(w > RANK_RTOL * top)) if top > 0 else 0

    @property
    def degradation(self) -> float:
        """``tr dS0`` by the Lyapunov solver (<= ``gamma_p``)."""
        return self._tr(self.delta_Sigma0)

    @property
    def plant_degradation(self) -> float:
        """``tr`` of the plant block of ``dS0``: how much noisier ``x`` gets."""
        return self._tr(self.delta_Sigma0, self._x)

    @property
    def controller_degradation(self) -> float:
        """``tr`` of the controller block of ``dS0``: how much noisier ``xc`` gets."""
        return self._tr(self.delta_Sigma0, self._c)

    def attacker_error(self, when: Literal["before", "after"], block: bool) -> float:
        """``tr`` of the attacker's steady-state error (controller block if ``block``)."""
        M = self.attacker_before if when == "before" else self.Sigma_inf
        return self._tr(M, self._c if block else None)

    def state_trace(
        self, when: Literal["before", "after"], part: Literal["plant", "controller"]
    ) -> float:
        """``E ||x||^2`` or ``E ||xc||^2`` in steady state, without/with the defence."""
        M = self.Sigma0_before if when == "before" else self.Sigma0_after
        return self._tr(M, self._x if part == "plant" else self._c)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready report of the design (the verdict keys of docs/json.md under ``verdict``)."""
        o, s = self.options, self.sdp
        return {
            "gamma_p": o.gamma_p,
            "objective": str(o.objective),
            "floor": o.floor,
            "existing_noise": str(o.existing),
            "solver": s.solver,
            "solver_status": s.status,
            "solver_iterations": s.iterations,
            "solver_tolerance": s.tolerance,
            "solver_fallback": s.fallback,
            "Sigma_nu": self.Sigma_nu.tolist(),
            "Sigma_nu_eigenvalues": self.Sigma_nu_eigenvalues.tolist(),
            "Sigma_nu_rank": self.rank,
            "Sigma_nu_written": _nu(self.model).tolist(),
            "attacker_error": {
                when: {
                    "whole": self.attacker_error(when, False),
                    "controller": self.attacker_error(when, True),
                }
                for when in ("before", "after")
            },
            "degradation": {
                "trace": self.degradation,
                "plant": self.plant_degradation,
                "controller": self.controller_degradation,
                "budget": o.gamma_p,
                "budget_scale": self.budget_scale,
            },
            "state_covariance_trace": {
                part: {w: self.state_trace(w, part) for w in ("before", "after")}
                for part in ("plant", "controller")
            },
            "verification": {
                "objective_sdp": s.objective,
                "objective_riccati": self.objective,
                "objective_rel_diff": self.objective_rel_diff,
                "Sigma_inf_rel_diff": self.Sigma_inf_rel_diff,
                "riccati_converged_at": self.riccati_converged_at,
                "degradation_sdp": s.budget,
                "degradation_lyapunov": self.degradation,
                "degradation_rel_diff": self.budget_rel_diff,
                "rtol": o.rtol,
            },
            "verdict_before": self.verdict_before.to_json(),
            "verdict": self.verdict_after.to_json(),
            "notes": list(self.notes),
        }


def _nu(model: Model) -> FloatArray:
    n = model.controller.n_c
    s = model.controller.Sigma_nu
    return np.zeros((n, n)) if s is None else np.asarray(s)


def psd_clip(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Symmetrise ``M`` and set its negative eigenvalues (solver noise) to zero.

    Returns the clipped matrix (exactly symmetric) and its eigenvalues, ascending.
    """
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    w = np.clip(w, 0.0, None)
    out = (V * w) @ V.T
    return frozen(0.5 * (out + out.T)), frozen(w)


def base_model(model: Model, existing: ExistingNoise) -> Model:
    """``model`` as the design starts from it under the ``existing`` policy (or an error)."""
    c = model.controller
    if model.plant is None:
        raise DefenceError(
            "plant: the defence needs the plant model (a [plant] table): the SDP of "
            "Proposition 5 is posed on the closed loop"
        )
    if not c.has_actuator_map:
        raise DefenceError(
            "controller.C: the defence needs the actuator map (controller C and D) "
            "to build the closed loop"
        )
    if not c.defended:
        return model
    if existing is ExistingNoise.REFUSE:
        raise DefenceError(
            "controller.Sigma_nu: the model already injects noise; say whether to design a "
            "new Sigma_nu in its place or an additional one on top of it",
            fix="existing",
        )
    if existing is ExistingNoise.REPLACE:
        return model.with_controller(
            Controller(c.A, c.B, c.C, c.D, None, c.y_offset, c.state_basis)
        )
    return model


def _defended(base: Model, added: FloatArray, options: DefenceOptions) -> Model:
    c = base.controller
    total = np.array(added) if c.Sigma_nu is None else np.asarray(c.Sigma_nu) + added
    total = 0.5 * (total + total.T)
    name = None if base.name is None else f"{base.name}, defended (gamma_p = {options.gamma_p:g})"
    return base.with_controller(
        Controller(c.A, c.B, c.C, c.D, total, c.y_offset, c.state_basis), name=name
    )


def design(model: Model, options: DefenceOptions) -> DefenceResult:
    """Design, clean up and verify the defence for ``model`` (see module docstring).

    Raises
    ------
    DefenceError
        Bad model (no plant, no actuator map, unstable closed loop, existing noise under
        ``refuse``), infeasible floor, solver failure, or an optimum that the Riccati
        recursion does not reproduce to ``options.rtol`` even with tightened tolerances.
    """
    base = base_model(model, options.existing)
    cl = closed_loop(base)
    if cl.Sigma0 is None:
        raise DefenceError(unstable_message(cl))
    notes: list[str] = []
    if model.controller.defended and options.existing is ExistingNoise.REPLACE:
        notes.append("the model's Sigma_nu was discarded (--replace); 'before' is undefended")
    if model.controller.defended and options.existing is ExistingNoise.ADD:
        notes.append(
            "the model's Sigma_nu is kept (--add): 'before' includes it, the budget applies "
            "to the additional degradation, and the file carries the sum"
        )
    blk, h = cl.controller_block, options.theory.horizon
    before = riccati.recursion(cl.Az, cl.Cz, cl.Q, cl.R, cl.Sigma0, h, blk)

    args = (cl, options.gamma_p, options.objective, options.floor)
    sdp = solve_sdp(*args, options.solver, "default")
    check = _verify(base, cl, sdp, options)
    if check.objective_rel_diff > options.rtol:
        sdp = replace(solve_sdp(*args, sdp.solver, "tight"), fallback=sdp.fallback)
        check = _verify(base, cl, sdp, options)
        if check.objective_rel_diff > options.rtol:
            raise DefenceError(
                f"the SDP optimum {sdp.objective:.10g} disagrees with its Riccati "
                f"recomputation {check.objective:.10g} (relative difference "
                f"{check.objective_rel_diff:.2e} > {options.rtol:g}) even with tightened "
                f"{CVXPY_NAME[sdp.solver]} tolerances; the design is not trusted"
            )
        notes.append("solver defaults did not reproduce the recomputation: re-solved tighter")
    if check.scale < 1.0:
        notes.append(
            f"Sigma_nu scaled by {check.scale:.12g} so that the recomputed tr dS0 meets "
            f"gamma_p = {options.gamma_p:g} exactly"
        )
    if check.converged_at is None:
        notes.append("the Riccati recursion with the defence had not converged in the horizon")
    return DefenceResult(
        options=options,
        model=check.model,
        n_x=cl.n_x,
        n_c=cl.n_c,
        Sigma_nu=check.Sigma_nu,
        Sigma_nu_eigenvalues=check.eigenvalues,
        sdp=sdp,
        Sigma_inf=check.Sigma_inf,
        objective=check.objective,
        objective_rel_diff=check.objective_rel_diff,
        Sigma_inf_rel_diff=check.Sigma_inf_rel_diff,
        riccati_converged_at=check.converged_at,
        delta_Sigma0=check.delta,
        budget_rel_diff=abs(sdp.budget - check.trace) / options.gamma_p,
        budget_scale=check.scale,
        attacker_before=before.final,
        Sigma0_before=cl.Sigma0,
        Sigma0_after=check.Sigma0,
        verdict_before=_verdict(base, options.theory),
        verdict_after=_verdict(check.model, options.theory),
        notes=tuple(notes),
    )


def _verdict(model: Model, options: TheoryOptions) -> TheoryResult:
    # Without the per-step traces (one float per step of the horizon): a sweep keeps many.
    return replace(analyse(model, options), sequence=None)


@dataclass(frozen=True, eq=False)
class _Check:
    Sigma_nu: FloatArray
    eigenvalues: FloatArray
    delta: FloatArray
    trace: float
    scale: float
    model: Model
    Sigma0: FloatArray
    Sigma_inf: FloatArray
    converged_at: int | None
    objective: float
    objective_rel_diff: float
    Sigma_inf_rel_diff: float


def _verify(base: Model, cl: ClosedLoop, sdp: SdpSolution, options: DefenceOptions) -> _Check:
    """Clean ``Sigma_nu`` up and recompute ``dS0`` (Lyapunov) and ``St`` (Riccati)."""
    assert cl.Sigma0 is not None
    nx, nz, blk = cl.n_x, cl.n_z, cl.controller_block
    nu, _ = psd_clip(sdp.Sigma_nu)

    def delta_of(n: FloatArray) -> FloatArray:
        dQ = np.zeros((nz, nz))
        dQ[nx:, nx:] = n
        return lyapunov(np.asarray(cl.Az_prime), dQ, "dSigma0 (eq. 10)")

    delta = delta_of(nu)
    trace = float(np.trace(delta))
    scale = 1.0
    if trace > options.gamma_p:
        # tr dS0 is linear in Sigma_nu: scaling meets the budget; the margin of a hair
        # keeps the rounding of the Lyapunov solve from pushing it just over again.
        scale = options.gamma_p / trace * (1.0 - BUDGET_HAIR)
        nu = frozen(nu * scale)
        delta = delta_of(nu)
        trace = float(np.trace(delta))
        if trace > options.gamma_p:
            raise DefenceError(f"tr dS0 = {trace!r} exceeds gamma_p = {options.gamma_p!r}")
    Sigma0 = cl.Sigma0 + delta
    Qd = np.array(cl.Q)
    Qd[nx:, nx:] += nu
    seq = riccati.recursion(cl.Az, cl.Cz, Qd, cl.R, Sigma0, options.theory.horizon, blk)
    S, X = np.asarray(seq.final), np.asarray(sdp.Sigma_inf)
    if options.objective is Objective.WHOLE:
        value = float(np.trace(S))
        mat_diff = relative_residual(X, S)
    else:
        value = float(np.trace(S[blk, blk]))
        mat_diff = relative_residual(X[blk, blk], S[blk, blk])
    return _Check(
        Sigma_nu=nu,
        eigenvalues=frozen(np.clip(np.linalg.eigvalsh(nu), 0.0, None)),
        delta=frozen(delta),
        trace=trace,
        scale=scale,
        model=_defended(base, nu, options),
        Sigma0=frozen(Sigma0),
        Sigma_inf=seq.final,
        converged_at=seq.converged_at,
        objective=value,
        objective_rel_diff=abs(sdp.objective - value) / max(abs(value), np.finfo(float).tiny),
        Sigma_inf_rel_diff=mat_diff,
    )


def sweep(model: Model, gammas: Sequence[float], options: DefenceOptions) -> list[DefenceResult]:
    """One verified design per budget in ``gammas`` (the other options as in ``options``)."""
    if not gammas:
        raise DefenceError("sweep: give at least one gamma_p")
    return [design(model, replace(options, gamma_p=g)) for g in gammas]
