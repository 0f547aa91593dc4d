"""A setpoint known to the attacker, or not (the model file's ``[reference]``).

With a reference ``r`` the closed loop of eq. (3) gains an input::

    z'(k+1) = Az' z'(k) + Gr r(k) + eta'(k),   Gr = [B Fr; Er],   y(k) = Cz z(k) + v(k)

* **r known** (logged, published): a known input. The predictor of eq. (5) adds ``Gr r(k)``
  to its prediction; the error, hence eq. (6) and every verdict, is that without ``r``.
* **r unknown**, with its model ``r(k+1) = Ar r(k) + q(k)``: the attacker estimates the
  augmented state ``[x; xc; r]``, whose decorrelated form (Section 2.1) is::

      Aa = [[Az, Gr], [0, Ar]],   Qa = blkdiag(Q, Sigma_r),   Ca = [Cz, 0]

  and eq. (6) on ``(Aa, Ca, Qa, R)`` is its error. Its prior: the loop has settled at
  the setpoint ``r(0) ~ N(mean, S0r)`` (``S0r`` the model's ``Sigma0``, by default the
  stationary covariance of a stable ``Ar``): ``z(0) = M r(0) + z~`` with
  ``M = (I - Az')^-1 Gr`` and ``z~ ~ N(0, Sigma0)`` (Assumption 3), so::

      Sa(0) = [[Sigma0 + M S0r M^T, M S0r], [S0r M^T, S0r]].

  Given ``r``, ``z(0)`` has the covariance ``Sigma0`` of the loop without ``r``: the two
  attackers start from one prior, and differ only by what ``r`` leaves unknown.

  A random walk's unit-circle mode is driven by noise, which the attacker never averages
  out: the unknown setpoint can hide the controller state.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg

from confaudit._validate import FloatArray, frozen
from confaudit.maths import riccati
from confaudit.maths.closedloop import ClosedLoop, closed_loop, lyapunov, spectral_radius
from confaudit.maths.stronger import SEVERITY
from confaudit.maths.theory import (
    Convergence,
    TheoryOptions,
    TheoryResult,
    Verdict,
    leak_time,
    residual_verdict,
)
from confaudit.model.records import Model

#: ``tr Sc <= ZERO_RTOL x prior`` counts as zero (as for the tapped attackers).
ZERO_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class AugmentedLoop:
    """The decorrelated loop ``[x; xc; r]`` of the attacker that does not know ``r``."""

    Az: FloatArray
    Cz: FloatArray
    Q: FloatArray
    R: FloatArray
    Sigma0: FloatArray
    n_x: int
    n_c: int
    n_r: int

    @property
    def controller_block(self) -> slice:
        return slice(self.n_x, self.n_x + self.n_c)


def reference_input(model: Model, cl: ClosedLoop) -> FloatArray:
    """``Gr = [B Fr; Er]``: how ``r`` enters ``z = [x; xc]``."""
    ref, plant, c = model.reference, model.plant, model.controller
    assert ref is not None and plant is not None and c.n_u is not None
    return np.vstack([plant.B @ ref.feedthrough(c.n_u), ref.E])


def augmented_loop(model: Model, cl: ClosedLoop) -> AugmentedLoop | None:
    """The augmented loop and its prior (module docstring); ``None`` when the closed
    loop has no stationary covariance or no model of ``r`` is stated."""
    ref = model.reference
    if ref is None or ref.Sigma is None or cl.Sigma0 is None:
        return None
    assert ref.A is not None
    n_z, n_r = cl.n_z, ref.n_r
    Gr = reference_input(model, cl)
    Az = np.block([[cl.Az, Gr], [np.zeros((n_r, n_z)), ref.A]])
    Q = scipy.linalg.block_diag(cl.Q, ref.Sigma)
    Cz = np.hstack([cl.Cz, np.zeros((cl.n_y, n_r))])
    # without Sigma0, rho(Ar) < 1 (the record insists): r's stationary covariance
    S0 = ref.Sigma0 if ref.Sigma0 is not None else lyapunov(ref.A, ref.Sigma, "reference.Sigma0")
    M = np.linalg.solve(np.eye(n_z) - cl.Az_prime, Gr)
    prior = np.block([[cl.Sigma0 + M @ S0 @ M.T, M @ S0], [S0 @ M.T, S0]])
    return AugmentedLoop(
        frozen(Az),
        frozen(Cz),
        frozen(Q),
        frozen(np.array(cl.R)),
        frozen(0.5 * (prior + prior.T)),
        cl.n_x,
        cl.n_c,
        n_r,
    )


@dataclass(frozen=True, eq=False)
class SetpointVerdicts:
    """The verdict for an attacker that knows the setpoint and for one that does not.

    ``unknown`` is ``None`` when it cannot be judged; ``why_not`` then says why.
    """

    known: TheoryResult
    unknown: TheoryResult | None
    why_not: str | None
    n_r: int
    random_walk: bool

    @property
    def hides(self) -> bool | None:
        """The unknown setpoint gives away less than the known one."""
        if self.unknown is None:
            return None
        return SEVERITY[self.unknown.verdict] < SEVERITY[self.known.verdict]

    def to_json(self) -> dict[str, Any]:
        return {
            "inputs": self.n_r,
            "random_walk": self.random_walk,
            "known": _summary(self.known),
            "unknown": None if self.unknown is None else _summary(self.unknown),
            "unknown_not_judged": self.why_not,
            "unknown_hides": self.hides,
        }


def _summary(r: TheoryResult) -> dict[str, Any]:
    return {
        "verdict": str(r.verdict),
        "perfectly_estimable": r.perfectly_estimable,
        "convergence": str(r.convergence),
        "attacker_error_trace": r.attacker_error_trace,
        "prior_trace": r.prior_trace,
        "residual_ratio": r.residual_ratio,
        "leak_time": r.leak_time,
        "riccati_converged_at": r.converged_at,
        "notes": list(r.notes),
    }


def judge_setpoint(
    model: Model,
    known: TheoryResult,
    options: TheoryOptions | None = None,
    *,
    closed: ClosedLoop | None = None,
    paper_attacker: bool = True,
) -> SetpointVerdicts:
    """Both attackers of a model with a ``[reference]``.

    ``known`` is the verdict already computed for the model (a known ``r`` changes no
    covariance, so it is the verdict of the attacker that knows ``r``). The attacker that
    does not know ``r`` is the paper's (every sensor, the predictor), judged by eq. (6) on
    the augmented loop; ``paper_attacker`` false (``known`` is another attacker's) leaves
    it unjudged.
    """
    ref = model.reference
    assert ref is not None and ref.A is not None
    opt = options or TheoryOptions()
    walk = bool(np.array_equal(ref.A, np.eye(ref.n_r)))

    def verdicts(unknown: TheoryResult | None, why: str | None) -> SetpointVerdicts:
        return SetpointVerdicts(known, unknown, why, ref.n_r, walk)

    if not paper_attacker:
        return verdicts(
            None,
            "the attacker that does not know r is judged as the paper's only (every "
            "sensor, the predictor)",
        )
    if model.plant is None or model.controller.C is None:
        return verdicts(
            None,
            "an unknown setpoint drives the controller; without a plant model (and the "
            "actuator map) nothing describes what it does to y",
        )
    if ref.Sigma is None:
        return verdicts(None, "no model of r is stated (reference.Sigma)")
    cl = closed if closed is not None else closed_loop(model)
    aug = augmented_loop(model, cl)
    if aug is None:
        return verdicts(None, "the closed loop is unstable: no stationary covariance")
    seq = riccati.recursion(
        aug.Az,
        aug.Cz,
        aug.Q,
        aug.R,
        aug.Sigma0,
        opt.horizon,
        aug.controller_block,
        backend=opt.backend,
    )
    return verdicts(_unknown_verdict(known, aug, seq, opt), None)


def _unknown_verdict(
    known: TheoryResult, aug: AugmentedLoop, seq: riccati.RiccatiSequence, opt: TheoryOptions
) -> TheoryResult:
    blk = aug.controller_block
    prior = float(np.trace(aug.Sigma0[blk, blk]))
    value = max(float(seq.trace_c[-1]), 0.0)
    conv = seq.converged_at
    zero = ZERO_RTOL * prior
    rho = spectral_radius(aug.Az[aug.n_x + aug.n_c :, aug.n_x + aug.n_c :])
    notes = [
        "the setpoint r is unknown to the attacker: it estimates [x; xc; r] with the stated "
        f"model of r (rho(Ar) = {rho:.6g}); the limit of eq. (6) on that augmented loop decides"
    ]
    if value <= zero and conv is not None:
        verdict, convergence = Verdict.LEAKS, Convergence.EXPONENTIAL
    elif value <= zero:
        verdict, convergence = Verdict.LEAKS_SLOWLY, Convergence.SUB_EXPONENTIAL
        notes.append("the error tends to zero, slower than exponentially")
    else:
        convergence = Convergence.NONE
        ratio = value / prior if prior > 0 else None
        verdict = residual_verdict(ratio, opt)
        if conv is None:
            notes.append(
                "the recursion had not converged within the horizon: attacker_error_trace "
                "is its value there, an upper bound on the limit"
            )
    return replace(
        known,
        verdict=verdict,
        perfectly_estimable=verdict in (Verdict.LEAKS, Verdict.LEAKS_SLOWLY),
        convergence=convergence,
        attacker_error_trace=value,
        prior_trace=prior,
        residual_ratio=value / prior if prior > 0 else None,
        leak_time=leak_time(seq.trace_c, prior, opt.epsilon),
        attacker_error_trace_at_horizon=float(seq.trace_c[-1]),
        converged_at=conv,
        sequence=seq,
        notes=tuple(notes),
        basis="numerical",
        cross_check=None,
        stronger_attackers=None,
        attacker=None,
    )


@dataclass(frozen=True, eq=False)
class KnownReference:
    """An audit with the setpoint logged: where ``r`` came from, how many grid points held
    an earlier value, and the two setpoint verdicts (:func:`judge_setpoint`)."""

    source: str
    held_samples: int
    verdicts: SetpointVerdicts

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "held_samples": self.held_samples, **self.verdicts.to_json()}


def hold_last(r: FloatArray) -> tuple[FloatArray, int]:
    """``r`` on the grid with each missing (NaN) row holding the last value before it (a
    setpoint is published when it changes), rows before the first holding the first; and
    how many rows were filled. ``r`` must have a finite row."""
    r = np.array(r, dtype=float)
    ok = np.all(np.isfinite(r), axis=1)
    first = int(np.argmax(ok))
    idx = np.where(ok, np.arange(r.shape[0]), 0)
    np.maximum.accumulate(idx, out=idx)
    idx[:first] = first
    return frozen(r[idx]), int(np.count_nonzero(~ok))


def reference_response(
    model: Model, r: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """What the known setpoint ``r`` (``(samples, nr)``) adds to ``y``, ``xc`` and ``u``.

    The loop is linear, so ``y = y_free + y_r`` (and so for ``xc``, ``u``), where the
    ``r``-part obeys the loop driven by ``r`` alone (module docstring)::

        z_r(k+1) = Az' z_r(k) + Gr r(k),   z_r(0) = (I - Az')^-1 Gr r(0)  (settled)
        y_r = C x_r,   u_r = Cc xc_r + Dc y_r + Fr r

    and ``y_free``, ``xc_free``, ``u_free`` are a log of the loop without ``r``: the
    attacker that knows ``r`` is the attacker of that log. Without a plant model, ``y`` is
    taken as it is and only the controller is split: ``s(k+1) = Ac s(k) + Er r(k)``,
    ``s(0) = 0``, ``xc_r = s``, ``u_r = Cc s + Fr r`` (the replica's error is then that of
    the log without ``r``). ``u_r`` is ``None`` without an actuator map.
    """
    ref, plant, c = model.reference, model.plant, model.controller
    assert ref is not None
    n, n_c = r.shape[0], c.n_c
    if plant is None or c.C is None:
        s = np.zeros((n, n_c))
        for k in range(n - 1):
            s[k + 1] = c.A @ s[k] + ref.E @ r[k]
        y_r = np.zeros((n, c.n_y))
        u_r = None if c.C is None else s @ c.C.T + r @ ref.feedthrough(c.C.shape[0]).T
        return frozen(y_r), frozen(s), None if u_r is None else frozen(u_r)
    cl = closed_loop(model)
    Gr = reference_input(model, cl)
    z = np.zeros((n, cl.n_z))
    if cl.Sigma0 is not None:
        z[0] = np.linalg.solve(np.eye(cl.n_z) - cl.Az_prime, Gr @ r[0])
    for k in range(n - 1):
        z[k + 1] = cl.Az_prime @ z[k] + Gr @ r[k]
    assert c.D is not None
    y_r = z[:, : cl.n_x] @ plant.C.T
    xc_r = z[:, cl.n_x :]
    u_r = xc_r @ c.C.T + y_r @ c.D.T + r @ ref.feedthrough(c.C.shape[0]).T
    return frozen(y_r), frozen(xc_r), frozen(u_r)
