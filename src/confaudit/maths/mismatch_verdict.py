"""The verdict for a mismatched attacker (``check``/``audit --attacker-model``).

The data come from ``truth``, the estimators from ``attacker`` (:mod:`confaudit.maths.mismatch`).
The attacker judged is the paper's: the time-varying Kalman predictor from its own
``Sigma0^`` when its model has a plant and the actuator map, else its controller replica.
Its *true* error (the augmented recursion over the horizon) decides:

* an attacker model bit-identical to the truth is the paper's attacker: the verdict is
  :func:`confaudit.maths.theory.analyse`'s, every number unchanged;
* no stationary ``Sigma0^`` (the attacker's own closed loop unstable): ``unknown``, it
  cannot start its filter;
* the augmented system unstable at the attacker's limiting gain, or an overflow: the error
  grows without bound, ``confidential``;
* else by the ratio of the true error at the horizon to the true prior: ``leaks`` when it
  is zero to :data:`ZERO_RTOL` (``leaks-slowly`` if the recursion had not converged),
  ``partial`` below ``min_residual``, else ``confidential``.

With ``state_basis = "identified"`` the error judged is the controller's free response
(basis-free) instead of ``xc``. The attacker's own belief is its model's verdict.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from confaudit.errors import ModelError
from confaudit.maths import mismatch as mm
from confaudit.maths.closedloop import ClosedLoop, closed_loop
from confaudit.maths.theory import (
    Convergence,
    TheoryOptions,
    TheoryResult,
    Verdict,
    analyse,
)
from confaudit.model.records import Model

#: A true error ``<= ZERO_RTOL * prior`` counts as zero (rounding of the recursion).
ZERO_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class AttackerJudgement:
    """What the verdict of a mismatched attacker rests on (rendered into the JSON)."""

    model: Model
    identical: bool
    estimator: mm.EstimatorName
    measure: mm.ReadoutName
    belief: TheoryResult
    closed_loop_spectral_radius: float | None
    augmented_spectral_radius: float | None
    error_bounded: bool | None
    stationary: dict[mm.EstimatorName, dict[str, Any]] = field(default_factory=dict)
    priors: dict[str, float] = field(default_factory=dict)

    @property
    def model_name(self) -> str | None:
        return self.model.name

    @property
    def belief_verdict(self) -> Verdict:
        return self.belief.verdict

    @property
    def belief_trace(self) -> float | None:
        """The attacker's own (Riccati) value of the error judged, at the horizon."""
        b = self.belief
        if self.measure == "xc" or b.sequence is None or b.attacker_error_trace is None:
            return b.attacker_error_trace
        c = self.model.controller
        assert c.C is not None
        G = mm.observability(c.C, c.A)
        n = c.n_c
        Sc = b.sequence.final[-n:, -n:]
        return float(np.trace(G @ Sc @ G.T))

    def to_json(self) -> dict[str, Any]:
        a = self.model
        return {
            "name": a.name,
            "identical": self.identical,
            "state_basis": a.controller.state_basis,
            "plant_order": None if a.plant is None else a.plant.n_x,
            "estimator": self.estimator,
            "measure": self.measure,
            "belief_verdict": str(self.belief.verdict),
            "closed_loop_spectral_radius": _finite(self.closed_loop_spectral_radius),
            "augmented_spectral_radius": _finite(self.augmented_spectral_radius),
            "error_bounded": self.error_bounded,
            "priors": {k.replace("-", "_"): v for k, v in self.priors.items()},
            "stationary": self.stationary,
        }


