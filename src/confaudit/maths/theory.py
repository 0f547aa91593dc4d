"""The verdict (docs/json.md) from the model alone (paper Sections 3 and 4).

* Theorem 1 / Corollary 1: ``Sc(k) -> 0`` iff ``rho(Ac) <= 1`` (with ``Snu = 0``);
* Proposition 2: exponentially iff ``rho(Ac) < 1``; Proposition 3 (the marginal case):
  slowly, not exponentially;
* Proposition 4: any ``Snu != 0`` makes perfect estimation impossible;
* Theorem 2: a fixed gain ``Lz = [L1; 0]`` with ``rho(A - L1 C) < 1`` estimates ``xc``
  perfectly iff ``rho(Ac) < 1`` (:func:`fixed_gain`).

Controller-only models (no plant) can only be judged for the controller replica
``xc^(k+1) = Ac xc^ + Bc y``, whose error obeys ``e(k+1) = Ac e(k)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, Protocol, get_args

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray, frozen
from confaudit.errors import ModelError, TheoryError
from confaudit.limits import check_horizon
from confaudit.maths import riccati
from confaudit.maths.access import Access, CrossCheck
from confaudit.maths.assumptions import check_assumptions
from confaudit.maths.closedloop import ClosedLoop, closed_loop, lyapunov, spectral_radius
from confaudit.model._display import html_block, log10_or_nan, num, svg_lines, text_repr
from confaudit.model.records import Model


class JsonDocument(Protocol):
    """Anything with a JSON rendering."""

    def to_json(self) -> dict[str, Any]: ...


class Verdict(StrEnum):
    LEAKS = "leaks"
    LEAKS_SLOWLY = "leaks-slowly"
    PARTIAL = "partial"
    CONFIDENTIAL = "confidential"
    UNKNOWN = "unknown"


class Convergence(StrEnum):
    EXPONENTIAL = "exponential"
    SUB_EXPONENTIAL = "sub-exponential"
    NONE = "none"


@dataclass(frozen=True)
class TheoryOptions:
    """Tolerances and horizon of the verdict (all reported beside it).

    Attributes
    ----------
    epsilon
        ``leak_time`` is the first ``k`` with ``tr Sc(k) <= epsilon * prior_trace``.
    min_residual
        ``partial`` rather than ``confidential`` below this ``residual_ratio``.
    unit_circle_tol
        ``|rho(Ac) - 1| <= unit_circle_tol`` counts as a mode on the unit circle.
    horizon
        Steps of the Riccati recursion (the paper ran ``10**6``; at most
        :data:`~confaudit.limits.MAX_HORIZON`).
    backend
        Engine of the recursion.
    """

    epsilon: float = 1e-3
    min_residual: float = 0.01
    unit_circle_tol: float = 1e-9
    horizon: int = 10**6
    backend: riccati.Backend = "numba"

    def __post_init__(self) -> None:
        for key, lo, hi, closed in (
            ("epsilon", 0.0, 1.0, False),
            ("min_residual", 0.0, 1.0, False),
            ("unit_circle_tol", 0.0, 0.5, True),
        ):
            v = getattr(self, key)
            real = isinstance(v, int | float) and not isinstance(v, bool) and _finite(v)
            if not real or not ((lo <= v) if closed else (lo < v)) or not v < hi:
                bounds = f"{'[' if closed else '('}{lo:g}, {hi:g})"
                raise ModelError(f"must be in {bounds}, got {v!r}", parameter=key)
            object.__setattr__(self, key, float(v))
        check_horizon(self.horizon)
        if not isinstance(self.backend, str) or self.backend not in get_args(riccati.Backend):
            raise ModelError(f"expected numba or numpy, got {self.backend!r}", parameter="backend")


def _finite(v: float) -> bool:
    """Whether a real number is finite (an integer beyond a float is not)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


class AttackerView(Protocol):
    """What a verdict for an attacker with its own model carries
    (:class:`confaudit.maths.mismatch_verdict.AttackerJudgement`)."""

    @property
    def identical(self) -> bool: ...

    @property
    def measure(self) -> str: ...

    @property
    def model_name(self) -> str | None: ...

    @property
    def belief_verdict(self) -> Verdict: ...

    @property
    def belief_trace(self) -> float | None: ...

    def to_json(self) -> dict[str, Any]: ...


