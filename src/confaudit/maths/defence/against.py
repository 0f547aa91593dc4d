"""A noise design against a chosen attacker, verified by the audit's own tap recursion.

:func:`design_against` poses the SDP of :mod:`.tapped` for the attacker ``access`` and
the noise (``Sigma_nu`` or ``Sigma_eta``), then trusts none of its output: ``V`` is
symmetrised and clipped to PSD; its cost is recomputed by the Lyapunov equation (``V``
scaled down when over the budget); the attacker's stationary error is recomputed by
:func:`confaudit.maths.taprecursion.tap_recursion` on the tap model of the defended loop
(for ``Sigma_nu`` the one :func:`confaudit.maths.access.tap_model` builds from the
defended model file, exactly what ``audit`` uses); the optimum must match it to ``rtol``,
else the SDP is solved again with tight tolerances, else the design is refused.

Before any solving, :func:`confaudit.maths.defence.tapped.certificate` decides whether the
controller-state noise can help at all; when it cannot, :func:`design_against` refuses
with :class:`NoNoiseHelps` (carrying the certificate), and the actuator noise or a
protected channel are what remain.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import DefenceError
from confaudit.maths.access import Access, Estimate, TapModel
from confaudit.maths.attackers import ZERO_RTOL
from confaudit.maths.closedloop import lyapunov
from confaudit.maths.defence.design import (
    BUDGET_HAIR,
    DefenceOptions,
    base_model,
    design,
    psd_clip,
)
from confaudit.maths.defence.sdp import Objective, SolverName
from confaudit.maths.defence.tapped import (
    MAX_SDP_LAG,
    Certificate,
    Noise,
    NoiseMap,
    TappedSdp,
    attacker_error,
    base_tap_model,
    certificate,
    defended_model,
    noise_map,
    solve_tapped,
    with_noise,
)
from confaudit.maths.exposure import TapSet
from confaudit.model.records import Model


class NoNoiseHelps(DefenceError):
    """The attacker reconstructs ``xc`` exactly whatever ``Sigma_nu`` is (the certificate)."""

    def __init__(self, cert: Certificate) -> None:
        rows = ", ".join(f"u[{a}]" for a in cert.actuators) or "none"
        super().__init__(
            f"no controller-state noise helps against the {cert.access.estimate}: the "
            f"noise-free tapped rows ({rows}) determine xc (rank {cert.controller_rank} "
            f"of n_c = {cert.n_c})"
        )
        self.certificate = cert


@dataclass(frozen=True, eq=False)
class AgainstResult:
    """A verified design against one attacker (module docstring).

    ``error_sdp`` is the SDP optimum, ``error_check`` the tap recursion's value of the
    same quantity (at the SDP's lag), ``error_after`` the attacker's error at its own lag
    (equal to ``error_check`` unless the smoother's lag was relaxed; then ``gap_bound =
    error_sdp - error_after`` bounds how far the design can be from the best one).
    ``cost`` is the recomputed ``<W, V>`` (``tr dSigma0`` or ``E ||x||^2`` increase).
    ``paper_error`` is this attacker's error under the paper's design (Proposition 5) at
    the same budget (``None`` for the actuator noise).
    """

    options: DefenceOptions
    access: Access
    noise: Noise
    objective: Objective
    V: FloatArray
    V_eigenvalues: FloatArray
    sdp: TappedSdp
    model: Model
    certificate: Certificate
    error_before: float
    error_sdp: float
    error_check: float
    error_after: float
    rel_diff: float
    gap_bound: float | None
    cost: float
    budget_scale: float
    converged_at: int | None
    plant_state_trace: tuple[float, float]
    controller_state_trace: tuple[float, float]
    paper_error: float | None
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        s = self.sdp
        return {
            "against": self.access.to_json(),
            "noise": str(self.noise),
            "gamma_p": self.options.gamma_p,
            "objective": str(self.objective),
            "cost_measure": "tr dSigma0"
            if self.noise is Noise.CONTROLLER
            else "tr dSigma0_plant (E|x|^2)",
            "solver": s.solver,
            "solver_status": s.status,
            "solver_iterations": s.iterations,
            "solver_tolerance": s.tolerance,
            "lmi_residual": s.lmi_residual,
            "sdp_lag": s.lag,
            "noise_covariance": self.V.tolist(),
            "noise_eigenvalues": self.V_eigenvalues.tolist(),
            "attacker_error": {
                "before": self.error_before,
                "after": self.error_after,
                "paper_design": self.paper_error,
            },
            "cost": self.cost,
            "budget_scale": self.budget_scale,
            "state_trace": {
                "plant": {"before": self.plant_state_trace[0], "after": self.plant_state_trace[1]},
                "controller": {
                    "before": self.controller_state_trace[0],
                    "after": self.controller_state_trace[1],
                },
            },
            "verification": {
                "objective_sdp": self.error_sdp,
                "objective_tap_recursion": self.error_check,
                "objective_rel_diff": self.rel_diff,
                "relaxation_gap_bound": self.gap_bound,
                "tap_recursion_converged_at": self.converged_at,
                "degradation_sdp": s.budget,
                "degradation_lyapunov": self.cost,
                "rtol": self.options.rtol,
            },
            "certificate": self.certificate.to_json(),
            "notes": list(self.notes),
        }


@dataclass(frozen=True, eq=False)
class AgainstRun:
    """A design (``result``) or the certificate with the options that remain."""

    access: Access
    certificate: Certificate
    result: AgainstResult | None = None
    protect: tuple[TapSet, ...] = ()
    actuator_option: AgainstResult | None = None
    actuator_refusal: str | None = None
    sweep: list[AgainstResult] = field(default_factory=list)

    @property
    def impossible(self) -> bool:
        return self.result is None and self.certificate.applies

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"access": self.access.to_json(), "impossible": self.impossible}
        doc["certificate"] = self.certificate.to_json()
        if self.result is not None:
            doc["design"] = self.result.to_json()
        if self.impossible:
            doc["options"] = {
                "protect": [{"sensors": list(s), "actuators": list(a)} for s, a in self.protect],
                "actuator_noise": None
                if self.actuator_option is None
                else self.actuator_option.to_json(),
                "actuator_noise_refused": self.actuator_refusal,
            }
        if self.sweep:
            doc["sweep"] = [
                {
                    "gamma_p": r.options.gamma_p,
                    "attacker_error": r.error_after,
                    "paper_design_error": r.paper_error,
                    "cost": r.cost,
                }
                for r in self.sweep
            ]
        return doc


@dataclass(frozen=True, eq=False)
class _Check:
    V: FloatArray
    tm: TapModel
    model: Model
    cost: float
    scale: float
    value: float
    converged_at: int | None
    rel_diff: float


def resolve_objective(access: Access, objective: Objective | None) -> Objective:
    """``whole`` for the predictor, ``controller`` otherwise, unless given; the smoother's
    error is the controller block's only (the tap recursion keeps no other)."""
    if objective is None:
        return Objective.WHOLE if access.estimate is Estimate.PREDICTOR else Objective.CONTROLLER
    if access.estimate is Estimate.SMOOTHER and objective is Objective.WHOLE:
        raise DefenceError(
            "the smoother is designed against its error on xc (controller)",
            parameter="objective",
        )
    return objective


def _cost_matrix(nm: NoiseMap, n_x: int, n_z: int) -> FloatArray:
    M = np.eye(n_z)
    if nm.noise is Noise.ACTUATOR:
        M[n_x:, n_x:] = 0.0
    return M


def _verify(
    base: Model,
    tm0: TapModel,
    nm: NoiseMap,
    sdp: TappedSdp,
    options: DefenceOptions,
    objective: Objective,
) -> _Check:
    V, _ = psd_clip(sdp.V)
    A = np.asarray(tm0.Az_prime)
    M = _cost_matrix(nm, tm0.n_x, tm0.n_z)

    def cost_of(v: FloatArray) -> float:
        dQ = np.asarray(nm.Eq) @ v @ np.asarray(nm.Eq).T
        return float(np.sum(M * lyapunov(A, 0.5 * (dQ + dQ.T), "dSigma0 (eq. 10)")))

    cost, scale = cost_of(V), 1.0
    if cost > options.gamma_p:
        scale = options.gamma_p / cost * (1.0 - BUDGET_HAIR)
        V = frozen(V * scale)
        cost = cost_of(V)
    if nm.noise is Noise.CONTROLLER:
        model = defended_model(base, V, options.gamma_p, tm0.access.label())
        tm = base_tap_model(model, tm0.access)
    else:
        model = base
        tm = with_noise(tm0, nm, V)
    value, seq = attacker_error(tm, objective, options.theory.horizon, sdp.lag)
    # relative to the value, or to 1e-4 of the prior trace for an optimum near zero (the
    # solver leaves an absolute error of its tolerance times the O(1) scaled problem)
    floor = 1e-4 * tm0.prior_trace
    rel = abs(sdp.objective - value) / max(abs(value), floor, float(np.finfo(float).tiny))
    return _Check(V, tm, model, cost, scale, value, seq.converged_at, rel)


def design_against(
    model: Model,
    options: DefenceOptions,
    access: Access,
    noise: Noise = Noise.CONTROLLER,
    objective: Objective | None = None,
    *,
    compare_paper: bool = True,
) -> AgainstResult:
    """Design and verify the noise against ``access`` (module docstring).

    Raises
    ------
    NoNoiseHelps
        ``noise`` is the controller's and the certificate says no ``Sigma_nu`` helps.
    DefenceError
        Bad model, unstable loop, solver failure, or an optimum that the tap recursion
        does not reproduce to ``options.rtol`` even with tight tolerances.
    """
    obj = resolve_objective(access, objective)
    # the actuator noise comes on top of whatever the controller already injects
    base = model if noise is Noise.ACTUATOR else base_model(model, options.existing)
    if noise is Noise.ACTUATOR and not access.actuators:
        raise DefenceError(
            "actuator noise hides only tapped actuator rows: this attacker taps none",
            parameter="actuators",
        )
    tm0 = base_tap_model(base, access)
    cert = certificate(tm0)
    if noise is Noise.CONTROLLER and cert.applies:
        raise NoNoiseHelps(cert)
    nm = noise_map(base, tm0, noise)
    lag = min(access.lag, MAX_SDP_LAG)
    solver: SolverName = "scs" if options.solver == "scs" else "clarabel"
    notes: list[str] = []
    sdp = solve_tapped(tm0, nm, options.gamma_p, obj, lag, solver)
    check = _verify(base, tm0, nm, sdp, options, obj)
    if check.rel_diff > options.rtol:
        sdp = solve_tapped(tm0, nm, options.gamma_p, obj, lag, solver, "tight")
        check = _verify(base, tm0, nm, sdp, options, obj)
        if check.rel_diff > options.rtol:
            raise DefenceError(
                f"the SDP optimum {sdp.objective:.10g} disagrees with the tap recursion's "
                f"{check.value:.10g} (relative difference {check.rel_diff:.2e} > "
                f"{options.rtol:g}) even with tight tolerances; the design is not trusted"
            )
        notes.append("solver defaults did not reproduce the tap recursion: re-solved tighter")
    if sdp.status != "optimal":
        notes.append(
            f"solver status {sdp.status}: accepted because the tap recursion reproduces "
            f"the optimum to {check.rel_diff:.1e}"
        )
    after, gap = check.value, None
    if access.estimate is Estimate.SMOOTHER and access.lag != lag:
        after, _ = attacker_error(check.tm, obj, options.theory.horizon)
        gap = max(sdp.objective - after, 0.0)
        notes.append(
            f"lag {access.lag} relaxed to {lag} in the SDP: the best lag-{access.lag} design "
            f"is at most {gap:.3g} above this one"
        )
    if check.scale < 1.0:
        notes.append(f"noise scaled by {check.scale:.12g} to meet the budget exactly")
    before, _ = attacker_error(tm0, obj, options.theory.horizon)
    if after <= ZERO_RTOL * tm0.prior_trace:
        notes.append(
            "this noise does not protect: the attacker's error stays at zero (rounding) "
            "whatever the SDP chooses"
        )
    x, c = slice(0, tm0.n_x), slice(tm0.n_x, tm0.n_z)
    S0, S1 = np.asarray(tm0.Sigma0), np.asarray(check.tm.Sigma0)
    paper = None
    if compare_paper and noise is Noise.CONTROLLER:
        paper_model = design(model, replace(options, objective=Objective.WHOLE)).model
        paper, _ = attacker_error(base_tap_model(paper_model, access), obj, options.theory.horizon)
    return AgainstResult(
        options=options,
        access=access,
        noise=noise,
        objective=obj,
        V=check.V,
        V_eigenvalues=frozen(np.clip(np.linalg.eigvalsh(check.V), 0.0, None)),
        sdp=sdp,
        model=check.model,
        certificate=cert,
        error_before=before,
        error_sdp=sdp.objective,
        error_check=check.value,
        error_after=after,
        rel_diff=check.rel_diff,
        gap_bound=gap,
        cost=check.cost,
        budget_scale=check.scale,
        converged_at=check.converged_at,
        plant_state_trace=(float(np.trace(S0[x, x])), float(np.trace(S1[x, x]))),
        controller_state_trace=(float(np.trace(S0[c, c])), float(np.trace(S1[c, c]))),
        paper_error=paper,
        notes=tuple(notes),
    )


def sweep_against(
    model: Model,
    gammas: list[float],
    options: DefenceOptions,
    access: Access,
    noise: Noise = Noise.CONTROLLER,
    objective: Objective | None = None,
) -> list[AgainstResult]:
    """One verified design per budget, each beside the paper's design at that budget."""
    if not gammas:
        raise DefenceError("sweep: give at least one gamma_p")
    return [
        design_against(model, replace(options, gamma_p=g), access, noise, objective) for g in gammas
    ]


@dataclass(frozen=True)
class PastToPresent:
    """What a recording's reconstruction of the past is worth now (every sensor tapped).

    With every sensor known, ``xc(k+L) = Ac^L xc(k) + sum_j Ac^j (Bc y(k+L-1-j) + nu)``: an
    error ``e`` on the smoothed past ``xc(k)`` becomes ``Ac^L e`` on the present, so the
    present error from the past estimate is ``tr(Ac^L Ps Ac^L^T)`` (plus ``Sigma_nu``'s
    share, none for an undefended controller), growing as ``rho(Ac)^(2L)``. ``lag`` is the
    least lag at which the smoother's error is at most ``threshold`` (``None`` if none up
    to ``max_lag``).
    """

    lag: int | None
    smoother_error: float | None
    present_error: float | None
    amplification: float | None
    filter_error: float
    prior: float
    rho: float
    threshold: float


def past_to_present(
    model: Model, threshold_rtol: float, horizon: int, max_lag: int = 200
) -> PastToPresent:
    """The smallest lag at which the smoother on every sensor reconstructs ``xc`` to
    ``threshold_rtol`` of the prior (bisection: the error is non-increasing in the lag),
    and what that estimate is worth at the present (:class:`PastToPresent`)."""
    n_y = model.controller.n_y
    filt = Access(tuple(range(n_y)), (), Estimate.FILTER)
    tm = base_tap_model(model, filt)
    prior = tm.prior_trace
    f_err, _ = attacker_error(tm, Objective.CONTROLLER, horizon)
    Ac = np.asarray(model.controller.A)
    rho = float(np.max(np.abs(np.linalg.eigvals(Ac))))
    thr = threshold_rtol * prior

    def smooth(lag: int) -> tuple[float, FloatArray]:
        acc = Access(tuple(range(n_y)), (), Estimate.SMOOTHER, lag)
        v, seq = attacker_error(base_tap_model(model, acc), Objective.CONTROLLER, horizon)
        return v, seq.final(Estimate.SMOOTHER)

    if smooth(max_lag)[0] > thr:
        return PastToPresent(None, None, None, None, f_err, prior, rho, thr)
    lo, hi = 0, max_lag  # smooth(hi) <= thr; lag lo is the filter, above it
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if smooth(mid)[0] <= thr:
            hi = mid
        else:
            lo = mid
    err, Ps = smooth(hi)
    AL = np.linalg.matrix_power(Ac, hi)
    present = float(np.trace(AL @ Ps @ AL.T))
    amp = float(np.linalg.norm(AL, 2) ** 2)
    return PastToPresent(hi, err, present, amp, f_err, prior, rho, thr)