def analyse_mismatch(
    truth: Model,
    attacker: Model,
    options: TheoryOptions | None = None,
    *,
    base: TheoryResult | None = None,
) -> TheoryResult:
    """The verdict for ``attacker``'s estimators on data from ``truth`` (module docstring).

    Raises
    ------
    ModelError
        The dimensions disagree, or ``truth`` has no plant or actuator map (the truth
        must describe ``y`` for the attacker's error to be computed).
    """
    opt = options or TheoryOptions()
    mm.check_dimensions(truth, attacker)
    # the truth's own verdict (with the tapped attacker's access fields when the caller has them)
    base = base if base is not None else analyse(truth, opt)
    belief = analyse(attacker, opt)
    identified = attacker.controller.state_basis == "identified"
    measure: mm.ReadoutName = "free-response" if identified else "xc"
    full = attacker.plant is not None and attacker.controller.has_actuator_map
    estimator: mm.EstimatorName = "kalman" if full else "replica"
    if mm.same_matrices(truth, attacker):
        j = AttackerJudgement(
            attacker, True, estimator, measure, belief,
            base.closed_loop_spectral_radius, None, base.attacker_error_trace is not None,
        )  # fmt: skip
        return with_attacker(base, j, exact=True)
    if truth.plant is None or not truth.controller.has_actuator_map:
        raise ModelError(
            "judging an attacker's model needs a true model with a plant and the actuator "
            "map (C, D): only then is y, and so the attacker's error, described",
            parameter="model",
        )
    cl = base.closed
    assert cl is not None
    if cl.Sigma0 is None:
        j = AttackerJudgement(attacker, False, estimator, measure, belief, None, None, None)
        return with_attacker(base, j, exact=False)
    acl = closed_loop(attacker) if full else None
    rho_att = None if acl is None else acl.closed_loop_spectral_radius
    if acl is not None and acl.Sigma0 is None:
        j = AttackerJudgement(attacker, False, estimator, measure, belief, rho_att, None, None)
        return unknown(base, j)
    t = mm.truth_system(truth, cl)
    pred = mm.predictor(estimator, attacker, acl)
    ro = mm.readouts(truth, cl, attacker, pred.n_x)
    judged = mm.readouts(truth, cl, attacker, pred.n_x, (measure,))  # per step: only this one
    seq = mm.sequence(
        t, pred, judged, mm.initial_covariance(cl, pred.n_x), np.zeros(opt.horizon, dtype=np.bool_),
        rtol=_rtol(), patience=_patience(), unstable_tol=opt.unit_circle_tol,
    )  # fmt: skip
    table, rho_aug = _stationary_table(truth, cl, attacker, acl, ro, opt)
    j = AttackerJudgement(
        attacker, False, estimator, measure, belief, rho_att, rho_aug.get(estimator),
        seq.bounded, table, {n: float(p) for n, p in zip(ro.names, ro.prior, strict=True)},
    )  # fmt: skip
    return _from_sequence(base, j, seq, judged, opt)


def _rtol() -> float:
    from confaudit.maths.riccati import DEFAULT_RTOL

    return DEFAULT_RTOL


def _patience() -> int:
    from confaudit.maths.riccati import DEFAULT_PATIENCE

    return DEFAULT_PATIENCE


def _stationary_table(
    truth: Model,
    cl: ClosedLoop,
    attacker: Model,
    acl: ClosedLoop | None,
    ro: mm.Readouts,
    opt: TheoryOptions,
) -> tuple[dict[mm.EstimatorName, dict[str, Any]], dict[mm.EstimatorName, float]]:
    """The stationary true error of each of the attacker's estimators (fixed gains)."""
    t = mm.truth_system(truth, cl)
    table: dict[mm.EstimatorName, dict[str, Any]] = {}
    rhos: dict[mm.EstimatorName, float] = {}
    order: tuple[mm.EstimatorName, ...] = ("kalman", "observer", "replica")
    for name in order:
        est: mm.EstimatorName = name
        if est != "replica" and (acl is None or acl.Sigma0 is None):
            continue
        gain = None
        if est == "kalman":
            assert acl is not None
            gain = mm.kalman_limit_gain(attacker, acl, opt.unit_circle_tol)
            if gain is None:
                continue
        if est == "observer" and (acl is None or acl.Lbar is None):
            continue
        pred = mm.predictor(est, attacker, acl, gain)
        r = mm.readouts(truth, cl, attacker, pred.n_x, ro.names)
        st = mm.stationary(t, pred, r)
        rhos[est] = st.spectral_radius
        row: dict[str, Any] = {"augmented_spectral_radius": _finite(st.spectral_radius)}
        for k, name_r in enumerate(r.names):
            key = name_r.replace("-", "_")
            row[key] = None if st.values is None else float(st.values[k])
        table[est] = row
    return table, rhos