@dataclass(frozen=True, eq=False)
class TheoryResult:
    """Everything the verdict keys of docs/json.md report, plus the arrays behind it."""

    verdict: Verdict
    perfectly_estimable: bool
    convergence: Convergence
    controller_spectral_radius: float
    closed_loop_spectral_radius: float | None
    attacker_error_trace: float | None
    prior_trace: float | None
    residual_ratio: float | None
    leak_time: int | None
    assumptions: dict[str, bool | None]
    options: TheoryOptions
    controller_eigenvalues: npt.NDArray[np.complex128]
    attacker_error_trace_at_horizon: float | None = None
    converged_at: int | None = None
    sequence: riccati.RiccatiSequence | None = None
    closed: ClosedLoop | None = None
    notes: tuple[str, ...] = field(default=())
    #: The attacker judged (set by :func:`confaudit.maths.attackers.analyse_access`).
    access: Access | None = None
    #: ``theorem`` (the paper's results decide) or ``numerical`` (the recursion does).
    basis: Literal["theorem", "numerical"] | None = None
    cross_check: CrossCheck | None = None
    #: The attackers one step stronger (a :class:`confaudit.maths.stronger.StrongerAttackers`,
    #: set by ``confaudit check`` and the audits; typed by its JSON only, against a cycle).
    stronger_attackers: JsonDocument | None = None
    #: The attacker's own model when it is not the truth's (``--attacker-model``).
    attacker: AttackerView | None = None

    def _display_rows(self) -> list[tuple[str, str]]:
        rows = [
            ("leak time", "n/a" if self.leak_time is None else f"k = {self.leak_time}"),
            ("tr Sc(inf)", num(self.attacker_error_trace)),
            ("prior tr Sc(0)", num(self.prior_trace)),
            ("residual ratio", num(self.residual_ratio)),
            ("convergence", self.convergence.value),
            ("rho(Ac)", num(self.controller_spectral_radius)),
            ("rho(Az')", num(self.closed_loop_spectral_radius)),
        ]
        if self.access is not None:
            rows.append(("attacker", f"{self.access.label()} ({self.basis or 'n/a'})"))
        if self.stronger_attackers is not None:
            warning = self.stronger_attackers.to_json().get("warning")
            if warning:
                rows.append(("stronger attackers", str(warning)))
        return rows

    def __repr__(self) -> str:
        when = "" if self.leak_time is None else f", leak time k = {self.leak_time}"
        return text_repr(
            "TheoryResult", f"verdict {self.verdict.value}{when}", self._display_rows()
        )

    def _repr_html_(self) -> str:
        """The verdict sentence, the numbers behind it and ``log10 tr Sc(k)`` as SVG."""
        plot = ""
        seq = self.sequence
        if seq is not None and seq.trace_c.size > 1:
            n = seq.trace_c.size
            shown = self.converged_at or self.leak_time or n
            stop = min(n, max(50, 4 * shown))
            plot = svg_lines(
                "log10 tr Sc(k): what the listener does not know",
                [("log10 tr Sc(k)", np.arange(stop), log10_or_nan(seq.trace_c[:stop]))],
            )
        sentence = leak_sentence(self, None)
        return html_block(f"Verdict: {self.verdict.value}", sentence, self._display_rows(), plot)

    def to_json(self) -> dict[str, Any]:
        """The verdict keys of docs/json.md (JSON-ready), then the options and extras."""
        eig = self.controller_eigenvalues
        extra: dict[str, Any] = {}
        if self.access is not None:
            extra["access"] = self.access.to_json()
            extra["verdict_basis"] = self.basis
            extra["limit_cross_check"] = (
                None if self.cross_check is None else self.cross_check.to_json()
            )
        if self.stronger_attackers is not None:
            extra["stronger_attackers"] = self.stronger_attackers.to_json()
        if self.attacker is not None:
            extra["attacker_belief_trace"] = self.attacker.belief_trace
            extra["attacker_model"] = self.attacker.to_json()
        return {
            "verdict": str(self.verdict),
            "perfectly_estimable": self.perfectly_estimable,
            "convergence": str(self.convergence),
            "controller_spectral_radius": self.controller_spectral_radius,
            "closed_loop_spectral_radius": self.closed_loop_spectral_radius,
            "attacker_error_trace": self.attacker_error_trace,
            "prior_trace": self.prior_trace,
            "residual_ratio": self.residual_ratio,
            "leak_time": self.leak_time,
            "assumptions": dict(self.assumptions),
            "epsilon": self.options.epsilon,
            "min_residual": self.options.min_residual,
            "unit_circle_tolerance": self.options.unit_circle_tol,
            "horizon": self.options.horizon,
            "attacker_error_trace_at_horizon": self.attacker_error_trace_at_horizon,
            "riccati_converged_at": self.converged_at,
            "controller_eigenvalues": [[float(z.real), float(z.imag)] for z in eig],
            "notes": list(self.notes),
            **extra,
        }


