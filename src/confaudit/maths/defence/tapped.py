"""Noise designed against a chosen tapped attacker, and the proof that none can help.

The attacker of :mod:`confaudit.maths.access` taps some sensor and actuator rows,
``m = H z + L_v eps``, over the closed loop ``z+ = Az' z + L_xi eps``. A designed noise
covariance ``V`` enters linearly::

    Q'(V) = Q' + Eq V Eq^T,   Sm(V) = Sm + Eq V Er^T,   Rm(V) = Rm + Er V Er^T

* controller-state noise ``nu`` (``V = Sigma_nu``, Section 4.1): ``Eq = [0; I]``,
  ``Er = 0``; its cost is the paper's ``tr dSigma0`` (eq. 10);
* actuator noise ``eta`` added to the command (``u + eta``, ``V = Sigma_eta``): ``Eq =
  [B; 0]``, ``Er = [0; T]`` (a tapped actuator row carries ``eta``); its cost is the
  plant's ``tr dSigma0_xx = E ||x||^2`` increase.

The cost is ``<W, V>`` with ``W = Eq^T Wo Eq``, ``Wo = Az'^T Wo Az' + M`` (``M = I`` or the
plant block), i.e. eq. (10) with ``dSigma0`` eliminated as in :mod:`.sdp`.

**Predictor.** ``P`` (``Cov(z(k) | m(0..k-1))``) satisfies the Riccati inequality::

    [[Az' P Az'^T + Q'(V) - P,  Az' P H^T + Sm(V)],
     [(Az' P H^T + Sm(V))^T,    H P H^T + Rm(V)  ]]  >= 0.

Every feasible ``P`` satisfies ``P <= R(P)`` (``R`` the Riccati map, monotone), hence
``P <= Sigma0`` and, iterating, ``P <= R^k(Sigma0) -> P_inf``, the limit of the tap
recursion from ``Sigma0``: ``P_inf`` is the largest feasible ``P``, so maximising a trace
of ``P`` over ``(P, V)`` maximises the attacker's stationary error.

**Filter.** ``Pf = P - P H^T (H P H^T + Rm)^- H P`` is a Schur complement: matrix-concave
and non-decreasing in ``P`` (it is ``min_K (I - K H) P (I - K H)^T + K Rm K^T``). One more
LMI, ``[[T P T^T - Y, T P H^T], [H P T^T, H P H^T + Rm(V)]] >= 0`` (``T`` selects the
block of interest), gives ``Y <= T Pf T^T`` (the range condition holds as ``P >= 0``), and
``max tr Y`` is attained at ``P = P_inf``.

**Fixed-lag smoother.** The filter of the state augmented with ``L`` delayed copies,
``zeta(k) = [z(k); ...; z(k-L)]``, estimates its last block from ``m(0..k)``: the smoother
of lag ``L``. The same two LMIs on the augmented system are exact. Their size is
``(L + 1) n_z``; above :data:`MAX_SDP_LAG` the SDP is solved at that lag instead, a
relaxation: for any ``V`` the lag-``L`` error is at most the lag-``MAX_SDP_LAG`` error,
so the SDP optimum bounds the best lag-``L`` design, and the gap (optimum minus the
design's lag-``L`` error by the tap recursion) is reported.

**When no controller-state noise helps.** ``Sigma_nu`` changes neither ``H`` nor the
noise of ``m``: the combinations ``N m`` with ``N L_v = 0`` reveal ``N H z`` exactly at
every step. If ``rank [N H; E_c^T] = rank N H`` (``E_c`` selecting ``xc``), ``xc(k)`` is a
linear function of them, and the filter's and the smoother's error on ``xc`` is zero
whatever ``Sigma_nu`` is (:func:`certificate`). Actuator noise puts noise on those rows.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import DefenceError
from confaudit.maths.access import Access, Estimate, TapModel, psd_sqrt, tap_model
from confaudit.maths.closedloop import closed_loop, lyapunov
from confaudit.maths.defence.sdp import CVXPY_NAME, Objective, SolverName, Tolerance, _cvxpy
from confaudit.maths.taprecursion import TapSequence, tap_recursion
from confaudit.model.records import Controller, Model

#: Largest smoother lag solved exactly (the augmented LMI grows as ``(L+1) n_z``; cvxpy's
#: set-up took 2 s at lag 5 and 44 s at lag 8 for the three-tank loop).
MAX_SDP_LAG = 5
#: Rank tolerance of the certificate, relative to the largest singular value.
CERT_RTOL = 1e-9
#: Statuses accepted from the solver; an inaccurate one only if the recomputation agrees.
_ACCEPTED = ("optimal", "optimal_inaccurate")

_TIGHT: dict[SolverName, dict[str, Any]] = {
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 400},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200_000},
}


class Noise(StrEnum):
    """Which noise is designed: the controller's state noise or the actuator command's."""

    CONTROLLER = "controller"
    ACTUATOR = "actuator"


@dataclass(frozen=True)
class Certificate:
    """The rank argument: the noise-free combinations of the tapped rows against ``xc``.

    ``known_rank`` is ``rank N H`` (the dimension of what is known exactly about ``z``),
    ``controller_rank`` the rank of its restriction to ``xc`` when the plant part is
    eliminated; ``determined`` is true when ``xc`` is a function of the known part.
    ``sensors``/``actuators`` are the tapped rows that enter a noise-free combination.
    """

    access: Access
    n_c: int
    known_rank: int
    controller_rank: int
    determined: bool
    sensors: tuple[int, ...]
    actuators: tuple[int, ...]

    @property
    def applies(self) -> bool:
        """No controller-state noise helps: ``xc`` determined and the attacker not a
        predictor (the predictor never sees the current step's rows)."""
        return self.determined and self.access.estimate is not Estimate.PREDICTOR

    def to_json(self) -> dict[str, Any]:
        return {
            "applies": self.applies,
            "determined": self.determined,
            "n_c": self.n_c,
            "known_rank": self.known_rank,
            "controller_rank": self.controller_rank,
            "noise_free_sensors": list(self.sensors),
            "noise_free_actuators": list(self.actuators),
            "access": self.access.to_json(),
        }


def certificate(tm: TapModel) -> Certificate:
    """The rank test of the module docstring for one tap set."""
    n_m, n_x, n_c = tm.n_m, tm.n_x, tm.n_c
    access = tm.access
    if n_m == 0:
        return Certificate(access, n_c, 0, 0, False, (), ())
    Lv = np.asarray(tm.L_v)
    U, sv, _ = np.linalg.svd(Lv, full_matrices=True)
    top = max(float(sv[0]) if sv.size else 0.0, float(np.sqrt(np.max(tm.scale))), 1e-300)
    rank_v = int(np.sum(sv > CERT_RTOL * top))
    N = U[:, rank_v:].T  # rows: noise-free combinations of m
    if N.shape[0] == 0:
        return Certificate(access, n_c, 0, 0, False, (), ())
    M = N @ np.asarray(tm.H)
    hs = max(float(np.linalg.norm(tm.H, 2)), 1e-300)

    def rank(X: FloatArray) -> int:
        if X.size == 0:
            return 0
        s = np.linalg.svd(X, compute_uv=False)
        return int(np.sum(s > CERT_RTOL * hs))

    r = rank(M)
    Ec = np.hstack([np.zeros((n_c, n_x)), np.eye(n_c)])
    determined = rank(np.vstack([M, Ec])) == r
    # the part of the known functionals that involves no plant state: project out M's x part
    Mx, Mc = M[:, :n_x], M[:, n_x:]
    if Mx.size and np.linalg.norm(Mx) > CERT_RTOL * hs:
        Ux, sx, _ = np.linalg.svd(Mx, full_matrices=True)
        rx = int(np.sum(sx > CERT_RTOL * hs))
        Mc = Ux[:, rx:].T @ Mc
    involved = np.max(np.abs(N), axis=0) > 1e-9 if N.size else np.zeros(n_m, bool)
    n_s = len(access.sensors)
    sensors = tuple(access.sensors[i] for i in range(n_s) if involved[i])
    actuators = tuple(a for j, a in enumerate(access.actuators) if involved[n_s + j])
    return Certificate(access, n_c, r, rank(Mc), determined, sensors, actuators)


@dataclass(frozen=True, eq=False)
class NoiseMap:
    """How the designed covariance ``V`` enters (module docstring): ``Eq``, ``Er`` and the
    cost weight ``W`` (``cost = <W, V>``)."""

    noise: Noise
    Eq: FloatArray
    Er: FloatArray
    W: FloatArray

    @property
    def size(self) -> int:
        return int(self.Eq.shape[1])


def noise_map(model: Model, tm: TapModel, noise: Noise) -> NoiseMap:
    """``Eq``, ``Er``, ``W`` for ``noise`` on the tap model ``tm`` of ``model``."""
    n_x, n_c, n_z = tm.n_x, tm.n_c, tm.n_z
    A = np.asarray(tm.Az_prime)
    if noise is Noise.CONTROLLER:
        Eq = np.vstack([np.zeros((n_x, n_c)), np.eye(n_c)])
        Er = np.zeros((tm.n_m, n_c))
        cost = np.eye(n_z)
    else:
        plant = model.plant
        assert plant is not None
        n_u = plant.n_u
        Eq = np.vstack([np.asarray(plant.B), np.zeros((n_c, n_u))])
        Et = np.eye(n_u)[list(tm.access.actuators)]
        Er = np.vstack([np.zeros((len(tm.access.sensors), n_u)), Et])
        cost = np.zeros((n_z, n_z))
        cost[:n_x, :n_x] = np.eye(n_x)
    Wo = lyapunov(A.T, cost, "cost Gramian of Az'")
    W = Eq.T @ Wo @ Eq
    return NoiseMap(noise, frozen(Eq), frozen(Er), frozen(0.5 * (W + W.T)))


def with_noise(tm: TapModel, nm: NoiseMap, V: FloatArray) -> TapModel:
    """The tap model with the designed noise ``V`` added (a new column block of ``eps``):
    the input of the tap recursion that verifies a design, built without the SDP."""
    F = psd_sqrt(np.asarray(V))
    L_xi = np.hstack([np.asarray(tm.L_xi), np.asarray(nm.Eq) @ F])
    L_v = np.hstack([np.asarray(tm.L_v), np.asarray(nm.Er) @ F])
    dQ = np.asarray(nm.Eq) @ np.asarray(V) @ np.asarray(nm.Eq).T
    dS0 = lyapunov(np.asarray(tm.Az_prime), 0.5 * (dQ + dQ.T), "dSigma0 (eq. 10)")
    Sigma0 = np.asarray(tm.Sigma0) + dS0
    R = L_v @ L_v.T
    H = np.asarray(tm.H)
    return replace(
        tm,
        Q_prime=frozen(L_xi @ L_xi.T),
        Sigma0=frozen(0.5 * (Sigma0 + Sigma0.T)),
        L_xi=frozen(L_xi),
        L_v=frozen(L_v),
        R=frozen(0.5 * (R + R.T)),
        S=frozen(L_xi @ L_v.T),
        scale=frozen(np.diag(H @ Sigma0 @ H.T + R).copy()),
    )


@dataclass(frozen=True, eq=False)
class TappedSdp:
    """What the solver returned, rescaled, with its own residuals.

    ``lmi_residual``: the most negative eigenvalue of the LMIs at the returned point,
    relative to their largest (0 when they hold); ``budget`` the SDP's ``<W, V>``.
    """

    V: FloatArray
    objective: float
    budget: float
    solver: SolverName
    status: str
    iterations: int | None
    tolerance: Tolerance
    lag: int | None
    lmi_residual: float


def _blocks(
    tm: TapModel, estimate: Estimate, lag: int, objective: Objective
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The (augmented) system and the selector ``T`` of the block whose error is maximised."""
    nz, nm = tm.n_z, tm.n_m
    L = lag if estimate is Estimate.SMOOTHER else 0
    n = nz * (L + 1)
    A = np.zeros((n, n))
    A[:nz, :nz] = tm.Az_prime
    for i in range(L):
        A[nz * (i + 1) : nz * (i + 2), nz * i : nz * (i + 1)] = np.eye(nz)
    H = np.zeros((nm, n))
    H[:, :nz] = tm.H
    Q = np.zeros((n, n))
    Q[:nz, :nz] = tm.Q_prime
    S = np.zeros((n, nm))
    S[:nz] = tm.S
    rows = range(tm.n_x, nz) if objective is Objective.CONTROLLER else range(nz)
    T = np.zeros((len(rows), n))
    for i, r in enumerate(rows):
        T[i, n - nz + r] = 1.0
    return A, H, Q, S, np.asarray(tm.R), T


def solve_tapped(
    tm: TapModel,
    nm: NoiseMap,
    gamma: float,
    objective: Objective,
    lag: int,
    solver: SolverName,
    tolerance: Tolerance = "default",
) -> TappedSdp:
    """Maximise the attacker's stationary error over ``V >= 0`` with ``<W, V> <= gamma``.

    Raises
    ------
    DefenceError
        The solver failed or stopped with a status other than optimal (or inaccurate).
    """
    cp = _cvxpy()
    est = tm.access.estimate
    A, H, Q, S, R, T = _blocks(tm, est, lag, objective)
    n, nv = A.shape[0], nm.size
    Eq = np.zeros((n, nv))
    Eq[: tm.n_z] = nm.Eq
    Er = np.asarray(nm.Er)
    # the LMIs are homogeneous in (P, Q, S, R, V): scale to O(1) as in .sdp
    s = (float(np.trace(tm.Sigma0)) + gamma) / tm.n_z
    P = cp.Variable((n, n), symmetric=True)
    V = cp.Variable((nv, nv), symmetric=True)
    off = A @ P @ H.T + S / s + Eq @ V @ Er.T
    Om = H @ P @ H.T + R / s + Er @ V @ Er.T
    ric = cp.bmat([[A @ P @ A.T + Q / s + Eq @ V @ Eq.T - P, off], [off.T, Om]])
    ric = 0.5 * (ric + ric.T)
    cons = [ric >> 0, P >> 0, V >> 0, cp.trace(np.asarray(nm.W) @ V) <= gamma / s]
    lmis = [ric]
    if est is Estimate.PREDICTOR:
        target = cp.trace(T @ P @ T.T)
    else:
        k = T.shape[0]
        Y = cp.Variable((k, k), symmetric=True)
        fil = cp.bmat([[T @ P @ T.T - Y, T @ P @ H.T], [H @ P @ T.T, Om]])
        fil = 0.5 * (fil + fil.T)
        cons.append(fil >> 0)
        lmis.append(fil)
        target = cp.trace(Y)
    problem = cp.Problem(cp.Maximize(target), cons)
    label = CVXPY_NAME[solver]
    try:
        with warnings.catch_warnings():
            # the status is checked below, and the design by the tap recursion after that
            warnings.filterwarnings("ignore", "Solution may be inaccurate", UserWarning)
            problem.solve(solver=label, **(_TIGHT[solver] if tolerance == "tight" else {}))
    except cp.SolverError as exc:
        raise DefenceError(f"{label} failed ({' '.join(str(exc).split())})") from None
    status = str(problem.status)
    if status not in _ACCEPTED or V.value is None:
        raise DefenceError(f"defence SDP not solved: {label} stopped with status {status}")
    stats = problem.solver_stats
    iters = None if stats is None or stats.num_iters is None else int(stats.num_iters)
    worst = 0.0
    for lmi in lmis:
        M = np.asarray(lmi.value, dtype=float)
        w = np.linalg.eigvalsh(0.5 * (M + M.T))
        worst = min(worst, float(w[0]) / max(float(np.max(np.abs(w))), 1e-300))
    Vv = np.asarray(V.value, dtype=float) * s
    Vv = 0.5 * (Vv + Vv.T)
    return TappedSdp(
        V=frozen(Vv),
        objective=float(problem.value) * s,
        budget=float(np.sum(np.asarray(nm.W) * Vv)),
        solver=solver,
        status=status,
        iterations=iters,
        tolerance=tolerance,
        lag=lag if est is Estimate.SMOOTHER else None,
        lmi_residual=-worst,
    )


def attacker_error(
    tm: TapModel, objective: Objective, horizon: int, lag: int | None = None
) -> tuple[float, TapSequence]:
    """The attacker's stationary error by the tap recursion (independent of any SDP):
    ``tr`` of its limit on ``xc`` (``controller``) or on ``z`` (``whole``, not for the
    smoother)."""
    a = tm.access
    use_lag = a.lag if lag is None else lag
    smooth = 0 if a.estimate is Estimate.SMOOTHER else None
    seq = tap_recursion(tm, horizon, lag=use_lag, smooth_steps=smooth)
    if objective is Objective.CONTROLLER or a.estimate is Estimate.SMOOTHER:
        return seq.limit(a.estimate), seq
    return float(np.trace(seq.final(a.estimate))), seq


def defended_model(model: Model, Sigma_nu: FloatArray, gamma: float, against: str) -> Model:
    """``model`` with ``Sigma_nu`` added to its controller's (the file a design writes)."""
    c = model.controller
    total = np.array(Sigma_nu) if c.Sigma_nu is None else np.asarray(c.Sigma_nu) + Sigma_nu
    name = None if model.name is None else f"{model.name}, defended against {against} ({gamma:g})"
    return model.with_controller(
        Controller(c.A, c.B, c.C, c.D, 0.5 * (total + total.T), c.y_offset, c.state_basis),
        name=name,
    )


def base_tap_model(model: Model, access: Access) -> TapModel:
    """The tap model of ``access`` on ``model``'s closed loop (a stable one required)."""
    cl = closed_loop(model)
    if cl.Sigma0 is None:
        raise DefenceError(
            f"closed loop unstable (rho(Az') = {cl.closed_loop_spectral_radius:.6g} >= 1): "
            "no stationary covariance, so no degradation budget (Assumption 2)"
        )
    return tap_model(model, cl, access)