def with_attacker(base: TheoryResult, j: AttackerJudgement, *, exact: bool) -> TheoryResult:
    """``base`` with the attacker's view and assumptions added (its numbers unchanged)."""
    acl_ok = None if j.closed_loop_spectral_radius is None else j.closed_loop_spectral_radius < 1
    if not exact and base.access is not None:
        # the paper's theorems are about the exact attacker: this verdict is computed
        base = replace(base, basis="numerical")
    return replace(
        base,
        assumptions={
            **base.assumptions,
            "attacker_model_exact": exact,
            "attacker_closed_loop_stable": acl_ok,
            "attacker_error_bounded": j.error_bounded,
        },
        attacker=j,
    )


def unknown(base: TheoryResult, j: AttackerJudgement) -> TheoryResult:
    """``base`` for an attacker whose own closed loop is unstable (no ``Sigma0^``)."""
    rho = j.closed_loop_spectral_radius
    note = (
        f"the attacker's own closed loop is unstable (rho(Az'^) = {rho:.6g} >= 1): its model "
        "has no stationary Sigma0, so it cannot start its Kalman filter; no leak to this attacker"
    )
    out = replace(
        base,
        verdict=Verdict.UNKNOWN,
        perfectly_estimable=False,
        convergence=Convergence.NONE,
        attacker_error_trace=None,
        residual_ratio=None,
        leak_time=None,
        attacker_error_trace_at_horizon=None,
        converged_at=None,
        sequence=None,
        notes=(note,),
    )
    return with_attacker(out, j, exact=False)


def _from_sequence(
    base: TheoryResult, j: AttackerJudgement, seq: mm.Sequence, ro: mm.Readouts, opt: TheoryOptions
) -> TheoryResult:
    col = ro.names.index(j.measure)
    prior = float(ro.prior[col])
    values = seq.values[:, col]
    notes: list[str] = [
        f"the attacker's estimators come from its own model ({j.model.name or 'unnamed'}); "
        "the errors are the true ones, from the augmented system [z; z^]"
    ]
    if j.measure == "free-response":
        notes.append(
            "the attacker's state basis is identified: the error judged is that of the "
            "controller's free response [Cc; Cc Ac; ...] xc (basis-free), not of xc"
        )
    if not seq.bounded:
        at = seq.unstable_at if seq.unstable_at is not None else seq.overflow_at
        notes.append(
            "the augmented system is unstable"
            + (f" (rho = {j.augmented_spectral_radius:.6g})" if j.augmented_spectral_radius else "")
            + f" from sample {at}: the attacker's error grows without bound"
        )
        out = replace(
            base,
            verdict=Verdict.CONFIDENTIAL,
            perfectly_estimable=False,
            convergence=Convergence.NONE,
            attacker_error_trace=None,
            prior_trace=prior,
            residual_ratio=None,
            leak_time=None,
            attacker_error_trace_at_horizon=None,
            converged_at=seq.attacker_converged_at,
            sequence=None,
            notes=tuple(notes),
        )
        return with_attacker(out, j, exact=False)
    final = max(float(values[-1]), 0.0)
    ratio = final / prior if prior > 0 else None
    converged = seq.converged_at is not None
    if not converged:
        notes.append(
            "the augmented recursion had not converged within the horizon: "
            "attacker_error_trace is its value at the horizon"
        )
    zero = ratio is not None and ratio <= ZERO_RTOL
    if zero:
        verdict = Verdict.LEAKS if converged else Verdict.LEAKS_SLOWLY
        conv = Convergence.EXPONENTIAL if converged else Convergence.SUB_EXPONENTIAL
    else:
        conv = Convergence.NONE
        small = ratio is not None and ratio < opt.min_residual
        verdict = Verdict.PARTIAL if small else Verdict.CONFIDENTIAL
    out = replace(
        base,
        verdict=verdict,
        perfectly_estimable=zero,
        convergence=conv,
        attacker_error_trace=final,
        prior_trace=prior,
        residual_ratio=ratio,
        leak_time=_lasting(values, opt.epsilon * prior),
        attacker_error_trace_at_horizon=final,
        converged_at=seq.attacker_converged_at,
        sequence=None,
        notes=tuple(notes),
    )
    return with_attacker(out, j, exact=False)


def _lasting(values: np.ndarray, threshold: float) -> int | None:
    """First ``k`` from which ``values <= threshold`` holds to the horizon."""
    above = np.flatnonzero(~(values <= threshold))
    if above.size == 0:
        return 0
    last = int(above[-1])
    return last + 1 if last + 1 < values.size else None


def _finite(x: float | None) -> float | None:
    return x if x is not None and np.isfinite(x) else None