@dataclass(frozen=True, eq=False)
class FixedGainResult:
    """Theorem 2 for one attacker gain ``Lz``.

    ``Sigma`` is the steady-state error covariance of the fixed-gain observer (eq. 8),
    ``None`` when ``Az - Lz Cz`` is not stable and the error diverges.
    """

    perfect: bool
    error_spectral_radius: float
    Sigma: FloatArray | None
    controller_error_trace: float | None
    gain_has_zero_controller_rows: bool


def residual_verdict(ratio: float | None, opt: TheoryOptions) -> Verdict:
    """The verdict of an error that does not vanish: ``partial`` when its limit is a small
    part of the prior (``ratio`` below ``opt.min_residual``), else ``confidential``."""
    if ratio is not None and ratio < opt.min_residual:
        return Verdict.PARTIAL
    return Verdict.CONFIDENTIAL


def leak_time(trace_c: FloatArray, prior: float, epsilon: float) -> int | None:
    """First ``k`` with ``trace_c[k] <= epsilon * prior``, or ``None`` within the horizon."""
    hit = np.flatnonzero(trace_c <= epsilon * prior)
    return int(hit[0]) if hit.size else None


def replica_leak_time(Ac: FloatArray, epsilon: float, horizon: int) -> int | None:
    """First ``k`` with ``||Ac^k||_2^2 <= epsilon``: the replica's error ``Ac^k e(0)``
    then has ``tr Sc(k) <= epsilon tr Sc(0)`` whatever ``Sc(0)``."""
    M = np.eye(Ac.shape[0])
    for k in range(horizon + 1):
        if np.linalg.norm(M, 2) ** 2 <= epsilon:
            return k
        M = Ac @ M
        if not np.all(np.isfinite(M)):
            return None
    return None


@dataclass(frozen=True)
class _Controller:
    """What the controller alone decides (Corollary 1): its spectrum and noise."""

    eigenvalues: npt.NDArray[np.complex128]
    spectral_radius: float
    stable: bool
    marginal: bool
    defended: bool

    @property
    def perfectly_estimable(self) -> bool:
        return (self.stable or self.marginal) and not self.defended


def analyse(
    model: Model,
    options: TheoryOptions | None = None,
    *,
    store_diag: bool = False,
    closed: ClosedLoop | None = None,
) -> TheoryResult:
    """The verdict (docs/json.md) for ``model``.

    Without a plant (or an actuator map) only the controller replica is judged; with an
    unstable closed loop no verdict is possible (Assumption 2 fails); otherwise the
    Riccati recursion from ``Sigma0`` decides (Theorem 1, Propositions 2-4). ``closed`` may
    pass the model's :func:`closed_loop` when the caller has it already.

    Raises
    ------
    TheoryError
        A matrix equation of the model cannot be solved in floating point (LAPACK gives up).
    """
    try:
        return _analyse(model, options or TheoryOptions(), store_diag, closed)
    except np.linalg.LinAlgError as exc:
        raise TheoryError(f"the model's matrices defeat the linear algebra ({exc})") from None


def _analyse(
    model: Model, opt: TheoryOptions, store_diag: bool, closed: ClosedLoop | None
) -> TheoryResult:
    c = model.controller
    eig = np.linalg.eigvals(c.A).astype(np.complex128)
    rho_c = float(np.max(np.abs(eig)))
    tol = opt.unit_circle_tol
    ctrl = _Controller(eig, rho_c, rho_c < 1.0 - tol, abs(rho_c - 1.0) <= tol, c.defended)
    base: dict[str, Any] = {
        "perfectly_estimable": ctrl.perfectly_estimable,
        "controller_spectral_radius": rho_c,
        "assumptions": check_assumptions(model, tol),
        "options": opt,
        "controller_eigenvalues": eig,
    }
    if model.plant is None or c.C is None:
        return _replica_only(c.A, ctrl, opt, base)
    cl = closed if closed is not None else closed_loop(model)
    if cl.Sigma0 is None:
        return TheoryResult(
            verdict=Verdict.UNKNOWN,
            convergence=Convergence.NONE,
            closed_loop_spectral_radius=cl.closed_loop_spectral_radius,
            attacker_error_trace=None,
            prior_trace=None,
            residual_ratio=None,
            leak_time=None,
            closed=cl,
            notes=(
                f"closed loop unstable (rho(Az') = {cl.closed_loop_spectral_radius:.6g} >= 1): "
                "Assumption 2 fails, no stationary covariance, no verdict",
            ),
            **base,
        )
    return _from_recursion(cl, ctrl, opt, base, store_diag)


def _replica_only(
    Ac: FloatArray, ctrl: _Controller, opt: TheoryOptions, base: dict[str, Any]
) -> TheoryResult:
    """A controller-only model: the replica's error ``e(k+1) = Ac e(k)`` (Theorem 2)."""
    notes = ["no plant model (or no actuator map): only the controller replica is judged"]
    lt: int | None = None
    err: float | None = None
    ratio: float | None = None
    if ctrl.defended:
        verdict, conv = Verdict.UNKNOWN, Convergence.NONE
        notes.append("Sigma_nu makes the replica's error noisy; its size needs the plant model")
    elif ctrl.stable:
        verdict, conv = Verdict.LEAKS, Convergence.EXPONENTIAL
        lt = replica_leak_time(Ac, opt.epsilon, opt.horizon)
        err, ratio = 0.0, 0.0
    elif ctrl.marginal:
        # Corollary 1 and Proposition 3 depend on the controller alone: the paper's
        # attacker (a Kalman filter that knows the plant) learns xc, slowly. The replica
        # does not (its error on the unit-circle mode never decays), so no leak time.
        verdict, conv = Verdict.LEAKS_SLOWLY, Convergence.SUB_EXPONENTIAL
        err, ratio = 0.0, 0.0
        notes.append(
            "a controller mode on the unit circle: the paper's attacker, a Kalman filter "
            "that knows the plant, estimates xc with an error that tends to zero, only "
            "polynomially fast (Proposition 3; the plant's Assumptions 1-3 are assumed, "
            "not checked); the replica alone does not, and the leak time needs the plant"
        )
    else:
        verdict, conv = Verdict.UNKNOWN, Convergence.NONE
    return TheoryResult(
        verdict=verdict,
        convergence=conv,
        closed_loop_spectral_radius=None,
        attacker_error_trace=err,
        prior_trace=None,
        residual_ratio=ratio,
        leak_time=lt,
        notes=tuple(notes),
        **base,
    )


def _from_recursion(
    cl: ClosedLoop, ctrl: _Controller, opt: TheoryOptions, base: dict[str, Any], store_diag: bool
) -> TheoryResult:
    """The verdict from the Riccati recursion eq. (6) started at ``Sigma0``."""
    assert cl.Sigma0 is not None
    seq = riccati.recursion(
        cl.Az,
        cl.Cz,
        cl.Q,
        cl.R,
        cl.Sigma0,
        opt.horizon,
        cl.controller_block,
        store_diag=store_diag,
        backend=opt.backend,
    )
    blk = cl.controller_block
    prior = float(np.trace(cl.Sigma0[blk, blk]))
    at_horizon = float(seq.trace_c[-1])
    notes: list[str] = []
    if ctrl.perfectly_estimable:
        # Theorem 1: the limit is the strong solution blkdiag(P, 0), whatever the horizon.
        err = 0.0 if ctrl.marginal else max(at_horizon, 0.0)
        if seq.converged_at is None and not ctrl.marginal:
            notes.append("the Riccati recursion had not converged within the horizon")
    else:
        err = at_horizon
        if seq.converged_at is None:
            notes.append(
                "the Riccati recursion had not converged within the horizon: "
                "attacker_error_trace is its value at the horizon"
            )
    ratio = err / prior if prior > 0 else None
    if ctrl.perfectly_estimable and ctrl.stable:
        verdict, conv = Verdict.LEAKS, Convergence.EXPONENTIAL
    elif ctrl.perfectly_estimable:
        verdict, conv = Verdict.LEAKS_SLOWLY, Convergence.SUB_EXPONENTIAL
        notes.append(
            "a controller mode on the unit circle: the error tends to zero, but only "
            "polynomially fast (Proposition 3)"
        )
    else:
        conv = Convergence.NONE
        verdict = residual_verdict(ratio, opt)
    return TheoryResult(
        verdict=verdict,
        convergence=conv,
        closed_loop_spectral_radius=cl.closed_loop_spectral_radius,
        attacker_error_trace=err,
        prior_trace=prior,
        residual_ratio=ratio,
        leak_time=leak_time(seq.trace_c, prior, opt.epsilon),
        attacker_error_trace_at_horizon=at_horizon,
        converged_at=seq.converged_at,
        sequence=seq,
        closed=cl,
        notes=tuple(notes),
        **base,
    )


def fixed_gain(cl: ClosedLoop, Lz: FloatArray, *, tol: float = 1e-9) -> FixedGainResult:
    """Theorem 2: the fixed-gain observer ``z^(k+1) = Az z^ + S R^-1 y + Lz (y - Cz z^)``.

    Its error covariance obeys ``S(k+1) = (Az - Lz Cz) S (Az - Lz Cz)^T + Q + Lz R Lz^T``
    (eq. 8); when ``rho(Az - Lz Cz) < 1`` it tends to the Lyapunov solution returned here.
    ``perfect`` means the controller block of that limit is zero (to ``tol`` relative).
    """
    Lz = np.asarray(Lz, dtype=float)
    F = cl.Az - Lz @ cl.Cz
    rho = spectral_radius(F)
    zero_rows = bool(np.all(Lz[cl.controller_block] == 0.0))
    if rho >= 1.0:
        return FixedGainResult(False, rho, None, None, zero_rows)
    Sigma = lyapunov(F, cl.Q + Lz @ cl.R @ Lz.T, "fixed-gain error covariance")
    blk = cl.controller_block
    tr_c = float(np.trace(Sigma[blk, blk]))
    scale = max(float(np.trace(Sigma)), np.finfo(float).tiny)
    return FixedGainResult(tr_c <= tol * scale, rho, frozen(Sigma), tr_c, zero_rows)


def observer_gain(cl: ClosedLoop) -> FloatArray | None:
    """The attacker gain ``Lz = [Lbar; 0]`` of Theorem 2 with the plant's Kalman gain."""
    if cl.Lbar is None:
        return None
    return frozen(np.vstack([cl.Lbar, np.zeros((cl.n_c, cl.n_y))]))


# The verdict in words: the one wording every output and every record's display uses
# (here, beside the verdict, so the records show it; confaudit.outputs.text re-exports it).


def samples_and_seconds(k: int, sample_time: float | None) -> str:
    """``12 samples (6 s)``; without a sample time just the count."""
    return f"{k} samples" + ("" if sample_time is None else f" ({k * sample_time:g} s)")


def verdict_label(verdict: Verdict) -> str:
    """The verdict as a headline word: ``LEAKS SLOWLY`` for ``leaks-slowly``."""
    return str(verdict).upper().replace("-", " ")


def leak_sentence(result: TheoryResult, sample_time: float | None) -> str:
    """The verdict as a sentence an operator understands (the one wording of every output)."""
    r = result
    pct = f"{100 * r.options.epsilon:g} %"
    when = "" if r.leak_time is None else f" after {samples_and_seconds(r.leak_time, sample_time)}"
    if r.verdict is Verdict.LEAKS:
        return (
            "A listener on the sensor channel reconstructs the controller state to within "
            f"{pct} of its variance{when}, and exactly in the limit."
        )
    if r.verdict is Verdict.LEAKS_SLOWLY:
        return (
            "A listener on the sensor channel reconstructs the controller state, but slowly: "
            f"to within {pct}{when}, and the rest only polynomially fast "
            "(a controller mode on the unit circle)."
        )
    ratio = "n/a" if r.residual_ratio is None else f"{100 * r.residual_ratio:.3g} %"
    if r.verdict is Verdict.PARTIAL:
        return (
            "A listener on the sensor channel gets close to the controller state but never "
            f"exactly: its error settles at {ratio} of what it knows without data."
        )
    if r.verdict is Verdict.CONFIDENTIAL and r.residual_ratio is None and r.attacker is not None:
        return (
            "The controller state stays confidential to this attacker: its estimator, built "
            "from its own model, has an error that grows without bound."
        )
    if r.verdict is Verdict.CONFIDENTIAL:
        return (
            "The controller state stays confidential: a listener's error settles at "
            f"{ratio} of what it knows without data."
        )
    return "No verdict is possible with this model: " + ("; ".join(r.notes) or "see the notes")
